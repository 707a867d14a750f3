//! `deconfound sweep`: the bench over a list of confounding strengths (values of
//! `--indicator-noise`), one bench folder per strength, and a summary of how each
//! learner's normalised score moves with the strength.

use super::slurm::{Launcher, SlurmArgs};
use super::{print_json, take_output_folder, BenchArgs, COMMIT};
use crate::commands::options::{EnvArgs, LearnerArgs, RerunArgs};
use crate::commands::plot::{write_png, Panel, Series};
use crate::commands::support::command_line;
use agents::orchestration::learners::Algo;
use agents::presets::Preset;
use agents::records::checkpoint::{load_json, save_json, write_atomic};
use anyhow::{bail, Context};
use clap::Args;
use envs::{AntIndicator, EnvKind};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The learners a sweep compares unless told otherwise.
const DEFAULT_ALGOS: [Algo; 7] = [
    Algo::OracleBc,
    Algo::NaiveBc,
    Algo::MarkovBc,
    Algo::Dagger,
    Algo::Deconfounded,
    Algo::DeconfoundedOffline,
    Algo::ExactBelief,
];

#[derive(Args, Debug)]
pub struct SweepArgs {
    /// Environment: halfcheetah-speed or ant-goal (the bandit has no strength to sweep).
    #[arg(long)]
    env: EnvKind,
    /// Confounding strengths, comma-separated values of --indicator-noise (default:
    /// 0,0.1,0.2,0.35,0.5 on halfcheetah-speed, the probability that the indicator is a
    /// random sign; 0,2.5,5,10,20 on ant-goal, the indicator noise's standard deviation in m).
    #[arg(long, value_delimiter = ',', value_name = "V1,V2,...")]
    values: Option<Vec<f64>>,
    /// Comma-separated learners (default: oracle-bc, naive-bc, markov-bc, dagger,
    /// deconfounded, deconfounded-offline, exact-belief where it runs).
    #[arg(long, value_delimiter = ',')]
    algos: Option<Vec<String>>,
    /// Training seeds per learner and strength.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=super::plan::MAX_SEEDS))]
    seeds: u64,
    #[arg(long, default_value = "cpu")]
    preset: Preset,
    /// Output folder (default: results/sweeps/<env>). Each strength is a bench folder in it,
    /// `indicator-noise-<value>`; a rerun reuses their finished cells.
    #[arg(long)]
    out: Option<PathBuf>,
    /// The bench that is the sweep's level at the env's default strength (default:
    /// results/<env> when --out is left out). The sweep reads that level's scores from its
    /// summary instead of training a second bench of the same setting, so one setting has
    /// one number; run the bench first. Without it (an --out of your own), the level trains
    /// in the sweep's folder like the others.
    #[arg(long, value_name = "DIR")]
    default_bench: Option<PathBuf>,
    /// ant-goal only: the indicator's encoding, as for `bench`.
    #[arg(long, value_name = "ENCODING")]
    indicator: Option<AntIndicator>,
    #[command(flatten)]
    learner: LearnerArgs,
    #[command(flatten)]
    rerun: RerunArgs,
    /// Where the cells run, as for `bench`. With `slurm` every strength is submitted; rerun
    /// the sweep once their collect jobs have finished to write its summary.
    #[arg(long, value_enum, default_value_t)]
    launcher: Launcher,
    #[command(flatten)]
    slurm: SlurmArgs,
    /// Write the summary of only the strengths asked for, though the summary in --out has
    /// others (without it such a sweep is refused: its summary would replace the fuller one).
    #[arg(long)]
    subset: bool,
    /// Also print the sweep's summary.json on stdout.
    #[arg(long)]
    json: bool,
}

/// What a learner scored at one strength (from that bench's summary.json).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct PointScore {
    mean_return: f64,
    normalized: f64,
    ci95: [f64; 2],
    iqm: f64,
    mean_metric: f64,
    /// Absent from summaries written before they were recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    seed_sd: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    worst_seed: Option<agents::orchestration::stats::WorstSeed>,
}

