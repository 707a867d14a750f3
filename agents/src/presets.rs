//! Budgets for the learners (docs/design.md §5): `paper` is the paper's table, `cpu` the
//! project's choice for a 2-core machine, `regress` reduced horizons on which the paper's
//! ordering still shows (the regression suite), `smoke` seconds per learner for the tests.

use envs::EnvKind;
use std::fmt;
use std::str::FromStr;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    Paper,
    Cpu,
    Regress,
    Smoke,
}

impl Preset {
    pub const ALL: [Preset; 4] = [Preset::Paper, Preset::Cpu, Preset::Regress, Preset::Smoke];

    /// The preset a learner's budget is read from on `kind`: the bandit's regression
    /// checks are its exact answers (agents/tests/bandit_learners.rs), so its `regress`
    /// is its `smoke`.
    pub fn on(self, kind: EnvKind) -> Preset {
        match (kind, self) {
            (EnvKind::Bandit, Preset::Regress) => Preset::Smoke,
            _ => self,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Preset::Paper => "paper",
            Preset::Cpu => "cpu",
            Preset::Regress => "regress",
            Preset::Smoke => "smoke",
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| format!("unknown preset `{s}`; choose one of paper, cpu, regress, smoke"))
    }
}
