//! Behaviour of the confounded environments against docs/design.md §3.

use envs::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn make(kind: EnvKind, horizon: Option<usize>) -> Box<dyn Env> {
    kind.make(&EnvOptions {
        horizon,
        ..Default::default()
    })
    .unwrap()
}

/// Runs one episode with a seeded random policy and returns every step's data.
fn episode(env: &mut dyn Env, seed: u64) -> (Observation, Vec<Step>) {
    let first = env.reset(seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xA5A5);
    let space = env.spec().action_space.clone();
    let mut buf = Vec::new();
    let mut steps = Vec::new();
    loop {
        let step = env.step(space.sample(&mut rng, &mut buf)).unwrap();
        let done = step.done;
        steps.push(step);
        if done {
            return (first, steps);
        }
    }
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn same_bits(a: &(Observation, Vec<Step>), b: &(Observation, Vec<Step>)) -> bool {
    bits(&a.0.expert) == bits(&b.0.expert)
        && a.1.len() == b.1.len()
        && a.1.iter().zip(&b.1).all(|(x, y)| {
            bits(&x.obs.expert) == bits(&y.obs.expert)
                && bits(&x.obs.imitator) == bits(&y.obs.imitator)
                && x.reward.to_bits() == y.reward.to_bits()
                && x.done == y.done
        })
}

// ----------------------------------------------------------------------------- specs

#[test]
fn observation_and_action_sizes_match_the_design() {
    let dims = |k: EnvKind| {
        let env = make(k, None);
        let s = env.spec();
        (s.expert_obs_dim, s.imitator_obs_dim, s.action_dim, s.horizon)
    };
    assert_eq!(dims(EnvKind::HalfCheetahSpeed), (19, 18, 6, 1000));
    assert_eq!(dims(EnvKind::AntGoal), (115, 115, 8, 200));
    assert_eq!(dims(EnvKind::Bandit), (6, 1, 5, 100));
    for kind in EnvKind::ALL {
        let mut env = make(kind, Some(3));
        let (first, steps) = episode(env.as_mut(), 1);
        assert_eq!(first.expert.len(), env.spec().expert_obs_dim);
        assert_eq!(first.imitator.len(), env.spec().imitator_obs_dim);
        assert_eq!(steps.len(), 3, "{kind}: horizon is a parameter");
        assert_eq!(env.latent().len(), env.spec().latent_dim);
    }
}

#[test]
fn halfcheetah_model_has_the_standard_robot_parameters() {
    let m = HalfCheetahSpeed::model().unwrap();
    assert_eq!((m.nq(), m.nv(), m.nu(), m.nbody()), (9, 9, 6, 8));
    assert_eq!(m.timestep(), 0.01);
    assert!(!m.uses_rk4());
    assert_eq!(m.actuator_gear(), vec![120.0, 90.0, 60.0, 120.0, 60.0, 30.0]);
    assert!(
        (m.body_mass().iter().sum::<f64>() - 14.0).abs() < 1e-9,
        "settotalmass 14"
    );
    let ranges = m.jnt_range();
    assert_eq!(ranges[3], [-0.52, 1.05], "bthigh range");
    assert_eq!(ranges[8], [-0.5, 0.5], "ffoot range");
    assert_eq!(m.actuator_ctrlrange(), &[[-1.0, 1.0]; 6]);
}

#[test]
fn ant_model_has_the_standard_robot_parameters() {
    let m = AntGoal::model().unwrap();
    assert_eq!((m.nq(), m.nv(), m.nu(), m.nbody()), (15, 14, 8, 14));
    assert_eq!(m.timestep(), 0.01);
    assert!(m.uses_rk4());
    assert_eq!(m.actuator_gear(), vec![150.0; 8]);
    assert_eq!(&m.qpos0()[..7], &[0.0, 0.0, 0.75, 1.0, 0.0, 0.0, 0.0]);
    let deg = std::f64::consts::PI / 180.0;
    let ankle_1 = m.jnt_range()[2];
    assert!((ankle_1[0] - 30.0 * deg).abs() < 1e-12 && (ankle_1[1] - 70.0 * deg).abs() < 1e-12);
    // A sphere torso of radius 0.25 at density 5.
    let torso = m.body_id("torso").unwrap();
    let expected_torso_mass = 5.0 * 4.0 / 3.0 * std::f64::consts::PI * 0.25f64.powi(3);
    assert!((m.body_mass()[torso] - expected_torso_mass).abs() < 1e-9);
}

// ----------------------------------------------------------------------------- halfcheetah

#[test]
fn halfcheetah_reward_is_minus_speed_error_minus_control_cost() {
    // Hand-computed: −|2.0 − 1.5| − 0.05 · 6 · 0.25 = −0.575.
    let r = halfcheetah_reward(2.0, 1.5, &[0.5; 6], 0.05);
    assert!((r + 0.575).abs() < 1e-12, "{r}");
    assert_eq!(halfcheetah_reward(1.0, 1.0, &[0.0; 6], 0.05), 0.0);
}

#[test]
fn halfcheetah_step_reward_uses_the_torso_displacement_and_clipped_action() {
    let mut env = HalfCheetahSpeed::new(HalfCheetahParams::default()).unwrap();
    env.reset(7).unwrap();
    let mut qvel = vec![0.0; 9];
    qvel[0] = 1.2; // moving forward
    env.set_state(&[0.0; 9], &qvel).unwrap();
    env.set_target_speed(2.0);
    let x_before = env.physics().unwrap().qpos()[0];
    // 3.0 is outside the box and is clipped to 1.0.
    let step = env.step(Action::Continuous(&[3.0, 0.0, 0.0, 0.0, 0.0, -0.5])).unwrap();
    let x_after = env.physics().unwrap().qpos()[0];
    let v = (x_after - x_before) / 0.05;
    let expected = -(v - 2.0).abs() - 0.05 * (1.0 + 0.25);
    assert!((step.reward - expected).abs() < 1e-12, "{} vs {expected}", step.reward);
    assert!((env.speed() - v).abs() < 1e-12);
    assert!(
        v > 0.5 && v < 2.5,
        "a torso launched at 1.2 m/s keeps moving forward, got {v}"
    );
}

#[test]
fn halfcheetah_observations_hold_qpos_without_x_qvel_indicator_and_theta() {
    let mut env = HalfCheetahSpeed::new(HalfCheetahParams::default()).unwrap();
    let obs = env.reset(11).unwrap();
    let d = env.physics().unwrap();
    assert_eq!(&obs.imitator[..8], &d.qpos()[1..]);
    assert_eq!(&obs.imitator[8..17], d.qvel());
    assert_eq!(obs.imitator[17], -1.0, "indicator is −1 at reset");
    assert_eq!(&obs.expert[..18], &obs.imitator[..]);
    let theta = env.latent()[0];
    assert_eq!(obs.expert[18], theta);
    assert!((0.0..3.0).contains(&theta));
    // Reset noise: qpos within ±0.1 of the reference pose, qvel small.
    assert!(d.qpos().iter().all(|q| q.abs() <= 0.1));
    assert!(d.qvel().iter().all(|v| v.abs() < 0.6));
    let step = env.step(Action::Continuous(&[0.0; 6])).unwrap();
    assert!(step.obs.imitator[17] == 1.0 || step.obs.imitator[17] == -1.0);
}

/// Fraction of steps whose indicator disagrees with the true sign of v − θ.
fn indicator_disagreement(noise: f64) -> f64 {
    let params = HalfCheetahParams {
        horizon: 200,
        indicator_noise: noise,
        ..Default::default()
    };
    let mut env = HalfCheetahSpeed::new(params).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (mut wrong, mut total) = (0usize, 0usize);
    for seed in 0..25 {
        env.reset(seed).unwrap();
        loop {
            let a: Vec<f64> = (0..6).map(|_| rng.random_range(-1.0..1.0)).collect();
            let step = env.step(Action::Continuous(&a)).unwrap();
            let truth = if env.speed() > env.latent()[0] { 1.0 } else { -1.0 };
            wrong += usize::from(step.obs.imitator[17] != truth);
            total += 1;
            if step.done {
                break;
            }
        }
    }
    wrong as f64 / total as f64
}

#[test]
fn indicator_is_replaced_by_a_random_sign_twenty_percent_of_the_time() {
    // A replaced indicator is a fair coin, so it is wrong half the time: 0.2 · 0.5 = 0.1.
    // 5000 steps give a standard error of 0.004 on the disagreement rate.
    let rate = indicator_disagreement(0.2);
    assert!((2.0 * rate - 0.2).abs() < 0.02, "replacement rate {}", 2.0 * rate);
    assert_eq!(indicator_disagreement(0.0), 0.0, "no noise: the indicator is exact");
    let coin = indicator_disagreement(1.0);
    assert!((coin - 0.5).abs() < 0.03, "all noise: a coin, got {coin}");
}

#[test]
fn metric_is_mean_speed_error_after_step_50() {
    let mut env = HalfCheetahSpeed::new(HalfCheetahParams {
        horizon: 120,
        ..Default::default()
    })
    .unwrap();
    env.reset(3).unwrap();
    let mut errors = Vec::new();
    for _ in 0..120 {
        env.step(Action::Continuous(&[0.3; 6])).unwrap();
        errors.push((env.speed() - env.latent()[0]).abs());
    }
    let expected = errors[50..].iter().sum::<f64>() / 70.0;
    assert!((env.metric() - expected).abs() < 1e-12);
}

// ----------------------------------------------------------------------------- ant

#[test]
fn ant_reward_is_minus_l1_distance_minus_contact_cost() {
    // Hand-computed: −(|1 − 4| + |2 + 2|) − 0.5e-3 · (0.25 + 1) = −7.000625.
    let mut forces = vec![0.0; 84];
    forces[0] = 0.5;
    forces[5] = -1.0;
    let r = ant_reward([1.0, 2.0], [4.0, -2.0], &forces);
    assert!((r + 7.000625).abs() < 1e-12, "{r}");
}

/// One step of an Ant held in the air with its goal at (3, 4): the step and the torso's xy.
fn ant_in_the_air(params: AntParams) -> (envs::Step, [f64; 2], AntGoal) {
    let mut env = AntGoal::new(params).unwrap();
    env.reset(0).unwrap();
    let qpos0 = AntGoal::model().unwrap().qpos0().to_vec();
    env.set_state(&qpos0, &[0.0; 14]).unwrap();
    env.set_goal([3.0, 4.0]);
    // Torso at 0.75 m with legs spread: nothing touches the floor within one step, so the
    // contact cost is zero and the torso does not move sideways.
    let step = env.step(Action::Continuous(&[0.0; 8])).unwrap();
    let xy = env.torso_xy();
    (step, xy, env)
}

#[test]
fn ant_in_the_air_earns_exactly_the_distance_term() {
    let (step, xy, env) = ant_in_the_air(AntParams {
        indicator_std: 0.0,
        ..AntParams::paper()
    });
    assert!(step.obs.imitator[29..113].iter().all(|&f| f == 0.0));
    assert!((step.reward + 7.0).abs() < 1e-9, "{}", step.reward);
    // Noise-free polar indicator: distance 5 and heading atan2(4, 3).
    let ind = &step.obs.imitator[113..];
    assert!(
        (ind[0] - 5.0).abs() < 1e-6 && (ind[1] - 4f64.atan2(3.0)).abs() < 1e-6,
        "{ind:?}"
    );
    assert_eq!(&step.obs.expert[113..], &[3.0, 4.0]);
    assert!((env.metric() - 5.0).abs() < 1e-6);
    assert!(xy[0].abs() < 1e-6 && xy[1].abs() < 1e-6);
}

#[test]
fn the_cartesian_indicator_is_the_goal_offset_plus_noise_of_its_sigma() {
    // Noise-free: the offset from the torso to the goal in the world frame.
    let (step, xy, _) = ant_in_the_air(AntParams {
        indicator_std: 0.0,
        ..Default::default()
    });
    let ind = &step.obs.imitator[113..];
    assert!((ind[0] - (3.0 - xy[0])).abs() < 1e-12 && (ind[1] - (4.0 - xy[1])).abs() < 1e-12);
    // With the default σ the errors have that spread in each coordinate, independently.
    let mut env = AntGoal::new(AntParams::default()).unwrap();
    let (mut errors, n) = (Vec::new(), 4000);
    for seed in 0..n / 20 {
        env.reset(seed).unwrap();
        for _ in 0..20 {
            let s = env.step(Action::Continuous(&[0.0; 8])).unwrap();
            let (goal, xy) = (env.latent(), env.torso_xy());
            errors.push([
                s.obs.imitator[113] - (goal[0] - xy[0]),
                s.obs.imitator[114] - (goal[1] - xy[1]),
            ]);
        }
    }
    let std = |k: usize| (errors.iter().map(|e| e[k] * e[k]).sum::<f64>() / errors.len() as f64).sqrt();
    let corr = errors.iter().map(|e| e[0] * e[1]).sum::<f64>() / errors.len() as f64 / (std(0) * std(1));
    // 4000 draws: the sample std is within 3% of σ with overwhelming probability.
    for k in 0..2 {
        assert!(
            (std(k) / envs::CARTESIAN_STD - 1.0).abs() < 0.03,
            "coordinate {k}: std {}",
            std(k)
        );
    }
    assert!(corr.abs() < 0.06, "correlated noise: {corr}");
}

#[test]
fn indicator_options_build_the_environment_they_name() {
    let make = |indicator, noise| {
        EnvKind::AntGoal.make(&EnvOptions {
            indicator,
            indicator_noise: noise,
            ..Default::default()
        })
    };
    // The paper's env: the polar indicator at its own σ unless one is given.
    let first_indicator = |env: &mut Box<dyn envs::Env>| {
        env.reset(3).unwrap();
        env.step(Action::Continuous(&[0.0; 8])).unwrap().obs.imitator[113..].to_vec()
    };
    let polar = first_indicator(&mut make(Some(envs::AntIndicator::Polar), None).unwrap());
    let mut reference = AntGoal::new(AntParams::paper()).unwrap();
    reference.reset(3).unwrap();
    let expected = reference.step(Action::Continuous(&[0.0; 8])).unwrap().obs.imitator[113..].to_vec();
    assert_eq!(polar, expected);
    assert!(make(Some(envs::AntIndicator::Cartesian), Some(-1.0)).is_err());
    for kind in [EnvKind::HalfCheetahSpeed, EnvKind::Bandit] {
        let err = kind.make(&EnvOptions {
            indicator: Some(envs::AntIndicator::Polar),
            ..Default::default()
        });
        assert!(err.is_err(), "{kind} took an ant-goal encoding");
    }
    assert_eq!("polar".parse(), Ok(envs::AntIndicator::Polar));
    assert!("spherical".parse::<envs::AntIndicator>().is_err());
}

#[test]
fn resolved_options_name_the_environment_they_build() {
    let opts = |horizon, indicator_noise, indicator| EnvOptions {
        horizon,
        indicator_noise,
        indicator,
        ..Default::default()
    };
    let polar = Some(envs::AntIndicator::Polar);
    let cartesian = Some(envs::AntIndicator::Cartesian);
    // Left to the default and named explicitly: the same environment, the same resolved options.
    let same = [
        (
            EnvKind::HalfCheetahSpeed,
            opts(None, None, None),
            opts(Some(1000), Some(0.2), None),
        ),
        (
            EnvKind::AntGoal,
            opts(None, None, None),
            opts(Some(200), Some(CARTESIAN_STD), cartesian),
        ),
        (
            EnvKind::AntGoal,
            opts(None, None, polar),
            opts(None, Some(POLAR_STD), polar),
        ),
        (EnvKind::Bandit, opts(None, None, None), opts(Some(100), None, None)),
    ];
    for (kind, implicit, explicit) in same {
        assert_eq!(kind.resolve(&implicit), kind.resolve(&explicit), "{kind}");
        assert_eq!(
            kind.resolve(&kind.resolve(&implicit)),
            kind.resolve(&implicit),
            "{kind}"
        );
        let a = episode(kind.make(&implicit).unwrap().as_mut(), 5);
        let b = episode(kind.make(&kind.resolve(&explicit)).unwrap().as_mut(), 5);
        assert!(
            same_bits(&a, &b),
            "{kind}: the resolved options built another environment"
        );
    }
    let differ = [
        (
            EnvKind::HalfCheetahSpeed,
            opts(None, None, None),
            opts(None, Some(0.35), None),
        ),
        (EnvKind::AntGoal, opts(None, None, None), opts(None, None, polar)),
        (EnvKind::AntGoal, opts(None, Some(10.0), None), opts(None, None, None)),
        (EnvKind::Bandit, opts(None, None, None), opts(Some(50), None, None)),
    ];
    for (kind, a, b) in differ {
        assert_ne!(kind.resolve(&a), kind.resolve(&b), "{kind}");
    }
    // What an env does not have survives resolving, for `make` to refuse.
    let foreign = EnvKind::Bandit.resolve(&opts(None, Some(0.1), polar));
    assert!(EnvKind::Bandit.make(&foreign).is_err());
}

#[test]
fn ant_observations_hold_state_contact_forces_and_the_right_extra() {
    let mut env = AntGoal::new(AntParams::default()).unwrap();
    let obs = env.reset(2).unwrap();
    assert_eq!(&obs.imitator[113..], &[1.0, 1.0], "indicator is [1, 1] at reset");
    assert_eq!(&obs.expert[113..], &env.latent()[..]);
    assert_eq!(&obs.expert[..113], &obs.imitator[..113]);
    for _ in 0..40 {
        env.step(Action::Continuous(&[0.5, -0.5, 0.5, -0.5, 0.5, -0.5, 0.5, -0.5]))
            .unwrap();
    }
    let step = env.step(Action::Continuous(&[0.0; 8])).unwrap();
    let d = env.physics().unwrap();
    assert_eq!(&step.obs.imitator[..15], d.qpos());
    assert_eq!(&step.obs.imitator[15..29], d.qvel());
    let contact = &step.obs.imitator[29..113];
    assert!(contact.iter().all(|f| (-1.0..=1.0).contains(f)));
    assert!(
        contact.iter().any(|&f| f != 0.0),
        "after 40 steps the feet touch the floor"
    );
    let goal = env.latent();
    let xy = env.torso_xy();
    let expected =
        -((xy[0] - goal[0]).abs() + (xy[1] - goal[1]).abs()) - 0.5e-3 * contact.iter().map(|f| f * f).sum::<f64>();
    assert!((step.reward - expected).abs() < 1e-12);
}

#[test]
fn goals_are_uniform_on_the_disk_of_radius_ten() {
    let mut env = AntGoal::new(AntParams::default()).unwrap();
    let n = 20_000;
    // Ten rings of equal area and eight equal angular sectors.
    let mut rings = [0usize; 10];
    let mut sectors = [0usize; 8];
    for seed in 0..n {
        env.reset(seed).unwrap();
        let g = env.latent();
        let r = g[0].hypot(g[1]);
        assert!(r <= 10.0);
        rings[((r / 10.0).powi(2) * 10.0).min(9.0) as usize] += 1;
        let angle = g[1].atan2(g[0]).rem_euclid(std::f64::consts::TAU);
        sectors[(angle / std::f64::consts::TAU * 8.0).min(7.0) as usize] += 1;
    }
    let chi2 = |counts: &[usize]| {
        let e = n as f64 / counts.len() as f64;
        counts.iter().map(|&c| (c as f64 - e).powi(2) / e).sum::<f64>()
    };
    // 99.9% quantiles of χ² with 9 and 7 degrees of freedom: 27.9 and 24.3.
    assert!(chi2(&rings) < 27.9, "radius not uniform in area: {rings:?}");
    assert!(chi2(&sectors) < 24.3, "angle not uniform: {sectors:?}");
    // A radius-uniform draw (the classic mistake) would put 30% of goals inside r < 3.
    let inner = rings[0] as f64 / n as f64;
    assert!((inner - 0.1).abs() < 0.01, "{inner}");
}

// ----------------------------------------------------------------------------- bandit

#[test]
fn bandit_dynamics_follow_the_design_frequencies() {
    let mut env = Bandit::new(BanditParams::default()).unwrap();
    let (mut good_ones, mut good_n, mut bad_ones, mut bad_n) = (0usize, 0usize, 0usize, 0usize);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for seed in 0..200 {
        let obs = env.reset(seed).unwrap();
        assert_eq!(obs.imitator, vec![0.0]);
        let theta = env.theta();
        assert_eq!(obs.expert[1 + theta], 1.0);
        assert_eq!(obs.expert[1..].iter().sum::<f64>(), 1.0);
        loop {
            let arm = rng.random_range(0..5);
            let step = env.step(Action::Discrete(arm)).unwrap();
            let s = step.obs.imitator[0];
            assert_eq!(step.reward, s, "reward is the next state");
            assert_eq!(step.obs.expert[0], s);
            if arm == theta {
                good_ones += s as usize;
                good_n += 1;
            } else {
                bad_ones += s as usize;
                bad_n += 1;
            }
            if step.done {
                break;
            }
        }
    }
    let (p_good, p_bad) = (good_ones as f64 / good_n as f64, bad_ones as f64 / bad_n as f64);
    assert!((p_good - 0.75).abs() < 0.02, "P(s'=1 | a=θ) = {p_good}");
    assert!((p_bad - 0.25).abs() < 0.01, "P(s'=1 | a≠θ) = {p_bad}");
}

#[test]
fn bandit_theta_is_uniform_and_expert_probs_are_the_design_ones() {
    let mut env = Bandit::new(BanditParams::default()).unwrap();
    let mut counts = [0usize; 5];
    for seed in 0..5000 {
        env.reset(seed).unwrap();
        counts[env.theta()] += 1;
    }
    assert!(counts.iter().all(|&c| (c as f64 - 1000.0).abs() < 110.0), "{counts:?}");
    assert_eq!(BanditParams::default().expert_probs(2), vec![0.1, 0.1, 0.6, 0.1, 0.1]);
    env.reset(0).unwrap();
    let theta = env.theta();
    for _ in 0..4 {
        env.step(Action::Discrete(theta)).unwrap();
    }
    env.step(Action::Discrete((theta + 1) % 5)).unwrap();
    assert_eq!(env.metric(), 0.8, "best-arm rate");
}

// ----------------------------------------------------------------------------- determinism

#[test]
fn same_seed_gives_a_bit_identical_episode_and_another_seed_differs() {
    for kind in EnvKind::ALL {
        let mut env = make(kind, Some(60));
        let a = episode(env.as_mut(), 42);
        let b = episode(env.as_mut(), 42);
        let mut fresh = make(kind, Some(60));
        let c = episode(fresh.as_mut(), 42);
        assert!(
            same_bits(&a, &b) && same_bits(&a, &c),
            "{kind}: same seed must repeat exactly"
        );
        let d = episode(env.as_mut(), 43);
        assert!(!same_bits(&a, &d), "{kind}: another seed must differ");
    }
}

#[test]
fn vectorised_stepping_equals_sequential_stepping() {
    for kind in EnvKind::ALL {
        let n = 6;
        let horizon = 40;
        let seeds: Vec<u64> = (100..100 + n as u64).collect();
        let mut sequential: Vec<_> = (0..n).map(|_| make(kind, Some(horizon))).collect();
        let mut vec_env = VecEnv::new((0..n).map(|_| make(kind, Some(horizon))).collect());
        let first = vec_env.reset(&seeds).unwrap();
        for (env, (seed, obs)) in sequential.iter_mut().zip(seeds.iter().zip(&first)) {
            assert_eq!(bits(&env.reset(*seed).unwrap().imitator), bits(&obs.imitator));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let space = sequential[0].spec().action_space.clone();
        for _ in 0..horizon {
            let mut bufs = vec![Vec::new(); n];
            let actions: Vec<Action> = bufs.iter_mut().map(|b| space.sample(&mut rng, b)).collect();
            let parallel = vec_env.step(&actions);
            for ((env, action), result) in sequential.iter_mut().zip(&actions).zip(parallel) {
                let (one, all) = (env.step(*action).unwrap(), result.unwrap());
                assert_eq!(bits(&one.obs.expert), bits(&all.obs.expert), "{kind}");
                assert_eq!(one.reward.to_bits(), all.reward.to_bits());
                assert_eq!(one.done, all.done);
            }
        }
    }
}

// ----------------------------------------------------------------------------- bad input

#[test]
fn bad_actions_are_errors_never_silent_steps() {
    for kind in [EnvKind::HalfCheetahSpeed, EnvKind::AntGoal] {
        let mut env = make(kind, Some(5));
        let dim = env.spec().action_dim;
        let zeros = vec![0.0; dim];
        assert!(matches!(
            env.step(Action::Continuous(&zeros)),
            Err(EnvError::NotRunning { .. })
        ));
        env.reset(0).unwrap();
        let mut a = zeros.clone();
        a[1] = f64::NAN;
        let err = env.step(Action::Continuous(&a)).unwrap_err();
        assert!(
            matches!(err, EnvError::NonFiniteAction { index: 1, value } if value.is_nan()),
            "{err:?}"
        );
        assert!(err.to_string().contains("finite"), "{err}");
        a[1] = f64::NEG_INFINITY;
        assert!(matches!(
            env.step(Action::Continuous(&a)),
            Err(EnvError::NonFiniteAction { index: 1, .. })
        ));
        let err = env.step(Action::Continuous(&vec![0.0; dim + 1])).unwrap_err();
        assert_eq!(
            err.to_string(),
            format!("action has {} entries but {kind} takes {dim}", dim + 1)
        );
        assert!(matches!(
            env.step(Action::Discrete(0)),
            Err(EnvError::ActionKind { .. })
        ));
        assert_eq!(env.t(), 0, "rejected actions do not advance the episode");
        for _ in 0..5 {
            env.step(Action::Continuous(&zeros)).unwrap();
        }
        assert!(matches!(
            env.step(Action::Continuous(&zeros)),
            Err(EnvError::NotRunning { .. })
        ));
    }
    let mut bandit = make(EnvKind::Bandit, None);
    bandit.reset(0).unwrap();
    assert!(matches!(
        bandit.step(Action::Discrete(5)),
        Err(EnvError::ArmOutOfRange { arm: 5, .. })
    ));
    assert!(matches!(
        bandit.step(Action::Continuous(&[1.0])),
        Err(EnvError::ActionKind { .. })
    ));
}

#[test]
fn out_of_box_actions_are_clipped() {
    for kind in [EnvKind::HalfCheetahSpeed, EnvKind::AntGoal] {
        let mut a = make(kind, Some(10));
        let mut b = make(kind, Some(10));
        a.reset(4).unwrap();
        b.reset(4).unwrap();
        let dim = a.spec().action_dim;
        for i in 0..10 {
            let big: Vec<f64> = (0..dim).map(|j| if (i + j) % 2 == 0 { 7.0 } else { -3.0 }).collect();
            let clipped: Vec<f64> = big.iter().map(|x| x.clamp(-1.0, 1.0)).collect();
            let x = a.step(Action::Continuous(&big)).unwrap();
            let y = b.step(Action::Continuous(&clipped)).unwrap();
            assert_eq!(bits(&x.obs.expert), bits(&y.obs.expert));
            assert_eq!(x.reward.to_bits(), y.reward.to_bits());
        }
    }
}

#[test]
fn a_diverging_simulation_ends_the_episode_with_an_error_that_says_so() {
    let mut env = HalfCheetahSpeed::new(HalfCheetahParams::default()).unwrap();
    env.reset(0).unwrap();
    let mut qvel = vec![0.0; 9];
    qvel[3] = 1e300;
    env.set_state(&[0.0; 9], &qvel).unwrap();
    let err = env.step(Action::Continuous(&[0.0; 6])).unwrap_err();
    assert!(matches!(err, EnvError::Diverged { step: 0, .. }), "{err:?}");
    assert!(err.to_string().contains("diverged"), "{err}");
    assert!(matches!(
        env.step(Action::Continuous(&[0.0; 6])),
        Err(EnvError::NotRunning { .. })
    ));
    env.reset(0).unwrap();
    env.step(Action::Continuous(&[0.0; 6])).expect("a reset recovers");

    let mut ant = AntGoal::new(AntParams::default()).unwrap();
    ant.reset(0).unwrap();
    let mut qvel = vec![0.0; 14];
    qvel[6] = f64::NAN;
    ant.set_state(AntGoal::model().unwrap().qpos0(), &qvel).unwrap();
    assert!(matches!(
        ant.step(Action::Continuous(&[0.0; 8])),
        Err(EnvError::Diverged { .. })
    ));
}

#[test]
fn bad_parameters_and_names_are_errors() {
    assert!(HalfCheetahSpeed::new(HalfCheetahParams {
        indicator_noise: 1.5,
        ..Default::default()
    })
    .is_err());
    assert!(HalfCheetahSpeed::new(HalfCheetahParams {
        horizon: 0,
        ..Default::default()
    })
    .is_err());
    assert!(AntGoal::new(AntParams {
        indicator_std: -1.0,
        ..Default::default()
    })
    .is_err());
    assert!(Bandit::new(BanditParams {
        arms: 1,
        ..Default::default()
    })
    .is_err());
    let err = EnvKind::Bandit.make(&EnvOptions {
        indicator_noise: Some(0.1),
        ..Default::default()
    });
    assert!(err.is_err());
    let err = "hopper".parse::<EnvKind>().unwrap_err();
    assert_eq!(
        err,
        "unknown environment `hopper`; choose one of halfcheetah-speed, ant-goal, bandit"
    );
    assert_eq!("ant-goal".parse::<EnvKind>(), Ok(EnvKind::AntGoal));
}

#[test]
fn a_counting_ledger_counts_every_step_of_every_env_made_from_its_options() {
    use envs::{StepLedger, VecEnv};
    let ledger = StepLedger::counting();
    let counted = EnvOptions {
        horizon: Some(20),
        ledger: ledger.clone(),
        ..Default::default()
    };
    let plain = EnvOptions {
        horizon: Some(20),
        ..Default::default()
    };
    assert_eq!(counted, plain, "a ledger is not part of what the options describe");
    assert_eq!(
        serde_json::to_string(&counted).unwrap(),
        serde_json::to_string(&plain).unwrap(),
        "nor of what is saved"
    );
    for kind in EnvKind::ALL {
        let before = ledger.steps();
        let mut one = kind.make(&counted).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut buf = Vec::new();
        one.reset(3).unwrap();
        for _ in 0..5 {
            let space = one.spec().action_space.clone();
            one.step(space.sample(&mut rng, &mut buf)).unwrap();
        }
        let mut batch = VecEnv::new((0..3).map(|_| kind.make(&counted).unwrap()).collect());
        batch.reset(&[1, 2, 3]).unwrap();
        let space = batch.spec().unwrap().action_space.clone();
        for _ in 0..4 {
            let actions: Vec<_> = (0..3).map(|_| space.sample_owned(&mut rng)).collect();
            let actions: Vec<_> = actions.iter().map(|a| a.as_action()).collect();
            for r in batch.step(&actions) {
                r.unwrap();
            }
        }
        let mut uncounted = kind.make(&plain).unwrap();
        uncounted.reset(3).unwrap();
        uncounted.step(space.sample(&mut rng, &mut buf)).unwrap();
        assert_eq!(
            ledger.steps() - before,
            5 + 3 * 4,
            "{kind}: one env and a batch of three"
        );
    }
    assert_eq!(StepLedger::default().steps(), 0);
    assert!(!StepLedger::default().is_counting());
}