#[derive(Debug, Serialize, Deserialize)]
struct Point {
    value: f64,
    /// The strength's bench folder, relative to the sweep's.
    bench: String,
    /// Training seeds per learner at this strength.
    seeds: u64,
    algos: BTreeMap<String, PointScore>,
    #[serde(skip_serializing_if = "Option::is_none")]
    p_deconfounded_beats_naive: Option<f64>,
}

#[derive(Debug, Serialize)]
struct SweepSummary {
    env: String,
    preset: String,
    seeds: u64,
    knob: &'static str,
    /// What the knob means on this env.
    knob_meaning: String,
    values: Vec<f64>,
    points: Vec<Point>,
    /// The metric of `mean_metric`.
    metric_name: String,
    statistics: String,
    commit: &'static str,
    command: String,
    /// Elapsed time of this invocation.
    wall_s: f64,
    /// Training and evaluation time of every cell of every strength.
    cells_wall_s: f64,
}

/// What one strength's bench would submit in a dry run.
#[derive(Serialize)]
struct DryRunLevel {
    value: f64,
    #[serde(flatten)]
    dry_run: super::slurm::DryRun,
}

/// The part of a bench's summary.json a sweep reads.
#[derive(Deserialize)]
struct LevelSummary {
    seeds: u64,
    algos: BTreeMap<String, PointScore>,
    #[serde(default)]
    p_deconfounded_beats_naive: Option<f64>,
    metric_name: String,
    statistics: String,
    cells_wall_s: f64,
}

fn default_values(kind: EnvKind) -> anyhow::Result<Vec<f64>> {
    Ok(match kind {
        EnvKind::HalfCheetahSpeed => vec![0.0, 0.1, 0.2, 0.35, 0.5],
        EnvKind::AntGoal => vec![0.0, 2.5, 5.0, 10.0, 20.0],
        EnvKind::Bandit => bail!(
            "the bandit has no confounding-strength option (its confounding is exact); sweep halfcheetah-speed or ant-goal"
        ),
    })
}

fn knob_meaning(kind: EnvKind, indicator: Option<AntIndicator>) -> String {
    match (kind, indicator) {
        (EnvKind::HalfCheetahSpeed, _) => "probability that the indicator is replaced by a random sign".into(),
        (_, Some(AntIndicator::Polar)) => {
            "standard deviation of the noise on the polar indicator (distance m, heading rad)".into()
        }
        _ => "standard deviation (m) of the noise on the cartesian indicator".into(),
    }
}

/// `indicator-noise-<value>`: a strength's bench folder.
fn level_dir(value: f64) -> String {
    format!("indicator-noise-{value}")
}

/// `to` as seen from the folder `from` (both made absolute from the working directory).
fn relative_path(from: &Path, to: &Path) -> String {
    let (Ok(from), Ok(to)) = (std::path::absolute(from), std::path::absolute(to)) else {
        return to.display().to_string();
    };
    let (f, t): (Vec<_>, Vec<_>) = (from.components().collect(), to.components().collect());
    let common = f.iter().zip(&t).take_while(|(a, b)| a == b).count();
    let mut out = PathBuf::new();
    for _ in common..f.len() {
        out.push("..");
    }
    for c in &t[common..] {
        out.push(c);
    }
    out.display().to_string()
}

/// Checks that the bench in `dir` is the sweep level `level` (the env's default strength):
/// the same env, preset, budget and environment, with a summary that has every learner of
/// the sweep. Its scores then stand for that level.
fn check_default_bench(dir: &Path, level: &BenchArgs, algos: &[String]) -> anyhow::Result<()> {
    let want = level.plan()?;
    let fix = format!(
        "run `deconfound bench --env {} --preset {} --out {}` first, or pass --default-bench with another bench",
        want.kind,
        want.preset,
        dir.display()
    );
    let have = super::plan::Plan::load(dir).with_context(|| format!("the default strength's bench: {fix}"))?;
    let same = have.kind == want.kind
        && have.preset == want.preset
        && have.kind.resolve(&have.env()) == want.kind.resolve(&want.env())
        && want
            .algos
            .iter()
            .all(|a| have.algos.contains(a) && have.budget.of_learner(*a) == want.budget.of_learner(*a));
    if !same {
        bail!(
            "{} is not this sweep's bench at the default strength (another env, preset, budget or environment, or it lacks some of {}); {fix}",
            dir.display(),
            algos.join(", ")
        );
    }
    if !dir.join("summary.json").is_file() {
        bail!("{} has no summary.json yet; {fix}", dir.display());
    }
    Ok(())
}

