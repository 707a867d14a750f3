//! The science at reduced horizons: every learner trained on halfcheetah-speed and ant-goal
//! with the `regress` preset (episodes of 150 and 100 steps, seeds 0 and 1) must keep the
//! paper's ordering. The margins come from the spread measured over four seeds (see
//! `docs/regression.md`): each is about three standard errors of a two-seed mean below the
//! measured gap, and a learner broken in a way that matters falls below it. A failure
//! prints the table it measured.

use serde_json::Value;
use std::process::Command;

/// Training seeds per learner.
const SEEDS: &str = "2";

/// The learners whose ordering the suite guards (the exact-belief reference has no margin
/// measured yet, and would add a minute).
const ALGOS: &str = "oracle-bc,naive-bc,markov-bc,dagger,deconfounded,deconfounded-offline,gail";

/// The offline imitator's margins above naive BC (normalised), set from its four-seed
/// spread as the others' were (docs/regression.md).
const OFFLINE_MARGIN_HC: f64 = 0.13;
const OFFLINE_MARGIN_ANT: f64 = 0.4;

/// Runs the `regress` bench of `env` and returns its summary.
fn bench(env: &str) -> Value {
    if cfg!(debug_assertions) {
        panic!("the regression suite trains for minutes in an optimised build: run it with `cargo test --release`");
    }
    let dir = std::env::temp_dir().join(format!("deconfound-regress-{env}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = Command::new(env!("CARGO_BIN_EXE_deconfound"))
        .args([
            "bench", "--env", env, "--preset", "regress", "--seeds", SEEDS, "--algos", ALGOS, "--json", "--out",
        ])
        .arg(&dir)
        .output()
        .expect("binary runs");
    assert!(
        out.status.success(),
        "{env}: the bench failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let _ = std::fs::remove_dir_all(&dir);
    summary
}

/// (normalised score, return, metric) of a learner.
fn score(s: &Value, algo: &str) -> (f64, f64, f64) {
    let a = &s["algos"][algo];
    let f = |k: &str| a[k].as_f64().unwrap_or(f64::NAN);
    (f("normalized"), f("mean_return"), f("mean_metric"))
}

fn table(s: &Value) -> String {
    let mut t = format!(
        "{} ({} preset, {} seeds, {:.0} s; random {:.1}, expert {:.1})\n{:<20} {:>10} {:>11} {:>9}\n",
        s["env"],
        s["preset"],
        s["seeds"],
        s["wall_s"].as_f64().unwrap_or(f64::NAN),
        s["random_return"].as_f64().unwrap_or(f64::NAN),
        s["expert_return"].as_f64().unwrap_or(f64::NAN),
        "learner",
        "return",
        "normalised",
        "metric"
    );
    for algo in [
        "oracle-bc",
        "dagger",
        "deconfounded",
        "deconfounded-offline",
        "naive-bc",
        "markov-bc",
        "gail",
    ] {
        let (n, r, m) = score(s, algo);
        t.push_str(&format!("{algo:<20} {r:>10.2} {n:>11.3} {m:>9.3}\n"));
    }
    t
}

/// Checks `claims` (description, holds) and reports every failed one with the table.
fn check(s: &Value, claims: &[(String, bool)]) {
    let failed: Vec<&String> = claims.iter().filter(|c| !c.1).map(|c| &c.0).collect();
    assert!(failed.is_empty(), "\n{}failed: {failed:#?}", table(s));
    eprintln!("{}", table(s));
}

/// The margins above naive BC (normalised score) of the remedies.
struct Margins {
    oracle: f64,
    dagger: f64,
    deconfounded: f64,
    offline: f64,
}

/// The claims both robots share: the remedies clearly above naive BC and above the random
/// policy; the offline imitator's score falls when it reads another episode's belief; GAIL
/// trained to a finite score no worse than half the expert–random gap below random (a
/// diverged GAIL is NaN or far below).
fn ordering(s: &Value, m: &Margins) -> Vec<(String, bool)> {
    let (margin_oracle, margin_dagger, margin_deconfounded) = (m.oracle, m.dagger, m.deconfounded);
    let n = |a: &str| score(s, a).0;
    let naive = n("naive-bc");
    vec![
        (
            format!("deconfounded-offline ≥ naive-bc + {}", m.offline),
            n("deconfounded-offline") >= naive + m.offline,
        ),
        (
            "deconfounded-offline above random".into(),
            n("deconfounded-offline") > 0.0,
        ),
        (
            format!("oracle-bc ≥ naive-bc + {margin_oracle}"),
            n("oracle-bc") >= naive + margin_oracle,
        ),
        (
            format!("dagger ≥ naive-bc + {margin_dagger}"),
            n("dagger") >= naive + margin_dagger,
        ),
        (
            format!("deconfounded ≥ naive-bc + {margin_deconfounded}"),
            n("deconfounded") >= naive + margin_deconfounded,
        ),
        ("oracle-bc above random".into(), n("oracle-bc") > 0.0),
        ("dagger above random".into(), n("dagger") > 0.0),
        ("markov-bc above random".into(), n("markov-bc") > 0.0),
        ("deconfounded above random".into(), n("deconfounded") > 0.0),
        (
            "gail did not diverge (finite, normalised ≥ -0.5)".into(),
            n("gail").is_finite() && n("gail") >= -0.5,
        ),
    ]
}

#[test]
fn halfcheetah_speed_keeps_the_papers_ordering() {
    let s = bench("halfcheetah-speed");
    let mut claims = ordering(
        &s,
        &Margins {
            oracle: 0.3,
            dagger: 0.2,
            deconfounded: 0.1,
            offline: OFFLINE_MARGIN_HC,
        },
    );
    let speed_error = |a: &str| score(&s, a).2;
    claims.push((
        "deconfounded's speed error ≤ 0.7 × naive-bc's".into(),
        speed_error("deconfounded") <= 0.7 * speed_error("naive-bc"),
    ));
    check(&s, &claims);
}

#[test]
fn ant_goal_keeps_the_papers_ordering() {
    let s = bench("ant-goal");
    let mut claims = ordering(
        &s,
        &Margins {
            oracle: 0.5,
            dagger: 0.4,
            deconfounded: 0.4,
            offline: OFFLINE_MARGIN_ANT,
        },
    );
    let distance = |a: &str| score(&s, a).2;
    claims.push((
        "deconfounded ends at least 2 m nearer the goal than naive-bc".into(),
        distance("deconfounded") <= distance("naive-bc") - 2.0,
    ));
    check(&s, &claims);
}
