//! Networks (candle) and learners.
//!
//! - [`numerics`]: layers, fused kernels, the GRU, AdamW, running normalisers, the probe.
//! - [`acting`]: the policy traits, lock-step rollouts and evaluation, the recurrent policy.
//! - [`algorithms`]: one file per learner (PPO, naive/oracle BC, DAgger, GAIL, deconfounded).
//! - [`bandit`]: exact answers on the confounded bandit.
//! - [`records`]: checkpoints, strict JSON, learning curves, folder locks (used by every
//!   algorithm); [`presets`] and [`seeds`], the budgets' names and the seed streams.
//! - [`orchestration`]: what uses every algorithm: the learner table (choosing, building,
//!   training, saving and loading learners), budgets, the evaluation protocol.
//!
//! Tensors are f32 on the CPU. Networks here are tiny, where candle's per-op cost and
//! its matmul thread pool dominate: call [`configure_threads`] once at start-up so that
//! matmuls run single-threaded and rayon's pool is kept for stepping environments.

pub mod acting;
pub mod algorithms;
pub mod bandit;
pub mod numerics;
pub mod orchestration;
pub mod presets;
pub mod records;
pub mod seeds;
#[cfg(test)]
mod test_util;

pub use candle_core::{Device, Tensor};

use std::sync::Once;

/// Errors of the learners.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error("tensor error: {0}")]
    Candle(#[from] candle_core::Error),
    #[error(transparent)]
    Env(#[from] envs::EnvError),
    #[error("{path}: {detail}")]
    Checkpoint { path: String, detail: String },
    #[error("{0}")]
    Config(String),
    #[error("training diverged: {0}")]
    Diverged(String),
}

pub type Result<T> = std::result::Result<T, AgentError>;

/// The stack of every thread of rayon's pool (see [`configure_threads`]).
const POOL_STACK_BYTES: usize = 256 << 20;

/// Sets up threading once per process: rayon's global pool gets `env_threads` workers
/// (0 = one per core) for parallel environments, and candle's matmuls run on the calling
/// thread. Measured on the design's 2-core machine: a 64×64 MLP fwd+bwd+AdamW at batch 64
/// costs 315 µs on one thread and 460 µs on two, so splitting tiny matmuls only loses.
pub fn configure_threads(env_threads: usize) {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // Never more threads than cores: rayon would otherwise take RAYON_NUM_THREADS as it
        // is (100 000 threads, each with its stack), though a smaller value is honoured.
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let asked = std::env::var("RAYON_NUM_THREADS")
            .ok()
            .and_then(|n| n.trim().parse::<usize>().ok())
            .filter(|&n| n > 0);
        let threads = match env_threads {
            0 => asked.unwrap_or(cores),
            n => n,
        };
        // The pool's threads run whole bench cells, whose deepest recursion (over an
        // episode's steps) grows with the horizon: a 2 MiB stack overflowed at 50 000 steps,
        // within the documented limit of 100 000. The stack is reserved, not committed.
        let builder = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.min(cores))
            .stack_size(POOL_STACK_BYTES);
        // Fails only if the pool was already built (by a caller that chose its own size).
        let _ = builder.build_global();
        // candle reads RAYON_NUM_THREADS before every matmul; rayon has already read it.
        std::env::set_var("RAYON_NUM_THREADS", "1");
    });
}