pub fn run(args: SweepArgs) -> anyhow::Result<()> {
    let start = Instant::now();
    let kind = args.env;
    // Also what refuses the bandit, which has no strength to sweep.
    let defaults = default_values(kind)?;
    args.slurm.refuse_unless(args.launcher)?;
    let mut values = args.values.clone().unwrap_or(defaults);
    if values.iter().any(|v| !v.is_finite()) {
        bail!("--values must be finite numbers");
    }
    // Each names a folder, `indicator-noise-<value>`: 1e-320 would be 330 digits long.
    if let Some(v) = values.iter().find(|v| v.to_string().len() > 24) {
        bail!("--values {v:?} is written with too many digits for a folder name; round it");
    }
    // −0 is the strength 0 (and would name a second folder for it, `indicator-noise--0`).
    for v in values.iter_mut().filter(|v| **v == 0.0) {
        *v = 0.0;
    }
    values.sort_by(f64::total_cmp);
    if let Some(w) = values.windows(2).find(|w| w[0] == w[1]) {
        bail!("--values names {} twice; name each strength once", w[0]);
    }
    let algos: Vec<String> = match &args.algos {
        Some(a) => a.clone(),
        None => {
            let options = envs::EnvOptions {
                indicator: args.indicator,
                ..Default::default()
            };
            DEFAULT_ALGOS
                .iter()
                .filter(|a| a.runs_with(kind, &options))
                .map(|a| a.name().to_string())
                .collect()
        }
    };
    let root = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("results").join("sweeps").join(kind.name()));
    // Every strength's bench, checked (options, learners, budget) before any work starts.
    let levels: Vec<(f64, BenchArgs)> = values
        .iter()
        .map(|&value| {
            let bench = BenchArgs {
                env: kind,
                algos: Some(algos.clone()),
                seeds: args.seeds,
                preset: args.preset,
                out: Some(root.join(level_dir(value))),
                env_args: EnvArgs {
                    indicator_noise: Some(value),
                    indicator: args.indicator,
                },
                learner: args.learner.clone(),
                rerun: args.rerun.clone(),
                subset: false,
                launcher: args.launcher,
                slurm: args.slurm.clone(),
                json: false,
            };
            bench
                .plan()
                .with_context(|| format!("--values {value:?}"))
                .map(|_| (value, bench))
        })
        .collect::<anyhow::Result<_>>()?;
    let default_bench = args
        .default_bench
        .clone()
        .or_else(|| args.out.is_none().then(|| Path::new("results").join(kind.name())));
    // The level at the env's default strength, when a bench stands for it.
    let default_level = match &default_bench {
        Some(dir) => levels
            .iter()
            .find(|(_, bench)| bench.is_default_strength())
            .map(|(value, bench)| check_default_bench(dir, bench, &algos).map(|()| *value))
            .transpose()?,
        None => None,
    };
    // A dry run writes nothing, the sweep's folder and lock included.
    let dry_run = args.launcher == Launcher::Slurm && args.slurm.dry_run();
    let _lock = if dry_run {
        None
    } else {
        Some(take_output_folder(&root)?)
    };
    refuse_to_shrink(&root, kind, args.preset, &values, args.subset)?;
    let mut dry_runs = Vec::new();
    for (value, bench) in levels {
        if Some(value) == default_level {
            eprintln!(
                "sweep {}: --indicator-noise {value} is the default bench in {}",
                kind.name(),
                default_bench
                    .as_deref()
                    .map_or_else(String::new, |d| d.display().to_string())
            );
            continue;
        }
        eprintln!("sweep {}: --indicator-noise {value}", kind.name());
        if let Some(dry) = super::launch(&bench).with_context(|| format!("--indicator-noise {value}"))? {
            dry_runs.push(DryRunLevel { value, dry_run: dry });
        }
    }
    if dry_run {
        if args.json {
            return print_json(&serde_json::json!({ "dry_run": true, "levels": dry_runs }));
        }
        for level in &dry_runs {
            println!("# --indicator-noise {}", level.value);
            level.dry_run.print();
        }
        return Ok(());
    }
    let level_folder = |v: f64| match (&default_bench, default_level) {
        (Some(dir), Some(d)) if d == v => dir.clone(),
        _ => root.join(level_dir(v)),
    };
    let pending: Vec<String> = values
        .iter()
        .map(|&v| level_folder(v))
        .filter(|d| !d.join("summary.json").is_file())
        .map(|d| d.display().to_string())
        .collect();
    if !pending.is_empty() {
        eprintln!(
            "submitted; {} have no summary yet: rerun this sweep when their collect jobs have finished",
            pending.join(", ")
        );
        return Ok(());
    }
    let summary = gather(kind, &args, &values, &root, &level_folder, &algos, start)?;
    save_json(&root.join("summary.json"), &summary)?;
    write_atomic(&root.join("summary.md"), markdown(&summary).as_bytes())?;
    write_png(
        &root.join("sweep.png"),
        &format!("{} — confounding sweep, {} preset", summary.env, summary.preset),
        &[panel(&summary)],
    )?;
    eprintln!("wrote {}/summary.json, summary.md and sweep.png", root.display());
    if args.json {
        print_json(&summary)?;
    }
    Ok(())
}

