//! Choosing, building, training, saving and loading learners: budgets, checkpoints, curves, locks.

pub mod checkpoint;
pub mod curve;
pub mod learners;
pub mod lock;
pub mod presets;
pub mod throughput;
