//! `bench`: plan the (learner, seed) cells, train the missing ones two at a time, and
//! summarise them; `report` writes the table, the figure and the recording.

mod report;
pub(crate) use report::{run_style, scores};

use super::{command_line, expert_for, print_json, take_output_folder, COMMIT};
use agents::acting::eval::{eval_seeds, mean_sem, run_lockstep, EVAL_SEED_BASE};
use agents::acting::policy::{evaluate, ExpertPolicy};
use agents::bandit::bench::return_at_best_arm_rate;
use agents::bandit::truth::best_arm_curves;
use agents::orchestration::checkpoint::{load_json, save_json, write_atomic};
use agents::orchestration::curve::{write_csv, CurvePoint};
use agents::orchestration::learners::{self, Algo, Budget, ImitatorMeta};
use agents::orchestration::presets::Preset;
use anyhow::{bail, Context};
use clap::Args;
use envs::{BanditParams, EnvKind, EnvOptions};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use report::{markdown, panels, record};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args, Debug)]
pub struct BenchArgs {
    #[arg(long)]
    env: EnvKind,
    /// Comma-separated learners (default: all that apply to the env).
    #[arg(long, value_delimiter = ',')]
    algos: Option<Vec<String>>,
    /// Training seeds per learner.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=1000))]
    seeds: u64,
    #[arg(long, default_value = "cpu")]
    preset: Preset,
    /// Output folder (default: results/<env>). A rerun with the same folder reuses the
    /// (learner, seed) cells that already finished.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    env_args: super::EnvArgs,
    #[command(flatten)]
    learner: super::LearnerArgs,
    #[command(flatten)]
    rerun: super::RerunArgs,
    /// Write the summary of only the learners and seeds asked for, though --out holds other
    /// finished cells (without it such a bench is refused: its summary would replace the
    /// fuller one).
    #[arg(long)]
    subset: bool,
    /// Also print summary.json on stdout.
    #[arg(long)]
    json: bool,
}

/// The finished cells in `cells_dir` (`<algo>-seed<S>.json`) that are not among `jobs`.
fn cells_outside(cells_dir: &Path, jobs: &[(Algo, u64)]) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(cells_dir) else {
        return Vec::new();
    };
    let mut outside: Vec<String> = entries
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let (algo, seed) = name.strip_suffix(".json")?.rsplit_once("-seed")?;
            let asked = jobs.iter().any(|(a, s)| a.name() == algo && s.to_string() == seed);
            (!asked).then(|| format!("{algo}/{seed}"))
        })
        .collect();
    outside.sort();
    outside
}

/// One finished (learner, seed) cell, saved as soon as it is done.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Cell {
    /// Empty in cells written before the env was recorded (their checkpoint names it).
    #[serde(default)]
    env: String,
    algo: String,
    seed: u64,
    preset: String,
    /// Mean return over the evaluation episodes, on the learner's own rollouts.
    online_return: f64,
    /// Mean task metric over the evaluation episodes.
    #[serde(default)]
    metric: f64,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    best_arm_online: Vec<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    best_arm_expert: Vec<f64>,
    #[serde(default)]
    curve: Vec<CurvePoint>,
    wall_s: f64,
    commit: String,
    /// What the cell was trained with (a bench reuses only cells of its own).
    #[serde(default)]
    budget: Option<Budget>,
    #[serde(default)]
    env_options: EnvOptions,
    /// The expert's folder given with `--expert` (none: the shipped expert).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    expert: Option<PathBuf>,
}

#[derive(Serialize)]
struct Gap {
    online: f64,
    expert: f64,
}

#[derive(Serialize)]
struct AlgoSummary {
    mean_return: f64,
    /// Standard error over training seeds.
    sem_return: f64,
    normalized: f64,
    mean_metric: f64,
    /// Training and evaluation time, summed over seeds.
    wall_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    best_arm_online: Option<Vec<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    best_arm_expert: Option<Vec<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    gap_to_true_conditional: Option<Gap>,
    #[serde(skip_serializing_if = "Option::is_none")]
    gap_to_true_interventional: Option<Gap>,
}

