//! What a bench writes from its cells: `summary.md`'s table, `curves.png` and the rerun
//! recording (every cell's curve, seed 0 of every learner replayed).

use super::record::Cell;
use super::summary::Summary;
use super::COMMIT;
use agents::orchestration::learners;
use agents::orchestration::learners::Algo;
use agents::records::curve::CurvePoint;
use envs::EnvKind;
use std::collections::BTreeMap;
use std::path::Path;

/// Evaluation episodes replayed per learner (seed 0) in the bench's recording, chosen
/// among all the evaluation episodes to spread over θ.
const RECORDED_EPISODES: usize = 4;

/// The bench's rerun recording: every learner's learning curve (the mean over its seeds,
/// from start to end of training) beside the expert's and the random policy's returns, and
/// seed 0 of every learner replayed from its checkpoint on evaluation episodes spread over
/// θ (3D scenes, the task's quantity, beliefs). Its name and id carry the env's options
/// and its folder, so that no two benches' recordings merge in a viewer.
pub(super) fn record(path: &Path, summary: &Summary, cells: &[Cell], cells_dir: &Path) -> anyhow::Result<()> {
    let kind: EnvKind = summary.env.parse().map_err(anyhow::Error::msg)?;
    let name = format!(
        "deconfound bench {kind} {}{}",
        summary.preset,
        option_flags(&summary.env_options)
    );
    let learners: std::collections::BTreeSet<&str> = cells.iter().map(|c| c.algo.as_str()).collect();
    let variant = variant(&option_flags(&summary.env_options), &learners);
    let mut rec = recording::Recording::create(path, kind, &variant, &name)?;
    rec.properties(&[
        ("env", summary.env.clone()),
        ("preset", summary.preset.clone()),
        ("commit", COMMIT.to_string()),
        ("command", summary.command.clone()),
    ])?;
    rec.summary(&markdown(summary))?;
    let rgb = super::super::plot::rgb;
    if kind != EnvKind::Bandit {
        for (name, value) in [("expert", summary.expert_return), ("random", summary.random_return)] {
            let label = format!("{name} (evaluation return)");
            rec.reference_line(name, &label, "rollout_return", value, rgb(color_of(name)))?;
        }
    }
    let learners: std::collections::BTreeSet<&str> = cells.iter().map(|c| c.algo.as_str()).collect();
    for learner in learners {
        let mine: Vec<&Cell> = cells.iter().filter(|c| c.algo == learner).collect();
        let label = format!("{learner} (mean of {})", seeds(mine.len() as u64));
        rec.style(learner, &label, rgb(color_of(learner)));
        rec.curve_by_progress(learner, &mean_curve(&mine))?;
    }
    let options = summary.env_options.with_horizon(summary.budget.horizon);
    let candidates = summary.budget.eval_seeds();
    let seeds = recording::spread_seeds(kind, &options, &candidates, RECORDED_EPISODES)?;
    for cell in cells.iter().filter(|c| c.seed == 0) {
        let (run, label, color) = run_style(&cell.algo, cell.seed);
        rec.style(&run, &label, color);
        let (imitator, meta) = learners::load(&cells_dir.join(format!("{}-seed0", cell.algo)), Some(kind))?;
        rec.policy_episodes(&run, kind, &meta.env(), &seeds, imitator.actor(seeds.len())?.as_mut())?;
    }
    rec.finish()?;
    Ok(())
}

/// The env options as the flags that set them (none for the defaults).
/// What sets a bench's layout apart from another's of the same env, for its recording's
/// application id: its options by name, and a hash of its options and learners (two
/// benches that differ only in their learners lay out other views).
fn variant(flags: &str, learners: &std::collections::BTreeSet<&str>) -> String {
    let slug: String = flags
        .split_whitespace()
        .map(|w| {
            w.trim_start_matches("--")
                .chars()
                .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
                .collect::<String>()
        })
        .collect::<Vec<_>>()
        .join("-");
    let key = format!("{flags} {}", learners.iter().copied().collect::<Vec<_>>().join(","));
    // Stable across builds: the same bench gets the same id every time.
    let hash = agents::records::temporary::fnv1a(key.as_bytes());
    let named = if slug.is_empty() {
        String::new()
    } else {
        format!("-{slug}")
    };
    format!("{named}-{:06x}", hash & 0xff_ffff)
}

