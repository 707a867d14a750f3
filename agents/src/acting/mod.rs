//! Acting in environments: policy traits, lock-step rollouts and evaluation, the recurrent policy.

pub mod eval;
pub mod policy;
pub mod recurrent;
