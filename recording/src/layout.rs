//! The viewer layout shipped in every recording (a rerun blueprint): an "episodes" tab
//! with one 3D view per recorded run and plots of the task quantity (speed against target
//! speed, arm against best arm, belief against θ), and a "training" tab with one plot per
//! learning-curve value comparing every run. It opens on the `step` timeline (on
//! `iteration` when there are no episodes).

use rerun::blueprint::{
    Blueprint, ContainerLike, Grid, Spatial3DView, Tabs, TextDocumentView, TimePanel, TimeSeriesView,
};
use std::collections::{BTreeMap, BTreeSet};

/// What was logged for one run (`<algo>/seed<S>` in a bench, `seed<S>` in a rollout).
#[derive(Debug, Default, Clone, PartialEq)]
pub struct RunLog {
    /// The learning-curve values logged under `train/<run>/`.
    pub values: BTreeSet<String>,
    /// Scalars logged under `eval/<run>/` (speed, arm, belief entities).
    pub eval: BTreeSet<String>,
    /// A 3D scene was logged under `eval/<run>/scene`.
    pub scene: bool,
}

/// Values shown first in the training tab; the rest follow in name order.
const FIRST_VALUES: [&str; 3] = ["eval_return", "rollout_return", "policy_nll"];

fn time_series(name: &str, entities: impl IntoIterator<Item = String>) -> ContainerLike {
    let contents: Vec<String> = entities.into_iter().map(|e| format!("+ {e}")).collect();
    TimeSeriesView::new(name)
        .with_origin("/")
        .with_contents(contents)
        .into()
}

/// The blueprint of a recording whose runs logged `runs` (and, with `summary`, a scores
/// table at `/summary`).
pub fn blueprint(runs: &BTreeMap<String, RunLog>, summary: bool) -> Blueprint {
    let mut episodes: Vec<ContainerLike> = runs
        .iter()
        .filter(|(_, r)| r.scene)
        .map(|(run, _)| {
            // Without the floor (the view draws its own grid) the camera frames the robot
            // and the goal, not 40 m of ground.
            Spatial3DView::new(run.as_str())
                .with_origin(format!("/eval/{run}/scene"))
                .with_contents([format!("+ /eval/{run}/scene/**"), format!("- /eval/{run}/scene/floor")])
                .into()
        })
        .collect();
    // One plot per task quantity, every run in it (the target speed and the best arm are
    // the same θ for every run: the first run's is enough).
    let eval_names: BTreeSet<&str> = runs
        .values()
        .flat_map(|r| r.eval.iter().map(String::as_str))
        .filter(|n| !n.starts_with("belief/"))
        .collect();
    for (quantity, reference) in [("speed", "target_speed"), ("arm", "best_arm")] {
        if eval_names.contains(quantity) {
            let mut entities: Vec<String> = runs
                .iter()
                .filter(|(_, r)| r.eval.contains(quantity))
                .map(|(run, _)| format!("/eval/{run}/{quantity}"))
                .collect();
            if let Some((run, _)) = runs.iter().find(|(_, r)| r.eval.contains(reference)) {
                entities.push(format!("/eval/{run}/{reference}"));
            }
            episodes.push(time_series(&format!("{quantity} against {reference}"), entities));
        }
    }
    for (run, r) in runs {
        if r.eval.iter().any(|n| n.starts_with("belief/")) {
            episodes.push(time_series(
                &format!("{run}: belief (probe) against θ"),
                [format!("/eval/{run}/belief/**")],
            ));
        }
    }

    if summary {
        episodes.push(TextDocumentView::new("scores").with_origin("/summary").into());
    }

    let values: BTreeSet<&str> = runs
        .values()
        .flat_map(|r| r.values.iter().map(String::as_str))
        .collect();
    let mut ordered: Vec<&str> = FIRST_VALUES.into_iter().filter(|v| values.contains(v)).collect();
    ordered.extend(values.iter().filter(|v| !FIRST_VALUES.contains(v)));
    let training: Vec<ContainerLike> = ordered
        .into_iter()
        .map(|value| {
            time_series(
                value,
                runs.iter()
                    .filter(|(_, r)| r.values.contains(value))
                    .map(|(run, _)| format!("/train/{run}/{value}")),
            )
        })
        .collect();

    // A recording of curves alone (a live one) opens on their timeline.
    let timeline = if episodes.is_empty() { "iteration" } else { "step" };
    let mut tabs: Vec<ContainerLike> = Vec::new();
    if !episodes.is_empty() {
        tabs.push(Grid::new(episodes).with_name("episodes (timeline: step)").into());
    }
    if !training.is_empty() {
        // Plots follow the time panel's timeline: the curves are on `iteration`.
        tabs.push(Grid::new(training).with_name("training (timeline: iteration)").into());
    }
    Blueprint::new(Tabs::new(tabs)).with_time_panel(TimePanel::new().with_timeline(timeline))
}
