//! The learners, one file each with its hyperparameters.

pub mod dagger;
pub mod deconfounded;
pub mod deconfounded_offline;
pub mod exact_belief;
pub mod gail;
pub mod markov_bc;
pub mod naive_bc;
pub mod oracle_bc;
pub mod ppo;
