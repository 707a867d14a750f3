//! What each imitator may see: θ never enters an imitator's input (oracle BC aside), and
//! the deconfounded imitator never queries the expert after the demonstrations.

use agents::deconfounded::{DeconfoundedActor, DeconfoundedImitator};
use agents::learners::{budget, train, Algo, Shapes};
use agents::policy::{BatchPolicy, ExpertPolicy};
use agents::presets::Preset;
use agents::recurrent::{ActionHead, Episode};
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
        (Algo::NaiveBc, false),
        (Algo::Dagger, true),
    ] {
        let expert = CountingExpert {
            calls: AtomicUsize::new(0),
        };
        train(EnvKind::AntGoal, algo, &b, &env, 0, &expert).unwrap();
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

fn poisoned(demos: &[Episode]) -> Vec<Episode> {
    demos
        .iter()
        .map(|e| Episode {
            latent: vec![f64::NAN; e.latent.len()],
            ..e.clone()
        })
        .collect()
}

#[test]
fn the_deconfounded_imitator_never_reads_theta() {
    agents::configure_threads(0);
    let kind = EnvKind::AntGoal;
    let b = budget(kind, Preset::Smoke);
    let env = b.env_options(&EnvOptions::default());
    let shapes = Shapes::of(kind, &env).unwrap();
    let expert = CountingExpert {
        calls: AtomicUsize::new(0),
    };
    let demos = agents::learners::demos_for(kind, &b, &EnvOptions::default(), &expert, 0).unwrap();
    assert!(demos.iter().all(|e| e.latent.iter().all(|x| x.is_finite())));
    let groups: Vec<usize> = shapes.obs_groups.iter().map(|g| g.1).collect();
    let make = || DeconfoundedImitator::new(shapes.obs_dim, shapes.head, &groups, b.deconfounded.clone(), 3).unwrap();
    let (told, blind) = (make(), make());
    let curve_told = told.train(&demos, kind, &env, 5).unwrap();
    let curve_blind = blind.train(&poisoned(&demos), kind, &env, 5).unwrap();
    let weights = |d: &DeconfoundedImitator| -> Vec<Vec<f32>> {
        let mut all = d.encoder.params.vars();
        all.extend(d.model_params.vars());
        all.extend(d.policy_params.vars());
        all.iter()
            .map(|(_, v)| v.flatten_all().unwrap().to_vec1().unwrap())
            .collect()
    };
    assert_eq!(
        weights(&told),
        weights(&blind),
        "θ in the demonstrations changed the training"
    );
    let strip = |c: &[agents::curve::CurvePoint]| -> Vec<Vec<(String, f64)>> {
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
    // Acting: the actor is handed every episode's θ (for oracles) and must ignore it.
    let obs: Vec<Vec<f64>> = demos.iter().take(3).map(|e| e.obs[5].clone()).collect();
    let rows: Vec<&[f64]> = obs.iter().map(Vec::as_slice).collect();
    let truth: Vec<Vec<f64>> = demos.iter().take(3).map(|e| e.latent.clone()).collect();
    let nan = vec![vec![f64::NAN; 2]; 3];
    let a = DeconfoundedActor::batched(&told, 3)
        .unwrap()
        .distributions(&rows, &truth)
        .unwrap();
    let b2 = DeconfoundedActor::batched(&told, 3)
        .unwrap()
        .distributions(&rows, &nan)
        .unwrap();
    assert_eq!(a, b2);
    assert!(matches!(told.head(), ActionHead::Gaussian(8)));
}
