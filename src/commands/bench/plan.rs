//! A bench's plan: which (learner, seed) cells it trains and with what, resolved once from
//! the command line and written to `plan.json`, so that a cell run alone (`deconfound
//! cell`) and `deconfound collect` read the same budget, options and expert as the bench.

use super::record::{Cell, TaskRecord};
use super::COMMIT;
use agents::orchestration::learners::{self, Algo, Budget};
use agents::presets::Preset;
use agents::records::checkpoint::{load_json, save_json};
use anyhow::{bail, Context};
use envs::{EnvKind, EnvOptions};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

const PLAN_FILE: &str = "plan.json";

/// The files `collect` writes into a bench's folder.
pub const SUMMARY_FILES: [&str; 6] = [
    "summary.json",
    "summary.md",
    "curves.png",
    "recording.rrd",
    "belief_ablation.json",
    "belief_ablation-deconfounded-offline.json",
];

/// The folders a bench writes into its own beside `plan.json` and [`SUMMARY_FILES`].
const OUTPUT_FOLDERS: [&str; 3] = ["cells", "curves", "slurm"];

/// The most training seeds of one learner in a bench (`--seeds`, `plan.json`).
pub const MAX_SEEDS: u64 = 1000;

/// Everything a bench's cells share, and which cells there are.
#[derive(Debug, Clone)]
pub struct Plan {
    pub kind: EnvKind,
    pub preset: Preset,
    /// In table order; cell `i` is learner `i / seeds`, seed `i % seeds`.
    pub algos: Vec<Algo>,
    pub seeds: u64,
    pub budget: Budget,
    pub env_options: EnvOptions,
    /// The expert's folder given with `--expert` (none: the shipped expert).
    pub expert: Option<PathBuf>,
    /// The summary may leave out finished cells that are not in this plan.
    pub subset: bool,
    /// The bench's command line, recorded in the summary.
    pub command: String,
}

/// `plan.json`: the plan with names for its learners, and the commit that wrote it.
#[derive(Serialize, Deserialize)]
struct PlanFile {
    env: String,
    preset: String,
    algos: Vec<String>,
    seeds: u64,
    budget: Budget,
    env_options: EnvOptions,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    expert: Option<PathBuf>,
    subset: bool,
    command: String,
    commit: String,
}

/// One cell of a plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CellId {
    pub algo: Algo,
    pub seed: u64,
}

impl CellId {
    /// `<algo>-seed<S>`: the cell's file and folder name under `cells/`.
    pub fn name(self) -> String {
        format!("{}-seed{}", self.algo, self.seed)
    }

    /// The cell's checkpoint folder.
    pub fn dir(self, cells_dir: &Path) -> PathBuf {
        cells_dir.join(self.name())
    }

    /// The finished cell's scores.
    pub fn file(self, cells_dir: &Path) -> PathBuf {
        cells_dir.join(format!("{}.json", self.name()))
    }
}

impl std::fmt::Display for CellId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.algo, self.seed)
    }
}

/// Largest magnitude of a score in a cell: far beyond any return these envs can give.
const MAX_SCORE: f64 = 1e9;

/// A cell's scores as a bench writes them: finite, in range, one return per evaluation
/// episode whose mean is the recorded mean (an edited or damaged cell would otherwise mix
/// inconsistent numbers into the summary).
fn check_scores(cell: &Cell, eval_episodes: usize) -> Result<(), String> {
    let in_range = |x: f64| x.is_finite() && x.abs() <= MAX_SCORE;
    if !in_range(cell.online_return) || !in_range(cell.metric) {
        return Err(format!(
            "its return {:?} or metric {:?} is not a finite number within ±{MAX_SCORE:e}",
            cell.online_return, cell.metric
        ));
    }
    if !(cell.wall_s.is_finite() && cell.wall_s >= 0.0) {
        return Err(format!("its wall time {:?} is not a duration", cell.wall_s));
    }
    let returns = &cell.episode_returns;
    if returns.is_empty() {
        // Written before they were recorded: the collect re-evaluates it.
        return Ok(());
    }
    if returns.len() != eval_episodes {
        return Err(format!(
            "it records {} episode returns, not one per evaluation episode ({eval_episodes})",
            returns.len()
        ));
    }
    if !returns.iter().all(|&r| in_range(r)) {
        return Err("an episode return is not a finite number in range".into());
    }
    let mean = returns.iter().sum::<f64>() / returns.len() as f64;
    if (mean - cell.online_return).abs() > 1e-9 * cell.online_return.abs().max(1.0) {
        return Err(format!(
            "its episode returns average {mean} where it records a mean of {}",
            cell.online_return
        ));
    }
    // The metric likewise, from what it is the mean of (cells of older versions record
    // neither per-episode metrics nor, on the robots, anything else to check it by).
    let (parts, of) = if !cell.episode_metrics.is_empty() {
        if cell.episode_metrics.len() != eval_episodes {
            return Err(format!(
                "it records {} episode metrics, not one per evaluation episode ({eval_episodes})",
                cell.episode_metrics.len()
            ));
        }
        (&cell.episode_metrics, "episode metrics")
    } else if !cell.best_arm_online.is_empty() {
        (&cell.best_arm_online, "best-arm rates")
    } else {
        return Ok(());
    };
    let mean = parts.iter().sum::<f64>() / parts.len() as f64;
    if !parts.iter().all(|x| x.is_finite()) || (mean - cell.metric).abs() > 1e-9 * cell.metric.abs().max(1.0) {
        return Err(format!(
            "its {of} average {mean} where it records a metric of {}",
            cell.metric
        ));
    }
    Ok(())
}

