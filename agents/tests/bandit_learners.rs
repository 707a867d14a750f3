//! Learners on the confounded bandit against its exact answers (docs/design.md §3.3).

use agents::acting::head::ActionHead;
use agents::acting::policy::{demonstrations, BatchPolicy};
use agents::acting::recurrent::{RecurrentActor, RecurrentPolicy};
use agents::algorithms::naive_bc::{self, BcConfig};
use agents::bandit::truth::{best_arm_curves, BanditExpert, Evidence, ExactActor};
use agents::orchestration::learners::{budget, Algo, Imitator, Shapes};
use agents::presets::Preset;
use envs::{BanditParams, EnvKind, EnvOptions};
use std::time::Instant;

fn mean_abs_gap(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>() / a.len() as f64
}

fn exact(evidence: Evidence) -> impl FnMut(usize) -> agents::Result<Box<dyn BatchPolicy>> {
    move |b| Ok(Box::new(ExactActor::new(evidence, &BanditParams::default(), b)) as Box<dyn BatchPolicy>)
}

fn demos(n: u64) -> Vec<agents::acting::episode::Episode> {
    let seeds: Vec<u64> = (0..n).collect();
    let expert = BanditExpert(BanditParams::default());
    demonstrations(&expert, EnvKind::Bandit, &EnvOptions::default(), &seeds, 7).unwrap()
}

#[test]
fn naive_bc_converges_to_the_conditional_policy() {
    agents::configure_threads(0);
    let demos = demos(2000);
    // The cpu preset's network with a shorter, faster schedule.
    let cpu = budget(EnvKind::Bandit, Preset::Cpu);
    let policy = RecurrentPolicy::new(1, ActionHead::Categorical(5), cpu.policy, 1).unwrap();
    let bc = BcConfig {
        grad_steps: 250,
        lr: 5e-3,
        ..cpu.bc
    };
    let t = Instant::now();
    let losses = naive_bc::train(&policy, &demos, &bc, 2, &mut |_| {}).unwrap();
    eprintln!(
        "naive BC: {} steps in {:.1} s, loss {:.4} -> {:.4}",
        bc.grad_steps,
        t.elapsed().as_secs_f64(),
        losses[0],
        losses[losses.len() - 1]
    );
    let learned = best_arm_curves(
        |b| Ok(Box::new(RecurrentActor::batched(&policy, b)?) as Box<dyn BatchPolicy>),
        400,
        10_000,
    )
    .unwrap();
    let truth = best_arm_curves(exact(Evidence::Conditional), 400, 10_000).unwrap();
    let (online, expert) = (
        mean_abs_gap(&learned.online, &truth.online),
        mean_abs_gap(&learned.expert, &truth.expert),
    );
    eprintln!("gap to true-conditional: online {online:.4}, expert {expert:.4}");
    assert!(
        online < 0.05 && expert < 0.05,
        "online gap {online}, expert gap {expert}"
    );
}

#[test]
fn deconfounded_imitator_escapes_the_conditional_plateau() {
    use agents::algorithms::deconfounded::DeconfoundedConfig;
    agents::configure_threads(0);
    let demos = demos(2000);
    // The cpu preset with a quarter of its rounds (the replay never fills at this length).
    let cpu = budget(EnvKind::Bandit, Preset::Cpu);
    let config = DeconfoundedConfig {
        iterations: 20,
        ..cpu.deconfounded
    };
    let shapes = Shapes::of(EnvKind::Bandit, &EnvOptions::default()).unwrap();
    let imitator =
        agents::algorithms::deconfounded::DeconfoundedImitator::new(1, shapes.head, &[1], config, 1).unwrap();
    let t = Instant::now();
    let curve = imitator
        .train(&demos, EnvKind::Bandit, &EnvOptions::default(), 3, &mut |_| {})
        .unwrap();
    for p in &curve {
        eprintln!("iter {} {:?}", p.iteration, p.values);
    }
    eprintln!("deconfounded: trained in {:.1} s", t.elapsed().as_secs_f64());
    let imitator = Imitator::Deconfounded(imitator);
    let learned = best_arm_curves(|b| imitator.actor(b), 400, 10_000).unwrap();
    let truth = best_arm_curves(exact(Evidence::Interventional), 400, 10_000).unwrap();
    let cond = best_arm_curves(exact(Evidence::Conditional), 400, 10_000).unwrap();
    let (online, expert) = (
        mean_abs_gap(&learned.online, &truth.online),
        mean_abs_gap(&learned.expert, &truth.expert),
    );
    eprintln!(
        "gap to true-interventional: online {online:.4}, expert {expert:.4}; to true-conditional online {:.4}",
        mean_abs_gap(&learned.online, &cond.online)
    );
    for t in [0, 5, 10, 20, 50, 99] {
        eprintln!(
            "t {t:>2}: learned {:.3} / {:.3}, interventional {:.3} / {:.3}",
            learned.online[t], learned.expert[t], truth.online[t], truth.expert[t]
        );
    }
    // The conditional policy locks onto its own early pulls and plateaus near 0.33 on its
    // own rollouts; an imitator whose belief reads only transitions keeps improving toward
    // the interventional 0.6.
    let late = |c: &[f64]| c[80..].iter().sum::<f64>() / 20.0;
    let rise = |c: &[f64]| c[99] - c[10];
    assert!(
        late(&learned.online) > late(&cond.online) + 0.03,
        "deconfounded online {:.3} does not beat the conditional plateau {:.3}",
        late(&learned.online),
        late(&cond.online)
    );
    assert!(
        rise(&learned.online) > rise(&cond.online) + 0.05,
        "the belief must keep sharpening from transitions: rise {:.3} vs conditional {:.3}",
        rise(&learned.online),
        rise(&cond.online)
    );
}

