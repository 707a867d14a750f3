//! The recurrent imitator shared by every learner that must infer θ: an MLP embedding
//! (ELU → LayerNorm) of (imitator observation ⊕ previous action), a GRU over the history,
//! and an MLP head on (GRU state ⊕ the current step's embedding) giving a categorical
//! (bandit) or Gaussian (robots) action distribution. The head reads the current features
//! beside the recurrent state, as the paper's imitators do, so that what the current
//! observation says need not pass through the GRU first.

use crate::acting::episode::Episode;
use crate::acting::head::{push_action, ActionHead, PolicyHead, INITIAL_LOG_STD};
use crate::numerics::fused::concat_columns;
use crate::numerics::gru::Gru;
use crate::numerics::nn::{loss_from_leaf, Mlp, Params};
use crate::numerics::normalizer::RunningNorm;
use crate::presets::Preset;
use crate::{AgentError, Result};
use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor};
use envs::{EnvKind, OwnedAction};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecurrentConfig {
    pub embed: usize,
    pub gru: usize,
    pub head: Vec<usize>,
}

impl RecurrentConfig {
    /// The recurrent imitator's sizes on `kind` under `preset` (naive BC, DAgger, GAIL's
    /// generator and critic; the paper's: GRU 500, head 2×128, embedding 128).
    pub fn preset(kind: EnvKind, preset: Preset) -> RecurrentConfig {
        let (embed, gru, head) = match (kind, preset.on(kind)) {
            (_, Preset::Paper) => (128, 500, vec![128, 128]),
            (EnvKind::Bandit, Preset::Cpu) => (32, 32, vec![32]),
            (_, Preset::Smoke) => (16, 16, vec![16]),
            (_, _) => (64, 64, vec![64]),
        };
        RecurrentConfig { embed, gru, head }
    }
}

pub struct RecurrentPolicy {
    pub params: Params,
    pub obs_dim: usize,
    pub action_head: PolicyHead,
    pub config: RecurrentConfig,
    embed: Mlp,
    gru: Gru,
    head: Mlp,
    pub obs_norm: RunningNorm,
}

impl RecurrentPolicy {
    pub fn new(obs_dim: usize, head_kind: ActionHead, config: RecurrentConfig, seed: u64) -> Result<Self> {
        Self::build(obs_dim, head_kind, head_kind.outputs(), config, seed)
    }

    /// A recurrent encoder: the same trunk over (observation ⊕ previous action, encoded as
    /// `actions` describes), with a head of `outputs` raw numbers.
    pub fn encoder(
        obs_dim: usize,
        actions: ActionHead,
        outputs: usize,
        config: RecurrentConfig,
        seed: u64,
    ) -> Result<Self> {
        Self::build(obs_dim, actions, outputs, config, seed)
    }

    fn build(
        obs_dim: usize,
        head_kind: ActionHead,
        outputs: usize,
        config: RecurrentConfig,
        seed: u64,
    ) -> Result<Self> {
        let mut params = Params::new(seed);
        let inputs = obs_dim + head_kind.outputs();
        let embed = Mlp::features(&mut params, "embed", inputs, &[config.embed])?;
        let gru = Gru::new(&mut params, "gru", config.embed, config.gru)?;
        let head = Mlp::new(
            &mut params,
            "head",
            config.gru + config.embed,
            &config.head,
            outputs,
            0.1,
        )?;
        let action_head = if outputs == head_kind.outputs() {
            PolicyHead::new(&mut params, head_kind, INITIAL_LOG_STD)?
        } else {
            PolicyHead::encoding_only(head_kind)
        };
        Ok(RecurrentPolicy {
            params,
            obs_dim,
            action_head,
            config,
            embed,
            gru,
            head,
            obs_norm: RunningNorm::identity(obs_dim),
        })
    }

    pub fn input_dim(&self) -> usize {
        self.obs_dim + self.action_head.kind.outputs()
    }

    /// Appends the network input for one step: normalised observation ⊕ previous action
    /// (one-hot for categorical heads, zeros before the first action).
    pub fn push_input(&self, obs: &[f64], prev: Option<&OwnedAction>, out: &mut Vec<f32>) -> Result<()> {
        if obs.len() != self.obs_dim {
            return Err(AgentError::Config(format!(
                "observation has {} entries, the policy takes {}",
                obs.len(),
                self.obs_dim
            )));
        }
        self.obs_norm.normalize_into(obs, out);
        push_action(self.action_head.kind, prev, out)
    }

    /// `[B, T, input_dim]` inputs and the actions taken, for `B` episodes of equal length.
    pub fn sequence_inputs(&self, episodes: &[&Episode]) -> Result<Tensor> {
        self.inputs_of(episodes, false)
    }

    /// `[B, T + 1, input_dim]`: [`RecurrentPolicy::sequence_inputs`] followed by the step
    /// after the last action (o_T ⊕ a_{T−1}), where a value function bootstraps.
    pub fn sequence_inputs_with_last(&self, episodes: &[&Episode]) -> Result<Tensor> {
        self.inputs_of(episodes, true)
    }

