//! The exact posterior of θ given the imitator's own observations, from the env's
//! indicator model and θ's prior: what the `exact-belief` reference acts on and what the
//! deconfounded imitators' belief probes compare with. It never reads θ.
//!
//! The posteriors (each observation after a step is one piece of evidence; the one after
//! `reset` carries a placeholder indicator and none):
//! - **halfcheetah-speed**: θ ~ U(0, 3); the indicator is sign(v − θ) with probability
//!   1 − p/2 and the other sign with p/2 (replaced by a random sign with probability p).
//!   The posterior is kept on a grid of [`SPEED_GRID`] cells. The env compares θ with the
//!   step's mean speed Δx/Δt. x is not observed, but it does not enter the dynamics: the
//!   step is simulated again from the observed qpos without x, qvel and the action taken,
//!   from x = 0, which gives the step's Δx (to MuJoCo's solver tolerance, whose warm start
//!   the imitator does not see). The likelihood keeps a wrong sign at least [`MIN_FLIP`]
//!   likely, so that a speed within that tolerance of a cell never rules the cell out.
//! - **ant-goal** (`cartesian`): every indicator plus the torso's xy is goal + N(0, σ² I),
//!   the goal uniform on the disk of radius R. The posterior is N(ȳ, σ²/n · I) truncated to
//!   the disk; its mean and spread come from a midpoint quadrature over ±6 standard
//!   deviations (or the Gaussian's own where the disk does not cut it). The `polar`

use crate::{AgentError, Result};
use envs::{AntIndicator, EnvKind, EnvOptions, OwnedAction};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Cells of the halfcheetah-speed grid over θ's range (0.005 m/s each on [0, 3]).
pub const SPEED_GRID: usize = 600;
/// The least probability of a wrong indicator sign (see the module's docs).
pub const MIN_FLIP: f64 = 1e-6;
/// Quadrature points per axis of the ant-goal posterior.
const GOAL_GRID: usize = 64;

/// Where the evidence sits in the imitator's observation.
const CHEETAH_QVEL: usize = 8; // qpos[1..] (8), then qvel (9)
const CHEETAH_INDICATOR: usize = 17;
const ANT_INDICATOR: usize = 113; // after qpos (15), qvel (14), contacts (84)

/// The exact belief model of one environment.
#[derive(Debug, Clone, PartialEq)]
pub enum Posterior {
    /// θ uniform on [lo, hi); the indicator is wrong with probability `flip`.
    Speed { lo: f64, hi: f64, flip: f64 },
    /// The goal uniform on the disk of `radius`; the indicator's noise has deviation `std`.
    Goal { radius: f64, std: f64 },
}

impl Posterior {
    /// The model of `kind` with `options` (resolved as the env resolves them).
    pub fn for_env(kind: EnvKind, options: &EnvOptions) -> Result<Posterior> {
        let resolved = kind.resolve(options);
        let noise = resolved.indicator_noise.unwrap_or(0.0);
        match kind {
            EnvKind::HalfCheetahSpeed => Ok(Posterior::Speed {
                lo: 0.0,
                hi: 3.0,
                flip: (noise / 2.0).max(MIN_FLIP),
            }),
            EnvKind::AntGoal if resolved.indicator == Some(AntIndicator::Polar) => Err(AgentError::Config(
                "exact-belief supports ant-goal's cartesian indicator only; use --indicator cartesian".into(),
            )),
            EnvKind::AntGoal => Ok(Posterior::Goal {
                radius: envs::AntParams::default().goal_radius,
                std: noise,
            }),
            EnvKind::Bandit => Err(AgentError::Config(
                "on the bandit the exact answers are true-conditional and true-interventional".into(),
            )),
        }
    }

    /// Entries of θ.
    pub fn dim(&self) -> usize {
        match self {
            Posterior::Speed { .. } => 1,
            Posterior::Goal { .. } => 2,
        }
    }

