//! The viewer layout shipped in every recording (a rerun blueprint). An episode's tab per
//! recorded episode, named by its θ: one 3D view per run, framed by an explicit camera
//! (the SDK's views take no camera), the task's quantity of every run against its target,
//! the belief of every run that infers θ against θ, and the scores. A training tab: one
//! plot per learning-curve value, every learner in it on one axis.
//!
//! The blueprint is written as the viewer stores it (containers and views as entities of
//! a blueprint store, with their properties beside them), since the SDK's builder cannot
//! set a view's camera or legend. Ids are numbered, so that the same runs give the same
//! file.

use crate::episodes::{describe, episode_path, Shown};
use envs::EnvKind;
use re_sdk_types::blueprint::archetypes as bp;
use rerun::blueprint::components::{ContainerKind, Corner2D, IncludedContent, PanelState, RootContainer, ViewClass};
use rerun::{AsComponents, RecordingStream};
use std::collections::{BTreeMap, BTreeSet};

/// What was logged for one run (`<learner>/seed<S>` or `<learner>` in a bench, `seed<S>`
/// or the policy in a rollout, `reference/<name>` for reference lines).
#[derive(Debug, Default, Clone, PartialEq)]
pub struct RunLog {
    /// The learning-curve values logged under `train/<run>/`.
    pub values: BTreeSet<String>,
    /// Scalars logged under `eval/episode<k>/<run>/` (task quantities, beliefs).
    pub eval: BTreeSet<String>,
    /// A 3D scene was logged under `eval/episode<k>/<run>/scene`.
    pub scene: bool,
}

/// Which part of a recording a layout shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Part {
    /// The episodes' tabs, on the `step` timeline.
    Episodes,
    /// The training tab, on the curves' timeline.
    Training(&'static str),
}

/// The imitation loss, whichever name a learner gives it: one plot.
const IMITATION_LOSS: [&str; 2] = ["loss", "policy_nll"];
/// Values shown first in the training tab (after the imitation loss); the rest follow in
/// name order.
const FIRST_VALUES: [&str; 2] = ["rollout_return", "eval_return"];

