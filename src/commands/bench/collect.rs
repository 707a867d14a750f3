//! Collecting a bench: from its finished cells, the summary (`summary.json`, `summary.md`),
//! the figure, the recording and the belief ablation; `deconfound collect` does it for a
//! plan whose cells ran elsewhere, and refuses while cells are missing.

use super::cells::{with_episode_returns, Setup};
use super::plan::Plan;
use super::record::Cell;
use super::report::{markdown, panels, record};
use super::summary::{AlgoSummary, Decomposition, Gap, Summary};
use super::{print_json, take_bench_folder, COMMIT};
use agents::acting::eval::mean_sem;
use agents::algorithms::deconfounded::ProbeByStep;
use agents::bandit::truth::best_arm_curves;
use agents::orchestration::learners::{self, Algo};
use agents::orchestration::protocol::{references, References};
use agents::orchestration::stats::{
    few_seeds_caution, gap_stats, probability_of_improvement, score_stats, seed_spread,
};
use agents::records::checkpoint::{save_json, write_atomic};
use anyhow::{bail, Context};
use clap::Args;
use envs::EnvKind;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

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

/// The belief-use check of the deconfounded imitator: every deconfounded cell evaluated
/// again on the evaluation seeds with each episode's belief replaced by another episode's.
#[derive(Serialize)]
struct BeliefAblation {
    env: String,
    algo: String,
    commit: &'static str,
    command: String,
    method: &'static str,
    /// Normalised score, mean over the cells, as evaluated.
    normal: f64,
    /// The same with shuffled beliefs.
    shuffled_belief: f64,
    mean_metric_normal: f64,
    mean_metric_shuffled: f64,
    /// The probes of the cells' beliefs per step, averaged over the cells.
    probe_r2_by_step: ProbeByStep,
    demo_probe_r2_by_step: Option<ProbeByStep>,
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
    /// Per step, the probe from the learned belief and from the exact posterior, on the
    /// evaluation episodes and on the cell's demonstrations.
    probe_r2_by_step: ProbeByStep,
    demo_probe_r2_by_step: Option<ProbeByStep>,
}

/// The belief ablation of `algo`'s cells (the online or the offline deconfounded imitator).
fn belief_ablation(setup: &Setup, algo: Algo, cells_dir: &Path, refs: &References) -> anyhow::Result<BeliefAblation> {
    let plan = setup.plan;
    let eval = plan.budget.eval_seeds();
    let mut out = Vec::new();
    for seed in 0..plan.seeds {
        let (imitator, _) = learners::load(&cells_dir.join(format!("{algo}-seed{seed}")), Some(plan.kind))?;
        let Some(d) = imitator.deconfounded() else {
            bail!("cells/{algo}-seed{seed} does not hold a deconfounded imitator");
        };
        let demos = setup
            .demos
            .get(plan.kind, &plan.budget, &plan.env_options, setup.expert.as_ref(), seed)?;
        let check = d.belief_check(plan.kind, &plan.env(), &eval, &demos)?;
        out.push(BeliefAblationCell {
            seed,
            normal: refs.normalize(check.return_normal),
            shuffled_belief: refs.normalize(check.return_shuffled),
            metric_normal: check.metric_normal,
            metric_shuffled: check.metric_shuffled,
            final_belief_probe_r2: check.final_belief_probe_r2,
            probe_r2_by_step: check.probe_r2_by_step,
            demo_probe_r2_by_step: check.demo_probe_r2_by_step,
        });
    }
    let avg = |f: fn(&BeliefAblationCell) -> f64| out.iter().map(f).sum::<f64>() / out.len().max(1) as f64;
    Ok(BeliefAblation {
        env: plan.kind.name().to_string(),
        algo: algo.name().to_string(),
        commit: COMMIT,
        command: plan.command.clone(),
        method: "each cell is evaluated on the bench's evaluation seeds twice, in one lockstep batch each: as trained, and with the policy of episode i acting on the online belief of episode i + 1 (mod the number of episodes) while its own encoder keeps reading its own history; scores are normalised like the summary's. Probes: at each listed step t, the out-of-sample R² (two-fold, even and odd episodes) of a linear map from the belief held at t to θ, from the learned posterior mean and from the exact posterior mean (the exact-belief learner's) on the same episodes: the evaluation episodes as trained, and the cell's own demonstrations, where the exact posterior reads the indicators only",
        normal: avg(|c| c.normal),
        shuffled_belief: avg(|c| c.shuffled_belief),
        mean_metric_normal: avg(|c| c.metric_normal),
        mean_metric_shuffled: avg(|c| c.metric_shuffled),
        probe_r2_by_step: ProbeByStep::average(out.iter().map(|c| &c.probe_r2_by_step)),
        demo_probe_r2_by_step: out
            .iter()
            .map(|c| c.demo_probe_r2_by_step.as_ref())
            .collect::<Option<Vec<_>>>()
            .map(|all| ProbeByStep::average(all.into_iter())),
        cells: out,
    })
}