fn option_flags(options: &envs::EnvOptions) -> String {
    let mut flags = String::new();
    if let Some(indicator) = options.indicator {
        flags.push_str(&format!(" --indicator {indicator}"));
    }
    if let Some(noise) = options.indicator_noise {
        flags.push_str(&format!(" --indicator-noise {noise}"));
    }
    if let Some(horizon) = options.horizon {
        flags.push_str(&format!(" --horizon {horizon}"));
    }
    flags
}

/// The mean over seeds of the learning curves: at each point the curves all have, every
/// value they all have.
fn mean_curve(cells: &[&Cell]) -> Vec<CurvePoint> {
    let len = cells.iter().map(|c| c.curve.len()).min().unwrap_or(0);
    (0..len)
        .map(|i| {
            let first = &cells[0].curve[i];
            let mut point = CurvePoint::new(first.iteration, first.grad_steps);
            for name in first.values.keys() {
                let ys: Vec<f64> = cells
                    .iter()
                    .filter_map(|c| c.curve[i].values.get(name).copied())
                    .collect();
                if ys.len() == cells.len() {
                    point
                        .values
                        .insert(name.clone(), ys.iter().sum::<f64>() / ys.len() as f64);
                }
            }
            point
        })
        .collect()
}

/// The mean over seeds of one named value of the learning curves, against `x`.
fn mean_series(cells: &[&Cell], value: &str, x: fn(&CurvePoint) -> f64) -> Vec<(f64, f64)> {
    mean_curve(cells)
        .iter()
        .filter_map(|p| p.values.get(value).map(|y| (x(p), *y)))
        .collect()
}

/// A run's name in recordings (`<learner>/seed<S>`, the entity path under `train/`), its
/// label and its colour: the same in a bench's recording and in the live ones.
pub(crate) fn run_style(learner: &str, seed: u64) -> (String, String, [u8; 3]) {
    (
        format!("{learner}/seed{seed}"),
        format!("{learner} seed {seed}"),
        super::super::plot::rgb(color_of(learner)),
    )
}

/// A run's score on the evaluation seeds, as a point at the iteration its `curve` ended.
pub(crate) fn scores(curve: &[CurvePoint], eval_return: f64, eval_metric: f64) -> CurvePoint {
    let last = curve.last();
    CurvePoint {
        iteration: last.map_or(0, |p| p.iteration),
        grad_steps: last.map_or(0, |p| p.grad_steps),
        values: BTreeMap::from([
            ("eval_return".to_string(), eval_return),
            ("eval_metric".to_string(), eval_metric),
        ]),
    }
}

/// A learner's (or reference's) colour, the same in every panel and every env's figure:
/// a slot in plotters' Palette99, in the order expert, random, then `Algo::ALL`. The six
/// learners of a robot bench take hues far apart (green oracle BC, purple naive BC, blue
/// DAgger, red deconfounded, orange for its offline variant, brown GAIL, teal
/// exact-belief); the references are navy and grey, and the bandit's exact answers yellow
/// and cyan.
pub(super) fn color_of(name: &str) -> usize {
    const SLOTS: [usize; Algo::ALL.len() + 2] = [18, 19, 2, 6, 1, 5, 3, 0, 4, 12, 10, 8];
    ["expert", "random"]
        .into_iter()
        .chain(Algo::ALL.iter().map(|a| a.name()))
        .position(|n| n == name)
        .and_then(|i| SLOTS.get(i).copied())
        // Anything else (a learner added later): olive, unused above.
        .unwrap_or(16)
}