/// A container or a view of the blueprint, before it is numbered and logged.
enum Node {
    Container {
        kind: ContainerKind,
        name: String,
        children: Vec<Node>,
    },
    View {
        class: &'static str,
        name: String,
        origin: String,
        contents: Vec<String>,
        /// View properties (camera, legend), by archetype name.
        properties: Vec<(&'static str, Vec<rerun::SerializedComponentBatch>)>,
    },
}

fn container(kind: ContainerKind, name: impl Into<String>, children: Vec<Node>) -> Node {
    Node::Container {
        kind,
        name: name.into(),
        children,
    }
}

fn view(class: &'static str, name: impl Into<String>, origin: impl Into<String>, contents: Vec<String>) -> Node {
    Node::View {
        class,
        name: name.into(),
        origin: origin.into(),
        contents,
        properties: Vec::new(),
    }
}

fn with_property(mut node: Node, name: &'static str, archetype: &dyn AsComponents) -> Node {
    if let Node::View { properties, .. } = &mut node {
        properties.push((name, archetype.as_serialized_batches()));
    }
    node
}

/// A plot of `entities` (entity paths, each one line), its legend in `corner`.
fn time_series(name: &str, entities: impl IntoIterator<Item = String>, corner: Corner2D) -> Node {
    let contents = entities.into_iter().map(|e| format!("+ {e}")).collect();
    with_property(
        view("TimeSeries", name, "/", contents),
        "PlotLegend",
        &bp::PlotLegend::new().with_corner(corner),
    )
}

/// The camera of episode `theta`'s 3D views: the cheetah (drawn in a frame that follows it)
/// from its side; the ant from behind its start, high enough to see the start and the goal.
fn camera(kind: EnvKind, theta: &[f64]) -> bp::EyeControls3D {
    let (eye, target) = match (kind, theta) {
        (EnvKind::AntGoal, [gx, gy, ..]) => {
            let (gx, gy) = (*gx as f32, *gy as f32);
            let far = gx.hypot(gy).max(1.0);
            let (ux, uy) = (gx / far, gy / far);
            // Nearer the goal than the start: the far side of the view has room beyond it.
            let target = [0.58 * gx, 0.58 * gy, 0.0];
            let back = 0.6 * far + 3.5;
            ([target[0] - ux * back, target[1] - uy * back, 0.85 * far + 4.0], target)
        }
        _ => ([0.4, -2.6, 0.9], [0.2, 0.0, 0.3]),
    };
    bp::EyeControls3D::new()
        .with_position(eye)
        .with_look_target(target)
        .with_eye_up([0.0, 0.0, 1.0])
}

/// The tab of episode `k`.
fn episode_tab(kind: EnvKind, k: usize, shown: &Shown, runs: &BTreeMap<String, RunLog>, summary: bool) -> Node {
    let base = episode_path(k);
    let mut views: Vec<Node> = Vec::new();
    for (run, _) in runs.iter().filter(|(_, r)| r.scene) {
        let scene = view(
            "3D",
            readable(run),
            format!("/{base}/{run}/scene"),
            vec!["$origin/**".to_string()],
        );
        // The floor marks are drawn with the scene (the viewer's grid would not move with
        // the cheetah's frame).
        let scene = with_property(scene, "EyeControls3D", &camera(kind, &shown.theta));
        views.push(with_property(
            scene,
            "LineGrid3D",
            &bp::LineGrid3D::new().with_visible(false),
        ));
    }
    let of_runs = |name: &str| -> Vec<String> {
        runs.iter()
            .filter(|(_, r)| r.eval.contains(name))
            .map(|(run, _)| format!("/{base}/{run}/{name}"))
            .collect()
    };
    let (quantity, title, reference, corner) = match kind {
        EnvKind::HalfCheetahSpeed => (
            "speed",
            "speed (m/s) against the target θ",
            Some("target_speed"),
            Corner2D::RightBottom,
        ),
        EnvKind::AntGoal => (
            "distance_to_goal",
            "distance to the goal (m)",
            None,
            Corner2D::LeftBottom,
        ),
        EnvKind::Bandit => (
            "best_arm_rate",
            "share of steps on the best arm so far",
            None,
            Corner2D::RightBottom,
        ),
    };
    let mut lines = of_runs(quantity);
    if !lines.is_empty() {
        lines.extend(reference.map(|r| format!("/{base}/{r}")));
        views.push(time_series(title, lines, corner));
    }
    let believers: Vec<&String> = runs
        .iter()
        .filter(|(_, r)| r.eval.iter().any(|n| n.starts_with("belief/")))
        .map(|(run, _)| run)
        .collect();
    if !believers.is_empty() {
        let mut lines: Vec<String> = believers.iter().map(|run| format!("/{base}/{run}/belief/**")).collect();
        lines.push(format!("/{base}/theta/**"));
        views.push(time_series(
            "belief (read by a linear probe) against θ",
            lines,
            Corner2D::RightBottom,
        ));
    }
    if summary {
        views.push(view("TextDocument", "scores", "/summary", vec!["$origin".to_string()]));
    }
    let name = format!("episode {} · {}", k + 1, describe(kind, &shown.theta));
    container(ContainerKind::Grid, name, views)
}

/// The training tab: one plot per value, every run that logged it in it.
fn training_tab(runs: &BTreeMap<String, RunLog>, summary: bool) -> Option<Node> {
    let values: BTreeSet<&str> = runs
        .values()
        .flat_map(|r| r.values.iter().map(String::as_str))
        .collect();
    let mut plots = Vec::new();
    // Each run's imitation loss under whichever name it has (the deconfounded imitator's
    // `loss` would be another quantity beside its `policy_nll`).
    let loss: Vec<String> = runs
        .iter()
        .filter_map(|(run, r)| {
            let name = IMITATION_LOSS.iter().rev().find(|n| r.values.contains(**n))?;
            Some(format!("/train/{run}/{name}"))
        })
        .collect();
    if !loss.is_empty() {
        plots.push(time_series(
            "imitation loss (NLL of the expert's actions)",
            loss,
            Corner2D::RightTop,
        ));
    }
    let mut ordered: Vec<&str> = FIRST_VALUES.into_iter().filter(|v| values.contains(v)).collect();
    ordered.extend(
        values
            .iter()
            .filter(|v| !FIRST_VALUES.contains(v) && !IMITATION_LOSS.contains(v) && !diagnostic(v)),
    );
    for value in ordered {
        let lines = runs
            .iter()
            .filter(|(_, r)| r.values.contains(value))
            .map(|(run, _)| format!("/train/{run}/{value}"));
        plots.push(time_series(value, lines, Corner2D::RightBottom));
    }
    if plots.is_empty() {
        return None;
    }
    if summary {
        plots.push(view("TextDocument", "scores", "/summary", vec!["$origin".to_string()]));
    }
    Some(container(ContainerKind::Grid, "training", plots))
}

/// The tabs of `part` of a recording whose runs logged `runs` over the episodes `shown`
/// (with `summary`, a scores table at `/summary`).
fn tabs(kind: EnvKind, runs: &BTreeMap<String, RunLog>, shown: &[Shown], summary: bool, part: Part) -> Vec<Node> {
    match part {
        Part::Episodes => shown
            .iter()
            .enumerate()
            .map(|(k, s)| episode_tab(kind, k, s, runs, summary))
            .collect(),
        Part::Training(_) => training_tab(runs, summary).into_iter().collect(),
    }
}

/// A run's name as a reader reads it (`dagger/seed0`: `dagger seed 0`).
fn readable(run: &str) -> String {
    run.replace("/seed", " seed ")
}

/// Values that say how long a phase took or what a schedule set (`*_s`, `lr`, `beta`):
/// in the recording, but not worth a plot of their own.
fn diagnostic(value: &str) -> bool {
    (value.ends_with("_s") && value != "wall_s") || value == "lr" || value == "beta"
}

/// A deterministic id: the `n`-th of this blueprint, as the UUID the viewer parses.
fn numbered(n: u64) -> ([u8; 16], String) {
    let mut bytes = [0u8; 16];
    bytes[..8].copy_from_slice(b"deconfnd");
    bytes[8..].copy_from_slice(&n.to_be_bytes());
    let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    let text = format!(
        "{}-{}-{}-{}-{}",
        &hex[..8],
        &hex[8..12],
        &hex[12..16],
        &hex[16..20],
        &hex[20..]
    );
    (bytes, text)
}

/// Logs `node` (children first) into the blueprint `stream`; returns its blueprint path.
fn log_node(node: &Node, stream: &RecordingStream, next: &mut u64) -> rerun::RecordingStreamResult<String> {
    *next += 1;
    let (_, uuid) = numbered(*next);
    match node {
        Node::Container { kind, name, children } => {
            let mut paths = Vec::new();
            for child in children {
                paths.push(log_node(child, stream, next)?);
            }
            let path = format!("container/{uuid}");
            let arch = bp::ContainerBlueprint::new(*kind)
                .with_display_name(name.as_str())
                .with_contents(paths.iter().map(|p| IncludedContent(p.as_str().into())));
            stream.log(path.as_str(), &arch)?;
            Ok(path)
        }
        Node::View {
            class,
            name,
            origin,
            contents,
            properties,
        } => {
            let path = format!("view/{uuid}");
            stream.log(
                format!("{path}/ViewContents"),
                &bp::ViewContents::new(contents.iter().map(String::as_str)),
            )?;
            let arch = bp::ViewBlueprint::new(ViewClass((*class).into()))
                .with_display_name(name.as_str())
                .with_space_origin(origin.as_str());
            stream.log(path.as_str(), &arch)?;
            for (property, batches) in properties {
                stream.log_serialized_batches(format!("{path}/{property}"), false, batches.iter().cloned())?;
            }
            Ok(path)
        }
    }
}

/// Sends the layout of `part` of `runs` and `shown` through `recording`, as blueprint
/// `serial` of the recording `id` (a live recording sends a new one whenever its runs
/// change; the viewer shows the last). The selection and time panels start collapsed;
/// the left one, which lists the file's recordings, stays open.
#[allow(clippy::too_many_arguments)]
pub fn send(
    recording: &RecordingStream,
    id: &str,
    serial: usize,
    kind: EnvKind,
    runs: &BTreeMap<String, RunLog>,
    shown: &[Shown],
    summary: bool,
    part: Part,
) -> rerun::RecordingStreamResult<()> {
    let app = recording
        .store_info()
        .map(|info| info.application_id().clone())
        .unwrap_or_else(|| rerun::ApplicationId::from("deconfound"));
    let (stream, storage) = rerun::RecordingStreamBuilder::new(app)
        .recording_id(format!("{id} · layout {serial}"))
        .blueprint()
        .memory()?;
    // The viewer reads blueprint data on its `blueprint` timeline, and on no other.
    stream.set_log_time_enabled(false);
    stream.set_time_sequence("blueprint", 0);
    let root = container(
        ContainerKind::Tabs,
        "deconfound",
        tabs(kind, runs, shown, summary, part),
    );
    let mut next = 0;
    let root_path = log_node(&root, &stream, &mut next)?;
    let (root_bytes, root_uuid) = numbered(1);
    debug_assert!(root_path.ends_with(&root_uuid));
    stream.log(
        "viewport",
        &bp::ViewportBlueprint::new()
            .with_root_container(RootContainer(root_bytes.into()))
            .with_auto_layout(false)
            .with_auto_views(false),
    )?;
    let timeline = match part {
        Part::Episodes => "step",
        Part::Training(timeline) => timeline,
    };
    let collapsed = || bp::PanelBlueprint::new().with_state(PanelState::Collapsed);
    stream.log("selection_panel", &collapsed())?;
    stream.log(
        "time_panel",
        &bp::TimePanelBlueprint::new()
            .with_timeline(timeline)
            .with_state(PanelState::Collapsed),
    )?;
    // Taking the messages flushes the stream.
    let messages = storage.take();
    let Some(blueprint_id) = messages.first().map(|m| m.store_id().clone()) else {
        return Ok(());
    };
    recording.send_blueprint(
        messages,
        re_log_types::BlueprintActivationCommand {
            blueprint_id,
            make_active: true,
            make_default: true,
        },
    );
    Ok(())
}