#[derive(Serialize)]
struct Summary {
    env: String,
    preset: String,
    seeds: u64,
    commit: &'static str,
    command: String,
    eval_episodes: usize,
    horizon: usize,
    metric_name: String,
    random_return: f64,
    expert_return: f64,
    expert_metric: f64,
    budget: Budget,
    /// The environment's options beside the budget's horizon (empty: its defaults).
    env_options: EnvOptions,
    algos: BTreeMap<String, AlgoSummary>,
    /// Elapsed time of this invocation (a resumed bench does not redo finished cells).
    wall_s: f64,
    /// Sum of every cell's training and evaluation time, whichever run trained it.
    cells_wall_s: f64,
    /// How many cells each commit trained (a resumed bench may mix commits).
    cell_commits: BTreeMap<String, usize>,
}

fn mean_curve(cells: &[&Cell], pick: impl Fn(&Cell) -> &Vec<f64>) -> Vec<f64> {
    let n = cells.len() as f64;
    let len = cells.first().map_or(0, |c| pick(c).len());
    (0..len)
        .map(|t| cells.iter().map(|c| pick(c)[t]).sum::<f64>() / n)
        .collect()
}

fn gap(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>() / a.len().max(1) as f64
}

/// What every cell of one bench shares.
struct Setup<'a> {
    kind: EnvKind,
    preset: Preset,
    budget: Budget,
    env_options: EnvOptions,
    expert: &'a dyn ExpertPolicy,
    expert_dir: Option<PathBuf>,
    /// Where the cells' curves stream (`--rerun`).
    live: &'a recording::live::LiveLog,
}

/// Trains and scores one (learner, seed) cell; its imitator is saved under `dir`.
fn run_cell(setup: &Setup, algo: Algo, seed: u64, dir: &Path) -> anyhow::Result<Cell> {
    let start = Instant::now();
    let (kind, preset, b) = (setup.kind, setup.preset, &setup.budget);
    let (run, label, color) = run_style(algo.name(), seed);
    setup.live.begin(&run, &label, color);
    let mut stream = |p: &CurvePoint| setup.live.point(&run, p);
    let trained = learners::train(kind, algo, b, &setup.env_options, seed, setup.expert, &mut stream)?;
    let meta = ImitatorMeta::new(kind, algo, preset, seed, COMMIT, trained.wall_s, b, &setup.env_options)?;
    learners::save(dir, &trained.imitator, &meta)?;
    let mut cell = Cell {
        env: kind.name().to_string(),
        algo: algo.name().to_string(),
        seed,
        preset: preset.name().to_string(),
        online_return: 0.0,
        metric: 0.0,
        best_arm_online: Vec::new(),
        best_arm_expert: Vec::new(),
        curve: trained.curve,
        wall_s: 0.0,
        commit: COMMIT.to_string(),
        budget: Some(b.clone()),
        env_options: setup.env_options.clone(),
        expert: setup.expert_dir.clone(),
    };
    if kind == EnvKind::Bandit {
        let curves = best_arm_curves(|n| trained.imitator.actor(n), b.eval_episodes as u64, EVAL_SEED_BASE)?;
        cell.online_return = curves.online_return;
        cell.metric = curves.online.iter().sum::<f64>() / curves.online.len().max(1) as f64;
        cell.best_arm_online = curves.online;
        cell.best_arm_expert = curves.expert;
    } else {
        let seeds = eval_seeds(b.eval_episodes);
        let r = evaluate(
            trained.imitator.actor(seeds.len())?.as_mut(),
            kind,
            &meta.env(),
            &seeds,
            EVAL_SEED_BASE,
        )?;
        let n = r.results.len().max(1) as f64;
        cell.online_return = r.results.iter().map(|e| e.ret).sum::<f64>() / n;
        cell.metric = r.results.iter().map(|e| e.metric).sum::<f64>() / n;
    }
    cell.wall_s = start.elapsed().as_secs_f64();
    setup
        .live
        .curve(&run, &[scores(&cell.curve, cell.online_return, cell.metric)]);
    Ok(cell)
}