/// The offline imitator learns from the demonstrations alone and still leaves the
/// conditional plateau: its q_on reads only transitions of its learned model.
#[test]
fn offline_deconfounded_imitator_escapes_the_conditional_plateau() {
    use agents::algorithms::deconfounded::DeconfoundedConfig;
    use agents::algorithms::deconfounded_offline::{OfflineConfig, OfflineImitator};
    agents::configure_threads(0);
    let demos = demos(2000);
    // The cpu preset with a quarter of its rounds and of its refit.
    let cpu = budget(EnvKind::Bandit, Preset::Cpu).deconfounded_offline;
    let config = OfflineConfig {
        pieces: DeconfoundedConfig {
            iterations: 20,
            ..cpu.pieces
        },
        refit_steps: 500,
        ..cpu
    };
    let shapes = Shapes::of(EnvKind::Bandit, &EnvOptions::default()).unwrap();
    let mut imitator = OfflineImitator::new(1, shapes.head, &[1], config, 1).unwrap();
    // The normaliser every learner gets: fitted on the demonstrations.
    let mut norm = agents::numerics::normalizer::RunningNorm::new(1);
    norm.update(&demos.iter().flat_map(|e| e.obs.iter().cloned()).collect::<Vec<_>>());
    norm.frozen = true;
    imitator.set_obs_norm(norm);
    let t = Instant::now();
    let curve = imitator.train(&demos, 3, &mut |_| {}).unwrap();
    let last = curve
        .iter()
        .rev()
        .find(|p| p.values.contains_key("synthetic_belief_r2"))
        .unwrap();
    eprintln!(
        "offline: trained in {:.1} s; last round {:?}",
        t.elapsed().as_secs_f64(),
        last.values
    );
    let imitator = Imitator::DeconfoundedOffline(imitator);
    let learned = best_arm_curves(|b| imitator.actor(b), 400, 10_000).unwrap();
    let truth = best_arm_curves(exact(Evidence::Interventional), 400, 10_000).unwrap();
    let cond = best_arm_curves(exact(Evidence::Conditional), 400, 10_000).unwrap();
    eprintln!(
        "gap to true-interventional: online {:.4}, expert {:.4}; to true-conditional online {:.4}",
        mean_abs_gap(&learned.online, &truth.online),
        mean_abs_gap(&learned.expert, &truth.expert),
        mean_abs_gap(&learned.online, &cond.online)
    );
    let late = |c: &[f64]| c[80..].iter().sum::<f64>() / 20.0;
    assert!(
        last.values["synthetic_belief_r2"] > 0.1,
        "q_on holds little of θ̃ on the model's own trajectories: {:?}",
        last.values
    );
    assert!(
        late(&learned.online) > late(&cond.online) + 0.03,
        "offline online {:.3} does not beat the conditional plateau {:.3}",
        late(&learned.online),
        late(&cond.online)
    );
}

#[test]
fn every_learner_trains_and_round_trips_on_every_env_at_smoke_size() {
    agents::configure_threads(0);
    let dir = std::env::temp_dir().join(format!("deconfound-roundtrip-{}", std::process::id()));
    let expert = BanditExpert(BanditParams::default());
    for algo in Algo::for_env(EnvKind::Bandit) {
        let b = budget(EnvKind::Bandit, Preset::Smoke);
        let env = EnvOptions::default();
        let trained =
            agents::orchestration::learners::train(EnvKind::Bandit, algo, &b, &env, 0, &expert, &mut |_| {}).unwrap();
        let meta = agents::orchestration::learners::ImitatorMeta::new(
            EnvKind::Bandit,
            algo,
            Preset::Smoke,
            0,
            "test",
            trained.wall_s,
            &b,
            &env,
        )
        .unwrap();
        let path = dir.join(algo.name());
        agents::orchestration::learners::save(&path, &trained.imitator, &meta).unwrap();
        let (loaded, _) = agents::orchestration::learners::load(&path, Some(EnvKind::Bandit)).unwrap();
        let a = best_arm_curves(|n| trained.imitator.actor(n), 20, 5).unwrap();
        let b = best_arm_curves(|n| loaded.actor(n), 20, 5).unwrap();
        assert_eq!(a.online, b.online, "{algo}: the loaded imitator acts differently");
        assert_eq!(a.expert, b.expert, "{algo}");
        let wrong = agents::orchestration::learners::load(&path, Some(EnvKind::AntGoal));
        assert!(wrong.is_err(), "{algo}: a bandit checkpoint loads for ant-goal");
    }
    let _ = std::fs::remove_dir_all(dir);
}
