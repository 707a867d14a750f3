use super::{print_json, COMMIT};
use agents::bandit_bench::{return_at_best_arm_rate, run_cell, BanditAlgo};
use agents::bandit_truth::BestArmCurves;
use agents::checkpoint::{load_json, save_json, write_atomic};
use agents::eval::mean_sem;
use agents::presets::Preset;
use anyhow::{bail, Context};
use clap::Args;
use envs::{BanditParams, EnvKind};
use rayon::prelude::*;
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
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    #[arg(long, default_value = "cpu")]
    preset: Preset,
    /// Output folder (default: results/<env>). A rerun with the same folder reuses the
    /// (learner, seed) cells that already finished.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also print summary.json on stdout.
    #[arg(long)]
    json: bool,
}

/// One finished (learner, seed) cell, saved as soon as it is done.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Cell {
    algo: String,
    seed: u64,
    preset: String,
    online_return: f64,
    best_arm_online: Vec<f64>,
    best_arm_expert: Vec<f64>,
    wall_s: f64,
    commit: String,
}

#[derive(Serialize)]
struct Gap {
    online: f64,
    expert: f64,
}

#[derive(Serialize)]
struct AlgoSummary {
    mean_return: f64,
    sem_return: f64,
    normalized: f64,
    wall_s: f64,
    best_arm_online: Vec<f64>,
    best_arm_expert: Vec<f64>,
    gap_to_true_conditional: Gap,
    gap_to_true_interventional: Gap,
}

#[derive(Serialize)]
struct Summary {
    env: String,
    preset: String,
    seeds: u64,
    commit: &'static str,
    command: String,
    eval_episodes: u64,
    random_return: f64,
    expert_return: f64,
    algos: BTreeMap<String, AlgoSummary>,
    wall_s: f64,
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

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    if args.env != EnvKind::Bandit {
        bail!(
            "bench --env {}: the MuJoCo imitators are not built yet; only `--env bandit` runs in this version",
            args.env
        );
    }
    if args.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    let algos: Vec<BanditAlgo> = match &args.algos {
        None => BanditAlgo::ALL.to_vec(),
        Some(names) => names
            .iter()
            .map(|n| n.parse::<BanditAlgo>().map_err(anyhow::Error::msg))
            .collect::<anyhow::Result<_>>()?,
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("results").join(args.env.name()));
    let cells_dir = out.join("cells");
    std::fs::create_dir_all(&cells_dir)
        .with_context(|| format!("cannot create the output folder {}", out.display()))?;
    write_atomic(&out.join(".write-test"), b"ok").context("the output folder is not writable")?;
    let _ = std::fs::remove_file(out.join(".write-test"));

