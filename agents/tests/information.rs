//! What each imitator may see: θ never enters an imitator's input (oracle BC aside), the
//! deconfounded imitator never queries the expert after the demonstrations, and its
//! offline variant neither queries the expert nor steps an environment.

use agents::acting::episode::Episode;
use agents::acting::head::ActionHead;
use agents::acting::policy::{BatchPolicy, ExpertPolicy};
use agents::algorithms::deconfounded::{DeconfoundedActor, DeconfoundedConfig, DeconfoundedImitator, EncoderKind};
use agents::orchestration::learners::{budget, train, train_sharing, Algo, Budget, DemoCache, Shapes};
use agents::presets::Preset;
use envs::{EnvKind, EnvOptions, Observation, OwnedAction};
use rand_chacha::ChaCha8Rng;
use std::sync::atomic::{AtomicUsize, Ordering};

/// An expert that counts the lockstep steps it is asked to act on and walks straight.
struct CountingExpert {
    calls: AtomicUsize,
}

impl ExpertPolicy for CountingExpert {
    fn act(&self, obs: &[Observation], _rng: &mut ChaCha8Rng) -> agents::Result<Vec<OwnedAction>> {
        self.calls.fetch_add(1, Ordering::SeqCst);
        Ok(obs.iter().map(|_| OwnedAction::Continuous(vec![0.3; 8])).collect())
    }
}

#[test]
fn learners_ask_the_expert_only_where_their_algorithm_says() {
    agents::configure_threads(0);
    let b = budget(EnvKind::AntGoal, Preset::Smoke);
    let horizon = b.horizon.unwrap_or(200);
    let env = EnvOptions::default();
    for (algo, queries_on_own_states) in [
        (Algo::Deconfounded, false),
        (Algo::DeconfoundedOffline, false),
        (Algo::ExactBelief, false),
        (Algo::NaiveBc, false),
        (Algo::Dagger, true),
    ] {
        let expert = CountingExpert {
            calls: AtomicUsize::new(0),
        };
        train(EnvKind::AntGoal, algo, &b, &env, 0, &expert, &mut |_| {}).unwrap();
        let calls = expert.calls.load(Ordering::SeqCst);
        // The demonstrations are one lockstep batch: one call per step.
        if queries_on_own_states {
            let rounds = b.dagger.iterations * horizon;
            assert_eq!(
                calls,
                horizon + rounds,
                "{algo}: demonstrations, then every step of every round"
            );
        } else {
            assert_eq!(calls, horizon, "{algo} queried the expert after its demonstrations");
        }
    }
}

#[test]
fn the_cells_of_one_seed_collect_its_demonstrations_once() {
    agents::configure_threads(0);
    let b = budget(EnvKind::AntGoal, Preset::Smoke);
    let horizon = b.horizon.unwrap_or(200);
    let env = EnvOptions::default();
    let cache = DemoCache::default();
    let shared = CountingExpert {
        calls: AtomicUsize::new(0),
    };
    let alone = CountingExpert {
        calls: AtomicUsize::new(0),
    };
    let from_cache = |algo: Algo, seed: u64| {
        train_sharing(EnvKind::AntGoal, algo, &b, &env, seed, &shared, &cache, &mut |_| {}).unwrap()
    };
    let own = |algo: Algo, seed: u64| train(EnvKind::AntGoal, algo, &b, &env, seed, &alone, &mut |_| {}).unwrap();
    for algo in [Algo::NaiveBc, Algo::OracleBc, Algo::NaiveBc] {
        let (cached, collected) = (from_cache(algo, 3), own(algo, 3));
        assert_eq!(cached.demos.len(), collected.demos.len());
        for (a, o) in cached.demos.iter().zip(&collected.demos) {
            assert_eq!(a.obs, o.obs, "{algo}: the cached demonstrations are the seed's own");
            assert_eq!(a.actions, o.actions);
        }
    }
    // Naive BC's weights do not depend on where its demonstrations came from.
    let weights = |t: &agents::orchestration::learners::Trained| match &t.imitator {
        agents::orchestration::learners::Imitator::Recurrent(p) => values(&p.params.vars()),
        _ => unreachable!("naive BC is recurrent"),
    };
    assert_eq!(weights(&from_cache(Algo::NaiveBc, 3)), weights(&own(Algo::NaiveBc, 3)));
    // One lockstep batch of demonstrations (one call per step) for four cells, against one
    // per cell without the cache.
    assert_eq!(shared.calls.load(Ordering::SeqCst), horizon);
    assert_eq!(alone.calls.load(Ordering::SeqCst), 4 * horizon);
    // Another seed is collected on its own.
    from_cache(Algo::OracleBc, 4);
    assert_eq!(shared.calls.load(Ordering::SeqCst), 2 * horizon);
}

