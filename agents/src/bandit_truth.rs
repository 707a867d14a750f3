//! The exact imitators of the confounded bandit (DESIGN.md §3.3), the regression suite's
//! ground truth.
//!
//! Both keep the posterior over the good arm θ in closed form and act with the expert's
//! policy averaged over it: π(a | h) = Σ_θ P(θ | h) π_E(a | θ). They differ only in what
//! counts as evidence:
//! - **conditional** (what naive behavioural cloning converges to): the whole history as
//!   if the expert had produced it, P(θ | h) ∝ P(θ) Π π_E(a_k | θ) p(s_{k+1} | a_k, θ), so
//!   the imitator's own actions are read as evidence about θ;
//! - **interventional** (what a deconfounded imitator should converge to): actions are
//!   interventions, P(θ | do(a), s) ∝ P(θ) Π p(s_{k+1} | a_k, θ).

use envs::{Action, Bandit, BanditParams, Env, EnvError};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{weighted::WeightedIndex, Distribution};
use serde::Serialize;

/// What the belief update treats as evidence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Evidence {
    /// Actions and transitions (the confounded, naive answer).
    Conditional,
    /// Transitions only (the deconfounded answer).
    Interventional,
}

/// An exact Bayesian imitator of the bandit expert.
#[derive(Debug, Clone)]
pub struct ExactBanditImitator {
    evidence: Evidence,
    params: BanditParams,
    /// Unnormalised log-posterior over θ.
    log_post: Vec<f64>,
}

impl ExactBanditImitator {
    pub fn new(evidence: Evidence, params: BanditParams) -> Self {
        let arms = params.arms;
        ExactBanditImitator {
            evidence,
            params,
            log_post: vec![0.0; arms],
        }
    }

    /// Back to the uniform prior.
    pub fn reset(&mut self) {
        self.log_post.fill(0.0);
    }

    /// P(θ | history).
    pub fn posterior(&self) -> Vec<f64> {
        let max = self.log_post.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let w: Vec<f64> = self.log_post.iter().map(|l| (l - max).exp()).collect();
        let z: f64 = w.iter().sum();
        w.into_iter().map(|x| x / z).collect()
    }

    /// π(a | history) for every arm.
    pub fn action_probs(&self) -> Vec<f64> {
        let post = self.posterior();
        let mut probs = vec![0.0; self.params.arms];
        for (theta, p_theta) in post.iter().enumerate() {
            for (a, p) in self.params.expert_probs(theta).into_iter().enumerate() {
                probs[a] += p_theta * p;
            }
        }
        probs
    }

    /// Folds in one step: action `a` was taken and the next state was `next_state`.
    pub fn observe(&mut self, a: usize, next_state: bool) {
        for theta in 0..self.params.arms {
            let p1 = self.params.p_next_one(a, theta);
            self.log_post[theta] += if next_state { p1.ln() } else { (1.0 - p1).ln() };
            if self.evidence == Evidence::Conditional {
                self.log_post[theta] += self.params.expert_probs(theta)[a].ln();
            }
        }
    }
}

/// Per-step probability that a policy picks the good arm, averaged over episodes, on its
/// own rollouts (`online`) and along expert trajectories (`expert`).
#[derive(Debug, Clone, Serialize)]
pub struct BestArmCurves {
    pub online: Vec<f64>,
    pub expert: Vec<f64>,
    /// Mean episode return of the policy on its own rollouts.
    pub online_return: f64,
    /// Mean episode return of the expert on the same seeds.
    pub expert_return: f64,
}

/// A bandit policy that can be scored step by step: it gives π(· | history) and is told
/// what happened.
pub trait BanditPolicy {
    /// Starts an episode. `latent` is θ (one-hot); only oracle policies may read it.
    fn reset(&mut self, latent: &[f64]) -> Result<(), EnvError>;
    /// π(· | history, current state).
    fn action_probs(&mut self, state: bool) -> Result<Vec<f64>, EnvError>;
    fn observe(&mut self, action: usize, next_state: bool);
}

impl BanditPolicy for ExactBanditImitator {
    fn reset(&mut self, _latent: &[f64]) -> Result<(), EnvError> {
        ExactBanditImitator::reset(self);
        Ok(())
    }
    fn action_probs(&mut self, _state: bool) -> Result<Vec<f64>, EnvError> {
        Ok(ExactBanditImitator::action_probs(self))
    }
    fn observe(&mut self, action: usize, next_state: bool) {
        ExactBanditImitator::observe(self, action, next_state)
    }
}

impl BanditPolicy for crate::recurrent::RecurrentActor<'_> {
    fn reset(&mut self, _latent: &[f64]) -> Result<(), EnvError> {
        crate::recurrent::RecurrentActor::reset(self).map_err(|e| EnvError::Policy(e.to_string()))
    }
    fn action_probs(&mut self, state: bool) -> Result<Vec<f64>, EnvError> {
        let probs = self
            .distribution(&[f64::from(u8::from(state))])
            .map_err(|e| EnvError::Policy(e.to_string()))?;
        Ok(probs.into_iter().map(f64::from).collect())
    }
    fn observe(&mut self, action: usize, _next_state: bool) {
        self.taken(envs::OwnedAction::Discrete(action));
    }
}

