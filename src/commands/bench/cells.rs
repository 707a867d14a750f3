//! Training a plan's cells: one cell (`run_cell`), saved atomically as it finishes
//! (`train_cell`); the local bench's way of running many (`longest_first`); and
//! `deconfound cell`, which runs one cell of a plan alone, as a Slurm array task does.

use super::plan::{CellId, Plan};
use super::record::TASK_FILE;
use super::record::{Cell, TaskRecord};
use super::{expert_for, COMMIT};
use agents::acting::policy::{evaluate, ExpertPolicy};
use agents::bandit::truth::best_arm_curves;
use agents::orchestration::learners::{self, ImitatorMeta};
use agents::records::checkpoint::save_json;
use agents::records::curve::{write_csv, CurvePoint};
use agents::records::lock::FolderLock;
use anyhow::Context;
use clap::Args;
use envs::EnvKind;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A plan and the expert its learners imitate: what every cell of one bench shares.
pub struct Setup<'a> {
    pub plan: &'a Plan,
    pub expert: Box<dyn ExpertPolicy>,
    /// Where the cells' curves stream (`--rerun`; off unless the bench sets it).
    pub live: recording::live::LiveLog,
    /// Each seed's demonstrations, collected once for all its cells.
    pub demos: learners::DemoCache,
}

