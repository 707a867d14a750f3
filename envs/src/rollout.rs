//! Running whole episodes with a policy.

use crate::{Env, EnvError, Observation, OwnedAction};
use serde::Serialize;

/// The outcome of one episode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeResult {
    pub seed: u64,
    #[serde(rename = "return")]
    pub ret: f64,
    pub length: usize,
    /// The environment's task metric at the end of the episode.
    pub metric: f64,
}

/// Runs one episode from `env.reset(seed)` to the horizon. The policy sees each
/// observation and returns an action; its errors end the episode like env errors do.
pub fn run_episode<P>(env: &mut dyn Env, seed: u64, mut policy: P) -> Result<EpisodeResult, EnvError>
where
    P: FnMut(&Observation) -> Result<OwnedAction, EnvError>,
{
    let mut obs = env.reset(seed)?;
    let mut ret = 0.0;
    loop {
        let action = policy(&obs)?;
        let step = env.step(action.as_action())?;
        ret += step.reward;
        obs = step.obs;
        if step.done {
            return Ok(EpisodeResult {
                seed,
                ret,
                length: env.t(),
                metric: env.metric(),
            });
        }
    }
}
