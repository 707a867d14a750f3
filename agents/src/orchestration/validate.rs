//! One validation of every budget field, used wherever a budget comes from a file a user can
//! edit (`--budget`, a bench's `plan.json`, a checkpoint's `imitator.json`): unknown keys,
//! ranges, and the products that decide an allocation, all checked before any work starts.
//! The limits are far beyond every preset (a test checks that each preset passes) and refuse
//! only what can be a typo: a size that would exhaust memory, a rate that cannot train.

use crate::orchestration::learners::Budget;
use envs::{EnvKind, EnvOptions};

/// The widest layer of any network.
pub const MAX_WIDTH: usize = 4096;
/// The most hidden layers of any MLP.
pub const MAX_LAYERS: usize = 16;
/// The largest latent of the deconfounded imitator.
pub const MAX_LATENT: usize = 1024;
/// Episodes of any one kind (demonstrations, evaluation, a batch, a round, a replay).
pub const MAX_EPISODES: usize = 100_000;
/// Iterations, rounds and gradient steps: beyond this a run could not end.
pub const MAX_STEPS: usize = 100_000_000;
/// Environments a PPO rollout steps at once.
pub const MAX_ENVS: usize = 4096;
/// Memory the episodes a run holds at once may take (half of the design's 24 GiB machine).
pub const MAX_EPISODE_BYTES: f64 = 12.0 * (1u64 << 30) as f64;
/// Parameters of one network.
pub const MAX_PARAMETERS: f64 = 1e8;
/// The most one gradient step of a recurrent net may keep, by [`recurrent_floats_per_row`]'s
/// estimate (the `paper` budgets need about 1.2 GiB).
pub const MAX_STEP_BYTES: f64 = 16.0 * (1u64 << 30) as f64;

/// The first out-of-range field of a budget, as one message naming its path.
struct Checker(Option<String>);

impl Checker {
    fn fail(&mut self, field: &str, value: impl std::fmt::Debug, want: &str) {
        if self.0.is_none() {
            self.0 = Some(format!("`{field}` is {value:?}; it must be {want}"));
        }
    }

    fn count(&mut self, field: &str, value: usize, lo: usize, hi: usize) {
        if !(lo..=hi).contains(&value) {
            self.fail(field, value, &format!("an integer from {lo} to {hi}"));
        }
    }

    /// A finite real in `[lo, hi]`, or `(lo, hi]` when `open`.
    fn real(&mut self, field: &str, value: f64, lo: f64, hi: f64, open: bool) {
        let above = if open { value > lo } else { value >= lo };
        if !(value.is_finite() && above && value <= hi) {
            let bracket = if open { "(" } else { "[" };
            self.fail(field, value, &format!("a finite number in {bracket}{lo:?}, {hi:?}]"));
        }
    }

    fn widths(&mut self, field: &str, widths: &[usize]) {
        if widths.len() > MAX_LAYERS {
            self.fail(field, widths, &format!("at most {MAX_LAYERS} layers"));
        }
        for (i, &w) in widths.iter().enumerate() {
            self.count(&format!("{field}[{i}]"), w, 1, MAX_WIDTH);
        }
    }
}

/// Parameters of an MLP `input → widths → output`.
fn mlp_parameters(input: usize, widths: &[usize], output: usize) -> f64 {
    let mut sizes = vec![input];
    sizes.extend_from_slice(widths);
    sizes.push(output);
    sizes.windows(2).map(|w| (w[0] as f64 + 1.0) * w[1] as f64).sum()
}

/// Parameters of a recurrent net: embedding MLP, GRU, head MLP.
fn recurrent_parameters(input: usize, c: &crate::acting::recurrent::RecurrentConfig, output: usize) -> f64 {
    let (e, g) = (c.embed as f64, c.gru as f64);
    (input as f64 + 1.0) * e + 3.0 * (e + g + 2.0) * g + mlp_parameters(c.gru, &c.head, output)
}

/// The floats a recurrent net keeps per row (one step of one episode) of a batch through a
/// gradient step, generously: each layer's outputs with what its fused op saves, the GRU's
/// input gates, activations and states, and the backward pass's gradients with candle's
/// zeroed copies of them.
fn recurrent_floats_per_row(c: &crate::acting::recurrent::RecurrentConfig) -> f64 {
    let head: usize = c.head.iter().sum();
    3.0 * (4 * c.embed + 9 * c.gru + 4 * head) as f64
}

