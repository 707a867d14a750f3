//! Oracle behavioural cloning: an MLP on (imitator observation ⊕ the true θ), cloned from
//! the expert's demonstrations. It cannot be confounded — it is told θ — and is the upper
//! reference the other imitators are measured against. The same MLP without θ
//! (`latent_dim` 0) is Markov BC (`markov_bc.rs`).

use crate::acting::episode::Episode;
use crate::acting::head::{ActionHead, PolicyHead, INITIAL_LOG_STD};
use crate::algorithms::naive_bc::{adamw, fit_with_curve, BcConfig};
use crate::numerics::nn::{stack_rows, Mlp, Params};
use crate::numerics::normalizer::RunningNorm;
use crate::presets::Preset;
use crate::records::curve::CurvePoint;
use crate::{AgentError, Result};
use candle_core::{Device, Tensor};
use envs::{EnvKind, OwnedAction};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The oracle's MLP widths on `kind` under `preset` (its cloning budget is `BcConfig`'s).
pub fn hidden_preset(kind: EnvKind, preset: Preset) -> Vec<usize> {
    match (kind, preset.on(kind)) {
        (_, Preset::Paper) => vec![128, 128],
        (EnvKind::Bandit, Preset::Cpu) => vec![32],
        (_, Preset::Smoke) => vec![16],
        (_, _) => vec![64, 64],
    }
}

pub struct OracleBc {
    pub params: Params,
    /// Normalises observation ⊕ θ; fitted on the demonstrations.
    pub norm: RunningNorm,
    net: Mlp,
    head: PolicyHead,
    obs_dim: usize,
    latent_dim: usize,
}

impl OracleBc {
    pub fn new(obs_dim: usize, latent_dim: usize, head: ActionHead, hidden: &[usize], seed: u64) -> Result<Self> {
        Self::named("oracle", obs_dim, latent_dim, head, hidden, seed)
    }

    /// The MLP with its parameters named `name`: `latent_dim` 0 reads the observation alone.
    pub(crate) fn named(
        name: &str,
        obs_dim: usize,
        latent_dim: usize,
        head: ActionHead,
        hidden: &[usize],
        seed: u64,
    ) -> Result<Self> {
        let mut params = Params::new(seed);
        let net = Mlp::new(&mut params, name, obs_dim + latent_dim, hidden, head.outputs(), 0.1)?;
        let head = PolicyHead::new(&mut params, head, INITIAL_LOG_STD)?;
        let norm = RunningNorm::identity(obs_dim + latent_dim);
        Ok(OracleBc {
            params,
            norm,
            net,
            head,
            obs_dim,
            latent_dim,
        })
    }

    /// The network's input rows, normalised observation ⊕ θ, one per step, concatenated.
    fn row_data(&self, steps: &[(&[f64], &[f64])]) -> Result<Vec<f32>> {
        let mut data = Vec::with_capacity(steps.len() * self.width());
        for (obs, latent) in steps {
            if obs.len() != self.obs_dim || latent.len() != self.latent_dim {
                return Err(AgentError::Config("oracle BC input has the wrong size".into()));
            }
            let row: Vec<f64> = obs.iter().chain(latent.iter()).copied().collect();
            self.norm.normalize_into(&row, &mut data);
        }
        Ok(data)
    }

    fn rows(&self, steps: &[(&[f64], &[f64])]) -> Result<Tensor> {
        Ok(Tensor::from_vec(
            self.row_data(steps)?,
            (steps.len(), self.width()),
            &Device::Cpu,
        )?)
    }

    fn width(&self) -> usize {
        self.obs_dim + self.latent_dim
    }

    /// The action distributions at the given (observation, θ) steps (θ empty without one).
    pub(crate) fn distributions(&self, steps: &[(&[f64], &[f64])]) -> Result<Vec<Vec<f32>>> {
        let out = self.net.forward(&self.rows(steps)?)?;
        self.head.distributions(&out)
    }

