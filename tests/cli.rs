//! The command-line contract of docs/design.md §7: JSON shapes, determinism, one-line errors.

mod common;

use common::{deconfound, json, one_line_error, succeeds};
use serde_json::Value;
use std::process::Command;

#[test]
fn envs_json_lists_the_three_environments_with_their_sizes() {
    let v = json(&["envs", "--json"]);
    let envs = v["envs"].as_array().unwrap();
    let row = |name: &str| {
        let e = envs
            .iter()
            .find(|e| e["name"] == name)
            .unwrap_or_else(|| panic!("{name} missing"));
        (
            e["expert_obs_dim"].as_u64(),
            e["imitator_obs_dim"].as_u64(),
            e["action_dim"].as_u64(),
            e["horizon"].as_u64(),
        )
    };
    assert_eq!(row("halfcheetah-speed"), (Some(19), Some(18), Some(6), Some(1000)));
    assert_eq!(row("ant-goal"), (Some(115), Some(115), Some(8), Some(200)));
    assert_eq!(row("bandit"), (Some(6), Some(1), Some(5), Some(100)));
}

#[test]
fn rollout_with_the_same_seed_repeats_and_another_seed_differs() {
    for env in ["halfcheetah-speed", "ant-goal", "bandit"] {
        let run = |seed: &str| {
            json(&[
                "rollout",
                "--env",
                env,
                "--policy",
                "random",
                "--episodes",
                "3",
                "--seed",
                seed,
                "--horizon",
                "60",
                "--json",
            ])
        };
        let (a, b, c) = (run("5"), run("5"), run("6"));
        assert_eq!(a["env"], env);
        assert_eq!(a["policy"], "random");
        let episodes = a["episodes"].as_array().unwrap();
        assert_eq!(episodes.len(), 3);
        assert_eq!(episodes[0]["seed"], 5);
        assert_eq!(episodes[2]["seed"], 7);
        assert!(episodes
            .iter()
            .all(|e| e["length"] == 60 && e["return"].is_f64() && e["metric"].is_f64()));
        assert_eq!(a["episodes"], b["episodes"], "{env}: same seed must repeat");
        assert_eq!(a["mean_return"], b["mean_return"]);
        assert_ne!(a["episodes"], c["episodes"], "{env}: another seed must differ");
        let mean: f64 = episodes.iter().map(|e| e["return"].as_f64().unwrap()).sum::<f64>() / 3.0;
        assert!((a["mean_return"].as_f64().unwrap() - mean).abs() < 1e-9);
        assert!(a["commit"].is_string() && a["wall_s"].is_f64());
    }
}

#[test]
fn perf_json_reports_env_and_raw_rates() {
    let v = json(&["perf", "--json", "--seconds", "0.5", "--env", "halfcheetah-speed"]);
    let t = &v["envs"]["halfcheetah-speed"];
    for key in [
        "env_steps_per_s",
        "raw_env_steps_per_s",
        "env_steps_per_s_all_cores",
        "env_over_raw",
    ] {
        assert!(t[key].as_f64().is_some_and(|x| x > 0.0), "{key}: {t}");
    }
    // PPO: rounds of the same iterations, the best one reported beside the median.
    let p = &v["ppo"]["halfcheetah-speed"];
    let rounds: Vec<f64> = p["round_env_steps_per_s"]
        .as_array()
        .expect("the rounds' rates")
        .iter()
        .map(|r| r.as_f64().expect("a rate"))
        .collect();
    assert_eq!(rounds.len(), 3, "{p}");
    let best = rounds.iter().copied().fold(0.0, f64::max);
    assert_eq!(p["train_env_steps_per_s"].as_f64(), Some(best), "{p}");
    let median = p["median_env_steps_per_s"].as_f64().expect("the median rate");
    assert!(
        rounds.iter().filter(|&&r| r <= median).count() >= 2 && median <= best,
        "{p}"
    );
    let fraction = p["fraction_of_all_cores_env_rate"].as_f64().expect("the fraction");
    let all_cores = t["env_steps_per_s_all_cores"].as_f64().expect("the all-cores rate");
    assert!((fraction - best / all_cores).abs() < 1e-12, "{p}");
}