/// The method of a summary's statistics, as it says in docs/learners.md.
pub const STATISTICS: &str = "normalised score of an episode = (return - random) / (expert - random); ci95: mean +- t * sqrt(V), V the variance of the mean of a crossed design (every seed scored on the same evaluation episodes: seed, episode and interaction components from the two-way ANOVA mean squares, negative components set to 0), t Student's 0.975 quantile with Satterthwaite's degrees of freedom; seed_sd: standard deviation of the seeds' mean scores; worst_seed: the seed with the lowest mean; iqm: mean of the middle half of all seed x episode scores; p_deconfounded_beats_naive: share of (deconfounded seed, naive seed, evaluation episode) triples where the deconfounded episode scores higher, ties half; decomposition gaps: difference of mean normalised scores, its interval likewise from each learner's seed components and the variance over the shared episodes of the difference of the two learners' episode means";

/// The summary of `cells` (every cell of the plan, finished), `start` being when this
/// invocation began.
fn summarise(setup: &Setup, cells: &[Cell], start: Instant) -> anyhow::Result<Summary> {
    let plan = setup.plan;
    let (kind, b) = (plan.kind, &plan.budget);
    let refs = references(kind, &plan.env(), b.eval_set, b.eval_episodes, setup.expert.as_ref())?;
    let truth = |a: Algo| -> anyhow::Result<(Vec<f64>, Vec<f64>)> {
        let trained = learners::train(kind, a, b, &plan.env_options, 0, setup.expert.as_ref(), &mut |_| {})?;
        let c = best_arm_curves(
            |n| trained.imitator.actor(n),
            b.eval_episodes as u64,
            b.eval_set.seed(0),
        )?;
        Ok((c.online, c.expert))
    };
    let truths = if kind == EnvKind::Bandit {
        Some((truth(Algo::TrueConditional)?, truth(Algo::TrueInterventional)?))
    } else {
        None
    };
    // Per learner, the normalised score of every (seed, evaluation episode).
    let scores_of = |algo: Algo| -> Vec<Vec<f64>> {
        cells
            .iter()
            .filter(|c| c.algo == algo.name())
            .map(|c| c.episode_returns.iter().map(|&r| refs.normalize(r)).collect())
            .collect()
    };
    let mut summary_algos = BTreeMap::new();
    for algo in &plan.algos {
        let mine: Vec<&Cell> = cells.iter().filter(|c| c.algo == algo.name()).collect();
        let (mean_return, sem_return) = mean_sem(&mine.iter().map(|c| c.online_return).collect::<Vec<_>>());
        let scores = scores_of(*algo);
        let stats = score_stats(&scores);
        let seed_means: Vec<(u64, f64)> = mine.iter().map(|c| (c.seed, refs.normalize(c.online_return))).collect();
        let spread = seed_spread(&seed_means).context("a learner of the plan has no finished cell")?;
        let mut summary = AlgoSummary {
            mean_return,
            sem_return,
            normalized: refs.normalize(mean_return),
            ci95: stats.ci95,
            iqm: stats.iqm,
            seed_sd: spread.seed_sd,
            worst_seed: spread.worst_seed,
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
    let has = |a: Algo| plan.algos.contains(&a);
    let p_deconfounded_beats_naive = (has(Algo::Deconfounded) && has(Algo::NaiveBc))
        .then(|| probability_of_improvement(&scores_of(Algo::Deconfounded), &scores_of(Algo::NaiveBc)));
    let decomposition = has(Algo::ExactBelief).then(|| {
        let exact = scores_of(Algo::ExactBelief);
        Decomposition {
            encoder_gap: has(Algo::Deconfounded).then(|| gap_stats(&exact, &scores_of(Algo::Deconfounded))),
            cloning_gap: has(Algo::Dagger).then(|| gap_stats(&scores_of(Algo::Dagger), &exact)),
            offline_gap: (has(Algo::Deconfounded) && has(Algo::DeconfoundedOffline))
                .then(|| gap_stats(&scores_of(Algo::Deconfounded), &scores_of(Algo::DeconfoundedOffline))),
        }
    });
    let spec = kind.spec(&plan.env())?;
    Ok(Summary {
        env: kind.name().to_string(),
        preset: plan.preset.name().to_string(),
        seeds: plan.seeds,
        commit: COMMIT,
        command: plan.command.clone(),
        eval_episodes: b.eval_episodes,
        eval_set: b.eval_set,
        horizon: spec.horizon,
        metric_name: spec.metric_name.to_string(),
        random_return: refs.random_return,
        expert_return: refs.expert_return,
        expert_metric: refs.expert_metric,
        budget: b.clone(),
        env_options: plan.env_options.clone(),
        algos: summary_algos,
        p_deconfounded_beats_naive,
        decomposition,
        statistics: STATISTICS,
        caution: few_seeds_caution(plan.seeds),
        wall_s: start.elapsed().as_secs_f64(),
        cells_wall_s: cells.iter().map(|c| c.wall_s).sum(),
        cell_commits: cells.iter().fold(BTreeMap::new(), |mut m, c| {
            *m.entry(c.commit.clone()).or_insert(0) += 1;
            m
        }),
    })
}

/// Writes the summary, table, figure, recording and (deconfounded imitator on a robot) the
/// belief ablation of the bench in `out` from `cells`, every cell of its plan.
pub fn write_outputs(setup: &Setup, out: &Path, mut cells: Vec<Cell>, start: Instant) -> anyhow::Result<Summary> {
    let plan = setup.plan;
    // Every output's name is checked before the first is written, so that a refusal (a
    // user's file named recording.rrd, a folder named summary.json) writes nothing.
    for name in super::plan::SUMMARY_FILES {
        agents::records::checkpoint::check_replaceable(&out.join(name))?;
    }
    recording::check_target(&out.join("recording.rrd"))?;
    let cells_dir = out.join("cells");
    cells.sort_by_key(|c| c.seed);
    let cells: Vec<Cell> = cells
        .into_iter()
        .map(|c| with_episode_returns(plan, &cells_dir, c))
        .collect::<anyhow::Result<_>>()?;
    let summary = summarise(setup, &cells, start)?;
    for (algo, file) in [
        (Algo::Deconfounded, "belief_ablation.json"),
        (Algo::DeconfoundedOffline, "belief_ablation-deconfounded-offline.json"),
    ] {
        if plan.kind.is_mujoco() && plan.algos.contains(&algo) {
            let refs = References {
                random_return: summary.random_return,
                expert_return: summary.expert_return,
                expert_metric: summary.expert_metric,
            };
            let ablation = belief_ablation(setup, algo, &cells_dir, &refs)?;
            save_json(&out.join(file), &ablation)?;
        }
    }
    save_json(&out.join("summary.json"), &summary)?;
    write_atomic(&out.join("summary.md"), markdown(&summary).as_bytes())?;
    super::super::plot::write_png(
        &out.join("curves.png"),
        &format!(
            "{} — {} preset, {}",
            super::report::title(&summary),
            summary.preset,
            super::report::seeds(summary.seeds)
        ),
        &panels(&summary, &cells, &plan.algos),
    )?;
    record(&out.join("recording.rrd"), &summary, &cells, &cells_dir)?;
    eprintln!(
        "wrote {}/summary.json, summary.md, curves.png and recording.rrd",
        out.display()
    );
    Ok(summary)
}

#[derive(Args, Debug)]
pub struct CollectArgs {
    /// The bench's output folder, holding its plan.json and cells.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Also print summary.json on stdout.
    #[arg(long)]
    json: bool,
}

/// `deconfound collect`: the outputs of a bench whose cells have all finished.
pub fn run(args: CollectArgs) -> anyhow::Result<()> {
    let start = Instant::now();
    let plan = Plan::load(&args.out)?;
    let cells_dir = args.out.join("cells");
    // Read-only until every cell is known to be finished: tasks may still be writing.
    plan.check_nothing_left_out(&cells_dir)?;
    let (done, todo) = plan.progress(&cells_dir)?;
    if !todo.is_empty() && agents::records::lock::FolderLock::is_held(&args.out) {
        bail!(
            "{} of {} cells have not finished, and a bench is training them now ({} is in use); wait for it to end (it writes the summary itself)",
            todo.len(),
            plan.cells().len(),
            args.out.display()
        );
    }
    if !todo.is_empty() {
        bail!(
            "{} of {} cells have not finished: {}; rerun the bench to train only these, then collect again",
            todo.len(),
            plan.cells().len(),
            plan.describe_unfinished(&cells_dir, &todo)
        );
    }
    let _lock = take_bench_folder(&args.out)?;
    super::super::plot::ensure_font()?;
    let setup = Setup::new(&plan)?;
    let summary = write_outputs(&setup, &args.out, done, start)?;
    if args.json {
        print_json(&summary)?;
    }
    Ok(())
}
