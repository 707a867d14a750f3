//! `bench --launcher slurm` on a real single-node Slurm cluster brought up by
//! `scripts/slurm-cluster.sh`: the collect job's summary and every cell equal the local
//! bench's of the same arguments; a rerun submits only the unfinished cells; a failed
//! task's cell names its log and the collect job says which cell failed.

mod common;

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// The test's own cluster (folder and ports), so that it neither meets nor stops another.
struct Cluster {
    dir: PathBuf,
}

const CTLD_PORT: &str = "6917";

impl Cluster {
    fn script(dir: &Path, action: &str) -> Output {
        Command::new("bash")
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/slurm-cluster.sh"))
            .arg(action)
            .env("DECONFOUND_SLURM_DIR", dir)
            .env("DECONFOUND_SLURM_PORT", CTLD_PORT)
            .output()
            .expect("bash runs")
    }

    /// Brings the cluster up, or fails the test with the script's words (the failing
    /// daemon's log line).
    fn up() -> Cluster {
        let dir = std::env::temp_dir().join(format!("deconfound-slurm-test-{}", std::process::id()));
        let cluster = Cluster { dir };
        let up = Cluster::script(&cluster.dir, "up");
        assert!(
            up.status.success(),
            "the Slurm cluster did not start: {}",
            String::from_utf8_lossy(&up.stderr)
        );
        cluster
    }

    fn conf(&self) -> PathBuf {
        self.dir.join("slurm.conf")
    }

    /// A Slurm client command (or deconfound) run against this cluster.
    fn command(&self, program: impl AsRef<std::ffi::OsStr>, args: &[&str]) -> Output {
        Command::new(program)
            .args(args)
            .env("SLURM_CONF", self.conf())
            .output()
            .expect("command runs")
    }

    fn deconfound(&self, args: &[&str]) -> Output {
        self.command(env!("CARGO_BIN_EXE_deconfound"), args)
    }