/// Episodes of the bandit expert, as the imitator sees them.
pub fn expert_episodes(
    params: &BanditParams,
    episodes: u64,
    seed: u64,
) -> Result<Vec<crate::recurrent::Episode>, EnvError> {
    let mut env = Bandit::new(params.clone())?;
    let mut out = Vec::with_capacity(episodes as usize);
    for e in 0..episodes {
        let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(e) ^ 0xDE_0505);
        let mut obs = env.reset(seed.wrapping_add(e))?.imitator;
        let probs = params.expert_probs(env.theta());
        let mut episode = crate::recurrent::Episode {
            obs: Vec::new(),
            actions: Vec::new(),
            last_obs: Vec::new(),
            latent: env.latent(),
        };
        loop {
            let a = sample(&probs, &mut rng)?;
            let step = env.step(Action::Discrete(a))?;
            episode.obs.push(std::mem::replace(&mut obs, step.obs.imitator));
            episode.actions.push(envs::OwnedAction::Discrete(a));
            if step.done {
                break;
            }
        }
        episode.last_obs = obs;
        out.push(episode);
    }
    Ok(out)
}

fn sample(probs: &[f64], rng: &mut ChaCha8Rng) -> Result<usize, EnvError> {
    Ok(WeightedIndex::new(probs)
        .map_err(|e| EnvError::Policy(e.to_string()))?
        .sample(rng))
}

/// Scores `policy` on `episodes` episodes of the bandit (seeds `seed..seed + episodes`).
pub fn best_arm_curves<P: BanditPolicy>(
    policy: &mut P,
    params: &BanditParams,
    episodes: u64,
    seed: u64,
) -> Result<BestArmCurves, EnvError> {
    let h = params.horizon;
    let mut online = vec![0.0; h];
    let mut expert = vec![0.0; h];
    let (mut online_return, mut expert_return) = (0.0f64, 0.0f64);
    let mut env = Bandit::new(params.clone())?;
    for e in 0..episodes {
        let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(e) ^ 0x00B4_DB17);
        for (acting_expert, curve, ret) in [
            (false, &mut online, &mut online_return),
            (true, &mut expert, &mut expert_return),
        ] {
            let mut state = env.reset(seed.wrapping_add(e))?.imitator[0] == 1.0;
            let theta = env.theta();
            policy.reset(&env.latent())?;
            for slot in curve.iter_mut() {
                let probs = policy.action_probs(state)?;
                *slot += probs[theta];
                let a = if acting_expert {
                    sample(&params.expert_probs(theta), &mut rng)?
                } else {
                    sample(&probs, &mut rng)?
                };
                let step = env.step(Action::Discrete(a))?;
                *ret += step.reward;
                state = step.obs.imitator[0] == 1.0;
                policy.observe(a, state);
            }
        }
    }
    let n = episodes.max(1) as f64;
    online.iter_mut().chain(expert.iter_mut()).for_each(|x| *x /= n);
    Ok(BestArmCurves {
        online,
        expert,
        online_return: online_return / n,
        expert_return: expert_return / n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_step_posteriors_match_hand_computation() {
        // After pulling arm 2 and seeing s' = 1:
        // interventional P(θ=2) = 0.75 / (0.75 + 4·0.25) = 3/7, π(2) = 3/7·0.6 + 4/7·0.1 = 0.3143;
        // conditional P(θ=2) = 0.6·0.75 / (0.6·0.75 + 4·0.1·0.25) = 9/11, π(2) = 9/11·0.6 + 2/11·0.1.
        let params = BanditParams::default();
        let mut int = ExactBanditImitator::new(Evidence::Interventional, params.clone());
        let mut cond = ExactBanditImitator::new(Evidence::Conditional, params);
        for p in [&int, &cond] {
            assert!(
                p.action_probs().iter().all(|&x| (x - 0.2).abs() < 1e-12),
                "uniform at t = 0"
            );
        }
        int.observe(2, true);
        cond.observe(2, true);
        assert!((int.posterior()[2] - 3.0 / 7.0).abs() < 1e-12);
        assert!((int.action_probs()[2] - (3.0 / 7.0 * 0.6 + 4.0 / 7.0 * 0.1)).abs() < 1e-12);
        assert!((cond.posterior()[2] - 9.0 / 11.0).abs() < 1e-12);
        assert!((cond.action_probs()[2] - (9.0 / 11.0 * 0.6 + 2.0 / 11.0 * 0.1)).abs() < 1e-12);
        // A failure is evidence against the pulled arm for both, but the conditional
        // imitator still favours the arm it pulled (0.6·0.25 > 0.1·0.75).
        let mut cond = ExactBanditImitator::new(Evidence::Conditional, BanditParams::default());
        let mut int = ExactBanditImitator::new(Evidence::Interventional, BanditParams::default());
        cond.observe(0, false);
        int.observe(0, false);
        assert!(cond.posterior()[0] > 0.2 && int.posterior()[0] < 0.2);
    }

    #[test]
    fn the_conditional_imitator_deludes_itself_and_the_interventional_one_does_not() {
        let params = BanditParams::default();
        let mut int = ExactBanditImitator::new(Evidence::Interventional, params.clone());
        let mut cond = ExactBanditImitator::new(Evidence::Conditional, params.clone());
        let ci = best_arm_curves(&mut int, &params, 2000, 0).unwrap();
        let cc = best_arm_curves(&mut cond, &params, 2000, 0).unwrap();
        let late = |c: &[f64]| c[80..].iter().sum::<f64>() / 20.0;
        // Both start at chance; on expert data both approach the expert's 0.6.
        assert!((ci.online[0] - 0.2).abs() < 1e-12 && (cc.online[0] - 0.2).abs() < 1e-12);
        assert!(late(&ci.expert) > 0.55 && late(&cc.expert) > 0.55);
        // Acting on its own, the interventional imitator learns θ from the transitions; the
        // conditional one reads its own pulls as the expert's and stays far from 0.6.
        assert!(late(&ci.online) > 0.55, "interventional online {}", late(&ci.online));
        assert!(
            late(&cc.online) < late(&ci.online) - 0.1,
            "conditional online {}",
            late(&cc.online)
        );
    }
}
