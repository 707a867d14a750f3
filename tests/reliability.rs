//! What docs/reliability.md promises, each promise shown failing-safe: full disks, special
//! files, locks, foreign or partial results folders, damaged files, absurd sizes.

mod common;

use agents::records::lock::FolderLock;
use common::{deconfound, json, one_line_error, succeeds};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("deconfound-rel-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// How every temporary file's name starts (`agents::records::temporary`).
const TEMPORARY: &str = ".deconfound-tmp-";

/// Every file under `dir` whose name marks it temporary.
fn temporaries(dir: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        if path.is_dir() {
            found.extend(temporaries(&path));
        } else if entry.file_name().to_string_lossy().starts_with(TEMPORARY) {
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
fn a_second_run_on_one_folder_is_refused_and_a_killed_runs_folder_is_free() {
    let dir = temp("lock");
    let out = dir.to_str().unwrap();
    let mut first = Command::new(env!("CARGO_BIN_EXE_deconfound"))
        .args(smoke_bench(out, &["--seeds", "200"]))
        .stderr(std::process::Stdio::null())
        .spawn()
        .map(common::Running)
        .unwrap();
    let lock = dir.join(".deconfound.lock");
    wait_for_lock(&dir, &mut first.0);
    // The plan is written just after the lock is taken.
    let start = std::time::Instant::now();
    while !dir.join("plan.json").exists() {
        assert!(start.elapsed().as_secs() < 60, "the bench never wrote its plan");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let e = one_line_error(&smoke_bench(out, &["--seeds", "1"]));
    assert!(e.contains(&format!("in use by process {}", first.0.id())), "{e}");
    // collect names the running bench rather than advising to rerun it.
    let e = one_line_error(&["collect", "--out", out]);
    assert!(e.contains("a bench is training them now"), "{e}");
    // A train into a bench's folder is refused whether the bench runs or not.
    let e = one_line_error(&[
        "train", "--env", "bandit", "--algo", "naive-bc", "--preset", "smoke", "--out", out,
    ]);
    assert!(e.contains("the bench writes alone"), "{e}");
    // Killed: its lock file and possibly a temporary file stay behind; the kernel has
    // released the lock, and the next run removes the temporary file.
    drop(first);
    assert!(lock.exists() && !FolderLock::is_held(&dir));
    succeeds(&smoke_bench(out, &["--seeds", "1", "--subset"]));
    assert!(!FolderLock::is_held(&dir), "the lock is released at the end");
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
    // A cell whose checkpoint's record is another seed's: it does not fit the weights.
    std::fs::write(&cell, &original).unwrap();
    let copy = |name: &str| {
        std::fs::copy(
            dir.join("cells/naive-bc-seed0").join(name),
            dir.join("cells/naive-bc-seed1").join(name),
        )
        .unwrap()
    };
    copy("imitator.json");
    let e = one_line_error(&args);
    assert!(e.contains("naive-bc-seed1.json") && e.contains("SHA-256"), "{e}");
    // A cell whose whole checkpoint is another seed's.
    copy("imitator.safetensors");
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
    assert!(e.contains("`demos` is 1000000000"), "{e}");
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
        e.contains("already holds imitator.json, curve.csv, eval.json") && e.contains("--overwrite"),
        "{e}"
    );
    assert_eq!(std::fs::read(dir.join("imitator.safetensors")).unwrap(), before);
    assert!(train(&["--seed", "1", "--overwrite"]).status.success());
    assert_ne!(std::fs::read(dir.join("imitator.safetensors")).unwrap(), before);
    let _ = std::fs::remove_dir_all(&dir);
}

/// An expert trained in a second or two: two iterations of 16 envs × 20 steps.
const TINY_EXPERT: [&str; 8] = [
    "expert",
    "train",
    "--env",
    "halfcheetah-speed",
    "--steps",
    "640",
    "--horizon",
    "20",
];

/// Overwrites the first value of the first tensor of a safetensors file with a NaN.
fn poison_first_weight(path: &Path) {
    set_first_weight(path, f32::NAN);
}

/// Overwrites the first value of the first tensor of a safetensors file.
fn set_first_weight(path: &Path, value: f32) {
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
    bytes[offset..offset + 4].copy_from_slice(&value.to_le_bytes());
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
    meta.as_object_mut().unwrap().remove("obs_norm");
    std::fs::write(&json_path, meta.to_string()).unwrap();
    let e = one_line_error(&rollout);
    assert!(e.contains("imitator.json") && e.contains("obs_norm"), "{e}");
    // A key this version does not know, at the top or inside the budget.
    let mut typo: Value = serde_json::from_str(&original).unwrap();
    typo["sede"] = 3.into();
    std::fs::write(&json_path, typo.to_string()).unwrap();
    let e = one_line_error(&rollout);
    assert!(e.contains("imitator.json") && e.contains("unknown key `sede`"), "{e}");
    let mut typo: Value = serde_json::from_str(&original).unwrap();
    typo["budget"]["demoss"] = 3.into();
    std::fs::write(&json_path, typo.to_string()).unwrap();
    let e = one_line_error(&rollout);
    assert!(e.contains("unknown key `budget.demoss`"), "{e}");
    std::fs::write(&json_path, &original).unwrap();
    // Weights without their metadata: a run that did not finish.
    std::fs::remove_file(&json_path).unwrap();
    let e = one_line_error(&rollout);
    assert!(e.contains("without imitator.json") && e.contains("--overwrite"), "{e}");
    std::fs::write(&json_path, &original).unwrap();
    // Weights that load but are not the ones written with this record.
    let weights = imitator.join("imitator.safetensors");
    let written = std::fs::read(&weights).unwrap();
    set_first_weight(&weights, 0.123);
    let e = one_line_error(&rollout);
    assert!(
        e.contains("imitator.safetensors is not the file written") && e.contains("SHA-256"),
        "{e}"
    );
    std::fs::write(&weights, &written).unwrap();
    poison_first_weight(&weights);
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
    let mut typo: Value = serde_json::from_str(&original).unwrap();
    typo["config"]["lrr"] = 0.1.into();
    std::fs::write(expert.join("expert.json"), typo.to_string()).unwrap();
    let e = one_line_error(&eval);
    assert!(
        e.contains("expert.json") && e.contains("unknown key `config.lrr`"),
        "{e}"
    );

    // An expert trained now records its weights' SHA-256, and weights that differ are refused.
    let trained = dir.join("trained");
    succeeds(
        &[
            &TINY_EXPERT[..],
            &["--eval-episodes", "1", "--out", trained.to_str().unwrap()],
        ]
        .concat(),
    );
    let eval = [
        "expert",
        "eval",
        "--env",
        "halfcheetah-speed",
        "--episodes",
        "1",
        "--dir",
        trained.to_str().unwrap(),
    ];
    succeeds(&eval);
    set_first_weight(&trained.join("expert.safetensors"), 0.123);
    let e = one_line_error(&eval);
    assert!(
        e.contains("expert.safetensors is not the file written") && e.contains("SHA-256"),
        "{e}"
    );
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
        entities.contains("/eval/episode0/random/best_arm_rate") && entities.contains("/eval/episode0/theta/best_arm"),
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
        assert!(!left.contains(TEMPORARY), "{args:?} left temporary files: {left}");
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
    assert!(!left.contains(TEMPORARY), "temporary files left: {left}");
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
    // train, with --overwrite, refuses an output name held by a folder before it trains.
    let out = dir.join("train");
    std::fs::create_dir_all(out.join("eval.json")).unwrap();
    let start = std::time::Instant::now();
    let e = one_line_error(&[
        "train",
        "--env",
        "halfcheetah-speed",
        "--algo",
        "naive-bc",
        "--preset",
        "smoke",
        "--overwrite",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(e.contains("eval.json") && e.contains("not a regular file"), "{e}");
    assert!(!out.join("imitator.safetensors").exists(), "it trained first");
    assert!(start.elapsed() < std::time::Duration::from_secs(10));
    // An expert whose expert.json is a folder is called that, not "no expert here".
    let expert = dir.join("expert");
    std::fs::create_dir_all(expert.join("expert.json")).unwrap();
    let e = one_line_error(&[
        "rollout",
        "--env",
        "halfcheetah-speed",
        "--episodes",
        "1",
        "--policy",
        expert.to_str().unwrap(),
    ]);
    assert!(e.contains("not a regular file") && !e.contains("no expert here"), "{e}");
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
    let train = run(&[&TINY_EXPERT[..], &["--max-iterations", "1"]].concat());
    assert!(String::from_utf8_lossy(&train.stderr).contains("stopped after 1 iterations"));
    assert!(dir
        .join("runs/experts/halfcheetah-speed/checkpoint.safetensors")
        .is_file());
    assert_eq!(std::fs::read(&shipped).unwrap(), before);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A user's files that an older rule took for temporary files (`.tmp<digits>` anywhere in
/// the name, anywhere below --out), and a name a writer probe once used.
const USERS_FILES: [&str; 4] = ["draft.tmp3.tex", "backup.tmp1", "x.tmp1", ".write-test"];

fn plant_users_files(dir: &Path) {
    for f in USERS_FILES {
        let path = dir.join(f);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, b"the user's").unwrap();
    }
    std::fs::create_dir_all(dir.join(".git/objects")).unwrap();
    std::fs::write(dir.join(".git/objects/pack.tmp42"), b"the user's").unwrap();
}

fn assert_users_files_kept(dir: &Path, after: &str) {
    let in_cells = ["cells/x.tmp1", "cells/naive-bc-seed0/x.tmp1"];
    let in_cells = in_cells.iter().filter(|f| dir.join(f).exists());
    for f in USERS_FILES.iter().chain(&[".git/objects/pack.tmp42"]).chain(in_cells) {
        assert_eq!(
            std::fs::read(dir.join(f)).ok().as_deref(),
            Some(&b"the user's"[..]),
            "{after} removed or replaced {f}"
        );
    }
}

/// Waits until a process holds `dir` (the process that takes it has started its work).
fn wait_for_lock(dir: &Path, child: &mut std::process::Child) {
    let start = std::time::Instant::now();
    // Held, and the holder has written its name into the lock file.
    let named = || std::fs::metadata(dir.join(".deconfound.lock")).is_ok_and(|m| m.len() > 0);
    while !(FolderLock::is_held(dir) && named()) {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the holder ended before it took {}",
            dir.display()
        );
        assert!(start.elapsed().as_secs() < 60, "{} was never taken", dir.display());
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

#[test]
fn a_users_files_under_an_output_folder_survive_every_command() {
    let dir = temp("users");
    let out = dir.to_str().unwrap();
    plant_users_files(&dir);
    succeeds(&smoke_bench(out, &["--seeds", "1", "--algos", "naive-bc"]));
    assert_users_files_kept(&dir, "bench");
    for f in ["cells/x.tmp1", "cells/naive-bc-seed0/x.tmp1"] {
        std::fs::write(dir.join(f), b"the user's").unwrap();
    }
    succeeds(&["collect", "--out", out]);
    assert_users_files_kept(&dir, "collect");
    // Killed while it trains, then resumed.
    let mut first = Command::new(env!("CARGO_BIN_EXE_deconfound"))
        .args(smoke_bench(out, &["--seeds", "200", "--algos", "naive-bc"]))
        .stderr(std::process::Stdio::null())
        .spawn()
        .map(common::Running)
        .unwrap();
    wait_for_lock(&dir, &mut first.0);
    std::thread::sleep(std::time::Duration::from_millis(300));
    drop(first);
    succeeds(&smoke_bench(out, &["--seeds", "1", "--algos", "naive-bc", "--subset"]));
    assert_users_files_kept(&dir, "a killed-then-resumed bench");

    // A linked --out: the folder it points at keeps its files too (beside the bench's
    // folder: nothing but the bench writes in it).
    let side = temp("users-side");
    let target = side.join("target");
    plant_users_files(&target);
    let link = side.join("link");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let train = |out: &Path, extra: &[&str]| {
        let mut args = vec![
            "train", "--env", "bandit", "--algo", "naive-bc", "--preset", "smoke", "--out",
        ];
        args.push(out.to_str().unwrap());
        args.extend_from_slice(extra);
        deconfound(&args)
    };
    assert!(train(&link, &[]).status.success());
    assert_users_files_kept(&target, "train through a link");

    // Files that train writes, left in a folder by someone else, are not replaced unasked.
    let other = side.join("other");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("eval.json"), b"mine").unwrap();
    std::fs::write(other.join("curve.csv"), b"mine").unwrap();
    let e = String::from_utf8_lossy(&train(&other, &[]).stderr).to_string();
    assert!(
        e.contains("already holds curve.csv, eval.json") && e.contains("--overwrite"),
        "{e}"
    );
    assert_eq!(std::fs::read(other.join("eval.json")).unwrap(), b"mine");
    let weights_only = side.join("weights-only");
    std::fs::create_dir_all(&weights_only).unwrap();
    std::fs::write(weights_only.join("imitator.safetensors"), b"mine").unwrap();
    let e = String::from_utf8_lossy(&train(&weights_only, &[]).stderr).to_string();
    assert!(
        e.contains("already holds imitator.safetensors") && e.contains("--overwrite"),
        "{e}"
    );
    assert_eq!(
        std::fs::read(weights_only.join("imitator.safetensors")).unwrap(),
        b"mine"
    );
    // A bench into a folder that is not a bench's but holds a bench's outputs is refused.
    std::fs::write(other.join("summary.md"), b"mine").unwrap();
    let e = one_line_error(&smoke_bench(other.to_str().unwrap(), &["--seeds", "1"]));
    assert!(e.contains("summary.md") && e.contains("not a bench's folder"), "{e}");
    assert_eq!(std::fs::read(other.join("summary.md")).unwrap(), b"mine");

    // A recording never replaces a file that is not one; a live one never extends one.
    std::fs::write(side.join("notes2.txt"), b"mine").unwrap();
    std::fs::write(side.join("notes.rrd"), b"mine").unwrap();
    let live_out = side.join("live");
    for (name, says) in [("notes2.txt", "end in .rrd"), ("notes.rrd", "not a rerun recording")] {
        let record = side.join(name);
        let e = one_line_error(&[
            "rollout",
            "--env",
            "bandit",
            "--episodes",
            "1",
            "--record",
            record.to_str().unwrap(),
        ]);
        assert!(e.contains(says), "{e}");
        assert_eq!(std::fs::read(&record).unwrap(), b"mine");
        let save = format!("save:{}", record.display());
        let live = train(&live_out, &["--overwrite", "--rerun", &save]);
        let said = String::from_utf8_lossy(&live.stderr);
        if name.ends_with(".rrd") {
            // Streaming never stops training: one warning, and the file is left alone.
            assert!(
                live.status.success() && said.contains("warning: ") && said.contains(name),
                "{said}"
            );
        } else {
            assert!(!live.status.success() && said.contains("ending in .rrd"), "{said}");
        }
        assert_eq!(std::fs::read(&record).unwrap(), b"mine");
    }
    let _ = std::fs::remove_dir_all(&side);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_killed_recordings_temporary_file_goes_and_a_long_name_is_recorded() {
    let dir = temp("record");
    std::fs::create_dir_all(&dir).unwrap();
    let record = dir.join(format!("{}.rrd", "r".repeat(250)));
    let half = common::killed_temporary(&record);
    std::fs::write(&half, vec![0u8; 1 << 20]).unwrap();
    let path = record.to_str().unwrap();
    succeeds(&["rollout", "--env", "bandit", "--episodes", "1", "--record", path]);
    assert!(record.is_file());
    assert!(!half.exists(), "the killed write's temporary file is left");
    // Recorded again: replaced, and said so.
    let again = succeeds(&["rollout", "--env", "bandit", "--episodes", "1", "--record", path]);
    assert!(String::from_utf8_lossy(&again.stderr).contains("replaces it"));
    assert_eq!(temporaries(&dir), Vec::<PathBuf>::new());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn folders_held_by_a_running_bench_are_refused_to_cells_trains_and_other_namespaces() {
    let dir = temp("held");
    // The holder runs under another binary's name.
    std::fs::create_dir_all(&dir).unwrap();
    let renamed = dir.join("renamed-harness");
    std::fs::copy(env!("CARGO_BIN_EXE_deconfound"), &renamed).unwrap();
    let bench_dir = dir.join("bench");
    let bench_out = bench_dir.to_str().unwrap();
    succeeds(&smoke_bench(bench_out, &["--seeds", "1", "--algos", "naive-bc"]));
    let mut holder = Command::new(&renamed)
        .args(smoke_bench(bench_out, &["--seeds", "200", "--algos", "naive-bc"]))
        .stderr(std::process::Stdio::null())
        .spawn()
        .map(common::Running)
        .unwrap();
    wait_for_lock(&bench_dir, &mut holder.0);
    // Its plan is written once it holds the folder.
    let start = std::time::Instant::now();
    while !std::fs::read_to_string(bench_dir.join("plan.json"))
        .unwrap_or_default()
        .contains("\"seeds\": 200")
    {
        assert!(start.elapsed().as_secs() < 60, "the holder never wrote its plan");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let in_use = format!("in use by process {}", holder.0.id());
    let e = one_line_error(&smoke_bench(bench_out, &["--seeds", "1", "--algos", "naive-bc"]));
    assert!(e.contains(&in_use), "{e}");
    // The last cell: still to train while the holder runs.
    let e = one_line_error(&["cell", "--out", bench_out, "--index", "199"]);
    assert!(e.contains(&in_use), "cell: {e}");
    // Any folder inside the bench's is the bench's.
    let inside = bench_dir.join("notes/run");
    let e = one_line_error(&[
        "train",
        "--env",
        "bandit",
        "--algo",
        "naive-bc",
        "--preset",
        "smoke",
        "--out",
        inside.to_str().unwrap(),
    ]);
    assert!(e.contains("the bench writes alone"), "train: {e}");
    // A second holder in another PID namespace, where the holder's PID means nothing (a
    // stand-in for another node of a cluster on a shared filesystem).
    let namespaced = Command::new("unshare")
        .args(["-r", "-m", "-p", "-f", "--mount-proc"])
        .arg(env!("CARGO_BIN_EXE_deconfound"))
        .args(smoke_bench(bench_out, &["--seeds", "1", "--algos", "naive-bc"]))
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&namespaced.stderr);
    assert!(
        !namespaced.status.success() && said.contains("in use by process"),
        "{said}"
    );
    drop(holder);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_cell_whose_checkpoint_was_replaced_is_not_reused() {
    let dir = temp("replaced");
    let out = dir.to_str().unwrap();
    let full = json(&smoke_bench(out, &["--seeds", "1", "--algos", "naive-bc", "--json"]));
    let mut budget = full["budget"].clone();
    budget["bc"]["lr"] = 0.02.into();
    let file = dir.join("other-lr.json");
    std::fs::write(&file, budget.to_string()).unwrap();
    // Trained elsewhere (a train into a bench's folder is refused) and copied over the cell's.
    let elsewhere = temp("replaced-elsewhere");
    let other = elsewhere.join("other-lr");
    succeeds(&[
        "train",
        "--env",
        "bandit",
        "--algo",
        "naive-bc",
        "--preset",
        "smoke",
        "--budget",
        file.to_str().unwrap(),
        "--out",
        other.to_str().unwrap(),
    ]);
    for f in ["imitator.json", "imitator.safetensors"] {
        std::fs::copy(other.join(f), dir.join("cells/naive-bc-seed0").join(f)).unwrap();
    }
    let e = one_line_error(&smoke_bench(out, &["--seeds", "1", "--algos", "naive-bc"]));
    assert!(e.contains("naive-bc-seed0.json") && e.contains("another budget"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `args` fails within 5 s with one line naming `says`.
fn refused_quickly(args: &[&str], says: &str) {
    let start = std::time::Instant::now();
    let e = one_line_error(args);
    assert!(
        start.elapsed().as_secs_f64() < 5.0,
        "{args:?} took {:?}",
        start.elapsed()
    );
    assert!(e.contains(says), "{args:?}: {e}");
}

#[test]
fn every_budget_and_plan_field_is_checked_before_any_work() {
    let dir = temp("fields");
    let out = dir.to_str().unwrap();
    let full = json(&smoke_bench(out, &["--seeds", "1", "--algos", "naive-bc", "--json"]));
    let budget_file = dir.join("budget.json");
    let b = budget_file.to_str().unwrap();
    let train = [
        "train", "--env", "bandit", "--algo", "naive-bc", "--preset", "smoke", "--budget", b, "--out",
    ];
    let train_out = dir.join("train");
    let train: Vec<&str> = train.iter().copied().chain([train_out.to_str().unwrap()]).collect();
    for (edit, says) in [
        (
            &(|v: &mut Value| v["typo_lr"] = 1.into()) as &dyn Fn(&mut Value),
            "unknown key `typo_lr`",
        ),
        (&|v: &mut Value| v["bc"]["lr"] = (-1.0).into(), "`bc.lr` is -1.0"),
        (&|v: &mut Value| v["eval_episodes"] = 0.into(), "`eval_episodes` is 0"),
        (
            &|v: &mut Value| v["policy"]["gru"] = 1_000_000_000u64.into(),
            "`policy.gru`",
        ),
        (
            &|v: &mut Value| v["deconfounded"]["latent"] = 10_000_000_000u64.into(),
            "`deconfounded.latent`",
        ),
    ] {
        let mut budget = full["budget"].clone();
        edit(&mut budget);
        std::fs::write(&budget_file, budget.to_string()).unwrap();
        refused_quickly(&train, says);
        let mut bench = smoke_bench(out, &["--seeds", "1", "--algos", "naive-bc", "--budget", b]);
        bench.push("--subset");
        refused_quickly(&bench, says);
    }
    let zero: Vec<&str> = train.iter().map(|a| if *a == b { "/dev/zero" } else { a }).collect();
    refused_quickly(&zero, "not a regular file");
    refused_quickly(&["review", "/dev/zero"], "not a regular file");
    assert!(!train_out.join("imitator.json").exists());

    // plan.json, as `cell` and `collect` read it.
    let plan_path = dir.join("plan.json");
    let plan: Value = serde_json::from_slice(&std::fs::read(&plan_path).unwrap()).unwrap();
    for (key, value, says) in [
        ("seeds", Value::from(0), "`seeds` is 0"),
        ("seeds", Value::from(u64::MAX), "`seeds` is 18446744073709551615"),
        ("algos", serde_json::json!([]), "`algos` is empty"),
        ("typo", Value::from(1), "unknown key `typo`"),
    ] {
        let mut edited = plan.clone();
        edited[key] = value;
        std::fs::write(&plan_path, edited.to_string()).unwrap();
        refused_quickly(&["cell", "--out", out, "--index", "0"], says);
        refused_quickly(&["collect", "--out", out], says);
    }
    let mut edited = plan.clone();
    edited["budget"]["demos"] = 1_000_000_000_000u64.into();
    std::fs::write(&plan_path, edited.to_string()).unwrap();
    refused_quickly(&["collect", "--out", out], "`demos`");
    std::fs::write(&plan_path, plan.to_string()).unwrap();
    refused_quickly(&["cell", "--out", out, "--index", "-1"], "negative");

    // Options and seeds out of range, said in few digits.
    let e = one_line_error(&[
        "train",
        "--env",
        "ant-goal",
        "--algo",
        "naive-bc",
        "--preset",
        "smoke",
        "--indicator-noise",
        "1e300",
        "--out",
        out,
    ]);
    assert!(e.contains("1e300") && e.contains("1000"), "{e}");
    let e = one_line_error(&["sweep", "--env", "ant-goal", "--values", "1e308", "--out", out]);
    assert!(e.contains("1e308") && e.len() < 300, "{e}");
    let e = one_line_error(&[
        "rollout",
        "--env",
        "bandit",
        "--seed",
        "18446744073709551615",
        "--episodes",
        "3",
    ]);
    assert!(e.contains("--seed"), "{e}");
    let e = one_line_error(&["sweep", "--env", "halfcheetah-speed", "--values=1e-320", "--out", out]);
    assert!(e.contains("too many digits") && e.len() < 200, "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_running_cell_is_called_running_and_a_slurm_cpu_count_is_capped_at_the_cores() {
    let dir = temp("running");
    let out = dir.to_str().unwrap();
    succeeds(&smoke_bench(out, &["--seeds", "1", "--algos", "naive-bc"]));
    // The plan's one cell made long, and unfinished.
    let plan_path = dir.join("plan.json");
    let mut plan: Value = serde_json::from_slice(&std::fs::read(&plan_path).unwrap()).unwrap();
    plan["budget"]["bc"]["grad_steps"] = 10_000_000.into();
    std::fs::write(&plan_path, plan.to_string()).unwrap();
    std::fs::remove_file(dir.join("cells/naive-bc-seed0.json")).unwrap();
    std::fs::remove_dir_all(dir.join("cells/naive-bc-seed0")).unwrap();
    let mut cell = Command::new(env!("CARGO_BIN_EXE_deconfound"))
        .args(["cell", "--out", out, "--index", "0"])
        .env("SLURM_CPUS_PER_TASK", "1024")
        .stderr(std::process::Stdio::null())
        .spawn()
        .map(common::Running)
        .unwrap();
    wait_for_lock(&dir.join("cells/naive-bc-seed0"), &mut cell.0);
    let e = one_line_error(&["collect", "--out", out]);
    assert!(e.contains("naive-bc/0 (running)"), "{e}");
    // A bench on the folder waits for its cells.
    let e = one_line_error(&smoke_bench(out, &["--seeds", "1", "--algos", "naive-bc"]));
    assert!(e.contains("runs that are still going"), "{e}");
    let status = std::fs::read_to_string(format!("/proc/{}/status", cell.0.id())).unwrap();
    let threads: usize = status
        .lines()
        .find_map(|l| l.strip_prefix("Threads:"))
        .and_then(|n| n.trim().parse().ok())
        .unwrap();
    let cores = std::thread::available_parallelism().unwrap().get();
    assert!(threads <= cores + 4, "{threads} threads on {cores} cores");
    drop(cell);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_live_recording_through_a_link_to_the_bench_is_refused() {
    let dir = temp("live-link");
    let bench = dir.join("bench");
    std::fs::create_dir_all(&bench).unwrap();
    let link = dir.join("link");
    std::os::unix::fs::symlink(&bench, &link).unwrap();
    let save = format!("save:{}/recording.rrd", link.display());
    let e = one_line_error(&smoke_bench(
        bench.to_str().unwrap(),
        &["--seeds", "1", "--rerun", &save],
    ));
    assert!(e.contains("the recording this command writes"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_live_recording_named_through_dot_dot_is_refused() {
    // The bench's folder does not exist yet, so nothing can be resolved through it: the
    // `..` must be resolved by name. Both forms replaced the bench's recording once.
    let dir = temp("live-dotdot");
    let bench = dir.join("b5");
    let parent = dir.file_name().unwrap().to_str().unwrap();
    for save in [
        format!("save:{}/cells/../recording.rrd", bench.display()),
        format!("save:{}/../{parent}/b5/recording.rrd", dir.display()),
    ] {
        let e = one_line_error(&smoke_bench(
            bench.to_str().unwrap(),
            &["--seeds", "1", "--rerun", &save],
        ));
        assert!(e.contains("the recording this command writes"), "{save}: {e}");
    }
    // An --out named with `..` is the same folder as its plain name.
    let out = dir.join("b6/x/..");
    let save = format!("save:{}/b6/recording.rrd", dir.display());
    let e = one_line_error(&smoke_bench(out.to_str().unwrap(), &["--seeds", "1", "--rerun", &save]));
    assert!(e.contains("the recording this command writes"), "{e}");
    assert!(!dir.join("b5").exists() && !dir.join("b6/recording.rrd").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn rayon_num_threads_is_capped_at_the_cores() {
    // 100 000 threads, each with its stack, made a half-second train take minutes.
    let dir = temp("rayon-threads");
    let mut train = Command::new(env!("CARGO_BIN_EXE_deconfound"))
        .args([
            "train", "--env", "bandit", "--algo", "naive-bc", "--preset", "smoke", "--out",
        ])
        .arg(&dir)
        .env("RAYON_NUM_THREADS", "100000")
        .stderr(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .spawn()
        .map(common::Running)
        .unwrap();
    let start = std::time::Instant::now();
    let status = loop {
        if let Some(status) = train.0.try_wait().unwrap() {
            break status;
        }
        // Far beyond the half second it takes, far below what 100 000 threads take.
        assert!(
            start.elapsed().as_secs() < 120,
            "a smoke train with RAYON_NUM_THREADS=100000 did not end"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    assert!(status.success());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn no_run_but_the_bench_writes_inside_a_bench_folder() {
    let dir = temp("inside");
    let out = dir.to_str().unwrap();
    succeeds(&smoke_bench(out, &["--seeds", "1", "--algos", "naive-bc"]));
    let recording = std::fs::read(dir.join("recording.rrd")).unwrap();
    // A train or expert into the bench's folder, its cells or any folder below it.
    for place in ["", "cells/naive-bc-seed0", "runs/mine/deeper"] {
        let target = dir.join(place);
        for args in [
            vec!["train", "--env", "bandit", "--algo", "naive-bc", "--preset", "smoke"],
            vec![
                "expert",
                "train",
                "--env",
                "halfcheetah-speed",
                "--steps",
                "640",
                "--horizon",
                "20",
            ],
        ] {
            let mut args = args.clone();
            args.extend(["--out", target.to_str().unwrap()]);
            let e = one_line_error(&args);
            assert!(e.contains("the bench writes alone"), "{place}: {e}");
        }
    }
    assert!(!dir.join("runs").exists(), "a refused run created its folder");
    // A recording into the bench's folder: its own recording, a file beside it, a stream.
    for file in ["recording.rrd", "mine.rrd", "cells/x.rrd"] {
        let path = dir.join(file);
        let e = one_line_error(&[
            "rollout",
            "--env",
            "bandit",
            "--episodes",
            "1",
            "--record",
            path.to_str().unwrap(),
        ]);
        assert!(e.contains("the bench writes alone"), "{file}: {e}");
        let save = format!("save:{}", path.display());
        let e = one_line_error(&[
            "train",
            "--env",
            "bandit",
            "--algo",
            "naive-bc",
            "--preset",
            "smoke",
            "--out",
            temp("inside-elsewhere").to_str().unwrap(),
            "--rerun",
            &save,
        ]);
        assert!(e.contains("the bench writes alone"), "{file}: {e}");
    }
    assert_eq!(std::fs::read(dir.join("recording.rrd")).unwrap(), recording);
    assert!(!dir.join("mine.rrd").exists() && !dir.join("cells/x.rrd").exists());
    // The bench itself goes on as before.
    succeeds(&smoke_bench(out, &["--seeds", "1", "--algos", "naive-bc"]));
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(temp("inside-elsewhere"));
}

#[test]
fn train_and_expert_train_never_replace_each_others_curve() {
    let dir = temp("curves-apart");
    let (expert, imitator) = (dir.join("expert"), dir.join("imitator"));
    succeeds(
        &[
            &TINY_EXPERT[..],
            &["--eval-episodes", "1", "--out", expert.to_str().unwrap()],
        ]
        .concat(),
    );
    let curve = std::fs::read(expert.join("curve.csv")).unwrap();
    let train = |out: &Path, extra: &[&str]| {
        let mut a = vec![
            "train",
            "--env",
            "halfcheetah-speed",
            "--algo",
            "naive-bc",
            "--preset",
            "smoke",
        ];
        a.extend(["--out", out.to_str().unwrap()]);
        a.extend(extra.iter().copied());
        a.iter().map(|s| s.to_string()).collect::<Vec<_>>()
    };
    let args = train(&expert, &["--overwrite"]);
    let e = one_line_error(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(e.contains("an expert's folder"), "{e}");
    assert_eq!(
        std::fs::read(expert.join("curve.csv")).unwrap(),
        curve,
        "the expert's curve was replaced"
    );
    let args = train(&imitator, &[]);
    succeeds(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let curve = std::fs::read(imitator.join("curve.csv")).unwrap();
    let e = one_line_error(&[&TINY_EXPERT[..], &["--out", imitator.to_str().unwrap()]].concat());
    assert!(e.contains("an imitator's folder"), "{e}");
    assert_eq!(
        std::fs::read(imitator.join("curve.csv")).unwrap(),
        curve,
        "the imitator's curve was replaced"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bench_cell_of_a_long_horizon_does_not_overflow_its_stack() {
    // 50 000 steps (the limit is 100 000) overflowed the 2 MiB stack of the pool's threads
    // that run a bench's cells, and aborted the bench (exit 134).
    let dir = temp("long-horizon");
    let out = dir.join("bench");
    let smoke = json(&[
        "bench",
        "--env",
        "halfcheetah-speed",
        "--preset",
        "smoke",
        "--algos",
        "naive-bc",
        "--seeds",
        "1",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let mut budget = smoke["budget"].clone();
    budget["horizon"] = 50_000.into();
    budget["demos"] = 2.into();
    budget["eval_episodes"] = 1.into();
    let file = dir.join("long.json");
    std::fs::write(&file, budget.to_string()).unwrap();
    let long = dir.join("long");
    let args = [
        "bench",
        "--env",
        "halfcheetah-speed",
        "--preset",
        "smoke",
        "--algos",
        "naive-bc",
        "--seeds",
        "1",
        "--budget",
        file.to_str().unwrap(),
        "--out",
        long.to_str().unwrap(),
    ];
    let run = deconfound(&args);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert!(long.join("cells/naive-bc-seed0.json").is_file());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bench_killed_before_its_plan_was_written_resumes() {
    // What a kill at plan.json's rename left before the plan came first: an empty cells/
    // and no plan. The rerun recognises its own half-made folder.
    let dir = temp("half-made");
    std::fs::create_dir_all(dir.join("cells")).unwrap();
    succeeds(&smoke_bench(
        dir.to_str().unwrap(),
        &["--seeds", "1", "--algos", "naive-bc"],
    ));
    assert!(dir.join("summary.json").is_file() && dir.join("cells/naive-bc-seed0.json").is_file());
    // A cells/ that holds something of its own is still someone else's.
    let other = temp("half-made-other");
    std::fs::create_dir_all(other.join("cells")).unwrap();
    std::fs::write(other.join("cells/notes.txt"), "mine").unwrap();
    let e = one_line_error(&smoke_bench(
        other.to_str().unwrap(),
        &["--seeds", "1", "--algos", "naive-bc"],
    ));
    assert!(e.contains("not a bench's folder"), "{e}");
    assert_eq!(std::fs::read_to_string(other.join("cells/notes.txt")).unwrap(), "mine");
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&other);
}

#[test]
fn someone_elses_experts_curves_summaries_and_plans_are_not_replaced() {
    let dir = temp("elses");
    // An expert folder without a checkpoint to resume: its expert and curve are kept.
    let expert = dir.join("expert");
    std::fs::create_dir_all(&expert).unwrap();
    std::fs::write(expert.join("curve.csv"), b"mine").unwrap();
    let e = one_line_error(&[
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
        "--out",
        expert.to_str().unwrap(),
    ]);
    assert!(e.contains("curve.csv") && e.contains("no checkpoint"), "{e}");
    assert_eq!(std::fs::read(expert.join("curve.csv")).unwrap(), b"mine");
    // A sweep into a folder with a sweep's file names but no sweep summary.
    let sweep = dir.join("sweep");
    std::fs::create_dir_all(&sweep).unwrap();
    std::fs::write(sweep.join("summary.md"), b"mine").unwrap();
    let e = one_line_error(&[
        "sweep",
        "--env",
        "halfcheetah-speed",
        "--values",
        "0",
        "--algos",
        "naive-bc",
        "--seeds",
        "1",
        "--preset",
        "smoke",
        "--out",
        sweep.to_str().unwrap(),
    ]);
    assert!(e.contains("summary.md") && e.contains("not a sweep's folder"), "{e}");
    assert_eq!(std::fs::read(sweep.join("summary.md")).unwrap(), b"mine");
    assert!(!sweep.join("indicator-noise-0").exists());
    // A plan.json that is not a bench's.
    let bench = dir.join("bench");
    std::fs::create_dir_all(&bench).unwrap();
    std::fs::write(bench.join("plan.json"), br#"{"my": "own plan"}"#).unwrap();
    let e = one_line_error(&smoke_bench(bench.to_str().unwrap(), &["--seeds", "1"]));
    assert!(e.contains("not a bench's plan"), "{e}");
    assert_eq!(
        std::fs::read(bench.join("plan.json")).unwrap(),
        br#"{"my": "own plan"}"#
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_edited_cell_is_refused_by_name() {
    let dir = temp("edited");
    let out = dir.to_str().unwrap();
    succeeds(&smoke_bench(out, &["--seeds", "1", "--algos", "naive-bc"]));
    let path = dir.join("cells/naive-bc-seed0.json");
    let original: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    let n = original["episode_returns"].as_array().unwrap().len();
    let edits: [(&str, Value, &str); 5] = [
        ("episode_returns", Value::from(vec![1e6; n]), "average"),
        ("metric", Value::from(0.99), "best-arm rates average"),
        (
            "episode_returns",
            Value::from(vec![0.0; 3]),
            "episode returns, not one per",
        ),
        ("wall_s", Value::from(-1.0), "wall time"),
        ("online_return", Value::from(1e308), "not a finite number within"),
    ];
    for (key, value, says) in edits {
        let mut cell = original.clone();
        cell[key] = value;
        std::fs::write(&path, cell.to_string()).unwrap();
        let e = one_line_error(&["collect", "--out", out]);
        assert!(e.contains("naive-bc-seed0.json") && e.contains(says), "{key}: {e}");
        assert!(e.len() < 400, "{e}");
    }
    // On a robot the metric is checked against the episodes' own.
    let robot = dir.join("robot");
    let r = robot.to_str().unwrap();
    succeeds(&[
        "bench",
        "--env",
        "halfcheetah-speed",
        "--preset",
        "smoke",
        "--seeds",
        "1",
        "--algos",
        "naive-bc",
        "--out",
        r,
    ]);
    let path = robot.join("cells/naive-bc-seed0.json");
    let mut cell: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    cell["metric"] = Value::from(cell["metric"].as_f64().unwrap() + 0.5);
    std::fs::write(&path, cell.to_string()).unwrap();
    let e = one_line_error(&["collect", "--out", r]);
    assert!(e.contains("episode metrics average"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn huge_files_that_are_no_weights_or_recording_are_refused_before_they_are_read() {
    let dir = temp("huge");
    let imitator = dir.join("imitator");
    succeeds(&[
        "train",
        "--env",
        "bandit",
        "--algo",
        "naive-bc",
        "--preset",
        "smoke",
        "--out",
        imitator.to_str().unwrap(),
    ]);
    // Sparse: 3 GB long, no disk used.
    let weights = std::fs::OpenOptions::new()
        .write(true)
        .open(imitator.join("imitator.safetensors"))
        .unwrap();
    weights.set_len(3 << 30).unwrap();
    drop(weights);
    let policy = imitator.to_str().unwrap();
    refused_quickly(
        &["rollout", "--env", "bandit", "--episodes", "1", "--policy", policy],
        "its header describes",
    );
    let recording = dir.join("sparse.rrd");
    std::fs::File::create(&recording).unwrap().set_len(2 << 30).unwrap();
    refused_quickly(&["review", recording.to_str().unwrap()], "not a rerun recording");
    refused_quickly(&["review", dir.join("absent.rrd").to_str().unwrap()], "No such file");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn output_that_cannot_be_written_is_one_line_and_a_closed_pipe_is_quiet() {
    let run = |stdout: std::process::Stdio| {
        Command::new(env!("CARGO_BIN_EXE_deconfound"))
            .args(["rollout", "--env", "bandit", "--episodes", "3000"])
            .stdout(stdout)
            .stderr(std::process::Stdio::piped())
            .output()
            .unwrap()
    };
    let full = run(std::fs::File::create("/dev/full").unwrap().into());
    let err = String::from_utf8_lossy(&full.stderr).to_string();
    assert!(!full.status.success());
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.contains("cannot write to standard output") && !err.contains("panicked"),
        "{err}"
    );
    // A reader that stops at once (`| head -c 1`): no message at all.
    let mut child = Command::new(env!("CARGO_BIN_EXE_deconfound"))
        .args(["rollout", "--env", "bandit", "--episodes", "3000"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!err.contains("panicked") && !err.contains("internal error"), "{err}");
}

#[test]
fn a_train_refused_for_its_options_or_its_expert_creates_no_folder() {
    let dir = temp("refused-train");
    let out = dir.join("out");
    for (extra, says) in [
        (
            &["--env", "ant-goal", "--algo", "exact-belief", "--indicator", "polar"][..],
            "cartesian",
        ),
        (
            &[
                "--env",
                "halfcheetah-speed",
                "--algo",
                "naive-bc",
                "--expert",
                "/nonexistent/expert",
            ][..],
            "no expert here",
        ),
    ] {
        let mut args = vec!["train", "--preset", "smoke", "--out", out.to_str().unwrap()];
        args.extend_from_slice(extra);
        let e = one_line_error(&args);
        assert!(e.contains(says), "{e}");
        assert!(!out.exists(), "{extra:?}: the refused run created {}", out.display());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn collect_refusing_a_users_recording_writes_nothing() {
    let dir = temp("collect-refuses");
    let out = dir.to_str().unwrap();
    succeeds(&smoke_bench(out, &["--seeds", "1", "--algos", "naive-bc"]));
    std::fs::write(dir.join("recording.rrd"), b"mine").unwrap();
    std::fs::remove_file(dir.join("summary.json")).unwrap();
    let e = one_line_error(&["collect", "--out", out]);
    assert!(
        e.contains("recording.rrd") && e.contains("not a rerun recording"),
        "{e}"
    );
    assert!(
        !dir.join("summary.json").exists(),
        "the refused collect wrote the summary"
    );
    assert_eq!(std::fs::read(dir.join("recording.rrd")).unwrap(), b"mine");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A bandit naive-BC train that runs for some seconds: the smoke budget with many more
/// gradient steps, written to `dir/budget.json`.
fn slow_train_budget(dir: &Path) -> PathBuf {
    let probe = dir.join("probe");
    succeeds(&[
        "train",
        "--env",
        "bandit",
        "--algo",
        "naive-bc",
        "--preset",
        "smoke",
        "--out",
        probe.to_str().unwrap(),
    ]);
    let meta: Value = serde_json::from_str(&std::fs::read_to_string(probe.join("imitator.json")).unwrap()).unwrap();
    let mut budget = meta["budget"].clone();
    budget["bc"]["grad_steps"] = Value::from(3000);
    let path = dir.join("budget.json");
    std::fs::write(&path, serde_json::to_string(&budget).unwrap()).unwrap();
    path
}

/// Starts a slow train into `out` with `extra` flags; killed when dropped.
fn start_slow_train(budget: &Path, out: &Path, extra: &[&str]) -> common::Running {
    Command::new(env!("CARGO_BIN_EXE_deconfound"))
        .args(["train", "--env", "bandit", "--algo", "naive-bc", "--budget"])
        .arg(budget)
        .arg("--out")
        .arg(out)
        .args(extra)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .map(common::Running)
        .unwrap()
}

#[test]
fn two_runs_never_write_one_recording_at_once() {
    let dir = temp("one-stream");
    std::fs::create_dir_all(&dir).unwrap();
    let live = dir.join("live.rrd");
    // Another run streams into live.rrd (its lock, as that run's process holds it).
    let other = agents::records::lock::FileLock::exclusive(&live).unwrap();
    let save = format!("save:{}", live.display());
    let e = one_line_error(&[
        "train",
        "--env",
        "bandit",
        "--algo",
        "naive-bc",
        "--preset",
        "smoke",
        "--out",
        dir.join("t").to_str().unwrap(),
        "--rerun",
        &save,
    ]);
    assert!(e.contains("is being written by"), "{e}");
    let e = one_line_error(&[
        "rollout",
        "--env",
        "bandit",
        "--policy",
        "random",
        "--episodes",
        "1",
        "--record",
        live.to_str().unwrap(),
    ]);
    assert!(e.contains("is being written by"), "{e}");
    assert!(!live.exists(), "a refused run wrote the recording");
    drop(other);
    // Free again: one stream, then a rollout's recording after it, each whole.
    succeeds(&[
        "train",
        "--env",
        "bandit",
        "--algo",
        "naive-bc",
        "--preset",
        "smoke",
        "--out",
        dir.join("t").to_str().unwrap(),
        "--rerun",
        &save,
    ]);
    assert!(!dir.join(".live.rrd.lock").exists(), "the stream's lock goes with it");
    common::rrd_verify(&live);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_file_made_while_a_run_goes_on_is_kept() {
    let dir = temp("made-meanwhile");
    std::fs::create_dir_all(&dir).unwrap();
    let budget = slow_train_budget(&dir);
    // A user's eval.json made inside a running train's folder.
    let out = dir.join("run");
    let mut train = start_slow_train(&budget, &out, &[]);
    wait_for_lock(&out, &mut train.0);
    std::fs::write(out.join("eval.json"), b"the user's").unwrap();
    let status = train.0.wait().unwrap();
    let mut stderr = String::new();
    std::io::Read::read_to_string(train.0.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    assert!(!status.success(), "{stderr}");
    assert!(stderr.contains("appeared while this run"), "{stderr}");
    assert_eq!(std::fs::read(out.join("eval.json")).unwrap(), b"the user's");
    // A text file put in place of a streamed recording: the stream stops with one warning.
    let live = dir.join("live4.rrd");
    let save = format!("save:{}", live.display());
    let mut train = start_slow_train(&budget, &dir.join("run2"), &["--rerun", &save]);
    let start = std::time::Instant::now();
    while !live.exists() {
        assert!(start.elapsed().as_secs() < 60, "the stream never began");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    std::fs::remove_file(&live).unwrap();
    std::fs::write(&live, b"my notes").unwrap();
    let status = train.0.wait().unwrap();
    let mut stderr = String::new();
    std::io::Read::read_to_string(train.0.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    assert!(status.success(), "{stderr}");
    assert!(stderr.contains("was replaced by another process"), "{stderr}");
    assert_eq!(std::fs::read(&live).unwrap(), b"my notes");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bench_never_trains_over_another_runs_files_in_a_cell_folder() {
    let dir = temp("cell-foreign");
    let bench = dir.join("bench");
    let b = bench.to_str().unwrap();
    succeeds(&smoke_bench(b, &["--seeds", "2", "--algos", "naive-bc"]));
    // A train into a bench's cells/ is refused, as a Slurm cell holds the bench only shared.
    let e = one_line_error(&[
        "train",
        "--env",
        "bandit",
        "--algo",
        "gail",
        "--preset",
        "smoke",
        "--out",
        &format!("{b}/cells/naive-bc-seed1"),
    ]);
    assert!(e.contains("the bench writes alone"), "{e}");
    // What a kill before the cell's record, then a gail train's files, would leave.
    let gail = dir.join("gail");
    succeeds(&[
        "train",
        "--env",
        "bandit",
        "--algo",
        "gail",
        "--preset",
        "smoke",
        "--out",
        gail.to_str().unwrap(),
    ]);
    let cell = bench.join("cells/naive-bc-seed1");
    std::fs::remove_file(bench.join("cells/naive-bc-seed1.json")).unwrap();
    std::fs::remove_dir_all(&cell).unwrap();
    std::fs::create_dir_all(&cell).unwrap();
    for f in ["imitator.json", "imitator.safetensors", "curve.csv", "eval.json"] {
        std::fs::copy(gail.join(f), cell.join(f)).unwrap();
    }
    let e = one_line_error(&smoke_bench(b, &["--seeds", "2", "--algos", "naive-bc"]));
    assert!(
        e.contains("does not write") && e.contains("curve.csv, eval.json"),
        "{e}"
    );
    // Its weights alone, of another learner: refused too, named by what they are.
    for f in ["curve.csv", "eval.json"] {
        std::fs::remove_file(cell.join(f)).unwrap();
    }
    let e = one_line_error(&smoke_bench(b, &["--seeds", "2", "--algos", "naive-bc"]));
    assert!(e.contains("imitator.json of gail seed 0"), "{e}");
    assert_eq!(
        std::fs::read(cell.join("imitator.safetensors")).unwrap(),
        std::fs::read(gail.join("imitator.safetensors")).unwrap()
    );
    // Emptied, it trains; then its own checkpoint, saved before a kill took its record,
    // is trained again.
    std::fs::remove_dir_all(&cell).unwrap();
    succeeds(&smoke_bench(b, &["--seeds", "2", "--algos", "naive-bc"]));
    std::fs::remove_file(bench.join("cells/naive-bc-seed1.json")).unwrap();
    succeeds(&smoke_bench(b, &["--seeds", "2", "--algos", "naive-bc"]));
    assert!(bench.join("cells/naive-bc-seed1.json").is_file());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn folders_and_files_of_the_wrong_kind_are_named_as_such() {
    let dir = temp("wrong-kind");
    std::fs::create_dir_all(&dir).unwrap();
    // A file given as an output folder.
    let file = dir.join("notes");
    std::fs::write(&file, b"mine").unwrap();
    let e = one_line_error(&[
        "train",
        "--env",
        "bandit",
        "--algo",
        "naive-bc",
        "--preset",
        "smoke",
        "--out",
        file.to_str().unwrap(),
    ]);
    assert!(e.contains("is a file, not a folder"), "{e}");
    assert_eq!(std::fs::read(&file).unwrap(), b"mine");
    // A bench's folder given as a policy, and as a sweep's folder.
    let bench = dir.join("bench");
    succeeds(&smoke_bench(
        bench.to_str().unwrap(),
        &["--seeds", "1", "--algos", "naive-bc"],
    ));
    let e = one_line_error(&[
        "rollout",
        "--env",
        "bandit",
        "--episodes",
        "1",
        "--policy",
        bench.to_str().unwrap(),
    ]);
    assert!(e.contains("is a bench's folder") && e.contains("cells/"), "{e}");
    let e = one_line_error(&[
        "sweep",
        "--env",
        "halfcheetah-speed",
        "--preset",
        "smoke",
        "--seeds",
        "1",
        "--algos",
        "naive-bc",
        "--values",
        "0",
        "--out",
        bench.to_str().unwrap(),
    ]);
    assert!(e.contains("is a bench's folder") && e.contains("not a sweep's"), "{e}");
    // An expert of another file format.
    let expert = dir.join("expert");
    std::fs::create_dir_all(&expert).unwrap();
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("experts/halfcheetah-speed");
    let meta = std::fs::read_to_string(shipped.join("expert.json")).unwrap();
    let later = meta.replacen("\"format\": 1", "\"format\": 2", 1);
    assert_ne!(meta, later);
    std::fs::write(expert.join("expert.json"), later).unwrap();
    std::fs::copy(shipped.join("expert.safetensors"), expert.join("expert.safetensors")).unwrap();
    let e = one_line_error(&[
        "rollout",
        "--env",
        "halfcheetah-speed",
        "--episodes",
        "1",
        "--policy",
        expert.to_str().unwrap(),
    ]);
    assert!(e.contains("expert format 2"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn another_benchs_or_sweeps_folder_is_refused_even_as_a_subset() {
    let dir = temp("other-bench");
    let bench = dir.join("b");
    let b = bench.to_str().unwrap();
    succeeds(&smoke_bench(b, &["--seeds", "1", "--algos", "naive-bc"]));
    let summary = std::fs::read(bench.join("summary.json")).unwrap();
    let e = one_line_error(&[
        "bench",
        "--env",
        "halfcheetah-speed",
        "--preset",
        "smoke",
        "--seeds",
        "1",
        "--algos",
        "exact-belief",
        "--subset",
        "--out",
        b,
    ]);
    assert!(
        e.contains("the folder of another bench") && e.contains("env bandit"),
        "{e}"
    );
    let e = one_line_error(&[
        "bench", "--env", "bandit", "--preset", "cpu", "--seeds", "1", "--algos", "naive-bc", "--subset", "--out", b,
    ]);
    assert!(e.contains("preset smoke"), "{e}");
    assert_eq!(std::fs::read(bench.join("summary.json")).unwrap(), summary);
    // A sweep's folder, by another env's sweep.
    let sweep = dir.join("s");
    let s = sweep.to_str().unwrap();
    let sweep_of = |env: &str, values: &str, extra: &[&str]| {
        let mut args = vec![
            "sweep", "--env", env, "--preset", "smoke", "--seeds", "1", "--algos", "naive-bc", "--values", values,
            "--out", s,
        ];
        args.extend_from_slice(extra);
        args.iter().map(|a| a.to_string()).collect::<Vec<_>>()
    };
    let args = sweep_of("ant-goal", "0,5", &[]);
    succeeds(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let before = std::fs::read(sweep.join("summary.json")).unwrap();
    let args = sweep_of("halfcheetah-speed", "0.35", &["--subset"]);
    let e = one_line_error(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(e.contains("a sweep of ant-goal"), "{e}");
    assert_eq!(std::fs::read(sweep.join("summary.json")).unwrap(), before);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_cell_keeps_a_task_record_it_did_not_write_and_a_full_stdout_is_status_1() {
    let dir = temp("task-record");
    let out = dir.to_str().unwrap();
    // A bench's cell made unfinished again, with a task record someone else wrote; the
    // cell trains without --log, so it writes no record and removes none.
    succeeds(&smoke_bench(out, &["--seeds", "1", "--algos", "naive-bc"]));
    let cell = dir.join("cells/naive-bc-seed0");
    std::fs::remove_file(dir.join("cells/naive-bc-seed0.json")).unwrap();
    std::fs::write(cell.join("task.json"), b"my notes").unwrap();
    succeeds(&["cell", "--out", out, "--index", "0"]);
    assert!(dir.join("cells/naive-bc-seed0.json").is_file());
    assert_eq!(std::fs::read(cell.join("task.json")).unwrap(), b"my notes");
    let full = std::process::Command::new(env!("CARGO_BIN_EXE_deconfound"))
        .args(["envs", "--json"])
        .stdout(std::fs::File::create("/dev/full").unwrap())
        .output()
        .unwrap();
    assert_eq!(full.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&full.stderr).starts_with("error: cannot write to standard output"));
    let _ = std::fs::remove_dir_all(&dir);
}
