//! Acting in environments: policy traits, lock-step rollouts and evaluation, the recurrent policy.

pub mod belief_policy;
pub mod episode;
pub mod eval;
pub mod head;
pub mod policy;
pub mod recurrent;
pub mod transition_encoder;