impl Plan {
    /// Checks the learners (known, applying to the env with `options`, each named once);
    /// by default every learner that runs there.
    pub fn algos_for(kind: EnvKind, names: Option<&[String]>, options: &EnvOptions) -> anyhow::Result<Vec<Algo>> {
        let algos: Vec<Algo> = match names {
            None => Algo::for_env(kind)
                .into_iter()
                .filter(|a| a.runs_with(kind, options))
                .collect(),
            Some(names) => names
                .iter()
                .map(|n| Algo::parse_for(n, kind).map_err(anyhow::Error::msg))
                .collect::<anyhow::Result<_>>()?,
        };
        if let Some(a) = algos.iter().find(|a| !a.runs_with(kind, options)) {
            bail!("`{a}` does not run on {kind} with these options: it has no exact posterior for ant-goal's polar indicator");
        }
        if let Some(twice) = algos
            .iter()
            .enumerate()
            .find_map(|(i, a)| algos[..i].contains(a).then_some(a))
        {
            bail!("--algos names `{twice}` twice; name each learner once");
        }
        Ok(algos)
    }

    /// The environment every cell trains and is evaluated in: the options with the
    /// budget's horizon.
    pub fn env(&self) -> EnvOptions {
        self.budget.env_options(&self.env_options)
    }

    /// Every cell, in index order.
    pub fn cells(&self) -> Vec<CellId> {
        self.algos
            .iter()
            .flat_map(|&algo| (0..self.seeds).map(move |seed| CellId { algo, seed }))
            .collect()
    }

    /// The cell at `index`, or a line saying how many cells there are.
    pub fn cell(&self, index: u64) -> anyhow::Result<CellId> {
        let cells = self.cells();
        usize::try_from(index)
            .ok()
            .and_then(|i| cells.get(i).copied())
            .with_context(|| {
                format!(
                    "cell index {index} is outside the plan, which has {} cells (0 to {})",
                    cells.len(),
                    cells.len().saturating_sub(1)
                )
            })
    }

    pub fn save(&self, out: &Path) -> anyhow::Result<()> {
        let file = PlanFile {
            env: self.kind.name().to_string(),
            preset: self.preset.name().to_string(),
            algos: self.algos.iter().map(|a| a.name().to_string()).collect(),
            seeds: self.seeds,
            budget: self.budget.clone(),
            env_options: self.env_options.clone(),
            expert: self.expert.clone(),
            subset: self.subset,
            command: self.command.clone(),
            commit: COMMIT.to_string(),
        };
        Ok(save_json(&out.join(PLAN_FILE), &file)?)
    }