#[test]
fn bad_input_gives_one_line_errors() {
    let e = one_line_error(&["rollout", "--env", "hopper"]);
    assert!(e.contains("unknown environment `hopper`"), "{e}");
    let e = one_line_error(&["rollout", "--env", "bandit", "--frobnicate"]);
    assert!(e.contains("--frobnicate"), "{e}");
    let e = one_line_error(&["rollout", "--env", "bandit", "--episodes", "many"]);
    assert!(e.contains("--episodes"), "{e}");
    one_line_error(&["rollout", "--env", "bandit", "--episodes", "0"]);
    let e = one_line_error(&["rollout", "--env", "bandit", "--policy", "/no/such/policy"]);
    assert!(e.contains("--policy"), "{e}");
    one_line_error(&["rollout", "--env", "ant-goal", "--horizon", "0"]);
    one_line_error(&["perf", "--seconds", "-1"]);
    one_line_error(&["perf", "--env", "bandit"]);
    one_line_error(&["launch-rockets"]);
    one_line_error(&[]);
}

#[test]
fn shipped_halfcheetah_expert_evaluates_and_rolls_out() {
    let v = json(&[
        "expert",
        "eval",
        "--env",
        "halfcheetah-speed",
        "--episodes",
        "2",
        "--json",
    ]);
    assert_eq!(v["env"], "halfcheetah-speed");
    assert_eq!(v["episodes"], 2);
    for key in ["mean_return", "sem_return", "mean_metric"] {
        assert!(v[key].is_f64(), "{key}: {v}");
    }
    assert!(v["metric_name"].is_string());
    let r = json(&[
        "rollout",
        "--env",
        "halfcheetah-speed",
        "--policy",
        "expert",
        "--episodes",
        "2",
        "--horizon",
        "80",
        "--json",
    ]);
    assert_eq!(r["policy"], "expert");
    assert_eq!(r["episodes"].as_array().map(Vec::len), Some(2));
    let b = json(&[
        "rollout",
        "--env",
        "bandit",
        "--policy",
        "expert",
        "--episodes",
        "50",
        "--json",
    ]);
    let rate = b["mean_metric"].as_f64().unwrap();
    assert!(
        (rate - 0.6).abs() < 0.05,
        "the bandit expert pulls the good arm 60% of the time: {rate}"
    );
}