    /// The belief before any evidence.
    pub fn start(&self) -> Belief {
        match *self {
            Posterior::Speed { lo, hi, .. } => Belief::Speed {
                cells: (0..SPEED_GRID)
                    .map(|j| lo + (hi - lo) * (j as f64 + 0.5) / SPEED_GRID as f64)
                    .collect(),
                log_w: vec![0.0; SPEED_GRID],
                last_state: None,
                replay: Replay::default(),
                model: self.clone(),
            },
            Posterior::Goal { .. } => Belief::Goal {
                sum: [0.0; 2],
                n: 0,
                reset_seen: false,
                model: self.clone(),
            },
        }
    }

    /// The posterior mean as the policy reads it: scaled to about [−1, 1] by the prior's
    /// range.
    pub fn features(&self, mean: &[f64]) -> Vec<f32> {
        match *self {
            Posterior::Speed { lo, hi, .. } => mean.iter().map(|m| ((2.0 * m - lo - hi) / (hi - lo)) as f32).collect(),
            Posterior::Goal { radius, .. } => mean.iter().map(|m| (m / radius) as f32).collect(),
        }
    }
}

/// The posterior of θ after the observations of one episode so far.
#[derive(Debug, Clone)]
pub enum Belief {
    Speed {
        /// Cell midpoints and their unnormalised log weights.
        cells: Vec<f64>,
        log_w: Vec<f64>,
        /// qpos without x, then qvel, in the previous observation (none before the reset's).
        last_state: Option<Vec<f64>>,
        replay: Replay,
        model: Posterior,
    },
    Goal {
        /// Σ (indicator + torso xy) over the steps, and how many.
        sum: [f64; 2],
        n: usize,
        reset_seen: bool,
        model: Posterior,
    },
}

/// A HalfCheetah that simulates an observed step again, for its Δx (built at first use; a
/// copy of a belief builds its own).
#[derive(Default)]
pub struct Replay(Option<Box<envs::HalfCheetahSpeed>>);

impl Clone for Replay {
    fn clone(&self) -> Self {
        Replay(None)
    }
}

impl std::fmt::Debug for Replay {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Replay")
    }
}

impl Replay {
    /// The mean speed Δx/Δt of the step taken with `action` from `state` (qpos without x,
    /// then qvel); `None` where it cannot be simulated (a state that diverges here).
    fn speed(&mut self, state: &[f64], action: &[f64]) -> Option<f64> {
        if self.0.is_none() {
            self.0 = envs::HalfCheetahSpeed::new(envs::HalfCheetahParams::default())
                .ok()
                .map(Box::new);
        }
        let env = self.0.as_mut()?;
        let (qpos, qvel) = state.split_at(CHEETAH_QVEL);
        let dx = env.replay_displacement(qpos, qvel, action).ok()?;
        Some(dx / env.step_seconds())
    }
}

/// A distribution over θ as weighted points (for means, spreads and samples), the points'
/// entries one after another.
struct Weighted {
    dim: usize,
    points: Vec<f64>,
    weights: Vec<f64>,
}

impl Weighted {
    fn mean_std(&self) -> (Vec<f64>, Vec<f64>) {
        let d = self.dim;
        let total: f64 = self.weights.iter().sum();
        let mut mean = vec![0.0; d];
        for (p, w) in self.points.chunks(d).zip(&self.weights) {
            for (m, x) in mean.iter_mut().zip(p) {
                *m += w * x / total;
            }
        }
        let mut var = vec![0.0; d];
        for (p, w) in self.points.chunks(d).zip(&self.weights) {
            for ((v, x), m) in var.iter_mut().zip(p).zip(&mean) {
                *v += w * (x - m).powi(2) / total;
            }
        }
        (mean, var.into_iter().map(f64::sqrt).collect())
    }

    fn sample(&self, rng: &mut ChaCha8Rng) -> Vec<f64> {
        let total: f64 = self.weights.iter().sum();
        let mut u = rng.random::<f64>() * total;
        let mut chosen = self.weights.len().saturating_sub(1);
        for (i, w) in self.weights.iter().enumerate() {
            u -= w;
            if u <= 0.0 {
                chosen = i;
                break;
            }
        }
        self.points[chosen * self.dim..(chosen + 1) * self.dim].to_vec()
    }
}