/// The belief-use check of the deconfounded imitator: every deconfounded cell evaluated
/// again on the evaluation seeds with each episode's belief replaced by another episode's.
#[derive(Serialize)]
struct BeliefAblation {
    env: String,
    commit: &'static str,
    command: String,
    method: &'static str,
    /// Normalised score, mean over the cells, as evaluated.
    normal: f64,
    /// The same with shuffled beliefs.
    shuffled_belief: f64,
    mean_metric_normal: f64,
    mean_metric_shuffled: f64,
    cells: Vec<BeliefAblationCell>,
}

#[derive(Serialize)]
struct BeliefAblationCell {
    seed: u64,
    normal: f64,
    shuffled_belief: f64,
    metric_normal: f64,
    metric_shuffled: f64,
    /// Out-of-sample R² of a linear probe θ ≈ W·θ̂_T + b from the final belief (two-fold:
    /// fitted on even episodes, scored on odd, and the reverse).
    final_belief_probe_r2: f64,
}

fn belief_ablation(
    setup: &Setup,
    cells_dir: &Path,
    seeds: u64,
    random: f64,
    expert: f64,
) -> anyhow::Result<BeliefAblation> {
    let normalize = |r: f64| (r - random) / (expert - random);
    let eval = eval_seeds(setup.budget.eval_episodes);
    let mut out = Vec::new();
    for seed in 0..seeds {
        let (imitator, meta) = learners::load(&cells_dir.join(format!("deconfounded-seed{seed}")), Some(setup.kind))?;
        let learners::Imitator::Deconfounded(d) = imitator else {
            bail!("cells/deconfounded-seed{seed} does not hold a deconfounded imitator");
        };
        let check = d.belief_check(setup.kind, &meta.env(), &eval)?;
        out.push(BeliefAblationCell {
            seed,
            normal: normalize(check.return_normal),
            shuffled_belief: normalize(check.return_shuffled),
            metric_normal: check.metric_normal,
            metric_shuffled: check.metric_shuffled,
            final_belief_probe_r2: check.final_belief_probe_r2,
        });
    }
    let avg = |f: fn(&BeliefAblationCell) -> f64| out.iter().map(f).sum::<f64>() / out.len().max(1) as f64;
    Ok(BeliefAblation {
        env: setup.kind.name().to_string(),
        commit: COMMIT,
        command: command_line(),
        method: "each deconfounded cell is evaluated on the bench's evaluation seeds twice, in one lockstep batch each: as trained, and with the policy of episode i acting on the online belief of episode i + 1 (mod the number of episodes) while its own encoder keeps reading its own history; scores are normalised like the summary's",
        normal: avg(|c| c.normal),
        shuffled_belief: avg(|c| c.shuffled_belief),
        mean_metric_normal: avg(|c| c.metric_normal),
        mean_metric_shuffled: avg(|c| c.metric_shuffled),
        cells: out,
    })
}

/// Runs `job` on every item of `jobs` on rayon's workers, the most costly first (by
/// `cost`), so that no long job starts last and ends alone on one core. Stops taking new
/// jobs after the first error, which it returns.
fn longest_first<J, T, C, F>(mut jobs: Vec<J>, cost: C, job: F) -> anyhow::Result<Vec<T>>
where
    J: Sync,
    T: Send,
    C: Fn(&J) -> f64,
    F: Fn(&J) -> anyhow::Result<T> + Sync,
{
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    use std::sync::Mutex;
    jobs.sort_by(|a, b| cost(b).total_cmp(&cost(a)));
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let results: Mutex<Vec<anyhow::Result<T>>> = Mutex::new(Vec::new());
    rayon::scope(|s| {
        for _ in 0..rayon::current_num_threads().min(jobs.len()) {
            s.spawn(|_| {
                while !failed.load(Ordering::SeqCst) {
                    let Some(j) = jobs.get(next.fetch_add(1, Ordering::SeqCst)) else {
                        break;
                    };
                    let r = job(j);
                    failed.fetch_or(r.is_err(), Ordering::SeqCst);
                    results.lock().unwrap_or_else(|p| p.into_inner()).push(r);
                }
            });
        }
    });
    results
        .into_inner()
        .unwrap_or_else(|p| p.into_inner())
        .into_iter()
        .collect()
}