    pub(crate) fn head(&self) -> &PolicyHead {
        &self.head
    }

    /// What a demonstration step hands the network beside its observation.
    fn latent_of<'e>(&self, e: &'e Episode) -> &'e [f64] {
        if self.latent_dim == 0 {
            &[]
        } else {
            &e.latent
        }
    }

    /// Fits the normaliser of observation ⊕ θ to the demonstrations, then freezes it:
    /// the observation part as `obs_norm` (the other imitators' normaliser), θ by its own
    /// statistics.
    pub fn fit_normalizer(&mut self, demos: &[Episode], obs_norm: &RunningNorm) {
        let latents: Vec<Vec<f64>> = demos.iter().map(|e| e.latent.clone()).collect();
        let mut theta = RunningNorm::new(self.latent_dim);
        theta.update(&latents);
        let mut norm = obs_norm.clone();
        norm.mean.extend(theta.mean);
        norm.var.extend(theta.var);
        norm.frozen = true;
        self.norm = norm;
    }

    /// Fits the policy to the demonstrations (each carrying its θ); returns the losses,
    /// and hands out the curve's rows as naive BC does.
    pub fn train(
        &self,
        demos: &[Episode],
        config: &BcConfig,
        seed: u64,
        on_point: &mut dyn FnMut(&CurvePoint),
    ) -> Result<Vec<f64>> {
        if demos.is_empty() || config.batch_episodes == 0 {
            return Err(AgentError::Config(
                "behavioural cloning needs demonstrations and a positive batch".into(),
            ));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut opt = adamw(&self.params, config);
        // The normaliser is frozen: every demonstration's rows are built once.
        let rows = demos
            .iter()
            .map(|e| {
                let steps: Vec<(&[f64], &[f64])> = e.obs.iter().map(|o| (o.as_slice(), self.latent_of(e))).collect();
                self.row_data(&steps)
            })
            .collect::<Result<Vec<_>>>()?;
        fit_with_curve(
            &mut opt,
            config,
            demos.len(),
            &mut rng,
            |idx| {
                let x = stack_rows(&rows, idx.iter().copied(), self.width())?;
                let actions: Vec<&OwnedAction> = idx.iter().flat_map(|&i| demos[i].actions.iter()).collect();
                self.net.differentiate(&x, |out| self.head.nll(out, &actions))
            },
            on_point,
        )
    }
}

/// Oracle BC acting in lockstep episodes: the one policy told each episode's θ.
pub struct OracleActor<'a> {
    policy: &'a OracleBc,
    /// θ of every episode, as the rollout told it last.
    latents: Vec<Vec<f64>>,
}

impl<'a> OracleActor<'a> {
    pub fn new(policy: &'a OracleBc) -> Self {
        OracleActor {
            policy,
            latents: Vec::new(),
        }
    }
}

impl crate::acting::policy::ReadsLatent for OracleActor<'_> {
    fn see(&mut self, latents: Vec<Vec<f64>>) {
        self.latents = latents;
    }
}

impl crate::acting::policy::BatchPolicy for OracleActor<'_> {
    fn distributions(&mut self, imitator: &[&[f64]]) -> Result<Vec<Vec<f32>>> {
        if self.latents.len() != imitator.len() {
            return Err(AgentError::Config(
                "oracle BC acts only where it is told every episode's θ".into(),
            ));
        }
        let steps: Vec<(&[f64], &[f64])> = imitator
            .iter()
            .zip(&self.latents)
            .map(|(o, l)| (*o, l.as_slice()))
            .collect();
        self.policy.distributions(&steps)
    }
    fn reads_latent(&mut self) -> Option<&mut dyn crate::acting::policy::ReadsLatent> {
        Some(self)
    }
    fn taken(&mut self, _actions: &[OwnedAction]) {}
    fn head(&self) -> ActionHead {
        self.policy.head.kind
    }
    fn action_std(&self) -> Result<Option<Vec<f32>>> {
        self.policy.head.action_std()
    }
}