impl<'a> Setup<'a> {
    pub fn new(plan: &'a Plan) -> anyhow::Result<Setup<'a>> {
        Ok(Setup {
            plan,
            expert: expert_for(plan.kind, plan.expert.as_deref())?,
            live: recording::live::LiveLog::off(),
            demos: learners::DemoCache::default(),
        })
    }
}

/// Trains and scores one (learner, seed) cell; its imitator is saved under `dir`.
fn run_cell(setup: &Setup, id: CellId, dir: &Path) -> anyhow::Result<Cell> {
    let start = Instant::now();
    let plan = setup.plan;
    let (kind, preset, b) = (plan.kind, plan.preset, &plan.budget);
    let (algo, seed) = (id.algo, id.seed);
    let (run, label, color) = super::run_style(algo.name(), seed);
    setup.live.begin(&run, &label, color);
    let mut stream = |p: &CurvePoint| setup.live.point(&run, p);
    let trained = learners::train_sharing(
        kind,
        algo,
        b,
        &plan.env_options,
        seed,
        setup.expert.as_ref(),
        &setup.demos,
        &mut stream,
    )?;
    let meta = ImitatorMeta::new(kind, algo, preset, seed, COMMIT, trained.wall_s, b, &plan.env_options)?;
    learners::save(dir, &trained.imitator, &meta)?;
    let mut cell = Cell {
        env: kind.name().to_string(),
        algo: algo.name().to_string(),
        seed,
        preset: preset.name().to_string(),
        online_return: 0.0,
        metric: 0.0,
        episode_returns: Vec::new(),
        episode_metrics: Vec::new(),
        best_arm_online: Vec::new(),
        best_arm_expert: Vec::new(),
        curve: trained.curve,
        wall_s: 0.0,
        commit: COMMIT.to_string(),
        budget: Some(b.clone()),
        env_options: plan.env_options.clone(),
        expert: plan.expert.clone(),
        interaction: Some(trained.interaction),
    };
    score(plan, &trained.imitator, &mut cell)?;
    cell.wall_s = start.elapsed().as_secs_f64();
    setup
        .live
        .curve(&run, &[super::scores(&cell.curve, cell.online_return, cell.metric)]);
    Ok(cell)
}

/// Evaluates `imitator` on the plan's evaluation seeds into `cell`: mean return and
/// metric, every episode's return, and on the bandit its best-arm curves.
fn score(plan: &Plan, imitator: &learners::Imitator, cell: &mut Cell) -> anyhow::Result<()> {
    let b = &plan.budget;
    if plan.kind == EnvKind::Bandit {
        let curves = best_arm_curves(|n| imitator.actor(n), b.eval_episodes as u64, b.eval_set.seed(0))?;
        cell.online_return = curves.online_return;
        cell.metric = curves.online.iter().sum::<f64>() / curves.online.len().max(1) as f64;
        cell.episode_returns = curves.online_returns;
        cell.best_arm_online = curves.online;
        cell.best_arm_expert = curves.expert;
    } else {
        let seeds = b.eval_seeds();
        let r = evaluate(
            imitator.actor(seeds.len())?.as_mut(),
            plan.kind,
            &plan.env(),
            &seeds,
            b.eval_set.seed(0),
        )?;
        let n = r.results.len().max(1) as f64;
        cell.online_return = r.results.iter().map(|e| e.ret).sum::<f64>() / n;
        cell.metric = r.results.iter().map(|e| e.metric).sum::<f64>() / n;
        cell.episode_returns = r.results.iter().map(|e| e.ret).collect();
        cell.episode_metrics = r.results.iter().map(|e| e.metric).collect();
    }
    Ok(())
}

/// A finished cell with its per-episode returns: a cell written before they were recorded
/// is evaluated again from its checkpoint (evaluation is deterministic, so its mean must
/// come out as recorded) and saved with them.
pub fn with_episode_returns(plan: &Plan, cells_dir: &Path, mut cell: Cell) -> anyhow::Result<Cell> {
    if !cell.episode_returns.is_empty() {
        return Ok(cell);
    }
    let id = CellId {
        algo: learners::Algo::parse_for(&cell.algo, plan.kind).map_err(anyhow::Error::msg)?,
        seed: cell.seed,
    };
    let (imitator, _) = learners::load(&id.dir(cells_dir), Some(plan.kind))?;
    let recorded = (cell.online_return, cell.metric);
    score(plan, &imitator, &mut cell)?;
    if (cell.online_return - recorded.0).abs() > 1e-9 * recorded.0.abs().max(1.0) {
        anyhow::bail!(
            "cells/{}: evaluating its checkpoint again gives a mean return of {} where the cell recorded {}; \
             retrain it (remove cells/{0}.json and rerun the bench)",
            id.name(),
            cell.online_return,
            recorded.0
        );
    }
    (cell.online_return, cell.metric) = recorded;
    save_json(&id.file(cells_dir), &cell)?;
    Ok(cell)
}

/// Trains cell `id` of the bench in `out`: its checkpoint under `cells/<name>/`, its curve
/// as `curves/<name>.csv`, and last `cells/<name>.json`, the mark of a finished cell.
pub fn train_cell(setup: &Setup, id: CellId, out: &Path) -> anyhow::Result<Cell> {
    let cells_dir = out.join("cells");
    check_unfinished(setup.plan, id, &id.dir(&cells_dir))?;
    let cell = run_cell(setup, id, &id.dir(&cells_dir)).with_context(|| format!("{} seed {}", id.algo, id.seed))?;
    write_csv(&out.join("curves").join(format!("{}.csv", id.name())), &cell.curve)?;
    save_json(&id.file(&cells_dir), &cell)?;
    Ok(cell)
}

/// What an unfinished cell's folder may hold: its lock, its Slurm task's record, temporary
/// files, and the checkpoint an earlier try of the same cell saved before it was killed.
const CELL_FILES: [&str; 4] = [
    agents::records::lock::LOCK_FILE,
    TASK_FILE,
    "imitator.json",
    "imitator.safetensors",
];

/// Refuses to train cell `id` into `dir` when the folder holds anything this cell did not
/// write (a `train` run into it, say): training would replace some of its files and leave
/// the others beside the cell's, mixed.
pub fn check_unfinished(plan: &Plan, id: CellId, dir: &Path) -> anyhow::Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    let mut foreign: Vec<String> = entries
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| !CELL_FILES.contains(&n.as_str()) && !agents::records::temporary::is_temporary(n))
        .collect();
    let meta = dir.join("imitator.json");
    if foreign.is_empty() && meta.exists() {
        // The cell's own checkpoint names its learner, seed and env.
        let text = agents::records::checkpoint::read_json_text(&meta)?;
        let value: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
        let same = value["algo"] == id.algo.name() && value["seed"] == id.seed && value["env"] == plan.kind.name();
        if !same {
            foreign.push(format!(
                "imitator.json of {} seed {} on {}",
                value["algo"].as_str().unwrap_or("another learner"),
                value["seed"],
                value["env"].as_str().unwrap_or("another env")
            ));
        }
    }
    if !foreign.is_empty() {
        foreign.sort();
        anyhow::bail!(
            "{} holds what this bench's cell does not write ({}: another run's output?); move it out of the bench's folder and rerun",
            dir.display(),
            foreign.join(", ")
        );
    }
    Ok(())
}

