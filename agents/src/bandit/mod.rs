//! Exact answers on the confounded bandit, and its bench of learners.

pub mod bench;
pub mod truth;
