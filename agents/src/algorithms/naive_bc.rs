//! Naive behavioural cloning: a recurrent policy fitted to the expert's demonstrations by
//! maximum likelihood, reading the imitator's observation history and its own previous
//! actions. On the expert's data its optimum is the *conditional* policy, which treats
//! past actions as evidence about θ — the confounding this benchmark measures.

use crate::acting::episode::Episode;
use crate::acting::recurrent::RecurrentPolicy;
use crate::numerics::nn::Params;
use crate::numerics::optim::{AdamW, AdamWConfig};
use crate::presets::Preset;
use crate::records::curve::{Chunks, CurvePoint, LOSS_CURVE_POINTS};
use crate::{AgentError, Result};
use candle_core::backprop::GradStore;
use candle_core::Tensor;
use envs::EnvKind;
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BcConfig {
    pub grad_steps: usize,
    /// Episodes per gradient step.
    pub batch_episodes: usize,
    pub lr: f64,
    pub weight_decay: f64,
    pub max_grad_norm: f64,
}

impl BcConfig {
    /// Cloning's budget on `kind` under `preset` (naive and oracle BC; DAgger's rounds
    /// share its gradient steps).
    pub fn preset(kind: EnvKind, preset: Preset) -> BcConfig {
        let (grad_steps, batch_episodes, lr) = match (kind, preset.on(kind)) {
            (_, Preset::Paper) => (30_000, 16, 3e-4),
            (EnvKind::Bandit, Preset::Cpu) => (600, 32, 3e-3),
            (EnvKind::Bandit, _) => (40, 16, 5e-3),
            (_, Preset::Smoke) => (20, 4, 3e-3),
            // Naive BC's loss on ant-goal (seed 0) was still falling at 3000 steps (−7.95,
            // −8.13 over the last 20%) and flat by 10 000 (−9.9, −10.1); 6000 sits between.
            (_, Preset::Cpu) => (6000, 16, 1e-3),
            (_, Preset::Regress) => (1500, 16, 1e-3),
        };
        BcConfig {
            grad_steps,
            batch_episodes,
            lr,
            weight_decay: 0.0,
            max_grad_norm: 1.0,
        }
    }
}

/// Fits `policy` to `demos`; returns the loss of every gradient step, and hands out the
/// curve's rows ([`chunked`](crate::records::curve::chunked) of the losses) as they
/// complete.
pub fn train(
    policy: &RecurrentPolicy,
    demos: &[Episode],
    config: &BcConfig,
    seed: u64,
    on_point: &mut dyn FnMut(&CurvePoint),
) -> Result<Vec<f64>> {
    if demos.is_empty() || config.batch_episodes == 0 {
        return Err(AgentError::Config(
            "behavioural cloning needs demonstrations and a positive batch".into(),
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut opt = adamw(&policy.params, config);
    fit_with_curve(
        &mut opt,
        config,
        demos.len(),
        &mut rng,
        |idx| {
            let picked: Vec<&Episode> = idx.iter().map(|&i| &demos[i]).collect();
            policy.bc_loss(&picked)
        },
        on_point,
    )
}

/// [`fit`], handing out the learning curve's rows (the losses averaged over
/// `LOSS_CURVE_POINTS` chunks of steps) as each chunk completes: naive and oracle BC.
pub fn fit_with_curve<F>(
    opt: &mut AdamW,
    config: &BcConfig,
    n: usize,
    rng: &mut ChaCha8Rng,
    loss: F,
    on_point: &mut dyn FnMut(&CurvePoint),
) -> Result<Vec<f64>>
where
    F: FnMut(&[usize]) -> Result<(Tensor, GradStore)>,
{
    let mut chunks = Chunks::new(config.grad_steps, LOSS_CURVE_POINTS, "loss");
    let mut on_loss = |loss: f64| {
        if let Some(row) = chunks.push(loss) {
            on_point(&row);
        }
    };
    fit(opt, config, n, rng, loss, &mut on_loss)
}

/// AdamW over `params` with the config's learning rate and weight decay.
pub fn adamw(params: &Params, config: &BcConfig) -> AdamW {
    AdamW::new(
        params.vars(),
        AdamWConfig {
            lr: config.lr,
            weight_decay: config.weight_decay,
            ..Default::default()
        },
    )
}

/// The supervised loop shared by the cloning learners: `config.grad_steps` steps, each on
/// `batch_episodes` of the `n` items drawn without replacement; `loss` builds a batch's
/// loss and its gradients from the drawn indices; `on_loss` sees each step's loss. Returns
/// the loss of every step.
pub fn fit<F>(
    opt: &mut AdamW,
    config: &BcConfig,
    n: usize,
    rng: &mut ChaCha8Rng,
    mut loss: F,
    on_loss: &mut dyn FnMut(f64),
) -> Result<Vec<f64>>
where
    F: FnMut(&[usize]) -> Result<(Tensor, GradStore)>,
{
    let batch = config.batch_episodes.min(n);
    let mut losses = Vec::with_capacity(config.grad_steps);
    for _ in 0..config.grad_steps {
        let idx = sample(rng, n, batch).into_vec();
        let (l, grads) = loss(&idx)?;
        opt.step(&grads, Some(config.max_grad_norm))?;
        let l = f64::from(l.to_scalar::<f32>()?);
        on_loss(l);
        losses.push(l);
    }
    Ok(losses)
}