/// Mean return and metric of the random policy and of the expert on the evaluation seeds.
fn references(setup: &Setup) -> anyhow::Result<(f64, f64, f64)> {
    let (kind, b, expert) = (setup.kind, &setup.budget, setup.expert);
    if kind == EnvKind::Bandit {
        let params = BanditParams::default();
        return Ok((
            return_at_best_arm_rate(&params, 1.0 / params.arms as f64),
            return_at_best_arm_rate(&params, params.expert_p_good),
            params.expert_p_good,
        ));
    }
    let options = b.env_options(&setup.env_options);
    let seeds = eval_seeds(b.eval_episodes);
    let space = kind.spec(&options)?.action_space.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(EVAL_SEED_BASE);
    let random = run_lockstep(kind, &options, &seeds, |obs, _| {
        Ok(obs.iter().map(|_| space.sample_owned(&mut rng)).collect())
    })?;
    let mut rng = ChaCha8Rng::seed_from_u64(EVAL_SEED_BASE);
    let by_expert = run_lockstep(kind, &options, &seeds, |obs, _| expert.act(obs, &mut rng))?;
    let mean = |v: &[envs::EpisodeResult], f: fn(&envs::EpisodeResult) -> f64| {
        v.iter().map(f).sum::<f64>() / v.len().max(1) as f64
    };
    Ok((
        mean(&random, |e| e.ret),
        mean(&by_expert, |e| e.ret),
        mean(&by_expert, |e| e.metric),
    ))
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    let kind = args.env;
    let algos: Vec<Algo> = match &args.algos {
        None => Algo::for_env(kind),
        Some(names) => names
            .iter()
            .map(|n| Algo::parse_for(n, kind).map_err(anyhow::Error::msg))
            .collect::<anyhow::Result<_>>()?,
    };
    if let Some(twice) = algos
        .iter()
        .enumerate()
        .find_map(|(i, a)| algos[..i].contains(a).then_some(a))
    {
        bail!("--algos names `{twice}` twice; name each learner once");
    }
    let env_options = args.env_args.options(kind)?;
    let b = args.learner.budget(kind, args.preset)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("results").join(kind.name()));
    let cells_dir = out.join("cells");
    args.rerun.check_not(&out.join("recording.rrd"))?;
    let _lock = take_output_folder(&out)?;
    std::fs::create_dir_all(&cells_dir).with_context(|| format!("cannot create {}", cells_dir.display()))?;
    super::plot::ensure_font()?;
    let expert = expert_for(kind, args.learner.expert.as_deref())?;
    let live = args.rerun.start(
        kind,
        &format!("deconfound bench {kind} {}", args.preset),
        Some(args.preset.name()),
    );
    let setup = Setup {
        kind,
        preset: args.preset,
        budget: b.clone(),
        env_options: env_options.clone(),
        expert: expert.as_ref(),
        expert_dir: args.learner.expert.clone(),
        live: &live,
    };

    let start = Instant::now();
    let jobs: Vec<(Algo, u64)> = algos
        .iter()
        .flat_map(|&a| (0..args.seeds).map(move |s| (a, s)))
        .collect();
    // Finished cells are read (and checked) before any work starts, so a corrupt or
    // foreign output folder fails at once with one line.
    let cell_path = |algo: Algo, seed: u64| cells_dir.join(format!("{algo}-seed{seed}.json"));
    let left_out = cells_outside(&cells_dir, &jobs);
    if !left_out.is_empty() && !args.subset {
        bail!(
            "{} holds finished cells this bench leaves out ({}); name the same --algos and --seeds, pass --subset to summarise only these, or use another --out",
            cells_dir.display(),
            left_out.join(", ")
        );
    }
    let mut done = Vec::new();
    for &(algo, seed) in &jobs {
        let path = cell_path(algo, seed);
        if path.exists() {
            let cell: Cell = load_json(&path)
                .with_context(|| format!("cannot reuse the finished cell {}; delete it to rerun", path.display()))?;
            let foreign = |what: String| {
                anyhow::anyhow!(
                    "{} belongs to another bench ({what}); use another --out, or delete the cell to retrain it",
                    path.display()
                )
            };
            if !cell.env.is_empty() && cell.env != kind.name() {
                return Err(foreign(format!("env {}", cell.env)));
            }
            if cell.preset != args.preset.name() || cell.algo != algo.name() || cell.seed != seed {
                return Err(foreign(format!(
                    "{} seed {}, preset {}",
                    cell.algo, cell.seed, cell.preset
                )));
            }
            let same_budget = cell.budget.as_ref().map(|cb| cb.of_learner(algo)) == Some(b.of_learner(algo));
            if !same_budget || cell.env_options != env_options {
                return Err(foreign("another budget or other environment options".into()));
            }
            if cell.expert != args.learner.expert {
                return Err(foreign(match &cell.expert {
                    Some(dir) => format!("the expert in {}", dir.display()),
                    None => "the shipped expert".into(),
                }));
            }
            // Every checkpoint is checked now rather than after hours of training: it must
            // load, and say the same env, learner, seed and preset as its cell.
            let dir = cells_dir.join(format!("{algo}-seed{seed}"));
            let (_, meta) = learners::load(&dir, Some(kind)).with_context(|| {
                format!(
                    "{} is finished but its checkpoint is unusable; delete the cell to retrain it",
                    path.display()
                )
            })?;
            if meta.algo != cell.algo || meta.seed != cell.seed || meta.preset != cell.preset {
                bail!(
                    "{} and its checkpoint disagree (the checkpoint is {} seed {}, preset {}); delete both to retrain the cell",
                    path.display(),
                    meta.algo,
                    meta.seed,
                    meta.preset
                );
            }
            done.push(cell);
        }
    }
    // A resumed bench's live recording starts with the cells it reuses.
    for cell in &done {
        let (run, label, color) = run_style(&cell.algo, cell.seed);
        live.begin(&run, &label, color);
        live.curve(&run, &cell.curve);
        live.curve(&run, &[scores(&cell.curve, cell.online_return, cell.metric)]);
    }
    if !done.is_empty() {
        let names: Vec<String> = done.iter().map(|c| format!("{}/{}", c.algo, c.seed)).collect();
        eprintln!(
            "reusing {} finished cells from {}: {}",
            done.len(),
            cells_dir.display(),
            names.join(", ")
        );
    }
    let todo: Vec<(Algo, u64)> = jobs
        .iter()
        .copied()
        .filter(|&(a, s)| !cell_path(a, s).exists())
        .collect();
    let bar = super::progress_bar(todo.len() as u64, "{elapsed_precise} [{bar:30}] {pos}/{len} cells");
    let horizon = kind.spec(&b.env_options(&env_options))?.horizon;
    let fresh = longest_first(
        todo,
        |&(algo, _)| learners::cost_estimate(algo, &b, horizon),
        |&(algo, seed)| {
            // Printed with the bar suspended: bar.println would drop the line when stderr is
            // not a terminal.
            bar.suspend(|| eprintln!("training {algo} seed {seed} on {kind} ({} preset) ...", args.preset));
            let dir = cells_dir.join(format!("{algo}-seed{seed}"));
            let cell = run_cell(&setup, algo, seed, &dir).with_context(|| format!("{algo} seed {seed}"))?;
            write_csv(&out.join("curves").join(format!("{algo}-seed{seed}.csv")), &cell.curve)?;
            save_json(&cell_path(algo, seed), &cell)?;
            bar.suspend(|| {
                eprintln!(
                    "finished {algo} seed {seed} in {:.1} s: return {:.2}",
                    cell.wall_s, cell.online_return
                )
            });
            bar.inc(1);
            Ok(cell)
        },
    )?;
    bar.finish_and_clear();
    let mut cells = done;
    cells.extend(fresh);
    cells.sort_by_key(|c| c.seed);

    let (random_return, expert_return, expert_metric) = references(&setup)?;
    let truth = |a: Algo| -> anyhow::Result<(Vec<f64>, Vec<f64>)> {
        let trained = learners::train(kind, a, &b, &env_options, 0, expert.as_ref(), &mut |_| {})?;
        let c = best_arm_curves(|n| trained.imitator.actor(n), b.eval_episodes as u64, EVAL_SEED_BASE)?;
        Ok((c.online, c.expert))
    };
    let truths = if kind == EnvKind::Bandit {
        Some((truth(Algo::TrueConditional)?, truth(Algo::TrueInterventional)?))
    } else {
        None
    };
    let mut summary_algos = BTreeMap::new();
    for algo in &algos {
        let mine: Vec<&Cell> = cells.iter().filter(|c| c.algo == algo.name()).collect();
        let (mean_return, sem_return) = mean_sem(&mine.iter().map(|c| c.online_return).collect::<Vec<_>>());
        let mut summary = AlgoSummary {
            mean_return,
            sem_return,
            normalized: (mean_return - random_return) / (expert_return - random_return),
            mean_metric: mine.iter().map(|c| c.metric).sum::<f64>() / mine.len().max(1) as f64,
            wall_s: mine.iter().map(|c| c.wall_s).sum(),
            best_arm_online: None,
            best_arm_expert: None,
            gap_to_true_conditional: None,
            gap_to_true_interventional: None,
        };
        if let Some((cond, int)) = &truths {
            let online = mean_curve(&mine, |c| &c.best_arm_online);
            let expert = mean_curve(&mine, |c| &c.best_arm_expert);
            summary.gap_to_true_conditional = Some(Gap {
                online: gap(&online, &cond.0),
                expert: gap(&expert, &cond.1),
            });
            summary.gap_to_true_interventional = Some(Gap {
                online: gap(&online, &int.0),
                expert: gap(&expert, &int.1),
            });
            summary.best_arm_online = Some(online);
            summary.best_arm_expert = Some(expert);
        }
        summary_algos.insert(algo.name().to_string(), summary);
    }
    let spec = kind.spec(&b.env_options(&env_options))?;
    let summary = Summary {
        env: kind.name().to_string(),
        preset: args.preset.name().to_string(),
        seeds: args.seeds,
        commit: COMMIT,
        command: command_line(),
        eval_episodes: b.eval_episodes,
        horizon: spec.horizon,
        metric_name: spec.metric_name.to_string(),
        random_return,
        expert_return,
        expert_metric,
        budget: b.clone(),
        env_options: env_options.clone(),
        algos: summary_algos,
        wall_s: start.elapsed().as_secs_f64(),
        cells_wall_s: cells.iter().map(|c| c.wall_s).sum(),
        cell_commits: cells.iter().fold(BTreeMap::new(), |mut m, c| {
            *m.entry(c.commit.clone()).or_insert(0) += 1;
            m
        }),
    };
    if kind.is_mujoco() && algos.contains(&Algo::Deconfounded) {
        let ablation = belief_ablation(&setup, &cells_dir, args.seeds, random_return, expert_return)?;
        save_json(&out.join("belief_ablation.json"), &ablation)?;
    }
    save_json(&out.join("summary.json"), &summary)?;
    write_atomic(&out.join("summary.md"), markdown(&summary).as_bytes())?;
    super::plot::write_png(
        &out.join("curves.png"),
        &format!("{} — {} preset, {} seeds", summary.env, summary.preset, summary.seeds),
        &panels(&summary, &cells, &algos),
    )?;
    record(&out.join("recording.rrd"), &summary, &cells, &cells_dir)?;
    eprintln!(
        "wrote {}/summary.json, summary.md, curves.png and recording.rrd",
        out.display()
    );
    if args.json {
        print_json(&summary)?;
    }
    Ok(())
}