/// The figure of a bench: the imitation loss of every learner over training, and either
/// the bandit's best-arm curves (the paper's Figure 7.4) or the return of the learners'
/// own rollouts during training against the final evaluation returns.
pub(super) fn panels(s: &Summary, cells: &[Cell], algos: &[Algo]) -> Vec<super::super::plot::Panel> {
    use super::super::plot::{Panel, Series};
    let of = |a: &Algo| -> Vec<&Cell> { cells.iter().filter(|c| c.algo == a.name()).collect() };
    let loss = Panel {
        title: "imitation loss (NLL of the expert's or labelled actions)".into(),
        x_label: "gradient steps".into(),
        y_label: "mean NLL".into(),
        series: algos
            .iter()
            .filter_map(|a| {
                let mine = of(a);
                let name = match a {
                    Algo::Deconfounded | Algo::DeconfoundedOffline => "policy_nll",
                    _ => "loss",
                };
                let points = mean_series(&mine, name, |p| p.grad_steps as f64);
                (!points.is_empty()).then(|| Series {
                    name: a.name().to_string(),
                    points,
                    color: color_of(a.name()),
                    thin: false,
                    band: None,
                })
            })
            .collect(),
    };
    let bandit = s.algos.values().any(|a| a.best_arm_online.is_some());
    let second = if bandit {
        Panel {
            title: "P(best arm) on the learners' own rollouts".into(),
            x_label: "step t".into(),
            y_label: "probability".into(),
            series: s
                .algos
                .iter()
                .filter_map(|(name, a)| {
                    a.best_arm_online.as_ref().map(|c| Series {
                        name: name.clone(),
                        points: c.iter().enumerate().map(|(t, p)| (t as f64, *p)).collect(),
                        color: color_of(name),
                        thin: false,
                        band: None,
                    })
                })
                .collect(),
        }
    } else {
        let iterations = cells.iter().map(|c| c.curve.len()).max().unwrap_or(1).max(1) as f64;
        let flat = |name: String, color: usize, y: f64| Series {
            name,
            points: vec![(0.0, y), (iterations - 1.0, y)],
            color,
            thin: false,
            band: None,
        };
        let mut series = vec![
            flat("expert".into(), color_of("expert"), s.expert_return),
            flat("random".into(), color_of("random"), s.random_return),
        ];
        for (name, a) in &s.algos {
            series.push(flat(format!("{name} (evaluation)"), color_of(name), a.mean_return));
        }
        for a in algos {
            let points = mean_series(&of(a), "rollout_return", |p| p.iteration as f64);
            if !points.is_empty() {
                series.push(Series {
                    name: format!("{a} (own rollouts in training)"),
                    points,
                    color: color_of(a.name()),
                    thin: true,
                    band: None,
                });
            }
        }
        Panel {
            title: "episode return".into(),
            x_label: "training iteration".into(),
            y_label: "return".into(),
            series,
        }
    };
    vec![loss, second]
}

/// The bench's env with the options that set it apart (a sweep's level, polar's
/// indicator): what its headings name first.
pub(super) fn title(s: &Summary) -> String {
    format!("{}{}", s.env, option_flags(&s.env_options))
}

/// "1 seed", "3 seeds".
pub(super) fn seeds(n: u64) -> String {
    if n == 1 {
        "1 seed".to_string()
    } else {
        format!("{n} seeds")
    }
}

/// A mean ± its standard error over seeds, to two decimals: "n/a" for one seed, where
/// there is no spread to estimate.
fn plus_minus(mean: f64, sem: f64, seeds: u64) -> String {
    if seeds < 2 {
        format!("{mean:.2} ± n/a")
    } else {
        format!("{mean:.2} ± {sem:.2}")
    }
}