    fn inputs_of(&self, episodes: &[&Episode], with_last: bool) -> Result<Tensor> {
        let t = episodes.first().map_or(0, |e| e.obs.len());
        let steps = t + usize::from(with_last);
        let mut data = Vec::with_capacity(episodes.len() * steps * self.input_dim());
        for e in episodes {
            if e.obs.len() != t || e.actions.len() != t {
                return Err(AgentError::Config("episodes in a batch must have equal lengths".into()));
            }
            for k in 0..steps {
                let obs = if k < t { &e.obs[k] } else { &e.last_obs };
                self.push_input(obs, if k == 0 { None } else { Some(&e.actions[k - 1]) }, &mut data)?;
            }
        }
        Ok(Tensor::from_vec(
            data,
            (episodes.len(), steps, self.input_dim()),
            &Device::Cpu,
        )?)
    }

    /// Head outputs for every step of a `[B, T, input_dim]` batch: `[B·T, outputs]`.
    pub fn sequence_outputs(&self, inputs: &Tensor) -> Result<Tensor> {
        let (b, t, i) = inputs.dims3()?;
        let e = self.embed.forward(&inputs.reshape((b * t, i))?)?;
        let h = self.gru.forward_rows(&e, b, t)?;
        self.head.forward(&concat_columns(&h, &e)?)
    }

    /// The zero state for `batch` parallel histories.
    pub fn initial_state(&self, batch: usize) -> Result<Tensor> {
        Ok(Tensor::zeros((batch, self.config.gru), DType::F32, &Device::Cpu)?)
    }

    /// One step for `[B, input_dim]` inputs: head outputs `[B, outputs]` and the new state.
    pub fn step(&self, inputs: &Tensor, state: &Tensor) -> Result<(Tensor, Tensor)> {
        let e = self.embed.forward(inputs)?;
        let h = self.gru.step(&e, state)?;
        Ok((self.head.forward(&concat_columns(&h, &e)?)?, h))
    }

    /// `loss` of the head outputs ([`RecurrentPolicy::sequence_outputs`]) of a
    /// `[B, T, input_dim]` batch, and its gradients in the policy's parameters and in
    /// whatever else `loss` reads: the values candle's `backward` gives through
    /// `sequence_outputs`, bit for bit, with the embedding, the GRU and the head
    /// differentiated by hand and only the loss on candle's autograd, from the outputs as a
    /// leaf.
    pub fn differentiate(
        &self,
        inputs: &Tensor,
        loss: impl FnOnce(&Tensor) -> Result<Tensor>,
    ) -> Result<(Tensor, GradStore)> {
        let (b, t, i) = inputs.dims3()?;
        let (e, embed_tape) = self.embed.forward_taped(&inputs.reshape((b * t, i))?)?;
        let (h, gru_tape) = self.gru.forward_taped(&e, b, t)?;
        let (out, head_tape) = self.head.forward_taped(&concat_columns(&h, &e)?)?;
        let (loss, d_out, mut grads) = loss_from_leaf(&out, loss)?;
        let d_joint = self.head.backward_taped_to_input(head_tape, &d_out, &mut grads)?;
        let (gru, embed) = (self.config.gru, self.config.embed);
        let d_h = d_joint.narrow(1, 0, gru)?.contiguous()?;
        let d_e_head = d_joint.narrow(1, gru, embed)?.contiguous()?;
        // The embedding feeds both the GRU and the head.
        let d_e = (d_e_head + self.gru.backward_taped(gru_tape, &d_h, &mut grads)?)?;
        self.embed.backward_taped(embed_tape, &d_e, &mut grads)?;
        Ok((loss, grads))
    }

    /// Behavioural-cloning loss, the mean negative log-likelihood of the episodes' actions,
    /// and its gradients.
    pub fn bc_loss(&self, episodes: &[&Episode]) -> Result<(Tensor, GradStore)> {
        let targets: Vec<&[OwnedAction]> = episodes.iter().map(|e| e.actions.as_slice()).collect();
        self.labelled_loss(episodes, &targets)
    }

    /// Mean negative log-likelihood of `targets` (one per step of each episode) given the
    /// episodes' histories, and its gradients: the histories' own actions for BC, an
    /// expert's labels for DAgger.
    pub fn labelled_loss(&self, episodes: &[&Episode], targets: &[&[OwnedAction]]) -> Result<(Tensor, GradStore)> {
        let actions: Vec<&OwnedAction> = targets.iter().flat_map(|t| t.iter()).collect();
        self.differentiate(&self.sequence_inputs(episodes)?, |out| {
            if actions.len() != out.dims()[0] {
                return Err(AgentError::Config("one target per step is needed".into()));
            }
            self.action_head.nll(out, &actions)
        })
    }
}

