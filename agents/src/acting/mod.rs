//! Acting in environments: policy traits, lock-step rollouts and evaluation, the recurrent
//! policy, and the exact posterior of θ that belief-based learners are measured against.

pub mod belief_policy;
pub mod episode;
pub mod eval;
pub mod head;
pub mod policy;
pub mod posterior;
pub mod recurrent;
pub mod transition_encoder;