/// Every parameter's values, in order: what two trainings are compared by.
fn values(vars: &[(String, candle_core::Var)]) -> Vec<Vec<f32>> {
    vars.iter()
        .map(|(_, v)| v.flatten_all().unwrap().to_vec1().unwrap())
        .collect()
}

fn poisoned(demos: &[Episode]) -> Vec<Episode> {
    demos
        .iter()
        .map(|e| Episode {
            latent: vec![f64::NAN; e.latent.len()],
            ..e.clone()
        })
        .collect()
}

/// ant-goal at the smoke budget: its budget, the environment it trains in, its shapes and
/// demonstrations of the counting expert.
fn ant_goal_smoke() -> (EnvKind, Budget, EnvOptions, Shapes, Vec<Episode>) {
    let kind = EnvKind::AntGoal;
    let b = budget(kind, Preset::Smoke);
    let env = b.env_options(&EnvOptions::default());
    let shapes = Shapes::of(kind, &env).unwrap();
    let expert = CountingExpert {
        calls: AtomicUsize::new(0),
    };
    let demos = agents::orchestration::learners::demos_for(kind, &b, &EnvOptions::default(), &expert, 0).unwrap();
    (kind, b, env, shapes, demos)
}

#[test]
fn the_deconfounded_imitator_never_reads_theta() {
    for encoder in [EncoderKind::Recurrent, EncoderKind::Transitions] {
        never_reads_theta(encoder);
    }
}

fn never_reads_theta(encoder: EncoderKind) {
    agents::configure_threads(0);
    let (kind, b, env, shapes, demos) = ant_goal_smoke();
    assert!(demos.iter().all(|e| e.latent.iter().all(|x| x.is_finite())));
    let groups: Vec<usize> = shapes.obs_groups.iter().map(|g| g.1).collect();
    let config = DeconfoundedConfig {
        encoder_kind: encoder,
        ..b.deconfounded.clone()
    };
    let make = || DeconfoundedImitator::new(shapes.obs_dim, shapes.head, &groups, config.clone(), 3).unwrap();
    let (told, blind) = (make(), make());
    let curve_told = told.train(&demos, kind, &env, 5, &mut |_| {}).unwrap();
    let curve_blind = blind.train(&poisoned(&demos), kind, &env, 5, &mut |_| {}).unwrap();
    let weights = |d: &DeconfoundedImitator| -> Vec<Vec<f32>> {
        let mut all = d.encoder.params().vars();
        all.extend(d.model_params.vars());
        all.extend(d.policy.params.vars());
        values(&all)
    };
    assert_eq!(
        weights(&told),
        weights(&blind),
        "{encoder:?}: θ in the demonstrations changed the training"
    );
    let strip = |c: &[agents::records::curve::CurvePoint]| -> Vec<Vec<(String, f64)>> {
        c.iter()
            .map(|p| {
                p.values
                    .iter()
                    .filter(|(k, _)| !k.ends_with("_s"))
                    .map(|(k, v)| (k.clone(), *v))
                    .collect()
            })
            .collect()
    };
    assert_eq!(strip(&curve_told), strip(&curve_blind));
    // Acting: the actor takes no θ.
    assert!(DeconfoundedActor::batched(&told, 3).unwrap().reads_latent().is_none());
    assert!(matches!(told.head(), ActionHead::Gaussian(8)));
}

#[test]
fn the_exact_belief_imitator_never_reads_theta() {
    use agents::acting::policy::BatchPolicy;
    use agents::algorithms::exact_belief::{ExactBeliefActor, ExactBeliefImitator};
    agents::configure_threads(0);
    let (kind, b, env, shapes, demos) = ant_goal_smoke();
    let make = || {
        let mut e =
            ExactBeliefImitator::new(kind, &env, shapes.obs_dim, shapes.head, b.deconfounded.clone(), 3).unwrap();
        e.obs_norm
            .update(&demos.iter().flat_map(|d| d.obs.iter().cloned()).collect::<Vec<_>>());
        e.obs_norm.frozen = true;
        e
    };
    let (told, blind) = (make(), make());
    told.train(&demos, 5, &mut |_| {}).unwrap();
    blind.train(&poisoned(&demos), 5, &mut |_| {}).unwrap();
    let weights = |e: &ExactBeliefImitator| values(&e.policy.params.vars());
    assert_eq!(
        weights(&told),
        weights(&blind),
        "θ in the demonstrations changed the training"
    );
    // Acting: the actor takes no θ.
    assert!(ExactBeliefActor::batched(&told, 3).reads_latent().is_none());
}