    let start = Instant::now();
    let jobs: Vec<(BanditAlgo, u64)> = algos
        .iter()
        .flat_map(|&a| (0..args.seeds).map(move |s| (a, s)))
        .collect();
    // Finished cells are read (and checked) before any work starts, so a corrupt or
    // foreign output folder fails at once with one line.
    let cell_path = |algo: BanditAlgo, seed: u64| cells_dir.join(format!("{algo}-seed{seed}.json"));
    let mut done = Vec::new();
    for &(algo, seed) in &jobs {
        let path = cell_path(algo, seed);
        if path.exists() {
            let cell: Cell = load_json(&path)
                .with_context(|| format!("cannot reuse the finished cell {}; delete it to rerun", path.display()))?;
            if cell.preset != args.preset.name() || cell.algo != algo.name() || cell.seed != seed {
                bail!(
                    "{} belongs to another bench (preset {}); use another --out",
                    path.display(),
                    cell.preset
                );
            }
            done.push(cell);
        }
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
    let todo: Vec<(BanditAlgo, u64)> = jobs
        .iter()
        .copied()
        .filter(|&(a, s)| !cell_path(a, s).exists())
        .collect();
    let fresh = todo
        .par_iter()
        .map(|&(algo, seed)| -> anyhow::Result<Cell> {
            eprintln!("training {algo} seed {seed} ({} preset) ...", args.preset);
            let (curves, wall_s): (BestArmCurves, f64) = run_cell(algo, args.preset, seed)?;
            let cell = Cell {
                algo: algo.name().to_string(),
                seed,
                preset: args.preset.name().to_string(),
                online_return: curves.online_return,
                best_arm_online: curves.online,
                best_arm_expert: curves.expert,
                wall_s,
                commit: COMMIT.to_string(),
            };
            save_json(&cell_path(algo, seed), &cell)?;
            eprintln!("finished {algo} seed {seed} in {wall_s:.1} s");
            Ok(cell)
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut cells = done;
    cells.extend(fresh);
    cells.sort_by_key(|c| c.seed);

    let params = BanditParams::default();
    let (random_return, expert_return) = (
        return_at_best_arm_rate(&params, 1.0 / params.arms as f64),
        return_at_best_arm_rate(&params, params.expert_p_good),
    );
    let truth = |a: BanditAlgo| -> anyhow::Result<(Vec<f64>, Vec<f64>)> {
        let (c, _) = run_cell(a, args.preset, 0)?;
        Ok((c.online, c.expert))
    };
    let (cond, int) = (
        truth(BanditAlgo::TrueConditional)?,
        truth(BanditAlgo::TrueInterventional)?,
    );
    let mut summary_algos = BTreeMap::new();
    for algo in &algos {
        let mine: Vec<&Cell> = cells.iter().filter(|c| c.algo == algo.name()).collect();
        let (mean_return, sem_return) = mean_sem(&mine.iter().map(|c| c.online_return).collect::<Vec<_>>());
        let online = mean_curve(&mine, |c| &c.best_arm_online);
        let expert = mean_curve(&mine, |c| &c.best_arm_expert);
        summary_algos.insert(
            algo.name().to_string(),
            AlgoSummary {
                mean_return,
                sem_return,
                normalized: (mean_return - random_return) / (expert_return - random_return),
                wall_s: mine.iter().map(|c| c.wall_s).sum(),
                gap_to_true_conditional: Gap {
                    online: gap(&online, &cond.0),
                    expert: gap(&expert, &cond.1),
                },
                gap_to_true_interventional: Gap {
                    online: gap(&online, &int.0),
                    expert: gap(&expert, &int.1),
                },
                best_arm_online: online,
                best_arm_expert: expert,
            },
        );
    }
    let summary = Summary {
        env: args.env.name().to_string(),
        preset: args.preset.name().to_string(),
        seeds: args.seeds,
        commit: COMMIT,
        command: std::iter::once("deconfound".to_string())
            .chain(std::env::args().skip(1))
            .collect::<Vec<_>>()
            .join(" "),
        eval_episodes: agents::bandit_bench::eval_episodes(args.preset),
        random_return,
        expert_return,
        algos: summary_algos,
        wall_s: start.elapsed().as_secs_f64(),
    };
    save_json(&out.join("summary.json"), &summary)?;
    write_atomic(&out.join("summary.md"), markdown(&summary).as_bytes())?;
    eprintln!("wrote {}/summary.json and summary.md", out.display());
    if args.json {
        print_json(&summary)?;
    }
    Ok(())
}

fn markdown(s: &Summary) -> String {
    let mut md = format!(
        "# {} — {} preset, {} seeds\n\nCommand: `{}`  \nCommit: `{}`  \nEvaluation: {} episodes on fixed seeds; random policy return {:.1}, expert return {:.1}.\n\n",
        s.env, s.preset, s.seeds, s.command, s.commit, s.eval_episodes, s.random_return, s.expert_return
    );
    md.push_str("| learner | return (mean ± sem) | normalised | best arm online, t = 99 | gap to true-conditional (online / expert) | gap to true-interventional (online / expert) | wall s |\n");
    md.push_str("| --- | --- | --- | --- | --- | --- | --- |\n");
    for (name, a) in &s.algos {
        md.push_str(&format!(
            "| {name} | {:.2} ± {:.2} | {:.3} | {:.3} | {:.3} / {:.3} | {:.3} / {:.3} | {:.1} |\n",
            a.mean_return,
            a.sem_return,
            a.normalized,
            a.best_arm_online.last().copied().unwrap_or(f64::NAN),
            a.gap_to_true_conditional.online,
            a.gap_to_true_conditional.expert,
            a.gap_to_true_interventional.online,
            a.gap_to_true_interventional.expert,
            a.wall_s
        ));
    }
    md
}
