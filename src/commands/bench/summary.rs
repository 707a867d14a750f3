//! `summary.json`: what a bench reports of its cells, per learner and for the bench. The
//! collect computes it; the report renders it as `summary.md`, the figure and the
//! recording.

use agents::acting::eval::EvalSet;
use agents::orchestration::learners::Budget;
use agents::orchestration::stats::{GapStats, WorstSeed};
use envs::EnvOptions;
use serde::Serialize;
use std::collections::BTreeMap;

#[derive(Serialize)]
pub struct Gap {
    pub online: f64,
    pub expert: f64,
}

#[derive(Serialize)]
pub struct AlgoSummary {
    pub mean_return: f64,
    /// Standard error over training seeds.
    pub sem_return: f64,
    pub normalized: f64,
    /// 95% interval of `normalized` for the crossed design of seeds × shared evaluation
    /// episodes (`agents::orchestration::stats::crossed_interval`).
    pub ci95: [f64; 2],
    /// Interquartile mean of the normalised episode scores.
    pub iqm: f64,
    /// Standard deviation of the seeds' mean normalised scores.
    pub seed_sd: f64,
    /// The seed whose mean normalised score is lowest.
    pub worst_seed: WorstSeed,
    pub mean_metric: f64,
    /// Training and evaluation time, summed over seeds.
    pub wall_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub best_arm_online: Option<Vec<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub best_arm_expert: Option<Vec<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gap_to_true_conditional: Option<Gap>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gap_to_true_interventional: Option<Gap>,
}

#[derive(Serialize)]
pub struct Decomposition {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub encoder_gap: Option<GapStats>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cloning_gap: Option<GapStats>,
    /// What learning from the demonstrations alone costs: the online deconfounded
    /// imitator's score minus its offline variant's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub offline_gap: Option<GapStats>,
}

#[derive(Serialize)]
pub struct Summary {
    pub env: String,
    pub preset: String,
    pub seeds: u64,
    pub commit: &'static str,
    pub command: String,
    pub eval_episodes: usize,
    /// The evaluation seeds scored: `report`, or `validation` for a bench that chooses a
    /// budget or hyperparameter.
    pub eval_set: EvalSet,
    pub horizon: usize,
    pub metric_name: String,
    pub random_return: f64,
    pub expert_return: f64,
    pub expert_metric: f64,
    pub budget: Budget,
    /// The environment's options beside the budget's horizon (empty: its defaults).
    pub env_options: EnvOptions,
    pub algos: BTreeMap<String, AlgoSummary>,
    /// P(the deconfounded imitator scores above naive BC on the same evaluation episode),
    /// over all pairs of their seeds (ties count half); when the bench has both.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub p_deconfounded_beats_naive: Option<f64>,
    /// With `exact-belief` in the bench: what the deconfounded imitator's encoder misses
    /// (exact-belief − deconfounded) and what cloning a policy on a belief costs (DAgger −
    /// exact-belief), in normalised score.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub decomposition: Option<Decomposition>,
    /// How `ci95`, `iqm` and `p_deconfounded_beats_naive` are computed.
    pub statistics: &'static str,
    /// Present when the intervals rest on fewer than 5 training seeds.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub caution: Option<String>,
    /// Elapsed time of this invocation (a resumed bench does not redo finished cells).
    pub wall_s: f64,
    /// Sum of every cell's training and evaluation time, whichever run trained it.
    pub cells_wall_s: f64,
    /// How many cells each commit trained (a resumed bench may mix commits).
    pub cell_commits: BTreeMap<String, usize>,
}
