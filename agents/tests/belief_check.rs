//! The belief check's probes: how much of θ the learned belief and the exact posterior
//! hold, step by step, on the imitator's own episodes and on its demonstrations.

use agents::acting::eval::eval_seeds;
use agents::acting::policy::ExpertPolicy;
use agents::orchestration::learners::{budget, train, Algo, Imitator};
use agents::presets::Preset;
use envs::{EnvKind, EnvOptions, Observation, OwnedAction};
use rand_chacha::ChaCha8Rng;

/// An expert that walks straight whatever the goal.
struct Walker;

impl ExpertPolicy for Walker {
    fn act(&self, obs: &[Observation], _rng: &mut ChaCha8Rng) -> agents::Result<Vec<OwnedAction>> {
        Ok(obs.iter().map(|_| OwnedAction::Continuous(vec![0.3; 8])).collect())
    }
}

#[test]
fn the_belief_check_probes_the_exact_posterior_beside_the_learned_belief() {
    agents::configure_threads(0);
    let kind = EnvKind::AntGoal;
    let b = budget(kind, Preset::Smoke);
    let env = b.env_options(&EnvOptions::default());
    let trained = train(kind, Algo::Deconfounded, &b, &env, 0, &Walker, &mut |_| {}).unwrap();
    let Imitator::Deconfounded(d) = &trained.imitator else {
        panic!("not the deconfounded imitator")
    };
    let check = d.belief_check(kind, &env, &eval_seeds(48), &trained.demos).unwrap();
    let last = b.horizon.unwrap() - 1;
    for (on, probe) in [
        ("own episodes", &check.probe_r2_by_step),
        ("demonstrations", check.demo_probe_r2_by_step.as_ref().unwrap()),
    ] {
        let exact = probe.exact.as_ref().unwrap();
        let steps = |p: &[(usize, f64)]| p.iter().map(|s| s.0).collect::<Vec<_>>();
        assert_eq!(steps(exact), steps(&probe.learned), "{on}");
        assert_eq!(exact.last().unwrap().0, last, "{on}");
        assert!(
            probe.learned.iter().all(|p| p.1.is_finite()),
            "{on}: {:?}",
            probe.learned
        );
    }
    // At σ = 5 m against a goal of 25 m² per coordinate, n indicators explain about
    // n / (n + 1) of it: ≈ 0.5 after one, ≈ 0.97 at the last of 30 steps.
    let exact = check.probe_r2_by_step.exact.unwrap();
    let (first, end) = (exact[0].1, exact.last().unwrap().1);
    assert!(end > 0.85 && end > first + 0.2, "the exact posterior's R²: {exact:?}");
    assert_eq!(
        check.final_belief_probe_r2,
        check.probe_r2_by_step.learned.last().unwrap().1
    );
}
