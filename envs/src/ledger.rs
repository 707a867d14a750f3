//! Counting the environment steps a piece of work takes.
//!
//! A learner that claims to learn from data alone must be seen not to act: the count is
//! kept here, where every environment is made, rather than asserted by the learner.
//! Options that carry a counting [`StepLedger`] make environments that add every step they
//! take to it, from whichever thread steps them.

use crate::{Action, Data, Env, EnvError, EnvSpec, Observation, Step};
use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// A shared count of environment steps, or none (the default: nothing is counted).
#[derive(Clone, Default)]
pub struct StepLedger(Option<Arc<AtomicU64>>);

impl StepLedger {
    /// A ledger that starts at zero and counts.
    pub fn counting() -> StepLedger {
        StepLedger(Some(Arc::new(AtomicU64::new(0))))
    }

    /// The steps counted so far (0 for a ledger that does not count).
    pub fn steps(&self) -> u64 {
        self.0.as_ref().map_or(0, |c| c.load(Ordering::Relaxed))
    }

    pub fn is_counting(&self) -> bool {
        self.0.is_some()
    }

    /// `env`, counting its steps into this ledger when it counts.
    pub(crate) fn attach(&self, env: Box<dyn Env>) -> Box<dyn Env> {
        match &self.0 {
            None => env,
            Some(count) => Box::new(Counted {
                inner: env,
                count: Arc::clone(count),
            }),
        }
    }
}

/// A ledger is not part of what options describe: every two compare equal.
impl PartialEq for StepLedger {
    fn eq(&self, _: &StepLedger) -> bool {
        true
    }
}

impl fmt::Debug for StepLedger {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.0 {
            None => f.write_str("StepLedger(off)"),
            Some(_) => write!(f, "StepLedger({} steps)", self.steps()),
        }
    }
}

/// An environment that adds each step it takes to a shared count.
struct Counted {
    inner: Box<dyn Env>,
    count: Arc<AtomicU64>,
}

impl Env for Counted {
    fn spec(&self) -> &EnvSpec {
        self.inner.spec()
    }
    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        self.inner.reset(seed)
    }
    fn step(&mut self, action: Action<'_>) -> Result<Step, EnvError> {
        self.count.fetch_add(1, Ordering::Relaxed);
        self.inner.step(action)
    }
    fn latent(&self) -> Vec<f64> {
        self.inner.latent()
    }
    fn metric(&self) -> f64 {
        self.inner.metric()
    }
    fn t(&self) -> usize {
        self.inner.t()
    }
    fn physics(&self) -> Option<&Data> {
        self.inner.physics()
    }
}
