//! Exact answers on the confounded bandit.

pub mod truth;
