//! `--rerun`: learning curves streamed while a run trains (docs/cli.md): the file decodes
//! with the curves on the bench recording's entity paths, a killed run leaves a readable
//! file, a resumed expert run continues the timeline, and a sink that fails is a warning
//! while training goes on, unchanged.

mod common;

use common::{deconfound, one_line_error, rrd_verify, succeeds};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("deconfound-live-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn smoke_train<'a>(out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "train", "--env", "bandit", "--algo", "naive-bc", "--preset", "smoke", "--out", out,
    ];
    args.extend_from_slice(extra);
    args
}

/// Waits for `child` at most `limit`; a run still going then is killed and reported hung.
fn finishes_within(mut child: Child, limit: Duration) -> std::process::Output {
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > limit {
            let _ = child.kill();
            panic!("still running after {limit:?}: training hung on its sink");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    child.wait_with_output().unwrap()
}

fn spawn(args: &[&str]) -> Child {
    spawn_with_path(args, None)
}

/// Starts the binary (with `PATH` set to `path` when given).
fn spawn_with_path(args: &[&str], path: Option<&str>) -> Child {
    let mut command = Command::new(env!("CARGO_BIN_EXE_deconfound"));
    if let Some(path) = path {
        command.env("PATH", path);
    }
    command
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn a_streamed_train_decodes_with_its_curve_and_trains_the_same_weights() {
    let dir = temp("train");
    let (plain, streamed) = (dir.join("plain"), dir.join("streamed"));
    let file = dir.join("live.rrd");
    succeeds(&smoke_train(plain.to_str().unwrap(), &[]));
    let sink = format!("save:{}", file.display());
    succeeds(&smoke_train(streamed.to_str().unwrap(), &["--rerun", &sink]));
    let weights = |d: &Path| std::fs::read(d.join("imitator.safetensors")).unwrap();
    assert_eq!(
        weights(&plain),
        weights(&streamed),
        "streaming changed what was trained"
    );
    rrd_verify(&file);
    let contents = recording::read_back(&file).unwrap();
    for value in ["loss", "wall_s", "grad_steps_per_s", "eval_return", "eval_metric"] {
        let entity = format!("/train/naive-bc/seed0/{value}");
        assert!(contents.entities.contains(&entity), "{entity}: {:?}", contents.entities);
    }
    assert!(contents.has_layout);
    // The curve's 20 rows, every one streamed.
    assert_eq!(contents.iterations.get("/train/naive-bc/seed0/loss"), Some(&(0, 19)));
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_streamed_bench_logs_what_its_recording_logs_and_a_resumed_one_its_reused_cells() {
    let dir = temp("bench");
    let out = dir.join("b");
    let (first, second) = (dir.join("first.rrd"), dir.join("second.rrd"));
    for file in [&first, &second] {
        let sink = format!("save:{}", file.display());
        succeeds(&[
            "bench",
            "--env",
            "bandit",
            "--algos",
            "naive-bc,dagger",
            "--seeds",
            "1",
            "--preset",
            "smoke",
            "--out",
            out.to_str().unwrap(),
            "--rerun",
            &sink,
        ]);
    }
    // Each learner's values: `/train/<learner>/seed<S>/<value>` live, `/train/<learner>/<value>`
    // (the mean over seeds) in the bench's own recording.
    let learner_values = |f: &Path| -> std::collections::BTreeSet<(String, String)> {
        let contents = recording::read_back(f).unwrap();
        contents
            .entities
            .into_iter()
            .filter_map(|e| {
                let parts: Vec<&str> = e.strip_prefix("/train/")?.split('/').collect();
                match parts.as_slice() {
                    ["reference", ..] => None,
                    [learner, _, value] | [learner, value] => Some((learner.to_string(), value.to_string())),
                    _ => None,
                }
            })
            .collect()
    };
    let final_one = learner_values(&out.join("recording.rrd"));
    assert!(
        final_one.contains(&("dagger".to_string(), "rollout_return".to_string())),
        "{final_one:?}"
    );
    // Trained (first) or reused (second), the live recording holds every curve the final one does.
    for file in [&first, &second] {
        rrd_verify(file);
        let live = learner_values(file);
        let missing: Vec<_> = final_one.iter().filter(|e| !live.contains(e)).collect();
        assert!(missing.is_empty(), "{} lacks {missing:?}", file.display());
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_killed_expert_run_leaves_a_recording_that_decodes_up_to_its_last_flush() {
    let dir = temp("killed");
    let file = dir.join("live.rrd");
    let sink = format!("save:{}", file.display());
    let out = dir.join("expert");
    let mut child = spawn(&[
        "expert",
        "train",
        "--env",
        "halfcheetah-speed",
        "--steps",
        "100000000",
        "--horizon",
        "50",
        "--out",
        out.to_str().unwrap(),
        "--rerun",
        &sink,
    ]);
    // Killed once a flush holds some of its iterations (flushes come every 2 s).
    let start = Instant::now();
    let iterations = loop {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no iteration streamed in 60 s"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before it was killed"
        );
        let streamed = recording::read_back(&file)
            .ok()
            .and_then(|c| c.iterations.get("/train/expert/seed0/mean_return").copied());
        if let Some(range) = streamed {
            break range;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let contents = recording::read_back(&file).unwrap();
    let after = contents.iterations["/train/expert/seed0/mean_return"];
    assert!(after.1 >= iterations.1, "{after:?} before {iterations:?}");
    for value in ["env_steps_per_s", "wall_s", "approx_kl", "lr"] {
        assert!(
            contents.entities.contains(&format!("/train/expert/seed0/{value}")),
            "{value}"
        );
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_resumed_expert_run_streams_a_new_recording_from_the_checkpoints_iteration() {
    let dir = temp("resume");
    let out = dir.join("expert");
    let (first, second) = (dir.join("first.rrd"), dir.join("second.rrd"));
    let run = |file: &Path, extra: &[&str]| {
        let sink = format!("save:{}", file.display());
        let mut args = vec![
            "expert",
            "train",
            "--env",
            "halfcheetah-speed",
            "--steps",
            "4096",
            "--horizon",
            "50",
            "--eval-episodes",
            "0",
            "--out",
            out.to_str().unwrap(),
            "--rerun",
            &sink,
        ];
        args.extend_from_slice(extra);
        deconfound(&args)
    };
    // Stopped after two iterations, leaving its checkpoint (and a non-zero exit).
    let stopped = run(&first, &["--max-iterations", "2", "--checkpoint-every", "1"]);
    assert!(!stopped.status.success());
    let resumed = run(&second, &[]);
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    let range = |f: &Path| recording::read_back(f).unwrap().iterations["/train/expert/seed0/mean_return"];
    let (before, after) = (range(&first), range(&second));
    assert_eq!(after.0, before.1 + 1, "first {before:?}, resumed {after:?}");
    assert!(after.1 > after.0);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_viewer_that_is_not_there_or_an_unwritable_file_is_one_warning_and_training_goes_on() {
    let dir = temp("gone");
    std::fs::write(dir.join("a-file"), b"").unwrap();
    let under_a_file = format!("save:{}/a-file/live.rrd", dir.display());
    // Nothing listens on port 1; `spawn` with no viewer on PATH; a folder that is a file.
    let cases = [
        ("connect:127.0.0.1:1", None),
        ("spawn", Some("/nonexistent")),
        (under_a_file.as_str(), None),
    ];
    for (i, (sink, path)) in cases.into_iter().enumerate() {
        let out = dir.join(format!("run{i}"));
        let output = finishes_within(
            spawn_with_path(&smoke_train(out.to_str().unwrap(), &["--rerun", sink]), path),
            Duration::from_secs(90),
        );
        let err = String::from_utf8_lossy(&output.stderr);
        assert!(output.status.success(), "{sink}: {err}");
        let warnings: Vec<&str> = err.lines().filter(|l| l.starts_with("warning: ")).collect();
        assert_eq!(warnings.len(), 1, "{sink}: {err}");
        assert!(warnings[0].starts_with("warning: rerun: "), "{sink}: {err}");
        assert!(out.join("imitator.safetensors").exists(), "{sink}: training stopped");
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_sink_that_is_not_one_is_a_one_line_error_and_a_file_that_is_not_a_recording_is_kept() {
    let dir = temp("bad");
    let out = dir.join("run");
    for bad in ["view", "save:run.csv", "connect:nohost"] {
        let err = one_line_error(&smoke_train(out.to_str().unwrap(), &["--rerun", bad]));
        assert!(err.contains("--rerun"), "{err}");
    }
    let bench = dir.join("b");
    let own = format!("save:{}/recording.rrd", bench.display());
    let err = one_line_error(&[
        "bench",
        "--env",
        "bandit",
        "--preset",
        "smoke",
        "--out",
        bench.to_str().unwrap(),
        "--rerun",
        &own,
    ]);
    assert!(err.contains("save the live one elsewhere"), "{err}");
    let notes = dir.join("notes.rrd");
    std::fs::write(&notes, b"my notes").unwrap();
    let sink = format!("save:{}", notes.display());
    let output = succeeds(&smoke_train(out.to_str().unwrap(), &["--rerun", &sink]));
    assert!(String::from_utf8_lossy(&output.stderr).contains("warning: rerun: "));
    assert_eq!(std::fs::read(&notes).unwrap(), b"my notes");
    let _ = std::fs::remove_dir_all(dir);
}