    /// The plan a bench wrote into `out`.
    pub fn load(out: &Path) -> anyhow::Result<Plan> {
        let path = out.join(PLAN_FILE);
        if !path.exists() {
            bail!(
                "{} holds no plan.json; run `deconfound bench` with this --out first",
                out.display()
            );
        }
        let text = agents::records::checkpoint::read_json_text(&path)?;
        let bad = |e: String| anyhow::anyhow!("{}: {e}", path.display());
        let file: PlanFile = agents::records::checkpoint::from_json_strict(&text).map_err(bad)?;
        let kind: EnvKind = file.env.parse().map_err(bad)?;
        if !(1..=MAX_SEEDS).contains(&file.seeds) {
            return Err(bad(format!(
                "`seeds` is {}; it must be from 1 to {MAX_SEEDS}",
                file.seeds
            )));
        }
        if file.algos.is_empty() {
            return Err(bad("`algos` is empty; name at least one learner".into()));
        }
        let env_options = file.env_options;
        let algos = Plan::algos_for(kind, Some(file.algos.as_slice()), &env_options).map_err(|e| bad(e.to_string()))?;
        kind.make(&env_options)
            .map_err(|e| bad(format!("`env_options`: {e}")))?;
        file.budget
            .check(kind, &env_options)
            .map_err(|e| bad(format!("budget: {e}")))?;
        Ok(Plan {
            kind,
            preset: file.preset.parse().map_err(bad)?,
            algos,
            seeds: file.seeds,
            budget: file.budget,
            env_options,
            expert: file.expert,
            subset: file.subset,
            command: file.command,
        })
    }

    /// Refuses a plan whose summary would silently drop finished cells of `cells_dir`
    /// (`<algo>-seed<S>.json`) that it does not name, unless it is a subset.
    pub fn check_nothing_left_out(&self, cells_dir: &Path) -> anyhow::Result<()> {
        let Ok(entries) = std::fs::read_dir(cells_dir) else {
            return Ok(());
        };
        let cells = self.cells();
        let mut outside: Vec<String> = entries
            .flatten()
            .filter_map(|e| {
                let name = e.file_name().to_string_lossy().into_owned();
                let (algo, seed) = name.strip_suffix(".json")?.rsplit_once("-seed")?;
                let asked = cells
                    .iter()
                    .any(|c| c.algo.name() == algo && c.seed.to_string() == seed);
                (!asked).then(|| format!("{algo}/{seed}"))
            })
            .collect();
        outside.sort();
        if !outside.is_empty() && !self.subset {
            bail!(
                "{} holds finished cells this bench leaves out ({}); name the same --algos and --seeds, pass --subset to summarise only these, or use another --out",
                cells_dir.display(),
                outside.join(", ")
            );
        }
        Ok(())
    }

    /// The finished cell `id` in `cells_dir`, checked to belong to this plan (same env,
    /// learner, seed, preset, budget, options and expert, with a checkpoint that loads and
    /// agrees); `None` when it has not finished.
    pub fn finished(&self, cells_dir: &Path, id: CellId) -> anyhow::Result<Option<Cell>> {
        let path = id.file(cells_dir);
        if !path.exists() {
            return Ok(None);
        }
        let cell: Cell = load_json(&path)
            .with_context(|| format!("cannot reuse the finished cell {}; delete it to rerun", path.display()))?;
        let foreign = |what: String| {
            anyhow::anyhow!(
                "{} belongs to another bench ({what}); use another --out, or delete the cell to retrain it",
                path.display()
            )
        };
        if !cell.env.is_empty() && cell.env != self.kind.name() {
            return Err(foreign(format!("env {}", cell.env)));
        }
        if cell.preset != self.preset.name() || cell.algo != id.algo.name() || cell.seed != id.seed {
            return Err(foreign(format!(
                "{} seed {}, preset {}",
                cell.algo, cell.seed, cell.preset
            )));
        }
        let same_budget =
            cell.budget.as_ref().map(|cb| cb.of_learner(id.algo)) == Some(self.budget.of_learner(id.algo));
        // Compared as the env builds them: a cell recorded with the default (`{}`) serves a
        // plan that names the default value, and the other way round.
        let same_env = self.kind.resolve(&self.budget.env_options(&cell.env_options)) == self.kind.resolve(&self.env());
        if !same_budget || !same_env {
            return Err(foreign("another budget or other environment options".into()));
        }
        check_scores(&cell, self.budget.eval_episodes)
            .map_err(|e| anyhow::anyhow!("{}: {e}; delete the cell to retrain it", path.display()))?;
        if cell.expert != self.expert {
            return Err(foreign(match &cell.expert {
                Some(dir) => format!("the expert in {}", dir.display()),
                None => "the shipped expert".into(),
            }));
        }
        // Every checkpoint is checked now rather than after hours of training: it must
        // load, and say the same env, learner, seed and preset as its cell.
        let (_, meta) = learners::load(&id.dir(cells_dir), Some(self.kind)).with_context(|| {
            format!(
                "{} is finished but its checkpoint is unusable; delete the cell to retrain it",
                path.display()
            )
        })?;
        // The checkpoint may have been replaced since the cell finished (`train --overwrite`
        // into its folder): it must have been trained as the plan says, too.
        let same_checkpoint = meta.budget.of_learner(id.algo) == self.budget.of_learner(id.algo)
            && self.kind.resolve(&meta.env()) == self.kind.resolve(&self.env());
        if !same_checkpoint {
            bail!(
                "{}'s checkpoint was trained with another budget or other environment options than the cell records (replaced since?); delete cells/{} and cells/{}.json to retrain it",
                path.display(),
                id.name(),
                id.name()
            );
        }
        if meta.algo != cell.algo || meta.seed != cell.seed || meta.preset != cell.preset {
            bail!(
                "{} and its checkpoint disagree (the checkpoint is {} seed {}, preset {}); delete both to retrain the cell",
                path.display(),
                meta.algo,
                meta.seed,
                meta.preset
            );
        }
        Ok(Some(cell))
    }

