//! What docs/reliability.md promises, each promise shown failing-safe: full disks, special
//! files, locks, foreign or partial results folders, damaged files, absurd sizes.

mod common;

use common::{deconfound, json, one_line_error, succeeds};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("deconfound-rel-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Every file under `dir` whose name marks it temporary.
fn temporaries(dir: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        if path.is_dir() {
            found.extend(temporaries(&path));
        } else if entry.file_name().to_string_lossy().contains(".tmp") {
            found.push(path);
        }
    }
    found
}

fn smoke_bench<'a>(out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec!["bench", "--env", "bandit", "--preset", "smoke", "--out", out];
    args.extend_from_slice(extra);
    args
}

#[test]
fn a_second_run_on_one_folder_is_refused_and_a_killed_runs_lock_is_taken_over() {
    let dir = temp("lock");
    let out = dir.to_str().unwrap();
    let mut first = Command::new(env!("CARGO_BIN_EXE_deconfound"))
        .args(smoke_bench(out, &["--seeds", "200"]))
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let lock = dir.join(".deconfound.lock");
    let start = std::time::Instant::now();
    while !lock.exists() {
        assert!(start.elapsed().as_secs() < 60, "the first bench never took its folder");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    for args in [
        smoke_bench(out, &["--seeds", "1"]),
        vec![
            "train", "--env", "bandit", "--algo", "naive-bc", "--preset", "smoke", "--out", out,
        ],
    ] {
        let e = one_line_error(&args);
        assert!(e.contains(&format!("in use by process {}", first.id())), "{e}");
    }
    // Killed: its lock and possibly a temporary file stay behind, and are taken over.
    first.kill().unwrap();
    first.wait().unwrap();
    assert!(lock.exists());
    succeeds(&smoke_bench(out, &["--seeds", "1", "--subset"]));
    assert!(!lock.exists(), "the lock is released at the end");
    assert_eq!(temporaries(&dir), Vec::<PathBuf>::new());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bench_never_shrinks_or_mixes_a_results_folder() {
    let dir = temp("mix");
    let out = dir.to_str().unwrap();
    let full = json(&smoke_bench(out, &["--seeds", "2", "--json"]));
    // A subset would replace the fuller summary: refused unless asked for.
    let e = one_line_error(&smoke_bench(out, &["--seeds", "1", "--algos", "naive-bc"]));
    assert!(
        e.contains("leaves out") && e.contains("naive-bc/1") && e.contains("--subset"),
        "{e}"
    );
    let summary =
        |d: &Path| -> Value { serde_json::from_slice(&std::fs::read(d.join("summary.json")).unwrap()).unwrap() };
    assert_eq!(
        summary(&dir)["algos"],
        full["algos"],
        "the refused bench left the summary alone"
    );
    let subset = json(&smoke_bench(
        out,
        &["--seeds", "1", "--algos", "naive-bc", "--subset", "--json"],
    ));
    assert_eq!(subset["algos"].as_object().unwrap().len(), 1);

    let cell = dir.join("cells/naive-bc-seed1.json");
    let original = std::fs::read_to_string(&cell).unwrap();
    let args = smoke_bench(out, &["--seeds", "2"]);
    // A cell of another env.
    std::fs::write(&cell, original.replace("\"env\": \"bandit\"", "\"env\": \"ant-goal\"")).unwrap();
    let e = one_line_error(&args);
    assert!(e.contains("naive-bc-seed1.json") && e.contains("env ant-goal"), "{e}");
    // A cell whose checkpoint is another seed's.
    std::fs::write(&cell, &original).unwrap();
    std::fs::copy(
        dir.join("cells/naive-bc-seed0/imitator.json"),
        dir.join("cells/naive-bc-seed1/imitator.json"),
    )
    .unwrap();
    let e = one_line_error(&args);
    assert!(e.contains("naive-bc-seed1.json") && e.contains("disagree"), "{e}");
    // A cell trained with another expert.
    std::fs::write(
        &cell,
        original.replace("\"commit\"", "\"expert\": \"/elsewhere\", \"commit\""),
    )
    .unwrap();
    let e = one_line_error(&args);
    assert!(e.contains("/elsewhere"), "{e}");
    // A budget file asking for a billion demonstrations.
    let mut budget = full["budget"].clone();
    budget["demos"] = 1_000_000_000u64.into();
    let file = dir.join("budget.json");
    std::fs::write(&file, budget.to_string()).unwrap();
    let e = one_line_error(&[
        "train",
        "--env",
        "bandit",
        "--algo",
        "naive-bc",
        "--budget",
        file.to_str().unwrap(),
    ]);
    assert!(e.contains("at most"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn train_keeps_an_existing_imitator_unless_told_to_replace_it() {
    let dir = temp("overwrite");
    let out = dir.to_str().unwrap();
    let train = |extra: &[&str]| {
        let mut args = vec![
            "train", "--env", "bandit", "--algo", "naive-bc", "--preset", "smoke", "--out", out,
        ];
        args.extend_from_slice(extra);
        deconfound(&args)
    };
    assert!(train(&[]).status.success());
    let before = std::fs::read(dir.join("imitator.safetensors")).unwrap();
    let e = String::from_utf8_lossy(&train(&["--seed", "1"]).stderr).to_string();
    assert!(
        e.contains("already holds a trained imitator") && e.contains("--overwrite"),
        "{e}"
    );
    assert_eq!(std::fs::read(dir.join("imitator.safetensors")).unwrap(), before);
    assert!(train(&["--seed", "1", "--overwrite"]).status.success());
    assert_ne!(std::fs::read(dir.join("imitator.safetensors")).unwrap(), before);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Overwrites the first value of the first tensor of a safetensors file with a NaN.
fn poison_first_weight(path: &Path) {
    let mut bytes = std::fs::read(path).unwrap();
    let header = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let meta: Value = serde_json::from_slice(&bytes[8..8 + header]).unwrap();
    let (_, first) = meta
        .as_object()
        .unwrap()
        .iter()
        .find(|(k, v)| *k != "__metadata__" && v["dtype"] == "F32")
        .unwrap();
    let offset = 8 + header + first["data_offsets"][0].as_u64().unwrap() as usize;
    bytes[offset..offset + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn nan_weights_and_impossible_normalisers_are_named_at_load() {
    let dir = temp("nan");
    let imitator = dir.join("imitator");
    succeeds(&[
        "train",
        "--env",
        "ant-goal",
        "--algo",
        "naive-bc",
        "--preset",
        "smoke",
        "--out",
        imitator.to_str().unwrap(),
    ]);
    let rollout = [
        "rollout",
        "--env",
        "ant-goal",
        "--episodes",
        "1",
        "--policy",
        imitator.to_str().unwrap(),
    ];
    let json_path = imitator.join("imitator.json");
    let original = std::fs::read_to_string(&json_path).unwrap();
    let mut meta: Value = serde_json::from_str(&original).unwrap();
    meta["obs_norm"]["var"][0] = (-1.0).into();
    std::fs::write(&json_path, meta.to_string()).unwrap();
    let e = one_line_error(&rollout);
    assert!(e.contains("imitator.json") && e.contains("variance"), "{e}");
    std::fs::write(&json_path, &original).unwrap();
    poison_first_weight(&imitator.join("imitator.safetensors"));
    let e = one_line_error(&rollout);
    assert!(e.contains("imitator.safetensors") && e.contains("NaN"), "{e}");

    // The same for an expert folder.
    let expert = dir.join("expert");
    std::fs::create_dir_all(&expert).unwrap();
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("experts/halfcheetah-speed");
    for f in ["expert.json", "expert.safetensors"] {
        std::fs::copy(shipped.join(f), expert.join(f)).unwrap();
    }
    let eval = [
        "expert",
        "eval",
        "--env",
        "halfcheetah-speed",
        "--episodes",
        "1",
        "--dir",
        expert.to_str().unwrap(),
    ];
    let original = std::fs::read_to_string(expert.join("expert.json")).unwrap();
    let mut meta: Value = serde_json::from_str(&original).unwrap();
    meta["obs_norm"]["clip"] = 0.0.into();
    std::fs::write(expert.join("expert.json"), meta.to_string()).unwrap();
    let e = one_line_error(&eval);
    assert!(e.contains("expert.json") && e.contains("clip"), "{e}");
    std::fs::write(expert.join("expert.json"), &original).unwrap();
    poison_first_weight(&expert.join("expert.safetensors"));
    let e = one_line_error(&eval);
    assert!(e.contains("expert.safetensors") && e.contains("NaN"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn absurd_sizes_and_missing_arguments_are_one_line_errors() {
    let huge = u64::MAX.to_string();
    for (args, says) in [
        (vec!["rollout", "--env", "ant-goal", "--horizon", "100000000"], "limit"),
        (
            vec![
                "expert",
                "train",
                "--env",
                "ant-goal",
                "--horizon",
                "100000000",
                "--out",
                "/tmp/deconfound-never",
            ],
            "limit",
        ),
        (vec!["bench", "--env", "bandit", "--seeds", &huge], "--seeds"),
        (vec!["rollout", "--env", "bandit", "--episodes", &huge], "--episodes"),
        (
            vec!["expert", "eval", "--env", "ant-goal", "--episodes", &huge],
            "--episodes",
        ),
        (vec!["train", "--algo", "naive-bc"], "--env"),
    ] {
        let e = one_line_error(&args);
        assert!(e.contains(says), "{args:?}: {e}");
    }
    assert!(!Path::new("/tmp/deconfound-never/checkpoint.safetensors").exists());
}

#[test]
fn an_output_folder_that_is_not_utf8_works() {
    use std::os::unix::ffi::OsStrExt;
    let dir = temp("utf8");
    let out = dir.join(std::ffi::OsStr::from_bytes(b"results-\xff"));
    let run = Command::new(env!("CARGO_BIN_EXE_deconfound"))
        .args(["bench", "--env", "bandit", "--preset", "smoke", "--seeds", "1", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let summary: Value = serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert!(summary["command"].as_str().unwrap().contains("results-\u{fffd}"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn review_says_a_truncated_or_damaged_recording_is_damaged() {
    let dir = temp("review");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("r.rrd");
    succeeds(&[
        "rollout",
        "--env",
        "ant-goal",
        "--episodes",
        "1",
        "--horizon",
        "10",
        "--record",
        path.to_str().unwrap(),
    ]);
    let whole = std::fs::read(&path).unwrap();
    assert!(recording::read_back(&path).is_ok());
    let damaged = dir.join("damaged.rrd");
    let review = || one_line_error(&["review", damaged.to_str().unwrap()]);
    for cut in [whole.len() - 1, whole.len() / 2, 40] {
        std::fs::write(&damaged, &whole[..cut]).unwrap();
        let e = review();
        assert!(e.contains("damaged.rrd") && e.contains("damaged"), "cut at {cut}: {e}");
    }
    // Bit flips all over the body: each is an error that says so, never a panic.
    for at in (100..whole.len() - 100).step_by(whole.len() / 23) {
        let mut flipped = whole.clone();
        flipped[at] ^= 0x5a;
        std::fs::write(&damaged, &flipped).unwrap();
        // No viewer on the PATH: a flip the decoder cannot see ends at "install the viewer".
        let run = Command::new(env!("CARGO_BIN_EXE_deconfound"))
            .args(["review", damaged.to_str().unwrap()])
            .env("PATH", &dir)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(
            !err.contains("internal error") && !err.contains("panicked"),
            "flip at {at}: {err}"
        );
    }
    std::fs::write(&damaged, b"not a recording").unwrap();
    assert!(review().contains("not a rerun recording"));
    // The bandit has no scene; its recording holds the arms pulled.
    succeeds(&[
        "rollout",
        "--env",
        "bandit",
        "--episodes",
        "1",
        "--record",
        path.to_str().unwrap(),
    ]);
    let entities = recording::read_back(&path).unwrap().entities;
    assert!(
        entities.contains("/eval/seed0/arm") && entities.contains("/eval/seed0/best_arm"),
        "{entities:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Runs `args` with a tmpfs of `size` mounted at a fresh folder (in a private mount
/// namespace, so no root is needed): (exit code, stderr, the files left in the folder).
fn on_a_full_disk(size: &str, args: &[&str]) -> (i32, String, String) {
    let dir = std::env::temp_dir().join(format!("deconfound-cli-full-{}-{size}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let d = dir.display();
    let quoted: Vec<String> = args
        .iter()
        .map(|a| format!("'{}'", a.replace("{dir}", &d.to_string())))
        .collect();
    let script = format!(
        "mount -t tmpfs -o size={size} none {d} || exit 200; timeout 60 '{}' {}; echo \"exit $?\"; ls -AR {d}",
        env!("CARGO_BIN_EXE_deconfound"),
        quoted.join(" ")
    );
    let out = Command::new("unshare")
        .args(["-r", "-m", "sh", "-c", &script])
        .output()
        .expect("unshare runs");
    assert_ne!(
        out.status.code(),
        Some(200),
        "cannot mount a tmpfs: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let code = stdout
        .lines()
        .find_map(|l| l.strip_prefix("exit "))
        .and_then(|c| c.trim().parse().ok())
        .unwrap_or(-1);
    let left = stdout
        .lines()
        .skip_while(|l| !l.starts_with("exit "))
        .skip(1)
        .collect::<Vec<_>>()
        .join(" ");
    let _ = std::fs::remove_dir_all(&dir);
    (code, String::from_utf8_lossy(&out.stderr).to_string(), left)
}

#[test]
fn a_full_disk_is_a_one_line_error_and_leaves_no_temporary_file() {
    for (size, args) in [
        (
            "100k",
            vec![
                "rollout",
                "--env",
                "ant-goal",
                "--episodes",
                "2",
                "--record",
                "{dir}/r.rrd",
            ],
        ),
        (
            "700k",
            vec![
                "bench", "--env", "bandit", "--preset", "smoke", "--seeds", "1", "--out", "{dir}/b",
            ],
        ),
    ] {
        let (code, err, left) = on_a_full_disk(size, &args);
        assert_ne!(code, 124, "{args:?} hung on a full disk");
        assert!(code != 0 && code != -1, "{args:?}: exit {code}");
        // Progress lines may come first; the failure itself is one line, the last.
        let errors: Vec<&str> = err
            .lines()
            .filter(|l| !l.starts_with("training ") && !l.starts_with("finished "))
            .collect();
        assert_eq!(errors.len(), 1, "{args:?}: {err}");
        assert!(
            errors[0].starts_with("error: ") && errors[0].contains("No space left"),
            "{args:?}: {err}"
        );
        assert!(!left.contains(".tmp"), "{args:?} left temporary files: {left}");
    }
}

#[test]
fn a_full_disk_under_a_live_recording_is_one_warning_and_training_goes_on() {
    let out = temp("live-full");
    let out = out.to_str().unwrap();
    let args = [
        "train",
        "--env",
        "bandit",
        "--algo",
        "naive-bc",
        "--preset",
        "smoke",
        "--out",
        out,
        "--rerun",
        "save:{dir}/live.rrd",
    ];
    let (code, err, left) = on_a_full_disk("8k", &args);
    assert_eq!(code, 0, "{err}");
    let warnings: Vec<&str> = err.lines().filter(|l| l.starts_with("warning: ")).collect();
    assert_eq!(warnings.len(), 1, "{err}");
    assert!(
        warnings[0].starts_with("warning: rerun: ") && warnings[0].contains("No space left"),
        "{err}"
    );
    assert!(!left.contains(".tmp"), "temporary files left: {left}");
    assert!(Path::new(out).join("imitator.safetensors").exists());
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn outputs_never_replace_devices_links_or_folders() {
    let dir = std::env::temp_dir().join(format!("deconfound-cli-special-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("a-folder.rrd")).unwrap();
    std::fs::write(dir.join("target.rrd"), b"kept").unwrap();
    std::os::unix::fs::symlink(dir.join("target.rrd"), dir.join("link.rrd")).unwrap();
    for path in [
        "/dev/null".to_string(),
        dir.join("a-folder.rrd").display().to_string(),
        dir.join("link.rrd").display().to_string(),
    ] {
        let e = one_line_error(&["rollout", "--env", "bandit", "--episodes", "1", "--record", &path]);
        assert!(e.contains("not a regular file"), "{e}");
    }
    use std::os::unix::fs::FileTypeExt;
    assert!(std::fs::metadata("/dev/null").unwrap().file_type().is_char_device());
    assert_eq!(std::fs::read(dir.join("target.rrd")).unwrap(), b"kept");
    assert!(dir.join("a-folder.rrd").is_dir());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn training_is_the_same_on_one_thread_and_on_several() {
    let dir = temp("threads");
    let weights: Vec<Vec<u8>> = ["1", "3"]
        .iter()
        .map(|threads| {
            let out = dir.join(threads);
            let run = Command::new(env!("CARGO_BIN_EXE_deconfound"))
                .args([
                    "train",
                    "--env",
                    "ant-goal",
                    "--algo",
                    "deconfounded",
                    "--preset",
                    "smoke",
                    "--out",
                ])
                .arg(&out)
                .env("RAYON_NUM_THREADS", threads)
                .output()
                .unwrap();
            assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
            std::fs::read(out.join("imitator.safetensors")).unwrap()
        })
        .collect();
    assert!(weights[0] == weights[1], "the weights depend on the thread count");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_shipped_experts_travel_with_the_binary_and_training_never_touches_them() {
    let dir = temp("travel");
    std::fs::create_dir_all(&dir).unwrap();
    let binary = dir.join("dc");
    std::fs::copy(env!("CARGO_BIN_EXE_deconfound"), &binary).unwrap();
    let run = |args: &[&str]| Command::new(&binary).args(args).current_dir(&dir).output().unwrap();
    let eval = run(&[
        "expert",
        "eval",
        "--env",
        "halfcheetah-speed",
        "--episodes",
        "1",
        "--json",
    ]);
    assert!(eval.status.success(), "{}", String::from_utf8_lossy(&eval.stderr));
    let v: Value = serde_json::from_slice(&eval.stdout).unwrap();
    assert_eq!(v["expert_dir"], "shipped");
    // Training without --out goes to runs/experts/<env> under the working folder.
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("experts/halfcheetah-speed/expert.safetensors");
    let before = std::fs::read(&shipped).unwrap();
    let train = run(&[
        "expert",
        "train",
        "--env",
        "halfcheetah-speed",
        "--steps",
        "640",
        "--horizon",
        "20",
        "--max-iterations",
        "1",
    ]);
    assert!(String::from_utf8_lossy(&train.stderr).contains("stopped after 1 iterations"));
    assert!(dir
        .join("runs/experts/halfcheetah-speed/checkpoint.safetensors")
        .is_file());
    assert_eq!(std::fs::read(&shipped).unwrap(), before);
    let _ = std::fs::remove_dir_all(&dir);
}
