//! The MuJoCo plumbing shared by the two robot environments: a cached model, seeded
//! noisy resets, action checking and clipping, frame-skipped stepping with divergence
//! detection.

use crate::{clip_action, Action, ActionSpace, EnvError};
use mujoco_sys::{Data, MjError, Model};
use rand::Rng;
use rand_distr::StandardNormal;
use std::sync::{Arc, OnceLock};

/// Compiles an embedded model once per process; every env of that kind shares it.
pub(crate) fn cached_model(
    cell: &'static OnceLock<Result<Arc<Model>, MjError>>,
    xml: &str,
) -> Result<Arc<Model>, MjError> {
    cell.get_or_init(|| Model::from_xml_str(xml)).clone()
}

pub(crate) struct Sim {
    env: &'static str,
    pub data: Data,
    frame_skip: usize,
    ranges: Vec<[f64; 2]>,
    /// The clipped action of the last step.
    pub action: Vec<f64>,
}

impl Sim {
    pub fn new(env: &'static str, model: &Arc<Model>, frame_skip: usize) -> Sim {
        let ranges = model.actuator_ctrlrange().to_vec();
        Sim {
            env,
            data: Data::new(model),
            frame_skip,
            action: vec![0.0; ranges.len()],
            ranges,
        }
    }

    /// Duration of one environment step (timestep × frame skip).
    pub fn dt(&self) -> f64 {
        self.data.model().timestep() * self.frame_skip as f64
    }

    pub fn action_ranges(&self) -> &[[f64; 2]] {
        &self.ranges
    }

    /// The actuators' control ranges as an action box.
    pub fn action_space(&self) -> ActionSpace {
        ActionSpace::Box {
            low: self.ranges.iter().map(|r| r[0]).collect(),
            high: self.ranges.iter().map(|r| r[1]).collect(),
        }
    }

    /// The reference pose perturbed by U(−w, w) on every qpos and `std`·N(0, 1) on every qvel.
    pub fn reset_noisy<R: Rng>(&mut self, rng: &mut R, qpos_half_width: f64, qvel_std: f64) {
        self.data.reset();
        let qpos0 = self.data.model().qpos0().to_vec();
        for (q, q0) in self.data.qpos_mut().iter_mut().zip(qpos0) {
            *q = q0 + rng.random_range(-qpos_half_width..qpos_half_width);
        }
        for v in self.data.qvel_mut() {
            *v = qvel_std * rng.sample::<f64, _>(StandardNormal);
        }
        self.data.forward();
        self.action.fill(0.0);
    }

    /// Sets the state exactly (for tests and analysis), then recomputes derived quantities.
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<(), EnvError> {
        let (nq, nv) = (self.data.model().nq(), self.data.model().nv());
        if qpos.len() != nq || qvel.len() != nv {
            return Err(EnvError::BadParameter {
                env: self.env,
                detail: format!(
                    "state needs {nq} qpos and {nv} qvel, got {} and {}",
                    qpos.len(),
                    qvel.len()
                ),
            });
        }
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        self.data.take_warning();
        Ok(())
    }

    /// Checks and clips the action, then runs `frame_skip` physics steps. Any MuJoCo
    /// warning or non-finite state is a divergence: MuJoCo would otherwise reset the state
    /// silently and the episode would continue from a pose it never reached.
    pub fn step(&mut self, action: Action<'_>, t: usize) -> Result<(), EnvError> {
        clip_action(self.env, action, &self.ranges, &mut self.action)?;
        self.data.ctrl_mut().copy_from_slice(&self.action);
        for _ in 0..self.frame_skip {
            self.data.step();
            if let Some((kind, text)) = self.data.take_warning() {
                let detail = if text.is_empty() {
                    format!("MuJoCo warning {kind:?}")
                } else {
                    text
                };
                return Err(EnvError::Diverged {
                    env: self.env,
                    step: t,
                    detail,
                });
            }
        }
        let finite = self.data.qpos().iter().chain(self.data.qvel()).all(|x| x.is_finite());
        if !finite {
            return Err(EnvError::Diverged {
                env: self.env,
                step: t,
                detail: "non-finite state".into(),
            });
        }
        Ok(())
    }
}