    /// Refuses an output folder that holds what a bench writes but no plan: someone else's
    /// folder, whose files a bench would replace.
    pub fn check_folder(out: &Path) -> anyhow::Result<()> {
        if std::fs::symlink_metadata(out.join(PLAN_FILE)).is_ok() {
            return Plan::load(out).map(drop).with_context(|| {
                format!(
                    "{} holds a plan.json that is not a bench's plan; choose another --out",
                    out.display()
                )
            });
        }
        // An empty folder of a bench's own (`cells/` made just before a killed bench could
        // write its plan) is that bench's half-made folder, not someone else's.
        let empty_dir = |name: &&str| std::fs::read_dir(out.join(name)).is_ok_and(|mut d| d.next().is_none());
        let outputs: Vec<&str> = SUMMARY_FILES
            .iter()
            .chain(OUTPUT_FOLDERS.iter().filter(|name| !empty_dir(name)))
            .copied()
            .collect();
        super::super::support::refuse_to_replace(
            out,
            &outputs,
            "it is not a bench's folder (it has no plan.json), and a bench would replace them; choose another --out",
        )
    }

    /// Refuses to write this plan over another bench's in `out`: a bench folder holds one
    /// env, preset, environment, expert and set of evaluation episodes (`--subset` means
    /// fewer learners or seeds of the same bench, never another bench).
    pub fn check_same_bench(&self, out: &Path) -> anyhow::Result<()> {
        if std::fs::symlink_metadata(out.join(PLAN_FILE)).is_err() {
            return Ok(());
        }
        let old = Plan::load(out)?;
        let mut differs = Vec::new();
        if old.kind != self.kind {
            differs.push(format!("env {}", old.kind));
        }
        if old.preset != self.preset {
            differs.push(format!("preset {}", old.preset));
        }
        if self.kind.resolve(&old.env()) != self.kind.resolve(&self.env()) {
            differs.push("other environment options".to_string());
        }
        if old.expert != self.expert {
            differs.push("another expert".to_string());
        }
        if old.budget.eval_set != self.budget.eval_set {
            differs.push("the other evaluation set".to_string());
        }
        if !differs.is_empty() {
            bail!(
                "{} is the folder of another bench ({}); choose another --out",
                out.display(),
                differs.join(", ")
            );
        }
        Ok(())
    }

    /// Every finished cell (checked), and the indices of the cells still to train.
    pub fn progress(&self, cells_dir: &Path) -> anyhow::Result<(Vec<Cell>, Vec<usize>)> {
        let mut done = Vec::new();
        let mut todo = Vec::new();
        for (index, id) in self.cells().into_iter().enumerate() {
            match self.finished(cells_dir, id)? {
                Some(cell) => done.push(cell),
                None => todo.push(index),
            }
        }
        Ok((done, todo))
    }

    /// One line naming the unfinished cells at `todo`, with the log of the task that last
    /// tried each (when a Slurm task did).
    pub fn describe_unfinished(&self, cells_dir: &Path, todo: &[usize]) -> String {
        let cells = self.cells();
        let described: Vec<String> = todo
            .iter()
            .filter_map(|&i| cells.get(i))
            .map(|&id| {
                let dir = id.dir(cells_dir);
                let running = agents::records::lock::FolderLock::is_held(&dir);
                match (TaskRecord::read(&dir), running) {
                    (Some(task), true) => format!("{id} (running, log {})", task.log.display()),
                    (Some(task), false) => format!("{id} ({}, log {})", task.state(), task.log.display()),
                    (None, true) => format!("{id} (running)"),
                    (None, false) => id.to_string(),
                }
            })
            .collect();
        described.join(", ")
    }
}