pub(super) fn markdown(s: &Summary) -> String {
    let set = match s.eval_set {
        agents::acting::eval::EvalSet::Report => "fixed seeds",
        agents::acting::eval::EvalSet::Validation => "the validation seeds (not the reported ones)",
    };
    let mut md = format!(
        "# {} — {} preset, {}\n\nCommand: `{}`  \nCommit: `{}`  \nEvaluation: {} episodes of {} steps on {set}; random policy return {:.2}, expert return {:.2} ({} {:.3}).\n\n",
        title(s), s.preset, seeds(s.seeds), s.command, s.commit, s.eval_episodes, s.horizon, s.random_return, s.expert_return, s.metric_name, s.expert_metric
    );
    if let Some(caution) = &s.caution {
        md.push_str(&format!("**Few seeds:** {caution}.\n\n"));
    }
    let trained_by: Vec<String> = s.cell_commits.iter().map(|(c, n)| format!("`{c}` ({n})")).collect();
    md.push_str(&format!(
        "Cells trained by: {}; {:.0} s of cell time in all.\n\n",
        trained_by.join(", "),
        s.cells_wall_s
    ));
    let bandit = s.algos.values().any(|a| a.gap_to_true_conditional.is_some());
    if bandit {
        md.push_str("| learner | return (mean ± sem) | normalised [95% CI] | seed sd | worst seed | IQM | best arm online, t = 99 | gap to true-conditional (online / expert) | gap to true-interventional (online / expert) | wall s |\n");
        md.push_str("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
    } else {
        md.push_str(&format!(
            "| learner | return (mean ± sem over seeds) | normalised [95% CI] | seed sd | worst seed | IQM | {} | wall s (all seeds) |\n",
            recording::markdown::cell(&s.metric_name)
        ));
        md.push_str("| --- | --- | --- | --- | --- | --- | --- | --- |\n");
    }
    for (name, a) in &s.algos {
        let name = recording::markdown::cell(name);
        let spread = format!(
            "{:.3} | {:.3} (seed {})",
            a.seed_sd, a.worst_seed.normalized, a.worst_seed.seed
        );
        match (&a.gap_to_true_conditional, &a.gap_to_true_interventional) {
            (Some(c), Some(i)) => md.push_str(&format!(
                "| {name} | {} | {:.3} [{:.3}, {:.3}] | {spread} | {:.3} | {:.3} | {:.3} / {:.3} | {:.3} / {:.3} | {:.1} |\n",
                plus_minus(a.mean_return, a.sem_return, s.seeds),
                a.normalized,
                a.ci95[0],
                a.ci95[1],
                a.iqm,
                a.best_arm_online
                    .as_ref()
                    .and_then(|c| c.last())
                    .copied()
                    .unwrap_or(f64::NAN),
                c.online,
                c.expert,
                i.online,
                i.expert,
                a.wall_s
            )),
            _ => md.push_str(&format!(
                "| {name} | {} | {:.3} [{:.3}, {:.3}] | {spread} | {:.3} | {:.3} | {:.1} |\n",
                plus_minus(a.mean_return, a.sem_return, s.seeds),
                a.normalized,
                a.ci95[0],
                a.ci95[1],
                a.iqm,
                a.mean_metric,
                a.wall_s
            )),
        }
    }
    if let Some(p) = s.p_deconfounded_beats_naive {
        md.push_str(&format!(
            "\nP(deconfounded beats naive BC on the same evaluation episode) = {p:.3}.\n"
        ));
    }
    if let Some(d) = &s.decomposition {
        let line = |name: &str, what: &str, g: &Option<agents::orchestration::stats::GapStats>| {
            g.map(|g| {
                format!(
                    "- {name} ({what}): {:.3} [{:.3}, {:.3}]\n",
                    g.mean, g.ci95[0], g.ci95[1]
                )
            })
            .unwrap_or_default()
        };
        md.push_str("\nDecomposition, in normalised score [95% CI]:\n\n");
        md.push_str(&line("encoder gap", "exact-belief − deconfounded", &d.encoder_gap));
        md.push_str(&line("cloning gap", "DAgger − exact-belief", &d.cloning_gap));
        md.push_str(&line(
            "offline gap",
            "deconfounded − deconfounded-offline",
            &d.offline_gap,
        ));
    }
    md.push_str(&format!("\nStatistics: {}.\n", s.statistics));
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn benches_of_other_options_or_learners_get_applications_of_their_own() {
        let all: std::collections::BTreeSet<&str> = ["naive-bc", "oracle-bc"].into();
        let fewer: std::collections::BTreeSet<&str> = ["naive-bc"].into();
        let polar = option_flags(&envs::EnvOptions {
            indicator: Some(envs::AntIndicator::Polar),
            ..Default::default()
        });
        let level = option_flags(&envs::EnvOptions {
            indicator_noise: Some(2.5),
            ..Default::default()
        });
        let ids = [
            variant("", &all),
            variant("", &fewer),
            variant(&polar, &all),
            variant(&level, &all),
        ];
        for (i, a) in ids.iter().enumerate() {
            for b in &ids[i + 1..] {
                assert_ne!(a, b);
            }
            // Characters an application id keeps as they are (rerun maps dots and others).
            assert!(a.chars().all(|c| c.is_ascii_alphanumeric() || c == '-'), "{a}");
        }
        // The same bench, the same id; the level by name, early in it.
        assert_eq!(variant(&level, &all), variant(&level, &all));
        assert!(ids[3].starts_with("-indicator-noise-2-5-"), "{}", ids[3]);
        assert!(ids[2].starts_with("-indicator-polar-"), "{}", ids[2]);
        assert_eq!((seeds(1), seeds(3)), ("1 seed".to_string(), "3 seeds".to_string()));
        assert_eq!(plus_minus(1.234, 0.0, 1), "1.23 ± n/a");
        assert_eq!(plus_minus(1.234, 0.5, 2), "1.23 ± 0.50");
    }
}
