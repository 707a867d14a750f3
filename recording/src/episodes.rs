//! Replayed evaluation episodes: every episode a call replays is recorded, under
//! `eval/episode<k>/`, with its θ. Per run: the 3D scene (`<run>/scene/…`), the task's
//! quantity at each step (halfcheetah-speed: `speed`; ant-goal: `distance_to_goal`; the
//! bandit: `best_arm_rate`, the running share of steps on the best arm) and, for policies
//! that infer θ, `belief/<component>`: the belief read through a linear probe. Per episode:
//! the references a plot compares with (`target_speed`, `theta/<component>`).

use crate::{Recording, RecordingError, Result};
use agents::acting::policy::BatchPolicy;
use envs::{EnvKind, EnvOptions, Observation, OwnedAction, VecEnv};

/// One recorded episode: its env seed and θ.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Shown {
    pub seed: u64,
    pub theta: Vec<f64>,
}

/// The entity under which episode `k` is recorded.
pub(crate) fn episode_path(k: usize) -> String {
    format!("eval/episode{k}")
}

/// The names of θ's components in belief plots (the bandit's one-hot θ is read as the
/// belief in its best arm).
pub(crate) fn components(kind: EnvKind) -> &'static [&'static str] {
    match kind {
        EnvKind::HalfCheetahSpeed => &["target_speed"],
        EnvKind::AntGoal => &["goal_x", "goal_y"],
        EnvKind::Bandit => &["best_arm"],
    }
}

/// What a reader is told about an episode's θ (tab names, labels).
pub(crate) fn describe(kind: EnvKind, theta: &[f64]) -> String {
    match (kind, theta) {
        (EnvKind::HalfCheetahSpeed, [v, ..]) => format!("target speed {v:.2} m/s"),
        (EnvKind::AntGoal, [x, y, ..]) => format!("goal ({x:.1}, {y:.1}) m, {:.1} m away", x.hypot(*y)),
        (EnvKind::Bandit, arms) => format!("best arm {}", best_arm(arms)),
        _ => format!("θ = {theta:?}"),
    }
}

/// The bandit's best arm: θ is its one-hot indicator.
fn best_arm(theta: &[f64]) -> usize {
    theta.iter().position(|&x| x == 1.0).unwrap_or(0)
}

/// Of the evaluation seeds `candidates`, `n` whose θ are spread over θ's range, in the
/// order of their θ: a one-dimensional θ at evenly spaced quantiles, a larger one by
/// farthest-point selection (ant-goal's goals far apart, the bandit's best arms distinct).
/// An episode's θ is drawn at its reset, so the choice costs one reset per candidate.
pub fn spread_seeds(kind: EnvKind, options: &EnvOptions, candidates: &[u64], n: usize) -> Result<Vec<u64>> {
    let mut thetas = Vec::with_capacity(candidates.len());
    for &seed in candidates {
        let mut env = kind.make(options)?;
        env.reset(seed)?;
        thetas.push((seed, env.latent()));
    }
    let n = n.min(thetas.len());
    if n == 0 {
        return Ok(Vec::new());
    }
    let distance = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>();
    let mut chosen: Vec<(u64, Vec<f64>)> = if thetas[0].1.len() == 1 {
        thetas.sort_by(|a, b| a.1[0].total_cmp(&b.1[0]));
        (0..n)
            .map(|i| thetas[(2 * i + 1) * thetas.len() / (2 * n)].clone())
            .collect()
    } else {
        // Start from the θ farthest from the origin, then add the one farthest from all chosen.
        let zero = vec![0.0; thetas[0].1.len()];
        let first = (0..thetas.len())
            .max_by(|&a, &b| distance(&thetas[a].1, &zero).total_cmp(&distance(&thetas[b].1, &zero)))
            .unwrap_or(0);
        let mut chosen = vec![thetas.swap_remove(first)];
        while chosen.len() < n {
            let nearest = |t: &[f64]| chosen.iter().map(|c| distance(t, &c.1)).fold(f64::INFINITY, f64::min);
            let next = (0..thetas.len())
                .max_by(|&a, &b| nearest(&thetas[a].1).total_cmp(&nearest(&thetas[b].1)))
                .unwrap_or(0);
            chosen.push(thetas.swap_remove(next));
        }
        chosen.sort_by(|a, b| a.1.partial_cmp(&b.1).unwrap_or(std::cmp::Ordering::Equal));
        chosen
    };
    Ok(chosen.drain(..).map(|(seed, _)| seed).collect())
}