/// The deconfounded imitators' shared pieces and schedule, under `name`.
fn pieces(c: &mut Checker, name: &str, d: &crate::algorithms::deconfounded::DeconfoundedConfig, horizon: usize) {
    c.count(&format!("{name}.latent"), d.latent, 1, MAX_LATENT);
    c.widths(&format!("{name}.decoder_hidden"), &d.decoder_hidden);
    c.widths(&format!("{name}.policy_hidden"), &d.policy_hidden);
    c.count(&format!("{name}.iterations"), d.iterations, 1, MAX_STEPS);
    c.count(
        &format!("{name}.episodes_per_iteration"),
        d.episodes_per_iteration,
        1,
        MAX_EPISODES,
    );
    c.count(&format!("{name}.replay_episodes"), d.replay_episodes, 1, MAX_EPISODES);
    c.count(&format!("{name}.encoder_steps"), d.encoder_steps, 1, MAX_STEPS);
    c.count(&format!("{name}.policy_steps"), d.policy_steps, 1, MAX_STEPS);
    c.count(&format!("{name}.batch_episodes"), d.batch_episodes, 1, MAX_EPISODES);
    c.real(&format!("{name}.lr"), d.lr, 0.0, 10.0, true);
    c.real(&format!("{name}.beta"), d.beta, 0.0, 1e6, false);
    c.real(&format!("{name}.recon_std"), d.recon_std, 0.0, 1e6, true);
    c.count(
        &format!("{name}.prediction_steps"),
        d.prediction_steps,
        1,
        horizon.max(1),
    );
    c.count(&format!("{name}.anchors"), d.anchors, 0, horizon);
}

impl Budget {
    /// Every field in range and every allocation it implies affordable, for `kind` with
    /// `env` (the budget's horizon applies over it); otherwise the first field that is not.
    pub fn check(&self, kind: EnvKind, env: &EnvOptions) -> std::result::Result<(), String> {
        let env = self.env_options(env);
        let spec = kind.spec(&env).map_err(|e| e.to_string())?;
        let mut c = Checker(None);
        if let Some(h) = self.horizon {
            c.count("horizon", h, 1, envs::MAX_HORIZON);
        }
        c.count("demos", self.demos, 1, MAX_EPISODES);
        c.count("eval_episodes", self.eval_episodes, 1, MAX_EPISODES);
        for (name, r) in [
            ("policy", &self.policy),
            ("deconfounded.encoder", &self.deconfounded.encoder),
            (
                "deconfounded_offline.pieces.encoder",
                &self.deconfounded_offline.pieces.encoder,
            ),
        ] {
            c.count(&format!("{name}.embed"), r.embed, 1, MAX_WIDTH);
            c.count(&format!("{name}.gru"), r.gru, 1, MAX_WIDTH);
            c.widths(&format!("{name}.head"), &r.head);
        }
        c.widths("oracle_hidden", &self.oracle_hidden);
        for (name, bc) in [("bc", &self.bc), ("dagger.fit", &self.dagger.fit)] {
            c.count(&format!("{name}.grad_steps"), bc.grad_steps, 1, MAX_STEPS);
            c.count(&format!("{name}.batch_episodes"), bc.batch_episodes, 1, MAX_EPISODES);
            c.real(&format!("{name}.lr"), bc.lr, 0.0, 10.0, true);
            c.real(&format!("{name}.weight_decay"), bc.weight_decay, 0.0, 1.0, false);
            c.real(&format!("{name}.max_grad_norm"), bc.max_grad_norm, 0.0, 1e12, true);
        }
        c.count("dagger.iterations", self.dagger.iterations, 1, MAX_STEPS);
        c.count(
            "dagger.episodes_per_iteration",
            self.dagger.episodes_per_iteration,
            1,
            MAX_EPISODES,
        );
        pieces(&mut c, "deconfounded", &self.deconfounded, spec.horizon);
        let offline = &self.deconfounded_offline;
        pieces(&mut c, "deconfounded_offline.pieces", &offline.pieces, spec.horizon);
        c.count(
            "deconfounded_offline.synthetic_horizon",
            offline.synthetic_horizon,
            0,
            spec.horizon,
        );
        c.count("deconfounded_offline.refit_steps", offline.refit_steps, 0, MAX_STEPS);
        if let Err(e) = offline.check() {
            c.fail("deconfounded_offline.pieces.decoder", offline.pieces.decoder, &e);
        }
        let g = &self.gail;
        let p = &g.ppo;
        c.count("gail.ppo.num_envs", p.num_envs, 1, MAX_ENVS);
        c.widths("gail.ppo.hidden", &p.hidden);
        c.count("gail.ppo.epochs", p.epochs, 1, 10_000);
        c.count("gail.ppo.minibatch_size", p.minibatch_size, 1, MAX_STEPS);
        c.real("gail.ppo.gamma", p.gamma, 0.0, 1.0, false);
        c.real("gail.ppo.gae_lambda", p.gae_lambda, 0.0, 1.0, false);
        c.real("gail.ppo.clip", p.clip, 0.0, 100.0, true);
        c.real("gail.ppo.ent_coef", p.ent_coef, 0.0, 1e6, false);
        c.real("gail.ppo.vf_coef", p.vf_coef, 0.0, 1e6, false);
        c.real("gail.ppo.max_grad_norm", p.max_grad_norm, 0.0, 1e12, true);
        c.real("gail.ppo.lr", p.lr, 0.0, 10.0, true);
        c.real("gail.ppo.init_log_std", p.init_log_std, -20.0, 5.0, false);
        if !(1..=100_000_000_000).contains(&p.total_steps) {
            c.fail(
                "gail.ppo.total_steps",
                p.total_steps,
                "an integer from 1 to 100000000000",
            );
        }
        c.widths("gail.discriminator_hidden", &g.discriminator_hidden);
        c.count("gail.discriminator_steps", g.discriminator_steps, 1, MAX_STEPS);
        c.count(
            "gail.discriminator_batch_episodes",
            g.discriminator_batch_episodes,
            1,
            MAX_EPISODES,
        );
        c.real("gail.discriminator_lr", g.discriminator_lr, 0.0, 10.0, true);
        if let Some(norm) = g.discriminator_max_grad_norm {
            c.real("gail.discriminator_max_grad_norm", norm, 0.0, 1e12, true);
        }
        if let Some(e) = c.0 {
            return Err(e);
        }
        self.check_allocations(&spec)
    }

