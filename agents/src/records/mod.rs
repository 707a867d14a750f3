//! What every learner writes and reads, below every algorithm: checkpoints and strict JSON,
//! learning curves, folder and file locks, the one rule for what may be removed
//! (`temporary`) and the one rule for what may be replaced (`replace`).
//! It imports nothing else of this crate.

pub mod checkpoint;
pub mod curve;
pub mod lock;
pub mod replace;
pub mod temporary;
