//! Choosing, building, training, saving and loading learners: budgets, checkpoints, curves, locks,
//! the one rule for what may be removed (`temporary`), and the evaluation protocol every score
//! is reported under (`protocol`, `stats`).

pub mod checkpoint;
pub mod curve;
pub mod learners;
pub mod lock;
pub mod presets;
pub mod protocol;
pub mod stats;
pub mod temporary;
pub mod throughput;
pub mod validate;