    /// The state Slurm gives job `id` once it has ended (COMPLETED, FAILED, …).
    fn wait_for(&self, id: &str, logs: &Path) -> String {
        let start = Instant::now();
        loop {
            let shown = self.command("scontrol", &["show", "job", "--oneliner", id]);
            let text = String::from_utf8_lossy(&shown.stdout).to_string();
            let state = text
                .split_whitespace()
                .find_map(|w| w.strip_prefix("JobState="))
                .unwrap_or("UNKNOWN")
                .to_string();
            if !["PENDING", "RUNNING", "CONFIGURING", "COMPLETING", "UNKNOWN"].contains(&state.as_str()) {
                return state;
            }
            assert!(
                start.elapsed() < Duration::from_secs(150),
                "job {id} still {state} after 150 s; logs: {}",
                read_logs(logs)
            );
            std::thread::sleep(Duration::from_millis(500));
        }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let down = Cluster::script(&self.dir, "down");
        if !down.status.success() {
            eprintln!("slurm-cluster.sh down: {}", String::from_utf8_lossy(&down.stderr));
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Every task log under `dir`, for failure messages.
fn read_logs(dir: &Path) -> String {
    let mut text = String::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        if entry.file_name().to_string_lossy().ends_with(".log") {
            text.push_str(&format!(
                "\n--- {}:\n{}",
                entry.path().display(),
                std::fs::read_to_string(entry.path()).unwrap_or_default()
            ));
        }
    }
    text
}

fn succeeded(what: &str, out: &Output) -> String {
    assert!(out.status.success(), "{what}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).to_string()
}

fn read_json(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())))
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

const ALGOS: [&str; 2] = ["naive-bc", "deconfounded"];
const SEEDS: u64 = 2;

/// A smoke bench of `ALGOS` × `SEEDS` on `env` into `out`, with `extra` flags.
fn bench(env: &str, out: &Path, extra: &[&str]) -> Vec<String> {
    let seeds = SEEDS.to_string();
    let algos = ALGOS.join(",");
    let mut args = vec![
        "bench",
        "--env",
        env,
        "--preset",
        "smoke",
        "--algos",
        &algos,
        "--seeds",
        &seeds,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    args.into_iter().map(String::from).collect()
}

/// The numbers the two benches must share: every return and score, per learner and per
/// cell, and the trained weights byte for byte (wall times and command lines differ).
fn assert_same_results(env: &str, on_slurm: &Path, here: &Path) {
    let (a, b) = (
        read_json(&on_slurm.join("summary.json")),
        read_json(&here.join("summary.json")),
    );
    for key in ["random_return", "expert_return", "expert_metric", "budget", "seeds"] {
        assert_eq!(a[key], b[key], "{env}: {key}");
    }
    for algo in ALGOS {
        for key in [
            "mean_return",
            "sem_return",
            "normalized",
            "mean_metric",
            "best_arm_online",
            "gap_to_true_interventional",
        ] {
            assert_eq!(a["algos"][algo][key], b["algos"][algo][key], "{env}: {algo}.{key}");
        }
        for seed in 0..SEEDS {
            let cell = format!("cells/{algo}-seed{seed}");
            let (x, y) = (
                read_json(&on_slurm.join(format!("{cell}.json"))),
                read_json(&here.join(format!("{cell}.json"))),
            );
            assert_eq!(x["online_return"], y["online_return"], "{env}: {cell}");
            let weights = |dir: &Path| std::fs::read(dir.join(&cell).join("imitator.safetensors")).unwrap();
            assert!(weights(on_slurm) == weights(here), "{env}: {cell}: other weights");
        }
    }
    if env != "bandit" {
        let ablation = |dir: &Path| read_json(&dir.join("belief_ablation.json"))["cells"].clone();
        assert_eq!(ablation(on_slurm), ablation(here), "{env}: belief ablation");
    }
    for file in ["summary.md", "curves.png", "recording.rrd", "plan.json"] {
        assert!(on_slurm.join(file).is_file(), "{env}: {file} missing");
    }
}

#[test]
fn a_slurm_bench_equals_the_local_bench_and_names_its_failed_cells() {
    let cluster = Cluster::up();
    let root = std::env::temp_dir().join(format!("deconfound-slurm-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let run = |args: Vec<String>| cluster.deconfound(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let envs = ["bandit", "halfcheetah-speed"];
    let mut collects = Vec::new();
    // A `[` in --out is no shell pattern: the tasks must not run in the folder it would match.
    let slurm_out = |env: &str| root.join(format!("{env}-slurm[ab]"));
    for env in envs {
        let on_slurm = slurm_out(env);
        std::fs::create_dir_all(root.join(format!("{env}-slurma"))).unwrap();
        let submitted: Value = serde_json::from_str(&succeeded(
            "bench --launcher slurm",
            &run(bench(
                env,
                &on_slurm,
                &["--launcher", "slurm", "--max-parallel", "2", "--json"],
            )),
        ))
        .unwrap();
        assert_eq!(submitted["tasks"], serde_json::json!([0, 1, 2, 3]), "{env}");
        // While they are queued or running, a resubmission would train the same cells twice.
        let twice = run(bench(env, &on_slurm, &["--launcher", "slurm"]));
        let said = String::from_utf8_lossy(&twice.stderr);
        assert!(
            !twice.status.success() && said.trim_end().lines().count() == 1 && said.contains("still queued or running"),
            "{said}"
        );
        // Also through a link to the folder.
        let link = root.join(format!("{env}-link"));
        std::os::unix::fs::symlink(&on_slurm, &link).unwrap();
        let twice = run(bench(env, &link, &["--launcher", "slurm"]));
        let said = String::from_utf8_lossy(&twice.stderr);
        assert!(
            !twice.status.success() && said.contains("still queued or running"),
            "through a link: {said}"
        );
        collects.push(submitted["collect_job"].as_str().unwrap().to_string());
    }
    for (env, collect) in envs.iter().zip(&collects) {
        let (on_slurm, here) = (slurm_out(env), root.join(format!("{env}-local")));
        succeeded("local bench", &run(bench(env, &here, &[])));
        let logs = on_slurm.join("slurm");
        assert_eq!(cluster.wait_for(collect, &logs), "COMPLETED", "{}", read_logs(&logs));
        assert_same_results(env, &on_slurm, &here);
        let decoy = root.join(format!("{env}-slurma"));
        assert_eq!(
            std::fs::read_dir(&decoy).unwrap().count(),
            0,
            "a task ran in {}",
            decoy.display()
        );
    }

    // A cell that fails: its curve cannot be written (a folder stands at its path). The
    // rerun submits only that cell; its folder names the task's log, and the collect job
    // fails saying which cell did not finish.
    let on_slurm = slurm_out("bandit");
    let logs = on_slurm.join("slurm");
    let failing = "naive-bc-seed1";
    std::fs::remove_file(on_slurm.join(format!("cells/{failing}.json"))).unwrap();
    std::fs::remove_file(on_slurm.join(format!("curves/{failing}.csv"))).unwrap();
    std::fs::create_dir_all(on_slurm.join(format!("curves/{failing}.csv"))).unwrap();
    let dry = succeeded(
        "bench --dry-run",
        &run(bench("bandit", &on_slurm, &["--launcher", "slurm", "--dry-run"])),
    );
    assert!(dry.contains("#SBATCH --array=1\n"), "{dry}");
    let resubmitted: Value = serde_json::from_str(&succeeded(
        "bench --launcher slurm (rerun)",
        &run(bench("bandit", &on_slurm, &["--launcher", "slurm", "--json"])),
    ))
    .unwrap();
    assert_eq!(resubmitted["tasks"], serde_json::json!([1]));
    let collect = resubmitted["collect_job"].as_str().unwrap().to_string();
    assert_eq!(cluster.wait_for(&collect, &logs), "FAILED", "{}", read_logs(&logs));
    let task = read_json(&on_slurm.join(format!("cells/{failing}/task.json")));
    assert_eq!(task["failed"], true);
    let task_log = PathBuf::from(task["log"].as_str().unwrap());
    assert!(
        std::fs::read_to_string(&task_log).unwrap().contains("error: "),
        "{}",
        task_log.display()
    );
    let collect_log = std::fs::read_to_string(logs.join(format!("collect-{collect}.log"))).unwrap();
    let said: Vec<&str> = collect_log.lines().collect();
    assert_eq!(said.len(), 1, "{collect_log}");
    assert!(
        said[0].starts_with("error: 1 of 4 cells have not finished: naive-bc/1 (failed, log ")
            && said[0].contains(task_log.to_str().unwrap()),
        "{collect_log}"
    );
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn cell_and_collect_refuse_bad_input_in_one_line() {
    use common::one_line_error;
    let dir = std::env::temp_dir().join(format!("deconfound-slurm-plan-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.to_str().unwrap();
    let e = one_line_error(&["collect", "--out", out]);
    assert!(e.contains("plan.json"), "{e}");
    let e = one_line_error(&["cell", "--out", out, "--index", "0"]);
    assert!(e.contains("plan.json"), "{e}");
    let args = [
        "bench",
        "--env",
        "bandit",
        "--preset",
        "smoke",
        "--algos",
        "naive-bc",
        "--seeds",
        "1",
        "--out",
        out,
        "--launcher",
        "slurm",
        "--dry-run",
    ];
    let printed = String::from_utf8_lossy(&common::succeeds(&args).stdout).to_string();
    assert!(
        printed.contains("#SBATCH --array=0\n") && printed.contains("--dependency=afterany:"),
        "{printed}"
    );
    assert!(!dir.join("plan.json").exists(), "a dry run writes nothing");
    // With --json, one JSON object: the scripts, the commands and the cells.
    let mut as_json = args.to_vec();
    as_json.push("--json");
    let dry: Value = serde_json::from_slice(&common::succeeds(&as_json).stdout).unwrap();
    assert_eq!(
        (&dry["dry_run"], &dry["cells"]),
        (&Value::Bool(true), &serde_json::json!(["naive-bc/0"]))
    );
    assert!(dry["cells_script"]["text"]
        .as_str()
        .unwrap()
        .contains("#SBATCH --array=0\n"));
    assert_eq!(dry["submit"].as_array().map(Vec::len), Some(2));
    // A sweep's dry run: one object for every strength, and no folder or lock made.
    let sweep_out = dir.with_extension("sweep");
    let sweep: Value = serde_json::from_slice(
        &common::succeeds(&[
            "sweep",
            "--env",
            "halfcheetah-speed",
            "--values",
            "0,0.5",
            "--algos",
            "naive-bc",
            "--seeds",
            "1",
            "--preset",
            "smoke",
            "--out",
            sweep_out.to_str().unwrap(),
            "--launcher",
            "slurm",
            "--dry-run",
            "--json",
        ])
        .stdout,
    )
    .unwrap();
    let values: Vec<&Value> = sweep["levels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| &l["value"])
        .collect();
    assert_eq!(values, [&serde_json::json!(0.0), &serde_json::json!(0.5)]);
    assert!(!sweep_out.exists(), "a sweep's dry run made {}", sweep_out.display());
    // An squeue that fails: the submission is refused before the folder is made.
    let bin = std::env::temp_dir().join(format!("deconfound-slurm-fake-{}", std::process::id()));
    std::fs::create_dir_all(&bin).unwrap();
    let fake = bin.join("squeue");
    std::fs::write(
        &fake,
        "#!/bin/sh\necho 'slurm_load_jobs error: Unable to contact slurm controller' >&2\nexit 1\n",
    )
    .unwrap();
    std::fs::set_permissions(&fake, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let path = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap_or_default());
    let refused = std::process::Command::new(env!("CARGO_BIN_EXE_deconfound"))
        .args(&args[..args.len() - 1])
        .env("PATH", path)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && e.trim_end().lines().count() == 1, "{e}");
    assert!(e.contains("squeue failed") && e.contains("Unable to contact"), "{e}");
    assert!(!dir.exists(), "a refused submission leaves no folder behind");
    let _ = std::fs::remove_dir_all(&bin);
    let e = one_line_error(&["bench", "--env", "bandit", "--partition", "gpu"]);
    assert!(e.contains("--launcher slurm"), "{e}");
    let e = one_line_error(&[
        "bench",
        "--env",
        "bandit",
        "--launcher",
        "slurm",
        "--dry-run",
        "--partition",
        "a b",
        "--out",
        out,
    ]);
    assert!(e.contains("--partition"), "{e}");
    // A plan of one cell, its cells run here one by one, then collected.
    common::succeeds(&[
        "bench", "--env", "bandit", "--preset", "smoke", "--algos", "naive-bc", "--seeds", "1", "--out", out,
    ]);
    let e = one_line_error(&["cell", "--out", out, "--index", "1"]);
    assert!(e.contains("outside the plan"), "{e}");
    let e = one_line_error(&["cell", "--out", out]);
    assert!(e.contains("--index"), "{e}");
    std::fs::remove_file(dir.join("cells/naive-bc-seed0.json")).unwrap();
    let e = one_line_error(&["collect", "--out", out]);
    assert!(e.contains("1 of 1 cells have not finished: naive-bc/0"), "{e}");
    common::succeeds(&["cell", "--out", out, "--index", "0"]);
    let again = common::succeeds(&["cell", "--out", out, "--index", "0"]);
    assert!(String::from_utf8_lossy(&again.stderr).contains("finished already"));
    common::succeeds(&["collect", "--out", out]);
    assert!(dir.join("summary.json").is_file());
    let _ = std::fs::remove_dir_all(&dir);
}