impl Belief {
    /// Takes in the imitator observation after a reset (`taken` is `None`: no evidence) or
    /// after a step with the action `taken`.
    pub fn observe(&mut self, obs: &[f64], taken: Option<&OwnedAction>) {
        match self {
            Belief::Speed {
                cells,
                log_w,
                last_state,
                replay,
                model,
            } => {
                let step = match (last_state.as_deref(), taken) {
                    (Some(state), Some(OwnedAction::Continuous(a))) => replay.speed(state, a),
                    _ => None,
                };
                if let (Some(speed), Posterior::Speed { flip, .. }) = (step, &*model) {
                    let faster = obs[CHEETAH_INDICATOR] > 0.0;
                    let (right, wrong) = ((1.0 - flip).ln(), flip.ln());
                    for (c, w) in cells.iter().zip(log_w.iter_mut()) {
                        *w += if (speed > *c) == faster { right } else { wrong };
                    }
                }
                *last_state = Some(obs[..CHEETAH_INDICATOR].to_vec());
            }
            Belief::Goal { sum, n, reset_seen, .. } => {
                if *reset_seen {
                    sum[0] += obs[ANT_INDICATOR] + obs[0];
                    sum[1] += obs[ANT_INDICATOR + 1] + obs[1];
                    *n += 1;
                }
                *reset_seen = true;
            }
        }
    }

    /// The posterior as weighted points.
    fn weighted(&self) -> Weighted {
        match self {
            Belief::Speed { cells, log_w, .. } => {
                let top = log_w.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                Weighted {
                    dim: 1,
                    points: cells.clone(),
                    weights: log_w.iter().map(|w| (w - top).exp()).collect(),
                }
            }
            Belief::Goal { sum, n, model, .. } => match *model {
                Posterior::Goal { radius, std } => goal_posterior(*sum, *n, radius, std),
                Posterior::Speed { .. } => Weighted {
                    dim: 2,
                    points: Vec::new(),
                    weights: Vec::new(),
                },
            },
        }
    }

    /// The posterior mean and standard deviation of each entry of θ.
    pub fn mean_std(&self) -> (Vec<f64>, Vec<f64>) {
        match self {
            // Interior Gaussians need no quadrature.
            Belief::Goal { sum, n, model, .. } => {
                if let Posterior::Goal { radius, std } = *model {
                    if let Some(closed) = goal_closed_form(*sum, *n, radius, std) {
                        return closed;
                    }
                }
                self.weighted().mean_std()
            }
            Belief::Speed { .. } => self.weighted().mean_std(),
        }
    }

    /// A draw from the posterior.
    pub fn sample(&self, rng: &mut ChaCha8Rng) -> Vec<f64> {
        self.weighted().sample(rng)
    }
}

/// The disk-truncated Gaussian's moments where the disk does not cut it (beyond 6 σ of its
/// mean), or where there is no spread; `None` where a quadrature is needed.
fn goal_closed_form(sum: [f64; 2], n: usize, radius: f64, std: f64) -> Option<(Vec<f64>, Vec<f64>)> {
    if n == 0 {
        // The prior: uniform on the disk, each coordinate's variance R²/4.
        return Some((vec![0.0; 2], vec![radius / 2.0; 2]));
    }
    let mean = [sum[0] / n as f64, sum[1] / n as f64];
    let s = std / (n as f64).sqrt();
    let r = mean[0].hypot(mean[1]);
    if s == 0.0 {
        // Noise-free: the goal itself (pulled onto the disk, where it always lies).
        let k = if r > radius { radius / r } else { 1.0 };
        return Some((vec![mean[0] * k, mean[1] * k], vec![0.0; 2]));
    }
    (r + 6.0 * s <= radius).then(|| (mean.to_vec(), vec![s; 2]))
}