/// Refuses a sweep whose summary would drop strengths that the summary already in `root`
/// has, unless it is a subset.
fn refuse_to_shrink(root: &Path, kind: EnvKind, preset: Preset, values: &[f64], subset: bool) -> anyhow::Result<()> {
    let path = root.join("summary.json");
    if root.join("plan.json").is_file() {
        bail!(
            "{} is a bench's folder (it holds plan.json), not a sweep's; choose another --out",
            root.display()
        );
    }
    if !path.exists() {
        // Without a sweep's summary, files of its names are someone else's.
        return super::super::support::refuse_to_replace(
            root,
            &["summary.md", "sweep.png"],
            "it is not a sweep's folder (it has no summary.json), and a sweep would replace them; choose another --out",
        );
    }
    #[derive(Deserialize)]
    struct Values {
        values: Vec<f64>,
        env: String,
        preset: String,
    }
    let old: Values = load_json(&path)?;
    // `--subset` means fewer strengths of the same sweep, never another sweep.
    if old.env != kind.name() || old.preset != preset.name() {
        bail!(
            "{} is the folder of a sweep of {} ({} preset); choose another --out",
            root.display(),
            old.env,
            old.preset
        );
    }
    if subset {
        return Ok(());
    }
    let left_out: Vec<String> = old
        .values
        .iter()
        .filter(|v| !values.contains(v))
        .map(|v| v.to_string())
        .collect();
    if !left_out.is_empty() {
        bail!(
            "{} summarises strengths this sweep leaves out ({}); name them in --values too, pass --subset to summarise only these, or use another --out",
            path.display(),
            left_out.join(", ")
        );
    }
    Ok(())
}