impl Recording {
    /// The index of the episode of `seed`, registering it (and logging its references over
    /// its `horizon` steps) the first time.
    fn episode(&self, seed: u64, theta: &[f64], horizon: usize) -> Result<usize> {
        let k = {
            let mut shown = self.shown.lock().unwrap_or_else(|p| p.into_inner());
            if let Some(k) = shown.iter().position(|s| s.seed == seed && s.theta == theta) {
                return Ok(k);
            }
            shown.push(Shown {
                seed,
                theta: theta.to_vec(),
            });
            shown.len() - 1
        };
        let base = episode_path(k);
        let last = horizon.saturating_sub(1);
        // References are lines over the whole episode: two points.
        let mut references: Vec<(String, &str, f64)> = Vec::new();
        match self.kind {
            EnvKind::HalfCheetahSpeed => {
                references.push(("target_speed".into(), "target speed θ (m/s)", theta[0]));
                references.push(("theta/target_speed".into(), "θ: target speed (m/s)", theta[0]));
            }
            EnvKind::AntGoal => {
                references.push(("theta/goal_x".into(), "θ: goal x (m)", theta[0]));
                references.push(("theta/goal_y".into(), "θ: goal y (m)", theta[1]));
            }
            EnvKind::Bandit => references.push(("theta/best_arm".into(), "θ: the best arm (1)", 1.0)),
        }
        for (i, (name, label, value)) in references.into_iter().enumerate() {
            let entity = format!("{base}/{name}");
            // The second reference of a pair is lighter, as its probe's line is.
            let grey = if i % 2 == 0 { [200, 200, 200] } else { [130, 130, 130] };
            if self.first_time(&entity) {
                self.series_style(&self.stream, &entity, label, Some(grey))?;
            }
            for t in [0, last] {
                self.at("step", t);
                self.stream
                    .log(entity.as_str(), &rerun::Scalars::single(value))
                    .map_err(|e| self.err(e))?;
            }
        }
        Ok(k)
    }

    /// Logs `value` of `run` in episode `k` at `step`: `eval/episode<k>/<run>/<name>`.
    fn scalar(&self, k: usize, run: &str, name: &str, step: usize, value: f64) -> Result<()> {
        let entity = format!("{}/{run}/{name}", episode_path(k));
        self.logged(run, |r| r.eval.insert(name.to_string()));
        if self.first_time(&entity) {
            let (label, color) = self.label_and_color(run);
            // A belief's second component (the goal's y) is drawn lighter.
            let (label, color) = match name.strip_prefix("belief/") {
                Some(c) => {
                    let second = components(self.kind).iter().position(|n| *n == c) == Some(1);
                    let light = color.map(|c| c.map(|x| x / 2 + 128));
                    (
                        format!("{label}: {}", c.replace('_', " ")),
                        if second { light } else { color },
                    )
                }
                None => (label, color),
            };
            self.series_style(&self.stream, &entity, &label, color)?;
        }
        self.at("step", step);
        self.stream
            .log(entity, &rerun::Scalars::single(value))
            .map_err(|e| self.err(e))
    }

