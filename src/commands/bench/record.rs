//! The records a bench keeps of its cells: a finished cell's scores (`cells/<name>.json`)
//! and a Slurm task's state (`cells/<name>/task.json`). The plan reads them to tell what is
//! finished; the cells write them.

use agents::orchestration::learners::{self, Budget};
use agents::records::checkpoint::{load_json, save_json};
use agents::records::curve::CurvePoint;
use envs::EnvOptions;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One finished (learner, seed) cell, saved as soon as it is done.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Cell {
    /// Empty in cells written before the env was recorded (their checkpoint names it).
    #[serde(default)]
    pub env: String,
    pub algo: String,
    pub seed: u64,
    pub preset: String,
    /// Mean return over the evaluation episodes, on the learner's own rollouts.
    pub online_return: f64,
    /// Mean task metric over the evaluation episodes.
    #[serde(default)]
    pub metric: f64,
    /// The return of every evaluation episode, in the order of the evaluation seeds (cells
    /// written before it was recorded get it when a bench collects them).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub episode_returns: Vec<f64>,
    /// The task metric of every evaluation episode on the robots, in the same order
    /// (absent in cells written before it was recorded, and on the bandit, whose metric is
    /// the mean of `best_arm_online`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub episode_metrics: Vec<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub best_arm_online: Vec<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub best_arm_expert: Vec<f64>,
    #[serde(default)]
    pub curve: Vec<CurvePoint>,
    pub wall_s: f64,
    pub commit: String,
    /// What the cell was trained with (a bench reuses only cells of its own).
    #[serde(default)]
    pub budget: Option<Budget>,
    #[serde(default)]
    pub env_options: EnvOptions,
    /// The expert's folder given with `--expert` (none: the shipped expert).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expert: Option<PathBuf>,
    /// The env steps and expert labels its training took, counted outside the learner
    /// (none in cells written before they were counted).
    #[serde(default, flatten, skip_serializing_if = "Option::is_none")]
    pub interaction: Option<learners::Interaction>,
}

pub(super) const TASK_FILE: &str = "task.json";

/// `cells/<name>/task.json`: written by a cell run with `--log` when it starts, marked
/// failed when it fails, removed when it finishes; a killed task leaves it as started.
/// It is how `collect` names the log of a cell that did not finish.
#[derive(Debug, Serialize, Deserialize)]
pub struct TaskRecord {
    pub log: PathBuf,
    /// The Slurm job and array task, when run by Slurm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slurm_task: Option<String>,
    pub failed: bool,
}

impl TaskRecord {
    pub fn read(cell_dir: &Path) -> Option<TaskRecord> {
        load_json(&cell_dir.join(TASK_FILE)).ok()
    }

    pub(super) fn write(&self, cell_dir: &Path) -> anyhow::Result<()> {
        Ok(save_json(&cell_dir.join(TASK_FILE), self)?)
    }

    /// What became of a task that is not running now.
    pub fn state(&self) -> &'static str {
        if self.failed {
            "failed"
        } else {
            "started, and ended without finishing (killed?)"
        }
    }
}
