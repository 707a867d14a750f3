//! An episode as an imitator sees it: what every learner, rollout and evaluation shares.

use envs::OwnedAction;

/// One episode as an imitator sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Imitator observations o₀ … o_{T−1} (the observation each action was taken in).
    pub obs: Vec<Vec<f64>>,
    pub actions: Vec<OwnedAction>,
    /// The observation after the last action (o_T).
    pub last_obs: Vec<f64>,
    /// The episode's θ as the env reports it (for oracle baselines; never an imitator input).
    pub latent: Vec<f64>,
}

impl Episode {
    /// o_{t+1}.
    pub fn next_obs(&self, t: usize) -> &[f64] {
        self.obs.get(t + 1).unwrap_or(&self.last_obs)
    }
}
