//! The exact imitators of the confounded bandit (docs/design.md §3.3), the regression suite's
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

use crate::acting::eval::rollout_lockstep;
use crate::acting::head::ActionHead;
use crate::acting::policy::{BatchPolicy, ExpertPolicy};
use crate::AgentError;
use envs::{BanditParams, EnvError, EnvKind, EnvOptions, Observation, OwnedAction};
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
    /// The return of each of those episodes.
    pub online_returns: Vec<f64>,
    /// Mean episode return of the expert on the same seeds.
    pub expert_return: f64,
}

/// The exact imitator acting in lockstep episodes (one belief per episode).
pub struct ExactActor {
    imitators: Vec<ExactBanditImitator>,
    /// Actions of the last step, folded in when the next states arrive.
    pending: Option<Vec<usize>>,
}

impl ExactActor {
    pub fn new(evidence: Evidence, params: &BanditParams, batch: usize) -> ExactActor {
        ExactActor {
            imitators: vec![ExactBanditImitator::new(evidence, params.clone()); batch],
            pending: None,
        }
    }
}

impl BatchPolicy for ExactActor {
    fn distributions(&mut self, imitator: &[&[f64]]) -> crate::Result<Vec<Vec<f32>>> {
        if let Some(actions) = self.pending.take() {
            for ((b, a), o) in self.imitators.iter_mut().zip(actions).zip(imitator) {
                b.observe(a, o[0] == 1.0);
            }
        }
        Ok(self
            .imitators
            .iter()
            .map(|b| b.action_probs().into_iter().map(|p| p as f32).collect())
            .collect())
    }
    fn taken(&mut self, actions: &[OwnedAction]) {
        self.pending = Some(
            actions
                .iter()
                .map(|a| match a {
                    OwnedAction::Discrete(i) => *i,
                    OwnedAction::Continuous(_) => usize::MAX,
                })
                .collect(),
        );
    }
    fn head(&self) -> ActionHead {
        ActionHead::Categorical(self.imitators.first().map_or(0, |b| b.params.arms))
    }
}

/// The bandit expert: pulls θ with probability 0.6 (it reads θ from its observation,
/// state ⊕ one-hot θ).
pub struct BanditExpert(pub BanditParams);

impl ExpertPolicy for BanditExpert {
    fn act(&self, obs: &[Observation], rng: &mut ChaCha8Rng) -> crate::Result<Vec<OwnedAction>> {
        obs.iter()
            .map(|o| {
                let theta = o.expert[1..]
                    .iter()
                    .position(|&x| x == 1.0)
                    .ok_or_else(|| AgentError::Config("bandit expert observation without θ".into()))?;
                Ok(OwnedAction::Discrete(sample(&self.0.expert_probs(theta), rng)?))
            })
            .collect()
    }
}

fn sample(probs: &[f64], rng: &mut ChaCha8Rng) -> Result<usize, EnvError> {
    Ok(WeightedIndex::new(probs)
        .map_err(|e| EnvError::Policy(e.to_string()))?
        .sample(rng))
}

/// Scores a policy on `episodes` bandit episodes (seeds `seed..seed + episodes`, all in
/// lockstep): the per-step probability it gives the good arm on its own rollouts and
/// along the expert's. `policy_for(B)` builds a fresh policy for `B` episodes.
pub fn best_arm_curves<'a, F>(mut policy_for: F, episodes: u64, seed: u64) -> crate::Result<BestArmCurves>
where
    F: FnMut(usize) -> crate::Result<Box<dyn BatchPolicy + 'a>>,
{
    let params = BanditParams::default();
    let options = EnvOptions::default();
    let seeds: Vec<u64> = (0..episodes).map(|e| seed.wrapping_add(e)).collect();
    let n = seeds.len().max(1) as f64;
    let expert = BanditExpert(params.clone());
    let mut curves = Vec::with_capacity(2);
    let mut returns = Vec::with_capacity(2);
    let mut online_returns = Vec::new();
    for acting_expert in [false, true] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x00B4_DB17 ^ u64::from(acting_expert));
        let mut policy = policy_for(seeds.len())?;
        let mut curve = vec![0.0; params.horizon];
        let rollouts = rollout_lockstep(EnvKind::Bandit, &options, &seeds, |obs, envs| {
            // θ scores the curve here; the policy gets it only if it may read it.
            let latents: Vec<Vec<f64>> = envs.envs().iter().map(|e| e.latent()).collect();
            let t = envs.envs().first().map_or(0, |e| e.t());
            let dists = crate::acting::policy::step(policy.as_mut(), obs, envs)?;
            for (d, l) in dists.iter().zip(&latents) {
                let theta = l.iter().position(|&x| x == 1.0).unwrap_or(0);
                curve[t] += f64::from(d[theta]) / n;
            }
            let actions = if acting_expert {
                expert.act(obs, &mut rng)?
            } else {
                dists
                    .iter()
                    .map(|d| {
                        let p: Vec<f64> = d.iter().map(|&x| f64::from(x)).collect();
                        Ok(OwnedAction::Discrete(sample(&p, &mut rng)?))
                    })
                    .collect::<crate::Result<Vec<_>>>()?
            };
            policy.taken(&actions);
            Ok(actions)
        })?;
        returns.push(rollouts.results.iter().map(|r| r.ret).sum::<f64>() / n);
        if !acting_expert {
            online_returns = rollouts.results.iter().map(|r| r.ret).collect();
        }
        curves.push(curve);
    }
    let expert_curve = curves.pop().unwrap_or_default();
    let online = curves.pop().unwrap_or_default();
    Ok(BestArmCurves {
        online,
        expert: expert_curve,
        online_return: returns[0],
        online_returns,
        expert_return: returns[1],
    })
}

/// Expected episode return of a policy that pulls the good arm with probability `p`
/// at every step: used for the random (p = 1/arms) and expert references.
pub fn return_at_best_arm_rate(params: &BanditParams, p: f64) -> f64 {
    params.horizon as f64 * (p * params.p_good + (1.0 - p) * params.p_bad)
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
        let exact = |evidence| {
            let params = params.clone();
            move |b| Ok(Box::new(ExactActor::new(evidence, &params, b)) as Box<dyn BatchPolicy>)
        };
        let ci = best_arm_curves(exact(Evidence::Interventional), 2000, 0).unwrap();
        let cc = best_arm_curves(exact(Evidence::Conditional), 2000, 0).unwrap();
        let late = |c: &[f64]| c[80..].iter().sum::<f64>() / 20.0;
        // Both start at chance; on expert data both approach the expert's 0.6.
        assert!((ci.online[0] - 0.2).abs() < 1e-6 && (cc.online[0] - 0.2).abs() < 1e-6);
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