#[test]
fn missing_or_corrupt_experts_are_one_line_errors() {
    let e = one_line_error(&[
        "expert",
        "eval",
        "--env",
        "halfcheetah-speed",
        "--dir",
        "/no/such/expert",
    ]);
    assert!(e.contains("no expert here"), "{e}");
    let dir = std::env::temp_dir().join(format!("deconfound-cli-corrupt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("expert.json"), "{ not json").unwrap();
    let e = one_line_error(&[
        "rollout",
        "--env",
        "halfcheetah-speed",
        "--policy",
        dir.to_str().unwrap(),
    ]);
    assert!(e.contains("corrupt"), "{e}");
    one_line_error(&["expert", "train", "--env", "bandit"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn help_and_version_succeed() {
    for args in [&["--help"][..], &["--version"], &["rollout", "--help"]] {
        let out = deconfound(args);
        assert!(out.status.success());
        assert!(!out.stdout.is_empty());
    }
}

#[test]
fn bandit_smoke_bench_writes_a_summary_and_resumes_without_redoing_cells() {
    let dir = std::env::temp_dir().join(format!("deconfound-cli-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.to_str().unwrap();
    let args = [
        "bench", "--env", "bandit", "--preset", "smoke", "--seeds", "2", "--out", out, "--json",
    ];
    let first = json(&args);
    assert_eq!(first["env"], "bandit");
    assert_eq!(first["preset"], "smoke");
    assert_eq!(first["seeds"], 2);
    assert!(first["commit"].is_string());
    for algo in [
        "true-conditional",
        "true-interventional",
        "oracle-bc",
        "naive-bc",
        "deconfounded",
        "deconfounded-offline",
        "gail",
    ] {
        let a = &first["algos"][algo];
        for key in ["mean_return", "sem_return", "normalized", "iqm", "wall_s"] {
            assert!(a[key].is_f64(), "{algo}.{key}: {a}");
        }
        let (lo, hi) = (a["ci95"][0].as_f64().unwrap(), a["ci95"][1].as_f64().unwrap());
        let mean = a["normalized"].as_f64().unwrap();
        assert!(
            lo <= mean && mean <= hi,
            "{algo}: {mean} outside its interval [{lo}, {hi}]"
        );
        for key in ["best_arm_online", "best_arm_expert"] {
            let curve = a[key].as_array().unwrap_or_else(|| panic!("{algo}.{key} missing"));
            assert_eq!(curve.len(), 100, "one probability per step of the horizon");
            assert!(curve.iter().all(|p| (0.0..=1.0).contains(&p.as_f64().unwrap())));
        }
    }
    let p = first["p_deconfounded_beats_naive"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&p), "{p}");
    assert!(first["statistics"].as_str().unwrap().contains("Satterthwaite"));
    // Two seeds: the summary says its intervals rest on few training runs.
    assert!(
        first["caution"].as_str().unwrap().contains("2 training seeds"),
        "{}",
        first["caution"]
    );
    assert!(first["algos"]["naive-bc"]["worst_seed"]["seed"].is_u64());
    let late = |algo: &str| first["algos"][algo]["best_arm_online"][99].as_f64().unwrap();
    assert!(late("true-interventional") > 0.55 && late("true-conditional") < 0.45);
    for f in ["summary.json", "summary.md", "cells/naive-bc-seed1.json"] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }

    // A bench killed after some cells finished: the rerun redoes only the missing cell and
    // gives the same results.
    std::fs::remove_file(dir.join("cells/naive-bc-seed1.json")).unwrap();
    std::fs::remove_file(dir.join("summary.json")).unwrap();
    let out2 = deconfound(&args);
    assert!(out2.status.success());
    let log = String::from_utf8_lossy(&out2.stderr);
    assert!(
        log.contains("reusing 17 finished cells") && log.contains("training naive-bc seed 1"),
        "{log}"
    );
    assert!(!log.contains("training naive-bc seed 0"), "{log}");
    let second: Value = serde_json::from_slice(&out2.stdout).unwrap();
    for algo in ["naive-bc", "deconfounded"] {
        for key in ["best_arm_online", "best_arm_expert", "mean_return"] {
            assert_eq!(
                first["algos"][algo][key], second["algos"][algo][key],
                "{algo}.{key} changed on resume"
            );
        }
    }

    // A finished seed-0 cell whose checkpoint (replayed into the recording) is gone is
    // refused before any training.
    std::fs::remove_dir_all(dir.join("cells/oracle-bc-seed0")).unwrap();
    let e = one_line_error(&args);
    assert!(e.contains("oracle-bc-seed0.json") && e.contains("checkpoint"), "{e}");
    std::fs::remove_file(dir.join("cells/oracle-bc-seed0.json")).unwrap();

    std::fs::write(dir.join("cells/naive-bc-seed0.json"), "{ broken").unwrap();
    let e = one_line_error(&args);
    assert!(e.contains("naive-bc-seed0.json"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_smoke_sweep_benches_each_strength_and_summarises_them() {
    let dir = std::env::temp_dir().join(format!("deconfound-cli-sweep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.to_str().unwrap();
    let args = [
        "sweep",
        "--env",
        "halfcheetah-speed",
        "--values",
        "0.5,0",
        "--algos",
        "naive-bc,deconfounded",
        "--seeds",
        "2",
        "--preset",
        "smoke",
        "--out",
        out,
        "--json",
    ];
    let s = json(&args);
    assert_eq!(s["env"], "halfcheetah-speed");
    assert_eq!(s["knob"], "indicator_noise");
    assert_eq!(s["values"], serde_json::json!([0.0, 0.5]), "sorted");
    let points = s["points"].as_array().unwrap();
    assert_eq!(points.len(), 2);
    for (p, value) in points.iter().zip([0.0, 0.5]) {
        assert_eq!(p["value"], value);
        for algo in ["naive-bc", "deconfounded"] {
            let a = &p["algos"][algo];
            for key in ["mean_return", "normalized", "mean_metric", "iqm"] {
                assert!(a[key].is_f64(), "{algo}.{key}: {a}");
            }
            assert!(a["ci95"][0].as_f64().unwrap() <= a["ci95"][1].as_f64().unwrap());
        }
        assert!(p["p_deconfounded_beats_naive"].is_f64());
        // Each strength is a bench whose cells record the option they were trained with.
        let cell: Value = serde_json::from_slice(
            &std::fs::read(dir.join(format!("indicator-noise-{value}/cells/naive-bc-seed1.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(cell["env_options"]["indicator_noise"], value);
    }
    for f in ["summary.json", "summary.md", "sweep.png"] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    // The strengths must differ in what they train: the noisier indicator moves naive BC.
    assert_ne!(
        points[0]["algos"]["naive-bc"]["mean_return"],
        points[1]["algos"]["naive-bc"]["mean_return"]
    );
    // A rerun reuses every cell and gives the same summary.
    let again = deconfound(&args);
    assert!(again.status.success());
    let log = String::from_utf8_lossy(&again.stderr);
    assert!(!log.contains("training "), "{log}");
    let second: Value = serde_json::from_slice(&again.stdout).unwrap();
    assert_eq!(s["points"], second["points"]);
    // A rerun with fewer strengths would shrink the summary: refused unless --subset.
    let mut fewer = args.to_vec();
    fewer[4] = "0.5";
    let e = one_line_error(&fewer);
    assert!(e.contains("leaves out (0)") && e.contains("--subset"), "{e}");
    let kept: Value = serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(
        kept["values"],
        serde_json::json!([0.0, 0.5]),
        "the refused sweep kept the summary"
    );
    fewer.push("--subset");
    assert_eq!(json(&fewer)["values"], serde_json::json!([0.5]));

    // Cells trained at the env's default serve a bench that names the default value
    // (the sweep's default strength can reuse the main bench's cells), and no other value.
    let bench = dir.join("default");
    let bench_args = |noise: Option<&'static str>| {
        let mut a = vec![
            "bench",
            "--env",
            "halfcheetah-speed",
            "--algos",
            "naive-bc",
            "--seeds",
            "1",
        ];
        a.extend(["--preset", "smoke", "--out", bench.to_str().unwrap()]);
        if let Some(n) = noise {
            a.extend(["--indicator-noise", n]);
        }
        a
    };
    assert!(deconfound(&bench_args(None)).status.success());
    let explicit = deconfound(&bench_args(Some("0.2")));
    assert!(explicit.status.success());
    let log = String::from_utf8_lossy(&explicit.stderr);
    assert!(!log.contains("training "), "the default's cell was retrained: {log}");
    let e = one_line_error(&bench_args(Some("0.35")));
    assert!(e.contains("environment options"), "{e}");

    // With --default-bench the level at the default strength is that bench, read and not
    // trained again, so one setting has one number; the other levels keep their own seeds.
    let reads = dir.join("reads-default");
    let sweep_args = [
        "sweep",
        "--env",
        "halfcheetah-speed",
        "--values",
        "0,0.2",
        "--algos",
        "naive-bc",
        "--seeds",
        "2",
        "--preset",
        "smoke",
        "--out",
        reads.to_str().unwrap(),
        "--default-bench",
        bench.to_str().unwrap(),
        "--json",
    ];
    let s = json(&sweep_args);
    let b: Value = serde_json::from_slice(&std::fs::read(bench.join("summary.json")).unwrap()).unwrap();
    let at_default = &s["points"][1];
    assert_eq!(at_default["value"], 0.2);
    assert_eq!(at_default["bench"], "../default");
    assert_eq!(
        (at_default["seeds"].as_u64(), s["points"][0]["seeds"].as_u64()),
        (Some(1), Some(2))
    );
    for key in ["normalized", "ci95", "seed_sd", "worst_seed"] {
        assert_eq!(
            at_default["algos"]["naive-bc"][key], b["algos"]["naive-bc"][key],
            "{key}"
        );
    }
    assert!(
        !reads.join("indicator-noise-0.2").exists(),
        "the default level was trained again"
    );
    let md = std::fs::read_to_string(reads.join("summary.md")).unwrap();
    assert!(md.contains("Few seeds"), "{md}");
    // A bench without a learner of the sweep cannot stand for its level.
    let mut more = sweep_args.to_vec();
    more[6] = "naive-bc,oracle-bc";
    let e = one_line_error(&more);
    assert!(e.contains("is not this sweep's bench"), "{e}");

    let e = one_line_error(&["sweep", "--env", "bandit", "--out", out]);
    assert!(e.contains("bandit"), "{e}");
    let e = one_line_error(&["sweep", "--env", "ant-goal", "--values", "1,1", "--out", out]);
    assert!(e.contains("twice"), "{e}");
    let e = one_line_error(&["sweep", "--env", "ant-goal", "--values=-0,0", "--out", out]);
    assert!(e.contains("names 0 twice"), "{e}");
    let e = one_line_error(&["sweep", "--env", "halfcheetah-speed", "--values", "0,1.5", "--out", out]);
    assert!(e.contains("1.5"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_bench_input_gives_one_line_errors() {
    let e = one_line_error(&[
        "bench",
        "--env",
        "bandit",
        "--algos",
        "naive-bc,telepathy",
        "--out",
        "/tmp/deconfound-never",
    ]);
    assert!(e.contains("telepathy"), "{e}");
    one_line_error(&["bench", "--env", "bandit", "--seeds", "0"]);
    one_line_error(&["bench", "--env", "bandit", "--preset", "huge"]);
    let e = one_line_error(&[
        "bench",
        "--env",
        "bandit",
        "--preset",
        "smoke",
        "--out",
        "/proc/deconfound/out",
    ]);
    assert!(e.contains("output folder"), "{e}");
    let e = one_line_error(&["bench", "--env", "ant-goal", "--algos", "true-conditional"]);
    assert!(e.contains("only for the bandit"), "{e}");
    let e = one_line_error(&["bench", "--env", "bandit", "--algos", "naive-bc,dagger,naive-bc"]);
    assert!(e.contains("twice"), "{e}");
}

#[test]
fn bad_train_input_gives_one_line_errors() {
    let e = one_line_error(&["train", "--env", "bandit", "--algo", "telepathy"]);
    assert!(e.contains("telepathy"), "{e}");
    let e = one_line_error(&["train", "--env", "moon", "--algo", "naive-bc"]);
    assert!(e.contains("moon"), "{e}");
    let e = one_line_error(&["train", "--env", "bandit", "--algo", "naive-bc", "--preset", "huge"]);
    assert!(e.contains("huge"), "{e}");
    let e = one_line_error(&["train", "--env", "ant-goal", "--algo", "true-interventional"]);
    assert!(e.contains("only for the bandit"), "{e}");
    let e = one_line_error(&[
        "train",
        "--env",
        "bandit",
        "--algo",
        "naive-bc",
        "--out",
        "/proc/deconfound/out",
    ]);
    assert!(e.contains("output folder"), "{e}");
}

#[test]
fn every_learner_trains_on_every_env_and_its_checkpoint_replays() {
    let root = std::env::temp_dir().join(format!("deconfound-train-{}", std::process::id()));
    for env in ["halfcheetah-speed", "ant-goal", "bandit"] {
        let robot = env != "bandit";
        let algos = [
            "oracle-bc",
            "naive-bc",
            "markov-bc",
            "dagger",
            "deconfounded",
            "deconfounded-offline",
            "gail",
            "exact-belief",
        ];
        for algo in algos.into_iter().filter(|&a| robot || a != "exact-belief") {
            let dir = root.join(format!("{env}-{algo}"));
            let out = deconfound(&[
                "train",
                "--env",
                env,
                "--algo",
                algo,
                "--preset",
                "smoke",
                "--json",
                "--out",
                dir.to_str().unwrap(),
            ]);
            assert!(
                out.status.success(),
                "{env} {algo}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            let v: Value = serde_json::from_slice(&out.stdout).unwrap();
            assert!(v["mean_return"].as_f64().unwrap().is_finite(), "{env} {algo}: {v}");
            // What training took from the world, as the env layer and the expert counted it.
            let (steps, queries) = (
                v["env_steps_in_training"].as_u64(),
                v["expert_queries_in_training"].as_u64(),
            );
            let acts = matches!(algo, "dagger" | "deconfounded" | "gail");
            assert_eq!(steps.map(|s| s > 0), Some(acts), "{env} {algo}: {v}");
            assert_eq!(queries.map(|q| q > 0), Some(algo == "dagger"), "{env} {algo}: {v}");
            for f in ["imitator.json", "imitator.safetensors", "curve.csv", "eval.json"] {
                assert!(dir.join(f).is_file(), "{env} {algo}: no {f}");
            }
            let curve = std::fs::read_to_string(dir.join("curve.csv")).unwrap();
            assert!(curve.lines().count() > 1, "{env} {algo}: empty curve");
            // Replaying the checkpoint on the training run's evaluation seeds gives the
            // same returns: the saved imitator is the trained one.
            let replay = deconfound(&[
                "rollout",
                "--env",
                env,
                "--policy",
                dir.to_str().unwrap(),
                "--episodes",
                &v["eval_episodes"].to_string(),
                "--seed",
                "1000000000",
                "--json",
            ]);
            assert!(replay.status.success(), "{}", String::from_utf8_lossy(&replay.stderr));
            let r: Value = serde_json::from_slice(&replay.stdout).unwrap();
            if env != "bandit" {
                let (a, b) = (r["mean_return"].as_f64().unwrap(), v["mean_return"].as_f64().unwrap());
                assert!((a - b).abs() < 1e-9, "{env} {algo}: replay {a} vs trained {b}");
            }
        }
    }
    // A checkpoint for one env does not load for another; a corrupt one is one line.
    let dir = root.join("bandit-naive-bc");
    let e = one_line_error(&["rollout", "--env", "ant-goal", "--policy", dir.to_str().unwrap()]);
    assert!(e.contains("bandit"), "{e}");
    std::fs::write(dir.join("imitator.safetensors"), b"garbage").unwrap();
    let e = one_line_error(&["rollout", "--env", "bandit", "--policy", dir.to_str().unwrap()]);
    assert!(e.contains("imitator.safetensors"), "{e}");
    let _ = std::fs::remove_dir_all(root);
}

/// A recording reads back: `review` decodes it (and, with no viewer on the PATH, says how
/// to install the matching one); where the rerun CLI is installed, `rerun rrd verify` also
/// checks it.
fn verify_recording(path: &std::path::Path) {
    let empty = std::env::temp_dir().join(format!("deconfound-empty-path-{}", std::process::id()));
    std::fs::create_dir_all(&empty).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_deconfound"))
        .args(["review", path.to_str().unwrap()])
        .env("PATH", &empty)
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "no viewer on an empty PATH: {log}");
    let lines: Vec<&str> = log.lines().collect();
    assert_eq!(lines.len(), 2, "{log}");
    assert!(lines[0].contains("messages") && lines[0].contains("entities"), "{log}");
    assert!(
        lines[1].starts_with("error: ") && lines[1].contains("pip install rerun-sdk==0.36.3"),
        "{log}"
    );
    common::rrd_verify(path);
}

#[test]
fn mujoco_smoke_benches_write_summary_plot_and_recording_and_resume() {
    for env in ["halfcheetah-speed", "ant-goal"] {
        let dir = std::env::temp_dir().join(format!("deconfound-cli-bench-{env}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let args = [
            "bench",
            "--env",
            env,
            "--preset",
            "smoke",
            "--seeds",
            "2",
            "--out",
            dir.to_str().unwrap(),
            "--json",
        ];
        let first = json(&args);
        let algos: Vec<&String> = first["algos"].as_object().unwrap().keys().collect();
        assert_eq!(
            algos,
            [
                "dagger",
                "deconfounded",
                "deconfounded-offline",
                "exact-belief",
                "gail",
                "markov-bc",
                "naive-bc",
                "oracle-bc"
            ],
            "{env}"
        );
        // The reference's gaps, with their intervals.
        for gap in ["encoder_gap", "cloning_gap", "offline_gap"] {
            let g = &first["decomposition"][gap];
            let (lo, hi) = (g["ci95"][0].as_f64().unwrap(), g["ci95"][1].as_f64().unwrap());
            assert!(
                g["mean"].as_f64().is_some_and(f64::is_finite) && lo <= hi,
                "{env} {gap}: {g}"
            );
        }
        for (algo, a) in first["algos"].as_object().unwrap() {
            for key in ["mean_return", "sem_return", "normalized", "wall_s", "mean_metric"] {
                assert!(a[key].as_f64().is_some_and(f64::is_finite), "{env} {algo}.{key}: {a}");
            }
        }
        assert!(first["expert_return"].as_f64().unwrap() > first["random_return"].as_f64().unwrap());
        for f in [
            "summary.json",
            "summary.md",
            "curves.png",
            "recording.rrd",
            "curves/dagger-seed1.csv",
        ] {
            assert!(dir.join(f).is_file(), "{env}: {f} missing");
        }
        let png = std::fs::read(dir.join("curves.png")).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{env}: not a PNG");
        verify_recording(&dir.join("recording.rrd"));
        let contents = recording::read_back(&dir.join("recording.rrd")).unwrap();
        assert!(contents.has_layout, "{env}: the recording carries its layout");
        // The episodes and the curves, each a recording with its own application (layout).
        // Both of the bench's own: `deconfound-<env>-<variant>` and its `-training`.
        let apps: Vec<String> = contents.application_ids.iter().cloned().collect();
        assert_eq!(apps.len(), 2, "{apps:?}");
        assert!(apps[0].starts_with(&format!("deconfound-{env}-")), "{apps:?}");
        assert_eq!(apps[1], format!("{}-training", apps[0]));
        for (entity, timelines) in &contents.timelines {
            let own = if entity.starts_with("/eval/") {
                "step"
            } else {
                recording::PROGRESS
            };
            if entity.starts_with("/eval/") || entity.starts_with("/train/") {
                assert!(
                    timelines.iter().all(|t| t == own),
                    "{env}: {entity} is on {timelines:?}"
                );
            }
        }
        assert_eq!(
            recording::markdown::check_tables(&contents.texts["/summary"]),
            Ok(()),
            "{env}"
        );
        let entities = contents.entities;
        // Every learner's mean curve, the references, and seed 0 replayed on every shown episode.
        for e in [
            "/train/deconfounded/kl",
            "/train/naive-bc/loss",
            "/train/gail/disc_loss",
            "/train/reference/expert/rollout_return",
            "/eval/episode0/oracle-bc/seed0/scene/robot/capsules",
            "/eval/episode3/deconfounded/seed0/belief/goal_y",
            "/eval/episode3/gail/seed0/distance_to_goal",
        ] {
            let e = if env == "halfcheetah-speed" {
                e.replace("goal_y", "target_speed").replace("distance_to_goal", "speed")
            } else {
                e.to_string()
            };
            assert!(entities.contains(&e), "{env}: {e} not in {entities:?}");
        }

        // Killed mid-bench: a cell and its checkpoint are gone, a half-written temporary file
        // is left behind. The rerun redoes that cell only and reproduces the summary.
        std::fs::remove_file(dir.join("cells/naive-bc-seed1.json")).unwrap();
        std::fs::remove_dir_all(dir.join("cells/naive-bc-seed1")).unwrap();
        let half = common::killed_temporary(&dir.join("cells/naive-bc-seed1.json"));
        std::fs::write(&half, "{ half").unwrap();
        let out2 = succeeds(&args);
        assert!(!half.exists(), "the killed run's temporary file is left");
        let log = String::from_utf8_lossy(&out2.stderr);
        assert!(log.contains("reusing 15 finished cells"), "{log}");
        let second: Value = serde_json::from_slice(&out2.stdout).unwrap();
        for (algo, a) in first["algos"].as_object().unwrap() {
            for key in ["mean_return", "sem_return", "normalized", "mean_metric"] {
                assert_eq!(
                    a[key], second["algos"][algo][key],
                    "{env} {algo}.{key} changed on resume"
                );
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn rollout_records_scenes_for_any_policy() {
    let dir = std::env::temp_dir().join(format!("deconfound-cli-record-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    for (env, policy) in [("ant-goal", "random"), ("halfcheetah-speed", "expert")] {
        let path = dir.join(format!("{env}.rrd"));
        succeeds(&[
            "rollout",
            "--env",
            env,
            "--policy",
            policy,
            "--episodes",
            "2",
            "--horizon",
            "20",
            "--record",
            path.to_str().unwrap(),
            "--json",
        ]);
        verify_recording(&path);
        // Each episode under its own path, with its θ.
        let contents = recording::read_back(&path).unwrap();
        let quantity = if env == "ant-goal" { "distance_to_goal" } else { "speed" };
        for k in 0..2 {
            for e in ["scene/robot/capsules", quantity] {
                let e = format!("/eval/episode{k}/{policy}/{e}");
                assert!(contents.entities.contains(&e), "{e}: {:?}", contents.entities);
            }
        }
        assert_eq!(
            contents.application_ids.len(),
            1,
            "episodes alone: no recording of curves"
        );
    }
    let e = one_line_error(&["review", dir.join("missing.rrd").to_str().unwrap()]);
    assert!(e.contains("missing.rrd"), "{e}");
    std::fs::write(dir.join("bad.rrd"), b"not a recording").unwrap();
    let e = one_line_error(&["review", dir.join("bad.rrd").to_str().unwrap()]);
    assert!(e.contains("bad.rrd"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
