//! What uses every learner: the learner table (choosing, building, training, saving and
//! loading them), their budgets and the checks of a budget a user edited, and the
//! evaluation protocol every score is reported under (`protocol`, `stats`). Nothing below
//! (`records`, `acting`, `algorithms`, `bandit`) imports from here.

pub mod learners;
pub mod protocol;
pub mod stats;
pub mod throughput;
pub mod validate;
