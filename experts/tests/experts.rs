//! Expert training on smoke sizes: checkpoints, exact resume, loading and its errors.

use agents::algorithms::ppo::PpoConfig;
use envs::{EnvKind, EnvOptions, Observation, OwnedAction};
use experts::{Expert, TrainOptions};
use std::path::{Path, PathBuf};

fn smoke_config() -> PpoConfig {
    PpoConfig {
        num_envs: 2,
        hidden: vec![16, 16],
        epochs: 2,
        minibatch_size: 20,
        total_steps: 2 * 20 * 4,
        ..experts::ppo_config(EnvKind::HalfCheetahSpeed).unwrap()
    }
}

fn options(out: &Path) -> TrainOptions {
    TrainOptions {
        config: smoke_config(),
        seed: 7,
        out: out.to_path_buf(),
        env_options: EnvOptions {
            horizon: Some(20),
            ..Default::default()
        },
        checkpoint_every: 1,
        eval_episodes: 3,
        max_iterations: None,
        extend: false,
        commit: "test".into(),
    }
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("deconfound-experts-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn probe_obs() -> Vec<Observation> {
    let mut env = EnvKind::HalfCheetahSpeed.make(&EnvOptions::default()).unwrap();
    (0..4).map(|s| env.reset(s).unwrap()).collect()
}

fn actions(expert: &Expert) -> Vec<Vec<u64>> {
    expert
        .act(&probe_obs())
        .unwrap()
        .into_iter()
        .map(|a| match a {
            OwnedAction::Continuous(v) => v.iter().map(|x| x.to_bits()).collect(),
            OwnedAction::Discrete(i) => vec![i as u64],
        })
        .collect()
}

#[test]
fn training_writes_an_expert_that_round_trips_to_identical_actions() {
    agents::configure_threads(0);
    let dir = temp_dir("roundtrip");
    let mut in_memory = None;
    let meta = experts::train(EnvKind::HalfCheetahSpeed, &options(&dir), |_, trainer| {
        let rows: Vec<Vec<f64>> = probe_obs().into_iter().map(|o| o.expert).collect();
        let refs: Vec<&[f64]> = rows.iter().map(|r| r.as_slice()).collect();
        // Normalise with the statistics frozen at this point, as the saved expert will.
        in_memory = Some(trainer.model.mean_actions(&refs).unwrap());
    })
    .unwrap();
    assert_eq!(meta.iterations, 4);
    assert_eq!(meta.env_steps, 160);
    assert_eq!(meta.eval.as_ref().unwrap().episodes, 3);
    for f in [
        "expert.safetensors",
        "expert.json",
        "curve.csv",
        "checkpoint.safetensors",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    let curve = std::fs::read_to_string(dir.join("curve.csv")).unwrap();
    assert_eq!(curve.lines().count(), 5, "header and one row per iteration");

    let loaded = Expert::load(&dir, EnvKind::HalfCheetahSpeed).unwrap();
    let again = Expert::load(&dir, EnvKind::HalfCheetahSpeed).unwrap();
    assert_eq!(actions(&loaded), actions(&again));
    let expected: Vec<Vec<u64>> = in_memory
        .unwrap()
        .into_iter()
        .map(|a| a.into_iter().map(|x| f64::from(x).to_bits()).collect())
        .collect();
    assert_eq!(
        actions(&loaded),
        expected,
        "the saved expert acts exactly as the trained one"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_interrupted_run_resumes_from_its_checkpoint_and_matches_the_uninterrupted_one() {
    agents::configure_threads(0);
    let (a, b) = (temp_dir("resume-a"), temp_dir("resume-b"));
    let mut interrupted = options(&a);
    interrupted.max_iterations = Some(2);
    let err = experts::train(EnvKind::HalfCheetahSpeed, &interrupted, |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("stopped after 2 iterations"), "{err}");
    assert!(!a.join("expert.json").exists());

    let mut resumed_from = None;
    interrupted.max_iterations = None;
    experts::train(EnvKind::HalfCheetahSpeed, &interrupted, |s, _| {
        resumed_from.get_or_insert(s.iteration);
    })
    .unwrap();
    assert_eq!(
        resumed_from,
        Some(2),
        "the second call continues at the saved iteration"
    );
    experts::train(EnvKind::HalfCheetahSpeed, &options(&b), |_, _| {}).unwrap();

    let weights = |d: &Path| std::fs::read(d.join("expert.safetensors")).unwrap();
    assert_eq!(
        weights(&a),
        weights(&b),
        "resumed training is bit-identical to uninterrupted training"
    );
    let returns = |d: &Path| -> Vec<String> {
        std::fs::read_to_string(d.join("curve.csv"))
            .unwrap()
            .lines()
            .map(|l| l.split(',').take(4).collect::<Vec<_>>().join(","))
            .collect()
    };
    assert_eq!(returns(&a), returns(&b));

    // A checkpoint from another configuration is refused, not silently mixed in.
    let mut other = options(&a);
    other.seed = 8;
    let _ = std::fs::remove_file(a.join("expert.json"));
    let err = experts::train(EnvKind::HalfCheetahSpeed, &other, |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("another run"), "{err}");
    // So is one of another horizon.
    let mut other = options(&a);
    other.env_options.horizon = Some(25);
    let err = experts::train(EnvKind::HalfCheetahSpeed, &other, |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("horizon 20, not 25"), "{err}");
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn a_checkpoint_damaged_in_place_is_refused_not_resumed_from() {
    agents::configure_threads(0);
    let dir = temp_dir("damaged-checkpoint");
    let mut opts = options(&dir);
    opts.max_iterations = Some(1);
    experts::train(EnvKind::HalfCheetahSpeed, &opts, |_, _| {}).unwrap_err();
    let path = dir.join("checkpoint.safetensors");
    let mut bytes = std::fs::read(&path).unwrap();
    // One bit of the last tensor's data: the file still parses, its values do not.
    let last = bytes.len() - 1;
    bytes[last] ^= 0x01;
    std::fs::write(&path, &bytes).unwrap();
    opts.max_iterations = None;
    let err = experts::train(EnvKind::HalfCheetahSpeed, &opts, |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("is damaged") && err.contains("remove it"), "{err}");
    assert!(!dir.join("expert.json").exists(), "nothing was trained from it");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_run_at_the_envs_own_horizon_resumes_when_that_horizon_is_named() {
    agents::configure_threads(0);
    let dir = temp_dir("resume-default-horizon");
    let mut opts = options(&dir);
    opts.env_options.horizon = None;
    // Rollouts are one episode long: two iterations of 2 envs × 1000 steps.
    opts.config.total_steps = 2 * 1000 * 2;
    opts.eval_episodes = 0;
    opts.max_iterations = Some(1);
    assert!(experts::train(EnvKind::HalfCheetahSpeed, &opts, |_, _| {}).is_err());
    // The same environment, named: halfcheetah-speed's own horizon is 1000 steps.
    opts.env_options.horizon = Some(1000);
    opts.max_iterations = None;
    let mut resumed_from = None;
    experts::train(EnvKind::HalfCheetahSpeed, &opts, |s, _| {
        resumed_from.get_or_insert(s.iteration);
    })
    .unwrap();
    assert_eq!(resumed_from, Some(1), "resumed, not restarted");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_finished_run_is_extended_only_when_asked_and_continues_from_its_last_step() {
    agents::configure_threads(0);
    let dir = temp_dir("extend");
    let mut opts = options(&dir);
    opts.eval_episodes = 0;
    experts::train(EnvKind::HalfCheetahSpeed, &opts, |_, _| {}).unwrap();
    let before = std::fs::read(dir.join("expert.safetensors")).unwrap();

    // More steps without --extend is refused and changes nothing.
    opts.config.total_steps = 240;
    let err = experts::train(EnvKind::HalfCheetahSpeed, &opts, |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("pass --extend"), "{err}");
    assert_eq!(std::fs::read(dir.join("expert.safetensors")).unwrap(), before);

    opts.extend = true;
    let mut seen = Vec::new();
    let meta = experts::train(EnvKind::HalfCheetahSpeed, &opts, |s, _| seen.push((s.iteration, s.lr))).unwrap();
    let iterations: Vec<u64> = seen.iter().map(|s| s.0).collect();
    assert_eq!(iterations, vec![4, 5], "continues at the saved iteration");
    let lr = opts.config.lr;
    assert!((seen[0].1 - lr * (1.0 - 160.0 / 240.0)).abs() < 1e-12, "{seen:?}");
    assert_eq!((meta.env_steps, meta.iterations), (240, 6));
    assert_eq!(meta.extended_from, vec![160]);
    assert_eq!(
        Expert::load(&dir, EnvKind::HalfCheetahSpeed)
            .unwrap()
            .meta
            .extended_from,
        vec![160]
    );
    let curve = std::fs::read_to_string(dir.join("curve.csv")).unwrap();
    assert_eq!(curve.lines().count(), 7, "the curve keeps the first run's rows");

    // Fewer steps than already trained cannot be an extension.
    opts.config.total_steps = 200;
    let err = experts::train(EnvKind::HalfCheetahSpeed, &opts, |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("already at 240 steps"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn missing_corrupt_or_foreign_experts_are_clear_errors() {
    agents::configure_threads(0);
    let dir = temp_dir("errors");
    let err = Expert::load(&dir, EnvKind::HalfCheetahSpeed).err().unwrap().to_string();
    assert!(err.contains("no expert here") && err.contains("expert train"), "{err}");

    let mut opts = options(&dir);
    opts.eval_episodes = 0;
    experts::train(EnvKind::HalfCheetahSpeed, &opts, |_, _| {}).unwrap();
    let err = Expert::load(&dir, EnvKind::AntGoal).err().unwrap().to_string();
    assert!(err.contains("for `halfcheetah-speed`, not `ant-goal`"), "{err}");

    // An expert whose metadata claims another observation size.
    let json = std::fs::read_to_string(dir.join("expert.json")).unwrap();
    std::fs::write(
        dir.join("expert.json"),
        json.replace("\"expert_obs_dim\": 19", "\"expert_obs_dim\": 18"),
    )
    .unwrap();
    let err = Expert::load(&dir, EnvKind::HalfCheetahSpeed).err().unwrap().to_string();
    assert!(err.contains("takes 18 observations"), "{err}");
    std::fs::write(dir.join("expert.json"), &json).unwrap();

    std::fs::write(dir.join("expert.safetensors"), b"not a safetensors file").unwrap();
    let err = Expert::load(&dir, EnvKind::HalfCheetahSpeed).err().unwrap().to_string();
    assert!(err.contains("corrupt weights"), "{err}");
    std::fs::write(dir.join("expert.json"), "{ truncated").unwrap();
    let err = Expert::load(&dir, EnvKind::HalfCheetahSpeed).err().unwrap().to_string();
    assert!(err.contains("corrupt or incompatible metadata"), "{err}");

    std::fs::write(dir.join("checkpoint.safetensors"), b"garbage").unwrap();
    let err = experts::train(EnvKind::HalfCheetahSpeed, &opts, |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("corrupt weights"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