/// What a learner is handed, by construction: θ reaches oracle BC alone. Every registered
/// learner on every env it runs on is trained from demonstrations with their θ and again
/// with NaN in its place: all but oracle BC come out bit for bit the same, and all but
/// oracle BC's actor refuse to be told θ while acting.
#[test]
fn theta_reaches_no_learner_but_oracle_bc() {
    agents::configure_threads(0);
    let dir = std::env::temp_dir().join(format!("deconfound-theta-{}", std::process::id()));
    for kind in [EnvKind::Bandit, EnvKind::HalfCheetahSpeed, EnvKind::AntGoal] {
        let b = budget(kind, Preset::Smoke);
        let env = EnvOptions::default();
        let expert: Box<dyn ExpertPolicy> = match kind {
            EnvKind::Bandit => Box::new(agents::bandit::truth::BanditExpert(envs::BanditParams::default())),
            _ => Box::new(Walker(kind.spec(&env).unwrap().action_dim)),
        };
        let demos = agents::orchestration::learners::demos_for(kind, &b, &env, expert.as_ref(), 0).unwrap();
        let nan = poisoned(&demos);
        for algo in Algo::for_env(kind) {
            let weights = |given: &[Episode], name: &str| -> agents::Result<Vec<u8>> {
                let cache = DemoCache::given(0, given.to_vec());
                let trained = train_sharing(kind, algo, &b, &env, 0, expert.as_ref(), &cache, &mut |_| {})?;
                assert_eq!(
                    trained.imitator.actor(2)?.reads_latent().is_some(),
                    algo.reads_latent(),
                    "{algo} on {kind}: only a learner that may read θ is told it while acting"
                );
                let out = dir.join(format!("{kind}-{algo}-{name}"));
                let meta = agents::orchestration::learners::ImitatorMeta::new(
                    kind,
                    algo,
                    Preset::Smoke,
                    0,
                    "test",
                    0.0,
                    &b,
                    &env,
                )?;
                agents::orchestration::learners::save(&out, &trained.imitator, &meta)?;
                Ok(std::fs::read(out.join("imitator.safetensors")).unwrap_or_default())
            };
            let told = weights(&demos, "told").unwrap();
            match weights(&nan, "nan") {
                Ok(blind) if !algo.reads_latent() => {
                    assert_eq!(
                        told, blind,
                        "{algo} on {kind}: θ in the demonstrations changed its training"
                    )
                }
                // Oracle BC reads θ: NaN in its place is refused or changes its weights.
                Ok(blind) => assert_ne!(told, blind, "{algo} on {kind}"),
                Err(e) => assert!(algo.reads_latent(), "{algo} on {kind}: {e}"),
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_deconfounded_encoder_never_trains_on_expert_data() {
    for encoder in [EncoderKind::Recurrent, EncoderKind::Transitions] {
        never_trains_on_expert_data(encoder);
    }
}

fn never_trains_on_expert_data(encoder: EncoderKind) {
    // With no policy steps the demonstrations could reach the encoder only through the ELBO:
    // two very different demonstration sets must leave identical encoders and decoders.
    agents::configure_threads(0);
    let (kind, b, env, shapes, demos) = ant_goal_smoke();
    let other: Vec<Episode> = demos
        .iter()
        .map(|e| Episode {
            obs: e
                .obs
                .iter()
                .map(|o| o.iter().map(|x| -3.0 * x + 1.0).collect())
                .collect(),
            actions: e
                .actions
                .iter()
                .map(|_| OwnedAction::Continuous(vec![-0.9; 8]))
                .collect(),
            ..e.clone()
        })
        .collect();
    let config = DeconfoundedConfig {
        policy_steps: 0,
        encoder_kind: encoder,
        ..b.deconfounded.clone()
    };
    let groups: Vec<usize> = shapes.obs_groups.iter().map(|g| g.1).collect();
    let make = || DeconfoundedImitator::new(shapes.obs_dim, shapes.head, &groups, config.clone(), 3).unwrap();
    let (a, c) = (make(), make());
    a.train(&demos, kind, &env, 5, &mut |_| {}).unwrap();
    c.train(&other, kind, &env, 5, &mut |_| {}).unwrap();
    let model = |d: &DeconfoundedImitator| -> Vec<Vec<f32>> {
        let mut all = d.encoder.params().vars();
        all.extend(d.model_params.vars());
        values(&all)
    };
    assert_eq!(
        model(&a),
        model(&c),
        "{encoder:?}: the demonstrations reached the encoder or decoder"
    );
    let before = make();
    assert_ne!(
        model(&a),
        model(&before),
        "{encoder:?}: the encoder did not train at all"
    );
}

#[test]
fn dagger_learns_the_experts_labels_on_its_own_states() {
    // An expert that answers 0.5 on every joint, whatever it sees: a DAgger imitator fitted
    // to its labels must end up acting so, on the states it visits itself.
    agents::configure_threads(0);
    struct Constant;
    impl ExpertPolicy for Constant {
        fn act(&self, obs: &[Observation], _rng: &mut ChaCha8Rng) -> agents::Result<Vec<OwnedAction>> {
            Ok(obs.iter().map(|_| OwnedAction::Continuous(vec![0.5; 8])).collect())
        }
    }
    let kind = EnvKind::AntGoal;
    let b = budget(kind, Preset::Smoke);
    let env = b.env_options(&EnvOptions::default());
    let shapes = Shapes::of(kind, &env).unwrap();
    let policy =
        agents::acting::recurrent::RecurrentPolicy::new(shapes.obs_dim, shapes.head, b.policy.clone(), 1).unwrap();
    let config = agents::algorithms::dagger::DaggerConfig {
        iterations: 3,
        episodes_per_iteration: 4,
        fit: agents::algorithms::naive_bc::BcConfig {
            grad_steps: 150,
            ..b.bc.clone()
        },
    };
    let expert = Constant;
    agents::algorithms::dagger::train(
        &policy,
        &config,
        kind,
        &env,
        |obs, rng| expert.act(obs, rng),
        2,
        &mut |_| {},
    )
    .unwrap();
    let rollouts = agents::acting::policy::evaluate(
        &mut agents::acting::recurrent::RecurrentActor::batched(&policy, 2).unwrap(),
        kind,
        &env,
        &[7, 8],
        0,
    )
    .unwrap();
    let actions: Vec<f64> = rollouts
        .episodes
        .iter()
        .flat_map(|e| e.actions.iter())
        .flat_map(|a| match a {
            OwnedAction::Continuous(v) => v.clone(),
            OwnedAction::Discrete(_) => Vec::new(),
        })
        .collect();
    let mean = actions.iter().sum::<f64>() / actions.len() as f64;
    let worst = actions.iter().map(|a| (a - 0.5).abs()).fold(0.0, f64::max);
    assert!(
        (mean - 0.5).abs() < 0.05 && worst < 0.3,
        "mean action {mean}, worst {worst}"
    );
}

/// The env layer's count of training steps and the expert's labels, as every cell records
/// them: none at all for the offline imitator on each env; the counts of their schedules
/// for the learners that act (so the count is not a constant).
#[test]
fn the_offline_imitator_takes_no_env_step_and_no_expert_label_while_it_trains() {
    agents::configure_threads(0);
    for kind in [EnvKind::Bandit, EnvKind::HalfCheetahSpeed, EnvKind::AntGoal] {
        let b = budget(kind, Preset::Smoke);
        let horizon = kind.spec(&b.env_options(&EnvOptions::default())).unwrap().horizon as u64;
        let expert: Box<dyn ExpertPolicy> = match kind {
            EnvKind::Bandit => Box::new(agents::bandit::truth::BanditExpert(Default::default())),
            _ => Box::new(Walker(kind.spec(&EnvOptions::default()).unwrap().action_dim)),
        };
        let run = |algo| {
            train(kind, algo, &b, &EnvOptions::default(), 0, expert.as_ref(), &mut |_| {})
                .unwrap()
                .interaction
        };
        let offline = run(Algo::DeconfoundedOffline);
        assert_eq!(offline.env_steps_in_training, 0, "{kind}: {offline:?}");
        assert_eq!(offline.expert_queries_in_training, 0, "{kind}: {offline:?}");
        let d = &b.deconfounded;
        let online = run(Algo::Deconfounded);
        assert_eq!(
            online.env_steps_in_training,
            (d.iterations * d.episodes_per_iteration) as u64 * horizon,
            "{kind}: the online imitator's own rollouts"
        );
        assert_eq!(online.expert_queries_in_training, 0, "{kind}");
        let dagger = run(Algo::Dagger);
        let rounds = (b.dagger.iterations * b.dagger.episodes_per_iteration) as u64 * horizon;
        assert_eq!(dagger.env_steps_in_training, rounds, "{kind}: DAgger's rounds");
        assert_eq!(
            dagger.expert_queries_in_training, rounds,
            "{kind}: a label per visited state"
        );
    }
}

/// A continuous expert that pushes every actuator a little.
struct Walker(usize);

impl ExpertPolicy for Walker {
    fn act(&self, obs: &[Observation], _rng: &mut ChaCha8Rng) -> agents::Result<Vec<OwnedAction>> {
        Ok(obs.iter().map(|_| OwnedAction::Continuous(vec![0.3; self.0])).collect())
    }
}