    /// The products of sizes that decide what a run allocates.
    fn check_allocations(&self, spec: &envs::EnvSpec) -> std::result::Result<(), String> {
        let (obs, act) = (spec.imitator_obs_dim, spec.action_dim);
        let d = &self.deconfounded;
        let networks = [
            ("policy", recurrent_parameters(obs, &self.policy, 2 * act)),
            (
                "oracle_hidden",
                mlp_parameters(obs + spec.latent_dim, &self.oracle_hidden, 2 * act),
            ),
            (
                "deconfounded.encoder",
                recurrent_parameters(obs + act, &d.encoder, 2 * d.latent),
            ),
            (
                "deconfounded.decoder_hidden",
                mlp_parameters(obs + act + d.latent, &d.decoder_hidden, obs * d.prediction_steps),
            ),
            (
                "deconfounded.policy_hidden",
                mlp_parameters(obs + d.latent, &d.policy_hidden, 2 * act),
            ),
            (
                "gail.discriminator_hidden",
                mlp_parameters(obs + act, &self.gail.discriminator_hidden, 1),
            ),
        ];
        for (name, parameters) in networks {
            if parameters > MAX_PARAMETERS {
                return Err(format!(
                    "`{name}` makes a network of {parameters:.3e} parameters; at most {MAX_PARAMETERS:e} (a typo in a width?)"
                ));
            }
        }
        // One gradient step over a batch of whole episodes, through a recurrent net.
        let (horizon, offline) = (spec.horizon as f64, &self.deconfounded_offline.pieces);
        let steps = [
            (
                "bc.batch_episodes",
                self.bc.batch_episodes as f64 * horizon,
                &self.policy,
            ),
            (
                "dagger.fit.batch_episodes",
                self.dagger.fit.batch_episodes as f64 * horizon,
                &self.policy,
            ),
            (
                "gail.ppo.minibatch_size",
                (self.gail.ppo.minibatch_size as f64).max(horizon),
                &self.policy,
            ),
            (
                "deconfounded.batch_episodes",
                d.batch_episodes as f64 * horizon,
                &d.encoder,
            ),
            (
                "deconfounded_offline.pieces.batch_episodes",
                offline.batch_episodes as f64 * horizon,
                &offline.encoder,
            ),
        ];
        for (name, rows, net) in steps {
            let bytes = 4.0 * rows * recurrent_floats_per_row(net);
            if bytes > MAX_STEP_BYTES {
                return Err(format!(
                    "`{name}` makes a gradient step over {rows:.0} steps of a recurrent net, which needs about {:.1} GiB; at most {:.0} GiB (a smaller batch, or narrower layers)",
                    bytes / (1u64 << 30) as f64,
                    MAX_STEP_BYTES / (1u64 << 30) as f64
                ));
            }
        }
        // Every step of an episode held in memory: both observations, the action, a reward.
        let episode_bytes = spec.horizon as f64 * (spec.expert_obs_dim + obs + act + 2) as f64 * 8.0;
        let held = self.demos as f64
            + self.eval_episodes as f64
            + self.dagger.iterations as f64 * self.dagger.episodes_per_iteration as f64
            + d.replay_episodes as f64
            + self.deconfounded_offline.pieces.replay_episodes as f64
            + self.gail.ppo.num_envs as f64;
        let bytes = held * episode_bytes;
        if bytes > MAX_EPISODE_BYTES {
            return Err(format!(
                "the episodes it holds (demos, evaluation, DAgger's rounds, the replays, GAIL's rollouts: {held:.0} of {} steps) need {:.1} GiB; at most {:.0} GiB",
                spec.horizon,
                bytes / (1u64 << 30) as f64,
                MAX_EPISODE_BYTES / (1u64 << 30) as f64
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::orchestration::learners::budget;
    use crate::presets::Preset;

    #[test]
    fn every_preset_passes() {
        for kind in EnvKind::ALL {
            for preset in [Preset::Paper, Preset::Cpu, Preset::Regress, Preset::Smoke] {
                let b = budget(kind, preset);
                b.check(kind, &EnvOptions::default())
                    .unwrap_or_else(|e| panic!("{kind} {preset:?}: {e}"));
            }
        }
    }

    #[test]
    fn typos_absurd_sizes_and_impossible_rates_are_named() {
        let kind = EnvKind::AntGoal;
        let base = serde_json::to_value(budget(kind, Preset::Cpu)).unwrap();
        let with = |path: &[&str], v: serde_json::Value| {
            let mut b = base.clone();
            let mut at = &mut b;
            for p in &path[..path.len() - 1] {
                at = &mut at[*p];
            }
            at[path[path.len() - 1]] = v;
            b.to_string()
        };
        let check = |text: String| -> String {
            match crate::records::checkpoint::from_json_strict::<Budget>(&text) {
                Err(e) => e,
                Ok(b) => b.check(kind, &EnvOptions::default()).unwrap_err(),
            }
        };
        use serde_json::json;
        for (path, value, says) in [
            (&["typo_lr"][..], json!(1), "`typo_lr`"),
            (&["bc", "typo"][..], json!(1), "`bc.typo`"),
            (&["bc", "lr"][..], json!(-1.0), "`bc.lr`"),
            (&["eval_episodes"][..], json!(0), "`eval_episodes`"),
            (&["policy", "gru"][..], json!(1_000_000_000u64), "`policy.gru`"),
            (
                &["policy", "head"][..],
                json!([1_000_000_000_000u64]),
                "`policy.head[0]`",
            ),
            (
                &["gail", "ppo", "num_envs"][..],
                json!(1_000_000_000u64),
                "`gail.ppo.num_envs`",
            ),
            (
                &["deconfounded", "latent"][..],
                json!(10_000_000_000u64),
                "`deconfounded.latent`",
            ),
            (&["demos"][..], json!(1_000_000_000_000u64), "`demos`"),
            (&["bc", "batch_episodes"][..], json!(100_000), "GiB"),
            (
                &["deconfounded_offline", "refit_steps"][..],
                json!(1_000_000_000u64),
                "`deconfounded_offline.refit_steps`",
            ),
            (&["deconfounded", "replay_episodes"][..], json!(99_000), "need"),
            (
                &["deconfounded", "decoder_hidden"][..],
                json!(vec![4096; 8]),
                "parameters",
            ),
        ] {
            let e = check(with(path, value));
            assert!(e.contains(says), "{path:?}: {e}");
        }
    }
}
