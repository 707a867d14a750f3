//! Choosing, building, training, saving and loading learners: budgets, checkpoints, curves, locks, and
//! the one rule for what may be removed (`temporary`).

pub mod checkpoint;
pub mod curve;
pub mod learners;
pub mod lock;
pub mod presets;
pub mod temporary;
pub mod throughput;
pub mod validate;