/// A recurrent policy acting step by step in `batch` episodes at once (one batched GRU
/// step per time step, so rollouts over many environments cost one forward pass).
pub struct RecurrentActor<'a> {
    pub policy: &'a RecurrentPolicy,
    batch: usize,
    state: Tensor,
    prev: Vec<Option<OwnedAction>>,
    /// The state after the current observations, committed when the actions are observed.
    pending: Option<Tensor>,
}

impl<'a> RecurrentActor<'a> {
    /// An actor for one episode.
    pub fn new(policy: &'a RecurrentPolicy) -> Result<Self> {
        Self::batched(policy, 1)
    }

    /// An actor for `batch` episodes in lockstep.
    pub fn batched(policy: &'a RecurrentPolicy, batch: usize) -> Result<Self> {
        Ok(RecurrentActor {
            policy,
            batch,
            state: policy.initial_state(batch)?,
            prev: vec![None; batch],
            pending: None,
        })
    }

    pub fn reset(&mut self) -> Result<()> {
        *self = Self::batched(self.policy, self.batch)?;
        Ok(())
    }

    /// Head outputs `[batch, outputs]` given the histories and the current observations.
    pub fn outputs(&mut self, obs: &[&[f64]]) -> Result<Tensor> {
        if obs.len() != self.batch {
            return Err(AgentError::Config(format!(
                "{} observations for an actor of {} episodes",
                obs.len(),
                self.batch
            )));
        }
        let mut x = Vec::with_capacity(self.batch * self.policy.input_dim());
        for (o, prev) in obs.iter().zip(&self.prev) {
            self.policy.push_input(o, prev.as_ref(), &mut x)?;
        }
        let x = Tensor::from_vec(x, (self.batch, self.policy.input_dim()), &Device::Cpu)?;
        let (out, h) = self.policy.step(&x, &self.state)?;
        self.pending = Some(h);
        Ok(out)
    }

    /// The action distribution (probabilities or means) of every episode.
    pub fn distributions(&mut self, obs: &[&[f64]]) -> Result<Vec<Vec<f32>>> {
        let out = self.outputs(obs)?;
        self.policy.action_head.distributions(&out)
    }

    /// The distribution of a one-episode actor.
    pub fn distribution(&mut self, obs: &[f64]) -> Result<Vec<f32>> {
        Ok(self.distributions(&[obs])?.swap_remove(0))
    }

    /// Records the actions taken after the last [`RecurrentActor::outputs`] call.
    pub fn taken_all(&mut self, actions: &[OwnedAction]) {
        if let Some(h) = self.pending.take() {
            self.state = h;
        }
        for (p, a) in self.prev.iter_mut().zip(actions) {
            *p = Some(a.clone());
        }
    }

    /// [`RecurrentActor::taken_all`] for a one-episode actor.
    pub fn taken(&mut self, action: OwnedAction) {
        self.taken_all(std::slice::from_ref(&action));
    }
}

impl crate::acting::policy::BatchPolicy for RecurrentActor<'_> {
    fn distributions(&mut self, imitator: &[&[f64]]) -> Result<Vec<Vec<f32>>> {
        RecurrentActor::distributions(self, imitator)
    }
    fn taken(&mut self, actions: &[OwnedAction]) {
        self.taken_all(actions)
    }
    fn head(&self) -> ActionHead {
        self.policy.action_head.kind
    }
    fn action_std(&self) -> Result<Option<Vec<f32>>> {
        self.policy.action_head.action_std()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::{assert_same_gradients, random_episodes};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// The hand-differentiated trunk gives the gradients of candle's `backward` through
    /// `sequence_outputs` bit for bit, for both heads (the log-std's included).
    #[test]
    fn hand_differentiated_trunk_gives_candles_gradients_bit_for_bit() {
        for head in [ActionHead::Gaussian(3), ActionHead::Categorical(4)] {
            let config = RecurrentConfig {
                embed: 8,
                gru: 6,
                head: vec![7],
            };
            let policy = RecurrentPolicy::new(5, head, config, 4).unwrap();
            let episodes = random_episodes(3, 9, 5, head, &mut ChaCha8Rng::seed_from_u64(2));
            let batch: Vec<&Episode> = episodes.iter().collect();
            let actions: Vec<&OwnedAction> = episodes.iter().flat_map(|e| e.actions.iter()).collect();
            let inputs = policy.sequence_inputs(&batch).unwrap();
            let by_candle = policy
                .action_head
                .nll(&policy.sequence_outputs(&inputs).unwrap(), &actions)
                .unwrap()
                .backward()
                .unwrap();
            let (loss, by_hand) = policy.bc_loss(&batch).unwrap();
            let learned_std = usize::from(matches!(head, ActionHead::Gaussian(_)));
            let what = format!("{head:?}");
            assert_same_gradients(&policy.params, &by_candle, &by_hand, 12 + learned_std, &what);
            assert!(loss.to_scalar::<f32>().unwrap().is_finite());
        }
    }
}