/// The sweep's summary from its strengths' bench summaries.
fn gather(
    kind: EnvKind,
    args: &SweepArgs,
    values: &[f64],
    root: &Path,
    level_folder: &dyn Fn(f64) -> PathBuf,
    algos: &[String],
    start: Instant,
) -> anyhow::Result<SweepSummary> {
    let mut points = Vec::new();
    let (mut metric_name, mut statistics, mut cells_wall_s) = (String::new(), String::new(), 0.0);
    for &value in values {
        let dir = level_folder(value);
        let mut level: LevelSummary =
            load_json(&dir.join("summary.json")).with_context(|| format!("the bench of --indicator-noise {value}"))?;
        // A default bench may hold more learners than the sweep compares.
        level.algos.retain(|name, _| algos.contains(name));
        metric_name = level.metric_name;
        statistics = level.statistics;
        cells_wall_s += level.cells_wall_s;
        points.push(Point {
            value,
            bench: relative_path(root, &dir),
            seeds: level.seeds,
            algos: level.algos,
            p_deconfounded_beats_naive: level.p_deconfounded_beats_naive,
        });
    }
    Ok(SweepSummary {
        env: kind.name().to_string(),
        preset: args.preset.name().to_string(),
        seeds: args.seeds,
        knob: "indicator_noise",
        knob_meaning: knob_meaning(kind, args.indicator),
        values: values.to_vec(),
        points,
        metric_name,
        statistics,
        commit: COMMIT,
        command: command_line(),
        wall_s: start.elapsed().as_secs_f64(),
        cells_wall_s,
    })
}

fn markdown(s: &SweepSummary) -> String {
    let algos: Vec<&String> = s.points.first().map(|p| p.algos.keys().collect()).unwrap_or_default();
    let mut md = format!(
        "# {} — confounding sweep, {} preset\n\nCommand: `{}`  \nCommit: `{}`  \nKnob: `--indicator-noise`, the {}. Each row is the bench in its folder (the env's default strength: its default bench), with its own number of training seeds; cells: {:.0} s in all.\n\nNormalised score [95% CI]:\n\n| indicator noise | seeds | {} | P(deconfounded > naive BC) |\n| --- | --- |{} --- |\n",
        s.env,
        s.preset,
        s.command,
        s.commit,
        s.knob_meaning,
        s.cells_wall_s,
        algos.iter().map(|a| recording::markdown::cell(a)).collect::<Vec<_>>().join(" | "),
        " --- |".repeat(algos.len()),
    );
    for p in &s.points {
        let cells: Vec<String> = algos
            .iter()
            .map(|a| match p.algos.get(*a) {
                Some(x) => format!("{:.3} [{:.3}, {:.3}]", x.normalized, x.ci95[0], x.ci95[1]),
                None => "—".into(),
            })
            .collect();
        let p_beats = p.p_deconfounded_beats_naive.map_or("—".into(), |v| format!("{v:.3}"));
        md.push_str(&format!(
            "| [{}]({}/summary.md) | {} | {} | {p_beats} |\n",
            p.value,
            p.bench,
            p.seeds,
            cells.join(" | ")
        ));
    }
    if let Some(few) = s
        .points
        .iter()
        .map(|p| p.seeds)
        .min()
        .and_then(agents::orchestration::stats::few_seeds_caution)
    {
        md.push_str(&format!("\n**Few seeds:** at the level with fewest, {few}.\n"));
    }
    md.push_str(&format!("\nStatistics: {}.\n", s.statistics));
    md
}

/// Pairs of numbers: (x, y) points, (low, high) band ends.
type XY = (f64, f64);

/// Normalised score against strength, one line per learner with its 95% band.
fn panel(s: &SweepSummary) -> Panel {
    let algos: Vec<String> = s
        .points
        .first()
        .map(|p| p.algos.keys().cloned().collect())
        .unwrap_or_default();
    let series = algos
        .iter()
        .map(|name| {
            let (points, band): (Vec<XY>, Vec<XY>) = s
                .points
                .iter()
                .filter_map(|p| {
                    p.algos
                        .get(name)
                        .map(|x| ((p.value, x.normalized), (x.ci95[0], x.ci95[1])))
                })
                .unzip();
            Series {
                name: name.clone(),
                points,
                color: super::report::color_of(name),
                thin: false,
                band: Some(band),
            }
        })
        .collect();
    Panel {
        title: "normalised score against confounding strength".into(),
        x_label: format!("indicator noise: {}", s.knob_meaning),
        y_label: "normalised score (95% CI)".into(),
        series,
    }
}