/// The disk-truncated Gaussian N(ȳ, σ²/n · I) as midpoint-quadrature points over ±6
/// standard deviations around ȳ, clipped to the disk's box (the prior: the whole disk).
fn goal_posterior(sum: [f64; 2], n: usize, radius: f64, std: f64) -> Weighted {
    let point = |p: Vec<f64>| Weighted {
        dim: 2,
        points: p,
        weights: vec![1.0],
    };
    let nearest_on_disk = |m: [f64; 2]| {
        let r = m[0].hypot(m[1]);
        let k = if r > radius { radius / r } else { 1.0 };
        vec![m[0] * k, m[1] * k]
    };
    let (mean, s) = if n == 0 {
        ([0.0, 0.0], f64::INFINITY)
    } else {
        ([sum[0] / n as f64, sum[1] / n as f64], std / (n as f64).sqrt())
    };
    if s == 0.0 {
        return point(nearest_on_disk(mean));
    }
    let span = |c: f64| ((c - 6.0 * s).max(-radius), (c + 6.0 * s).min(radius));
    let (x_span, y_span) = (span(mean[0]), span(mean[1]));
    let (mut points, mut weights) = (Vec::new(), Vec::new());
    let g = GOAL_GRID as f64;
    for i in 0..GOAL_GRID {
        let x = x_span.0 + (x_span.1 - x_span.0) * (i as f64 + 0.5) / g;
        for j in 0..GOAL_GRID {
            let y = y_span.0 + (y_span.1 - y_span.0) * (j as f64 + 0.5) / g;
            if x.hypot(y) > radius {
                continue;
            }
            let d2 = (x - mean[0]).powi(2) + (y - mean[1]).powi(2);
            points.extend([x, y]);
            weights.push(if s.is_finite() {
                (-d2 / (2.0 * s * s)).exp()
            } else {
                1.0
            });
        }
    }
    if weights.iter().sum::<f64>() > 0.0 {
        Weighted {
            dim: 2,
            points,
            weights,
        }
    } else {
        // All the likelihood's mass lies off the disk (possible only far beyond 6 σ).
        point(nearest_on_disk(mean))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    /// Posterior mean and deviation by brute force: θ drawn from the prior, weighted by the
    /// likelihood of the evidence.
    fn brute_force(
        draws: usize,
        prior: impl Fn(&mut ChaCha8Rng) -> Vec<f64>,
        log_lik: impl Fn(&[f64]) -> f64,
    ) -> (Vec<f64>, Vec<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let points: Vec<Vec<f64>> = (0..draws).map(|_| prior(&mut rng)).collect();
        let logs: Vec<f64> = points.iter().map(|p| log_lik(p)).collect();
        let top = logs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Weighted {
            dim: points[0].len(),
            weights: logs.iter().map(|l| (l - top).exp()).collect(),
            points: points.concat(),
        }
        .mean_std()
    }

    fn disk(rng: &mut ChaCha8Rng, radius: f64) -> Vec<f64> {
        let (a, r) = (
            rng.random::<f64>() * std::f64::consts::TAU,
            radius * rng.random::<f64>().sqrt(),
        );
        vec![r * a.cos(), r * a.sin()]
    }

    /// An ant-goal imitator observation with torso at `xy` and indicator `ind`.
    fn ant_obs(xy: [f64; 2], ind: [f64; 2]) -> Vec<f64> {
        let mut o = vec![0.0; ANT_INDICATOR + 2];
        o[..2].copy_from_slice(&xy);
        o[ANT_INDICATOR..].copy_from_slice(&ind);
        o
    }

    #[test]
    fn the_goal_posterior_matches_brute_force_inside_and_at_the_edge_of_the_disk() {
        let (radius, std) = (10.0, 5.0);
        let model = Posterior::Goal { radius, std };
        let noise = Normal::new(0.0, std).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for (goal, steps) in [([2.0, -1.0], 1), ([9.0, 3.0], 3), ([-6.0, 7.5], 40), ([0.5, 0.5], 200)] {
            let mut belief = model.start();
            belief.observe(&ant_obs([0.0, 0.0], [1.0, 1.0]), None);
            let mut ys = Vec::new();
            for _ in 0..steps {
                let xy = [rng.random::<f64>() * 4.0 - 2.0, rng.random::<f64>() * 4.0 - 2.0];
                let y = [goal[0] + noise.sample(&mut rng), goal[1] + noise.sample(&mut rng)];
                belief.observe(&ant_obs(xy, [y[0] - xy[0], y[1] - xy[1]]), None);
                ys.push(y);
            }
            let (mean, sd) = belief.mean_std();
            let (bm, bs) = brute_force(
                400_000,
                |r| disk(r, radius),
                |g| {
                    ys.iter()
                        .map(|y| -((y[0] - g[0]).powi(2) + (y[1] - g[1]).powi(2)) / (2.0 * std * std))
                        .sum()
                },
            );
            for i in 0..2 {
                let tol = 0.03 * bs[i].max(0.05) + 0.01;
                assert!(
                    (mean[i] - bm[i]).abs() < 3.0 * tol,
                    "{goal:?} n={steps}: mean {mean:?} vs {bm:?}"
                );
                assert!(
                    (sd[i] - bs[i]).abs() < 3.0 * tol,
                    "{goal:?} n={steps}: sd {sd:?} vs {bs:?}"
                );
            }
        }
        // No evidence: the prior; no noise: the goal itself.
        assert_eq!(model.start().mean_std(), (vec![0.0; 2], vec![radius / 2.0; 2]));
        let mut exact = Posterior::Goal { radius, std: 0.0 }.start();
        exact.observe(&ant_obs([0.0; 2], [1.0, 1.0]), None);
        exact.observe(&ant_obs([1.0, 2.0], [2.0, -5.0]), None);
        assert_eq!(exact.mean_std().0, vec![3.0, -3.0]);
    }

    /// `steps` steps of halfcheetah-speed with indicator noise `p` from seed `seed`, acting
    /// with `act` (given the current imitator observation): every imitator observation
    /// (the reset's first), the actions, the env's own speeds and θ.
    fn cheetah_episode(
        p: f64,
        seed: u64,
        steps: usize,
        theta: Option<f64>,
        mut act: impl FnMut(&[f64]) -> Vec<f64>,
    ) -> (Vec<Vec<f64>>, Vec<OwnedAction>, Vec<f64>, f64) {
        use envs::{Action, Env};
        let mut env = envs::HalfCheetahSpeed::new(envs::HalfCheetahParams {
            indicator_noise: p,
            ..Default::default()
        })
        .unwrap();
        let mut obs = vec![env.reset(seed).unwrap().imitator];
        if let Some(theta) = theta {
            env.set_target_speed(theta);
        }
        let (mut actions, mut speeds) = (Vec::new(), Vec::new());
        for _ in 0..steps {
            let a = act(obs.last().unwrap());
            obs.push(env.step(Action::Continuous(&a)).unwrap().obs.imitator);
            speeds.push(env.speed());
            actions.push(OwnedAction::Continuous(a));
        }
        let theta = env.latent()[0];
        (obs, actions, speeds, theta)
    }

    /// The belief after every observation of an episode, each with the action before it.
    fn believe(model: &Posterior, obs: &[Vec<f64>], actions: &[OwnedAction]) -> Belief {
        let mut belief = model.start();
        for (t, o) in obs.iter().enumerate() {
            belief.observe(o, t.checked_sub(1).map(|i| &actions[i]));
        }
        belief
    }

    #[test]
    fn the_speed_posterior_matches_brute_force_on_the_envs_own_speeds() {
        for p in [0.2, 0.5] {
            let model = Posterior::Speed {
                lo: 0.0,
                hi: 3.0,
                flip: p / 2.0,
            };
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let (obs, actions, speeds, _) = cheetah_episode(p, 11, 40, None, |_| {
                (0..6).map(|_| rng.random::<f64>() * 2.0 - 1.0).collect()
            });
            let (mean, sd) = believe(&model, &obs, &actions).mean_std();
            let flip: f64 = p / 2.0;
            let (bm, bs) = brute_force(
                200_000,
                |r| vec![r.random::<f64>() * 3.0],
                |t| {
                    speeds
                        .iter()
                        .zip(&obs[1..])
                        .map(|(&s, o)| {
                            if (s > t[0]) == (o[CHEETAH_INDICATOR] > 0.0) {
                                (1.0 - flip).ln()
                            } else {
                                flip.ln()
                            }
                        })
                        .sum()
                },
            );
            assert!((mean[0] - bm[0]).abs() < 0.01, "p {p}: {mean:?} vs {bm:?}");
            assert!((sd[0] - bs[0]).abs() < 0.01, "p {p}: {sd:?} vs {bs:?}");
        }
    }

    /// The model against the environments themselves: the observation indices and the
    /// indicator's definition.
    #[test]
    fn the_models_read_the_environments_evidence() {
        use envs::Action;
        // ant-goal without noise: every step's indicator plus the torso is the goal.
        let options = EnvOptions {
            indicator_noise: Some(0.0),
            ..Default::default()
        };
        let mut env = EnvKind::AntGoal.make(&options).unwrap();
        let mut belief = Posterior::for_env(EnvKind::AntGoal, &options).unwrap().start();
        belief.observe(&env.reset(5).unwrap().imitator, None);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for _ in 0..20 {
            let a: Vec<f64> = (0..8).map(|_| rng.random::<f64>() * 2.0 - 1.0).collect();
            let step = env.step(Action::Continuous(&a)).unwrap();
            belief.observe(&step.obs.imitator, None);
        }
        let (mean, _) = belief.mean_std();
        let goal = env.latent();
        assert!(
            (mean[0] - goal[0]).abs() < 1e-9 && (mean[1] - goal[1]).abs() < 1e-9,
            "{mean:?} vs {goal:?}"
        );
        // halfcheetah-speed without noise, with θ where an imitator runs, at the speeds the
        // episode itself reaches (the median forward one, so that the speed crosses θ again and again
        // and many steps lie close to it): the replayed speed is the env's, so every
        // indicator agrees with it and θ keeps the highest weight.
        let model = Posterior::for_env(EnvKind::HalfCheetahSpeed, &options).unwrap();
        let mut crossings = 0;
        for seed in 0..5 {
            let random = |seed| {
                let mut noise = ChaCha8Rng::seed_from_u64(seed);
                move |_: &[f64]| -> Vec<f64> { (0..6).map(|_| noise.random::<f64>() * 2.0 - 1.0).collect() }
            };
            let (_, _, first, _) = cheetah_episode(0.0, seed, 300, None, random(seed));
            // Random actions run slowly: the median of the forward speeds (θ's prior is [0, 3)).
            let mut forward: Vec<f64> = first.into_iter().filter(|&v| v > 0.0).collect();
            forward.sort_by(f64::total_cmp);
            let median = forward[forward.len() / 2];
            let (obs, actions, speeds, theta) = cheetah_episode(0.0, seed, 300, Some(median), random(seed));
            let mut replay = Replay::default();
            for (t, speed) in speeds.iter().enumerate() {
                let OwnedAction::Continuous(a) = &actions[t] else {
                    unreachable!()
                };
                let replayed = replay.speed(&obs[t][..CHEETAH_INDICATOR], a).unwrap();
                assert!(
                    (replayed - speed).abs() < 1e-6,
                    "seed {seed} step {t}: {replayed} vs {speed}"
                );
            }
            crossings += speeds.windows(2).filter(|w| (w[0] > theta) != (w[1] > theta)).count();
            let belief = believe(&model, &obs, &actions);
            let Belief::Speed { cells, log_w, .. } = &belief else {
                unreachable!()
            };
            let top = log_w.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let at_theta = cells.iter().position(|&c| c >= theta).unwrap_or(cells.len() - 1);
            assert!(log_w[at_theta] >= top - 1e-9, "seed {seed}: θ {theta} lost its weight");
            let (mean, sd) = belief.mean_std();
            assert!(
                (mean[0] - theta).abs() < 3.0 * sd[0] + 0.01,
                "seed {seed}: {mean:?} ± {sd:?} vs {theta}"
            );
        }
        assert!(crossings >= 20, "the policy ran near θ only {crossings} times");
    }
}
