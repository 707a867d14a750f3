//! The flags the subcommands share: the environment's options, what a learner trains
//! from, and where live learning curves stream (`--rerun`).

/// The environment options of `train`, `bench` and `rollout`.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct EnvArgs {
    /// The confounding strength. halfcheetah-speed: the probability that the indicator is
    /// replaced by a random sign (default 0.2); ant-goal: the standard deviation of the
    /// indicator's noise (default 5 m for `cartesian`, 0.1 for `polar`; at most 1000). The
    /// bandit has none.
    #[arg(long, value_name = "X", allow_negative_numbers = true)]
    pub indicator_noise: Option<f64>,
    /// ant-goal only: the indicator's encoding, `cartesian` (the goal's xy offset, the
    /// default) or `polar` (distance and raw heading, the paper's: one observation
    /// reveals the goal at its noise of 0.1).
    #[arg(long, value_name = "ENCODING")]
    pub indicator: Option<envs::AntIndicator>,
}

impl EnvArgs {
    /// The options, checked by building the environment once (a bad value is one line
    /// before any work).
    pub fn options(&self, kind: envs::EnvKind) -> anyhow::Result<envs::EnvOptions> {
        let options = envs::EnvOptions {
            horizon: None,
            indicator_noise: self.indicator_noise,
            indicator: self.indicator,
            ..Default::default()
        };
        kind.make(&options)?;
        Ok(options)
    }
}

/// What a training run learns from and with: the expert, the budget (a preset's, or one
/// read from a file) and the deconfounded imitator's variants (the thesis's Algorithms 3
/// and 4) for ablations.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct LearnerArgs {
    /// The expert to imitate: a folder written by `expert train` (default: the shipped one).
    #[arg(long, value_name = "DIR")]
    pub expert: Option<std::path::PathBuf>,
    /// A budget to use instead of the preset's: a JSON file of the shape of summary.json's
    /// "budget" (the preset's name is still recorded beside it).
    #[arg(long, value_name = "FILE.json")]
    pub budget: Option<std::path::PathBuf>,
    /// deconfounded: the belief the policy is cloned on, `step` (the posterior mean at the
    /// current step, the default) or `hindsight` (after the whole episode, Algorithm 3).
    #[arg(long, value_name = "LATENT")]
    pub policy_latent: Option<agents::algorithms::deconfounded::PolicyLatent>,
    /// deconfounded: act on the posterior `mean` (the default) or on a `sample` of it
    /// at every step (Algorithm 4).
    #[arg(long, value_name = "BELIEF")]
    pub act_on: Option<agents::algorithms::deconfounded::ActOn>,
    /// deconfounded: the decoder, `multi-step` (one MLP predicts the next k observations)
    /// or `rolled` (the paper's one-step model over the k true steps).
    #[arg(long, value_name = "DECODER")]
    pub decoder: Option<agents::algorithms::deconfounded::Decoder>,
    /// deconfounded: the encoder, `recurrent` (a GRU over observation ⊕ previous action,
    /// the thesis's) or `transitions` (a product of per-transition Gaussian factors).
    #[arg(long, value_name = "ENCODER")]
    pub encoder: Option<agents::algorithms::deconfounded::EncoderKind>,
    /// The evaluation episodes that score the run: `report` (the default: the episodes
    /// every table reports) or `validation` (a disjoint set of seeds, to choose a budget or
    /// a hyperparameter on without tuning on the reported episodes).
    #[arg(long, value_name = "SET")]
    pub eval_set: Option<agents::acting::eval::EvalSet>,
}

impl LearnerArgs {
    /// The budget of `kind` under `preset`, or the one in `--budget` (every field checked,
    /// for the environment `env`), with the chosen variants.
    pub fn budget(
        &self,
        kind: envs::EnvKind,
        preset: agents::presets::Preset,
        env: &envs::EnvOptions,
    ) -> anyhow::Result<agents::orchestration::learners::Budget> {
        use anyhow::Context;
        let mut budget = match &self.budget {
            None => agents::orchestration::learners::budget(kind, preset),
            Some(path) => {
                let text = agents::records::checkpoint::read_json_text(path)
                    .with_context(|| format!("--budget {}", path.display()))?;
                agents::records::checkpoint::from_json_strict(&text)
                    .map_err(|e| anyhow::anyhow!("--budget {}: {e}", path.display()))?
            }
        };
        let d = &mut budget.deconfounded;
        d.policy_latent = self.policy_latent.unwrap_or(d.policy_latent);
        d.act_on = self.act_on.unwrap_or(d.act_on);
        d.decoder = self.decoder.unwrap_or(d.decoder);
        d.encoder_kind = self.encoder.unwrap_or(d.encoder_kind);
        budget.eval_set = self.eval_set.unwrap_or(budget.eval_set);
        if let Some(path) = &self.budget {
            budget
                .check(kind, env)
                .map_err(|e| anyhow::anyhow!("--budget {}: {e}", path.display()))?;
        }
        Ok(budget)
    }
}

/// `--rerun`, on every command that trains: where its learning curves stream while it runs.
#[derive(clap::Args, Debug, Clone)]
pub struct RerunArgs {
    /// Stream the learning curves to rerun while training: save:FILE.rrd (extended every
    /// 2 s; a recording already there is kept, the new one after it), connect[:HOST:PORT]
    /// (a running viewer; default 127.0.0.1:9876) or spawn (start the `rerun` viewer).
    #[arg(long, value_name = "SINK")]
    rerun: Option<recording::live::Sink>,
}

impl RerunArgs {
    pub fn given(&self) -> bool {
        self.rerun.is_some()
    }

    /// Refuses a `save:` file in a bench's folder, for the commands other than `bench`.
    pub fn check_outside_benches(&self) -> anyhow::Result<()> {
        match &self.rerun {
            Some(recording::live::Sink::Save(file)) => super::support::refuse_in_a_bench(file, "--rerun save:"),
            _ => Ok(()),
        }
    }

    /// Refuses a `save:` file that is `path`, a file the command writes itself.
    pub fn check_not(&self, path: &std::path::Path) -> anyhow::Result<()> {
        if let Some(recording::live::Sink::Save(file)) = &self.rerun {
            // Compared as real paths: a link to the folder names the same file.
            let real = super::support::real_path;
            if real(file) == real(path) {
                anyhow::bail!(
                    "--rerun save:{} is the recording this command writes at the end; save the live one elsewhere",
                    file.display()
                );
            }
        }
        Ok(())
    }

    /// The live recording of a run of `kind` named `name` (with `preset` among its
    /// properties); without `--rerun`, one that drops what it is given. A `save:` file
    /// another run streams into is refused.
    pub fn start(
        &self,
        kind: envs::EnvKind,
        name: &str,
        preset: Option<&str>,
    ) -> anyhow::Result<recording::live::LiveLog> {
        let Some(sink) = &self.rerun else {
            return Ok(recording::live::LiveLog::off());
        };
        let mut properties = vec![("env", kind.name().to_string())];
        properties.extend(preset.map(|p| ("preset", p.to_string())));
        properties.extend([
            ("commit", super::COMMIT.to_string()),
            ("command", super::support::command_line()),
        ]);
        Ok(recording::live::LiveLog::start(sink.clone(), kind, name, properties)?)
    }
}