    /// Runs `policy` on one episode per seed as evaluation does (Gaussian heads act with
    /// their means, categorical heads sample, seeded by the first episode's seed) and
    /// records them as [`Recording::episodes`] does.
    pub fn policy_episodes(
        &self,
        run: &str,
        kind: EnvKind,
        options: &EnvOptions,
        seeds: &[u64],
        policy: &mut dyn BatchPolicy,
    ) -> Result<Vec<f64>> {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seeds.first().copied().unwrap_or(0));
        self.episodes(run, kind, options, seeds, |obs, envs| {
            let dists = agents::acting::policy::step(policy, obs, envs)?;
            let actions = dists
                .iter()
                .map(|d| agents::acting::head::sample_action(policy.head(), d, None, &mut rng))
                .collect::<agents::Result<Vec<OwnedAction>>>()?;
            policy.taken(&actions);
            Ok((actions, policy.beliefs()))
        })
    }

    /// Runs one episode per seed in lockstep, `act` choosing every step's actions (and
    /// optionally reporting the policy's beliefs θ̂), and records every episode: its 3D
    /// scene at every step, the task's quantity, and the belief through a linear probe
    /// θ ≈ W·θ̂ + b fitted on all the episodes of this call (two at least: on one, the probe
    /// would read θ off its intercept). Returns every episode's return.
    pub fn episodes<F>(
        &self,
        run: &str,
        kind: EnvKind,
        options: &EnvOptions,
        seeds: &[u64],
        mut act: F,
    ) -> Result<Vec<f64>>
    where
        F: FnMut(&[Observation], &VecEnv) -> agents::Result<(Vec<OwnedAction>, Option<Vec<Vec<f32>>>)>,
    {
        // Per episode: its index in the recording and θ, set at the first step.
        let mut shown: Vec<(usize, Vec<f64>)> = Vec::new();
        // (episode, step, θ̂ₜ), for the probe.
        let mut beliefs: Vec<(usize, usize, Vec<f32>)> = Vec::new();
        let mut previous_x: Vec<Option<f64>> = vec![None; seeds.len()];
        let mut on_best = vec![0usize; seeds.len()];
        let as_agent = |e: RecordingError| agents::AgentError::Config(e.to_string());
        // Each call sees the state before step t: the scene of step t is logged then.
        let rollouts = agents::acting::eval::rollout_lockstep(kind, options, seeds, |obs, envs| {
            let t = envs.envs()[0].t();
            if t == 0 {
                let horizon = envs.spec().map_or(0, |s| s.horizon);
                for (env, &seed) in envs.envs().iter().zip(seeds) {
                    let theta = env.latent();
                    let k = self.episode(seed, &theta, horizon).map_err(as_agent)?;
                    if env.physics().is_some() {
                        self.static_scene(&format!("{}/{run}/scene", episode_path(k)), kind, &theta)
                            .map_err(as_agent)?;
                        self.logged(run, |r| {
                            r.scene = true;
                            true
                        });
                    }
                    shown.push((k, theta));
                }
            }
            for (i, env) in envs.envs().iter().enumerate() {
                let (k, theta) = (shown[i].0, &shown[i].1);
                let Some(data) = env.physics() else { continue };
                let dt = env.spec().frame_skip as f64 * data.model().timestep();
                let scene = format!("{}/{run}/scene", episode_path(k));
                self.scene(run, &scene, kind, t, dt, data, theta).map_err(as_agent)?;
                let q = data.qpos();
                match kind {
                    EnvKind::HalfCheetahSpeed => {
                        if let Some(x0) = previous_x[i] {
                            self.scalar(k, run, "speed", t - 1, (q[0] - x0) / dt)
                                .map_err(as_agent)?;
                        }
                        previous_x[i] = Some(q[0]);
                    }
                    EnvKind::AntGoal => {
                        let distance = (q[0] - theta[0]).hypot(q[1] - theta[1]);
                        self.scalar(k, run, "distance_to_goal", t, distance).map_err(as_agent)?;
                    }
                    EnvKind::Bandit => {}
                }
            }
            let (actions, b) = act(obs, envs)?;
            for (i, action) in actions.iter().enumerate() {
                if let (EnvKind::Bandit, OwnedAction::Discrete(arm)) = (kind, action) {
                    let (k, theta) = (shown[i].0, &shown[i].1);
                    on_best[i] += usize::from(*arm == best_arm(theta));
                    let rate = on_best[i] as f64 / (t + 1) as f64;
                    self.scalar(k, run, "best_arm_rate", t, rate).map_err(as_agent)?;
                }
            }
            if let Some(b) = b {
                beliefs.extend(b.into_iter().enumerate().map(|(i, mu)| (i, t, mu)));
            }
            Ok(actions)
        })?;
        if shown.len() >= 2 {
            self.probe(run, &beliefs, &shown)?;
        }
        Ok(rollouts.results.iter().map(|r| r.ret).collect())
    }

    /// Fits θ ≈ W·θ̂ + b by least squares over every (episode, step) and logs the probe's
    /// reading of every episode's belief beside its true θ.
    fn probe(&self, run: &str, beliefs: &[(usize, usize, Vec<f32>)], shown: &[(usize, Vec<f64>)]) -> Result<()> {
        let x: Vec<Vec<f64>> = beliefs
            .iter()
            .map(|b| b.2.iter().map(|&v| f64::from(v)).collect())
            .collect();
        let y: Vec<Vec<f64>> = beliefs.iter().map(|b| shown[b.0].1.clone()).collect();
        if x.is_empty() {
            return Ok(());
        }
        let probe = agents::numerics::probe::LinearProbe::fit(&x, &y);
        for ((i, t, _), xi) in beliefs.iter().zip(&x) {
            let (k, theta) = (shown[*i].0, &shown[*i].1);
            let guess = probe.predict(xi);
            if self.kind == EnvKind::Bandit {
                self.scalar(k, run, "belief/best_arm", *t, guess[best_arm(theta)])?;
                continue;
            }
            for (name, g) in components(self.kind).iter().zip(guess) {
                self.scalar(k, run, &format!("belief/{name}"), *t, g)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;

    fn thetas(kind: EnvKind, seeds: &[u64]) -> Vec<Vec<f64>> {
        seeds
            .iter()
            .map(|&s| {
                let mut env = kind.make(&EnvOptions::default()).unwrap();
                env.reset(s).unwrap();
                env.latent()
            })
            .collect()
    }

    #[test]
    fn shown_episodes_spread_over_theta() {
        let candidates: Vec<u64> = (100..164).collect();
        // The cheetah's target speeds at evenly spaced quantiles, in order.
        let speeds: Vec<f64> = thetas(
            EnvKind::HalfCheetahSpeed,
            &spread_seeds(EnvKind::HalfCheetahSpeed, &EnvOptions::default(), &candidates, 4).unwrap(),
        )
        .into_iter()
        .map(|t| t[0])
        .collect();
        assert_eq!(speeds.len(), 4);
        assert!(speeds.windows(2).all(|w| w[1] - w[0] > 0.3), "{speeds:?}");
        assert!(speeds[0] < 0.75 && speeds[3] > 2.25, "{speeds:?}");
        // The ant's goals far from each other, the bandit's best arms all different.
        let goals = thetas(
            EnvKind::AntGoal,
            &spread_seeds(EnvKind::AntGoal, &EnvOptions::default(), &candidates, 4).unwrap(),
        );
        for (i, a) in goals.iter().enumerate() {
            for b in &goals[i + 1..] {
                assert!((a[0] - b[0]).hypot(a[1] - b[1]) > 5.0, "{goals:?}");
            }
        }
        let arms: BTreeSet<usize> = thetas(
            EnvKind::Bandit,
            &spread_seeds(EnvKind::Bandit, &EnvOptions::default(), &candidates, 4).unwrap(),
        )
        .iter()
        .map(|t| best_arm(t))
        .collect();
        assert_eq!(arms.len(), 4, "{arms:?}");
    }
}
