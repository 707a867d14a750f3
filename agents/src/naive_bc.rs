//! Naive behavioural cloning: a recurrent policy fitted to the expert's demonstrations by
//! maximum likelihood, reading the imitator's observation history and its own previous
//! actions. On the expert's data its optimum is the *conditional* policy, which treats
//! past actions as evidence about θ — the confounding this benchmark measures.

use crate::optim::{AdamW, AdamWConfig};
use crate::recurrent::{Episode, RecurrentPolicy};
use crate::{AgentError, Result};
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

/// Fits `policy` to `demos`; returns the loss of every gradient step.
pub fn train(policy: &RecurrentPolicy, demos: &[Episode], config: &BcConfig, seed: u64) -> Result<Vec<f64>> {
    if demos.is_empty() || config.batch_episodes == 0 {
        return Err(AgentError::Config(
            "behavioural cloning needs demonstrations and a positive batch".into(),
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let adam = AdamWConfig {
        lr: config.lr,
        weight_decay: config.weight_decay,
        ..Default::default()
    };
    let mut opt = AdamW::new(policy.params.vars(), adam);
    let batch = config.batch_episodes.min(demos.len());
    let mut losses = Vec::with_capacity(config.grad_steps);
    for _ in 0..config.grad_steps {
        let picked: Vec<&Episode> = sample(&mut rng, demos.len(), batch)
            .into_iter()
            .map(|i| &demos[i])
            .collect();
        let loss = policy.bc_loss(&picked)?;
        opt.step(&loss.backward()?, Some(config.max_grad_norm))?;
        losses.push(f64::from(loss.to_scalar::<f32>()?));
    }
    Ok(losses)
}