/// Runs `job` on every item of `jobs` on rayon's workers, the most costly first (by
/// `cost`), so that no long job starts last and ends alone on one core. Stops taking new
/// jobs after the first error, which it returns.
pub fn longest_first<J, T, C, F>(mut jobs: Vec<J>, cost: C, job: F) -> anyhow::Result<Vec<T>>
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

#[derive(Args, Debug)]
pub struct CellArgs {
    /// The bench's output folder, holding its plan.json.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Which cell of the plan to train, from 0 (default: $SLURM_ARRAY_TASK_ID).
    #[arg(long, value_name = "I", allow_negative_numbers = true, value_parser = parse_index)]
    index: Option<u64>,
    /// Where this run's output goes; recorded in the cell's folder so that `collect` can
    /// name it if the cell does not finish.
    #[arg(long, value_name = "FILE")]
    log: Option<PathBuf>,
}

/// A cell index: a whole number from 0 (a negative one is named as such, not as an
/// unknown flag).
fn parse_index(text: &str) -> Result<u64, String> {
    match text.parse::<i128>() {
        Ok(i) if i < 0 => Err(format!("`{text}` is negative; cells are numbered from 0")),
        _ => text
            .parse()
            .map_err(|_| format!("`{text}` is not a cell index (a whole number from 0)")),
    }
}

/// `deconfound cell`: trains one cell of the plan in `--out`, unless it has finished.
pub fn run(args: CellArgs) -> anyhow::Result<()> {
    let index = match args.index {
        Some(i) => i,
        None => match std::env::var("SLURM_ARRAY_TASK_ID") {
            Ok(id) => id
                .parse()
                .with_context(|| format!("SLURM_ARRAY_TASK_ID is `{id}`, not a cell index"))?,
            Err(_) => {
                anyhow::bail!("say which cell with --index I (a Slurm array task takes it from SLURM_ARRAY_TASK_ID)")
            }
        },
    };
    if let Some(log) = args.log.as_ref().filter(|l| l.to_str().is_none()) {
        anyhow::bail!("--log {} is not UTF-8; give a UTF-8 path", log.display());
    }
    let plan = Plan::load(&args.out)?;
    let id = plan.cell(index)?;
    let cells_dir = args.out.join("cells");
    let finished = |plan: &Plan| -> anyhow::Result<bool> {
        Ok(match plan.finished(&cells_dir, id)? {
            Some(cell) => {
                eprintln!(
                    "{id} has finished already (return {:.2}); nothing to do",
                    cell.online_return
                );
                true
            }
            None => false,
        })
    };
    if finished(&plan)? {
        return Ok(());
    }
    // Cells run side by side, but never beside a bench or collect on the same folder; one
    // process per cell, and another task of the same cell may have finished it meanwhile.
    let _bench = FolderLock::shared(&args.out)?;
    let dir = id.dir(&cells_dir);
    let _lock = FolderLock::exclusive(&dir)?;
    if finished(&plan)? {
        return Ok(());
    }
    let record = |failed: bool| -> anyhow::Result<()> {
        let Some(log) = &args.log else { return Ok(()) };
        let slurm_task = match (
            std::env::var("SLURM_ARRAY_JOB_ID"),
            std::env::var("SLURM_ARRAY_TASK_ID"),
        ) {
            (Ok(job), Ok(task)) => Some(format!("{job}_{task}")),
            _ => None,
        };
        TaskRecord {
            log: log.clone(),
            slurm_task,
            failed,
        }
        .write(&dir)
    };
    record(false)?;
    eprintln!(
        "training {} seed {} on {} ({} preset) ...",
        id.algo, id.seed, plan.kind, plan.preset
    );
    let trained = Setup::new(&plan).and_then(|setup| train_cell(&setup, id, &args.out));
    match trained {
        Ok(cell) => {
            // Only the record this task wrote (with --log): a file of that name otherwise is
            // someone else's.
            if args.log.is_some() {
                let _ = std::fs::remove_file(dir.join(TASK_FILE));
            }
            eprintln!(
                "finished {} seed {} in {:.1} s: return {:.2}",
                id.algo, id.seed, cell.wall_s, cell.online_return
            );
            Ok(())
        }
        Err(e) => {
            // The failure itself is what the task reports; the record only marks it.
            let _ = record(true);
            Err(e)
        }
    }
}
