//! rerun recordings (`.rrd`, written with the rerun SDK) for reviewing runs: training
//! curves over iterations, and evaluation episodes as 3D scenes built from MuJoCo's geom
//! poses, with the target speed (`halfcheetah-speed`), the goal (`ant-goal`) and, for
//! policies that infer θ, their belief against the true θ.
//!
//! Entity paths: `train/<run>/<value>` on the `iteration` timeline; `eval/<run>/scene/…`,
//! `eval/<run>/speed`, `eval/<run>/target_speed`, `eval/<run>/belief/…` on the `step`
//! timeline. The recording is kept in memory and written at [`Recording::finish`], under a
//! temporary name and renamed when complete (the SDK's file sink blocks forever when the
//! disk is full; this way a full disk is an error like any other write's). [`live`]
//! streams the same curves while a run trains.

use agents::records::curve::CurvePoint;
use envs::EnvKind;
use rerun::{RecordingStream, RecordingStreamBuilder};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("recording {path}: {detail}")]
    Io { path: String, detail: String },
    #[error(transparent)]
    Agent(#[from] agents::AgentError),
    #[error(transparent)]
    Env(#[from] envs::EnvError),
}

pub type Result<T> = std::result::Result<T, RecordingError>;

/// The timeline of a bench's learning curves: the share of training done, in thousandths.
pub const PROGRESS: &str = "progress_permille";
const PROGRESS_END: usize = 1000;

/// The rerun viewer version that reads these files (the SDK's own version).
pub const RERUN_VERSION: &str = "0.36.3";

mod episodes;
mod layout;
pub mod live;
pub mod markdown;
mod scene;

pub use episodes::spread_seeds;

/// Where a recording goes.
enum Target {
    /// A file written whole, at [`Recording::finish`], from the memory sink's `storage`.
    File {
        path: PathBuf,
        storage: rerun::sink::MemorySinkStorage,
    },
    /// A file written whole at every flush, with everything logged so far (a live
    /// `save:`): at any moment the file is one complete `.rrd` stream, footer included, so a
    /// killed run leaves its last flush and a full disk leaves the one before. Curves are
    /// small; rewriting them costs little beside a run.
    Rewritten {
        path: PathBuf,
        storage: rerun::sink::MemorySinkStorage,
        /// Every message so far (those of a recording that was at `path` first).
        messages: Vec<rerun::log::LogMsg>,
    },
    /// A viewer, over gRPC.
    Viewer,
}

/// The learning curves of a recording file, a recording of their own in the same file:
/// the viewer has one timeline for all the views of a recording, and the curves' is not
/// the episodes'. Their own application id gives them their own layout.
struct Curves {
    stream: RecordingStream,
    storage: rerun::sink::MemorySinkStorage,
    id: String,
}

/// An open recording; [`Recording::finish`] makes the file appear at its path.
pub struct Recording {
    /// The episodes and scores (a live recording's curves).
    stream: RecordingStream,
    /// A file's learning curves, when it has its episodes apart.
    curves: Option<Curves>,
    target: Target,
    /// The file or viewer, in messages.
    place: String,
    /// The recording id (its layouts are numbered under it).
    id: String,
    /// Layouts sent so far.
    layouts_sent: usize,
    /// What each run logged, for the layout written at [`Recording::finish`].
    runs: std::sync::Mutex<BTreeMap<String, layout::RunLog>>,
    /// The runs as the layout sent last showed them (live recordings resend it on change).
    laid_out: BTreeMap<String, layout::RunLog>,
    /// Each run's label and colour, in plots and scenes alike.
    styles: BTreeMap<String, (String, [u8; 3])>,
    /// The episodes recorded so far, in the order they were first logged.
    shown: std::sync::Mutex<Vec<episodes::Shown>>,
    /// Entities whose series style was logged.
    styled: std::sync::Mutex<BTreeSet<String>>,
    kind: EnvKind,
    /// A table of scores was logged (`summary`).
    summary: bool,
}

/// Sets `stream`'s time to `t` on `timeline` alone: a curve never carries an episode's
/// step, nor an episode a curve's iteration.
fn at(stream: &RecordingStream, timeline: &'static str, t: usize) {
    stream.reset_time();
    stream.set_time_sequence(timeline, t as i64);
}

/// Names a new recording's `stream` and keeps the SDK's wall-clock timeline out of it
/// (it would put curves and episodes on one axis).
fn start(stream: &RecordingStream, name: &str, place: &str) -> Result<()> {
    stream
        .send_recording_name(name)
        .map_err(|e| place_err(place, format!("cannot start: {e}")))?;
    stream.set_log_time_enabled(false);
    Ok(())
}

fn io_err(path: &Path, detail: impl std::fmt::Display) -> RecordingError {
    place_err(&path.display().to_string(), detail)
}

fn place_err(place: &str, detail: impl std::fmt::Display) -> RecordingError {
    RecordingError::Io {
        path: place.to_string(),
        detail: detail.to_string(),
    }
}

/// A stream of the application `deconfound-<kind><part>` (the viewer keeps a layout per
/// application: each env, and each of its parts, has its own), named `name`, with
/// recording id `id`; `place` names it in errors.
fn builder(kind: EnvKind, part: &str, name: &str, id: &str, place: &str) -> Result<RecordingStreamBuilder> {
    let app_id = rerun::ApplicationId::try_new(format!("deconfound-{kind}{part}"))
        .map_err(|e| place_err(place, format!("cannot start: {e}")))?;
    Ok(RecordingStreamBuilder::new(app_id)
        .recording_name(name)
        .recording_id(id.to_string()))
}

impl Recording {
    /// Starts a recording of `kind` that will be saved at `path`, named `name` in the
    /// viewer: the episodes and scores (application `deconfound-<kind><variant>`, opening
    /// on the `step` timeline) and, beside them in the file, the learning curves
    /// (`deconfound-<kind><variant>-training`, opening on [`PROGRESS`]). The viewer keeps
    /// one layout per application: recordings whose layouts differ (benches of other
    /// options or learners) need a `variant` of their own to open side by side.
    pub fn create(path: &Path, kind: EnvKind, variant: &str, name: &str) -> Result<Recording> {
        // Before any work: the target must be one this process may replace.
        check_target(path)?;
        let place = path.display().to_string();
        // A fixed recording id keeps the file's contents a function of the run alone; the
        // path in it keeps two recordings of alike runs (a bench and its variant in another
        // folder) apart when a viewer opens both.
        let id = format!("{name} · {}", path.display());
        let (stream, storage) = builder(kind, variant, name, &id, &place)?
            .memory()
            .map_err(|e| io_err(path, format!("cannot start: {e}")))?;
        let target = Target::File {
            path: path.to_path_buf(),
            storage,
        };
        let curves_id = format!("{id} · training");
        let curves_name = format!("{name} · training");
        let (curves, curves_storage) = builder(kind, &format!("{variant}-training"), &curves_name, &curves_id, &place)?
            .memory()
            .map_err(|e| io_err(path, format!("cannot start: {e}")))?;
        start(&curves, &curves_name, &place)?;
        let mut recording = Recording::open(stream, target, kind, name, &id, &place)?;
        recording.curves = Some(Curves {
            stream: curves,
            storage: curves_storage,
            id: curves_id,
        });
        Ok(recording)
    }

    fn open(
        stream: RecordingStream,
        target: Target,
        kind: EnvKind,
        name: &str,
        id: &str,
        place: &str,
    ) -> Result<Recording> {
        start(&stream, name, place)?;
        Ok(Recording {
            stream,
            curves: None,
            target,
            place: place.to_string(),
            id: id.to_string(),
            layouts_sent: 0,
            runs: Default::default(),
            laid_out: BTreeMap::new(),
            styles: BTreeMap::new(),
            shown: Default::default(),
            styled: Default::default(),
            kind,
            summary: false,
        })
    }

    /// Sets the episodes' time to `t` on `timeline` alone.
    fn at(&self, timeline: &'static str, t: usize) {
        at(&self.stream, timeline, t);
    }

    /// Where the learning curves go.
    fn curve_stream(&self) -> &RecordingStream {
        self.curves.as_ref().map_or(&self.stream, |c| &c.stream)
    }

    /// Both recordings of a file (one of a live recording).
    fn streams(&self) -> impl Iterator<Item = &RecordingStream> {
        std::iter::once(&self.stream).chain(self.curves.as_ref().map(|c| &c.stream))
    }

    fn err(&self, e: impl std::fmt::Display) -> RecordingError {
        place_err(&self.place, e)
    }

    /// Recording properties (shown by the viewer beside the recording's name): what made
    /// the recording, such as the env, preset, commit and command.
    pub fn properties(&self, fields: &[(&'static str, String)]) -> Result<()> {
        let values = fields.iter().fold(rerun::AnyValues::default(), |v, (name, value)| {
            v.with_component::<rerun::components::Text>(*name, [value.as_str()])
        });
        self.streams()
            .try_for_each(|s| s.send_property("deconfound", &values).map_err(|e| self.err(e)))
    }

    /// The scores table (Markdown), shown beside the episodes and the curves.
    pub fn summary(&mut self, markdown: &str) -> Result<()> {
        self.summary = true;
        let table = rerun::TextDocument::from_markdown(markdown);
        self.streams()
            .try_for_each(|s| s.log_static("summary", &table).map_err(|e| self.err(e)))
    }

    /// Gives `run` a label and a colour, used by its curves, its plots and its robot.
    pub fn style(&mut self, run: &str, label: &str, color: [u8; 3]) {
        self.styles.insert(run.to_string(), (label.to_string(), color));
    }

    /// What `run` has logged so far (a poisoned lock only means a panic elsewhere).
    fn logged(&self, run: &str, change: impl FnOnce(&mut layout::RunLog) -> bool) -> bool {
        let mut runs = self.runs.lock().unwrap_or_else(|p| p.into_inner());
        change(runs.entry(run.to_string()).or_default())
    }

    /// Whether `entity` is styled for the first time (it then must be).
    fn first_time(&self, entity: &str) -> bool {
        let mut styled = self.styled.lock().unwrap_or_else(|p| p.into_inner());
        styled.insert(entity.to_string())
    }

    /// `run`'s label and colour (its own name, and the viewer's colour, when unstyled).
    fn label_and_color(&self, run: &str) -> (String, Option<[u8; 3]>) {
        match self.styles.get(run) {
            Some((label, color)) => (label.clone(), Some(*color)),
            None => (run.to_string(), None),
        }
    }

    /// The style of the line at `entity`: its name in legends and its colour.
    fn series_style(&self, stream: &RecordingStream, entity: &str, label: &str, color: Option<[u8; 3]>) -> Result<()> {
        let mut lines = rerun::SeriesLines::new().with_names([label]);
        if let Some([r, g, b]) = color {
            lines = lines.with_colors([rerun::Color::from_rgb(r, g, b)]);
        }
        stream.log_static(entity, &lines).map_err(|e| self.err(e))
    }

    /// Logs a learning curve: every named value on the `iteration` timeline (a live
    /// recording's, which does not know how long training will be).
    pub fn curve(&self, run: &str, curve: &[CurvePoint]) -> Result<()> {
        self.log_curve(run, curve, |p, _| ("iteration", p.iteration))
    }

    /// Logs a whole learning curve on the [`PROGRESS`] timeline: its points spread evenly
    /// from the start (0) to the end (1000) of training, so that every learner's curve spans
    /// the same width however many iterations it has.
    pub fn curve_by_progress(&self, run: &str, curve: &[CurvePoint]) -> Result<()> {
        let last = curve.len().saturating_sub(1).max(1);
        self.log_curve(run, curve, |_, i| (PROGRESS, i * PROGRESS_END / last))
    }

    /// Logs a reference value (the expert's return, the random policy's) as a line over
    /// the whole of training, in the plot of `value`; drawn in `color` beside the learners.
    pub fn reference_line(
        &mut self,
        name: &str,
        label: &str,
        value_name: &str,
        value: f64,
        color: [u8; 3],
    ) -> Result<()> {
        let run = format!("reference/{name}");
        self.style(&run, label, color);
        let point = |i| CurvePoint::new(i, 0).with(value_name, value);
        self.curve_by_progress(&run, &[point(0), point(1)])
    }

    fn log_curve(
        &self,
        run: &str,
        curve: &[CurvePoint],
        time: impl Fn(&CurvePoint, usize) -> (&'static str, usize),
    ) -> Result<()> {
        let stream = self.curve_stream();
        for (i, p) in curve.iter().enumerate() {
            for name in p.values.keys() {
                let entity = format!("train/{run}/{name}");
                self.logged(run, |r| r.values.insert(name.clone()));
                if self.first_time(&entity) {
                    let (label, color) = self.label_and_color(run);
                    self.series_style(stream, &entity, &label, color)?;
                }
            }
            let (timeline, t) = time(p, i);
            at(stream, timeline, t);
            for (name, value) in &p.values {
                stream
                    .log(format!("train/{run}/{name}"), &rerun::Scalars::single(*value))
                    .map_err(|e| self.err(e))?;
            }
        }
        Ok(())
    }

    /// Writes the viewer layout, flushes the recording and moves it to its final path.
    pub fn finish(mut self) -> Result<()> {
        self.flush(true)
    }
}

/// A view of a recording's layout: its name, the entity it is rooted at and the queries
/// that pick its entities (`+ /path`, `+ /path/**`, `$origin/**`).
#[derive(Debug, Clone, Default)]
pub struct LaidOutView {
    pub name: String,
    pub origin: String,
    pub queries: Vec<String>,
}

impl LaidOutView {
    /// The queries of the view that pick none of `entities`.
    pub fn unmatched<'a>(&'a self, entities: &BTreeSet<String>) -> Vec<&'a str> {
        let origin = self.origin.trim_end_matches('/');
        self.queries
            .iter()
            .filter(|q| {
                let path = q.trim_start_matches("+ ").replace("$origin", origin);
                let found = match path.strip_suffix("/**") {
                    Some(prefix) => entities
                        .iter()
                        .any(|e| e == prefix || e.starts_with(&format!("{prefix}/"))),
                    None => entities.contains(&path),
                };
                !found
            })
            .map(String::as_str)
            .collect()
    }
}

/// What a recording file holds, read back with rerun's decoder.
#[derive(Debug, Clone, Default)]
pub struct Contents {
    pub messages: usize,
    pub entities: std::collections::BTreeSet<String>,
    /// The recording carries its viewer layout (a blueprint).
    pub has_layout: bool,
    /// The application ids of the recordings in the file (a bench's: its episodes and its
    /// curves), and their recording ids.
    pub application_ids: BTreeSet<String>,
    pub recording_ids: BTreeSet<String>,
    /// The text of every text document (the scores table), by entity.
    pub texts: BTreeMap<String, String>,
    /// The views of the layouts, by their blueprint path.
    pub views: BTreeMap<String, LaidOutView>,
    /// The timelines each entity was logged on (none for static data).
    pub timelines: std::collections::BTreeMap<String, std::collections::BTreeSet<String>>,
    /// The first and last `iteration` each entity was logged at.
    pub iterations: std::collections::BTreeMap<String, (i64, i64)>,
}

/// Reads an `.rrd` file back and lists its entity paths (a check that it is readable).
/// Refuses a recording's target that is not a `.rrd` name, or that exists and is not a
/// regular file holding a rerun recording (someone's notes are never replaced by one);
/// `true` when a recording is there, which the new one replaces.
pub fn check_target(path: &Path) -> Result<bool> {
    agents::records::checkpoint::check_replaceable(path)?;
    if path.extension().and_then(|e| e.to_str()) != Some("rrd") {
        return Err(io_err(path, "a recording's file name must end in .rrd"));
    }
    match starts_as_recording(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(io_err(path, format!("cannot open: {e}"))),
        Ok(false) => Err(io_err(
            path,
            "exists and is not a rerun recording; refusing to replace it (choose another name or remove it)",
        )),
        Ok(true) => Ok(true),
    }
}

/// Whether the file at `path` begins as a rerun recording does (`RRF`), read from its first
/// bytes only.
fn starts_as_recording(path: &Path) -> std::io::Result<bool> {
    use std::io::Read;
    let mut magic = [0u8; 3];
    let file = std::fs::File::open(path)?;
    Ok(file.take(3).read_exact(&mut magic).is_ok() && &magic == b"RRF")
}

pub fn read_back(path: &Path) -> Result<Contents> {
    // A device or a pipe would be read without end; a large file that is no recording is
    // told by its first bytes, before it is read whole.
    match std::fs::metadata(path) {
        Err(e) => return Err(io_err(path, format!("cannot open: {e}"))),
        Ok(m) if !m.is_file() => return Err(io_err(path, "is not a regular file; give a recording (.rrd)")),
        Ok(_) => {}
    }
    if !starts_as_recording(path).map_err(|e| io_err(path, format!("cannot open: {e}")))? {
        return Err(io_err(path, "is not a rerun recording (.rrd)"));
    }
    let bytes = std::fs::read(path).map_err(|e| io_err(path, format!("cannot open: {e}")))?;
    // A whole recording ends with the stream footer the encoder writes last; without it
    // the file was cut short (the decoder would read the part that is there as if whole).
    use re_log_encoding::{Decodable, StreamFooter};
    let footer = bytes.len().checked_sub(StreamFooter::ENCODED_SIZE_BYTES);
    if footer.is_none_or(|start| StreamFooter::from_rrd_bytes(&bytes[start..]).is_err()) {
        return Err(io_err(
            path,
            "is damaged: it ends before the recording's footer (a truncated or partly copied file?)",
        ));
    }
    // The decoder panics on some damaged bytes: that is a damaged file, not a bug here.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let decoded = std::panic::catch_unwind(|| decode(path, &bytes));
    std::panic::set_hook(hook);
    decoded.unwrap_or_else(|_| Err(io_err(path, "is damaged: its contents do not decode")))
}

/// Every message of the recording at `path` (checked as [`read_back`] checks it), for a
/// live recording that continues it.
pub(crate) fn read_messages(path: &Path) -> Result<Vec<rerun::log::LogMsg>> {
    read_back(path)?;
    let bytes = std::fs::read(path).map_err(|e| io_err(path, format!("cannot open: {e}")))?;
    let decoder = re_log_encoding::DecoderApp::decode_eager(bytes.as_slice())
        .map_err(|e| io_err(path, format!("not a readable recording: {e}")))?;
    decoder
        .map(|m| m.map_err(|e| io_err(path, format!("is damaged: {e}"))))
        .collect()
}

fn decode(path: &Path, bytes: &[u8]) -> Result<Contents> {
    use rerun::log::LogMsg;
    let decoder = re_log_encoding::DecoderApp::decode_eager(bytes)
        .map_err(|e| io_err(path, format!("not a readable recording: {e}")))?;
    let mut contents = Contents::default();
    for msg in decoder {
        let msg = msg.map_err(|e| io_err(path, format!("is damaged: {e}")))?;
        contents.messages += 1;
        if let LogMsg::ArrowMsg(store, arrow) = &msg {
            if store.kind() == rerun::StoreKind::Blueprint {
                // The viewer layout, not recorded data.
                contents.has_layout = true;
                let chunk =
                    rerun::log::Chunk::from_arrow_msg(arrow).map_err(|e| io_err(path, format!("is damaged: {e}")))?;
                read_view(&chunk, &mut contents.views);
                continue;
            }
            contents.application_ids.insert(store.application_id().to_string());
            contents.recording_ids.insert(store.recording_id().to_string());
        }
        if let LogMsg::ArrowMsg(_, arrow) = &msg {
            let chunk =
                rerun::log::Chunk::from_arrow_msg(arrow).map_err(|e| io_err(path, format!("is damaged: {e}")))?;
            let entity = chunk.entity_path().to_string();
            contents
                .timelines
                .entry(entity.clone())
                .or_default()
                .extend(chunk.timelines().keys().map(|t| t.to_string()));
            let iterations = chunk
                .timelines()
                .get(&rerun::TimelineName::from_static_str("iteration"));
            let times = iterations.map(|t| t.times_buffer().iter().copied());
            if let Some((first, last)) = times.and_then(|t| Some((t.clone().min()?, t.max()?))) {
                let range = contents.iterations.entry(entity.clone()).or_insert((first, last));
                *range = (range.0.min(first), range.1.max(last));
            }
            let text = rerun::TextDocument::descriptor_text().component;
            for row in chunk.iter_component::<rerun::components::Text>(text) {
                for t in row.as_slice() {
                    contents.texts.insert(entity.clone(), t.as_str().to_string());
                }
            }
            contents.entities.insert(entity);
        }
    }
    if contents.entities.is_empty() {
        return Err(io_err(
            path,
            "holds no recorded data (not an .rrd written by deconfound?)",
        ));
    }
    Ok(contents)
}

/// What a blueprint chunk says of a view: its name and origin, or its queries.
fn read_view(chunk: &rerun::log::Chunk, views: &mut BTreeMap<String, LaidOutView>) {
    use re_sdk_types::blueprint::archetypes::{ViewBlueprint, ViewContents};
    use rerun::blueprint::components::{QueryExpression, ViewOrigin};
    let entity = chunk.entity_path().to_string();
    let entity = entity.trim_start_matches('/');
    if let Some(view) = entity.strip_suffix("/ViewContents").filter(|v| v.starts_with("view/")) {
        let queries = chunk.iter_component::<QueryExpression>(ViewContents::descriptor_query().component);
        let entry = views.entry(view.to_string()).or_default();
        for row in queries {
            entry.queries = row.as_slice().iter().map(|q| q.0.to_string()).collect();
        }
    } else if entity.starts_with("view/") && entity.matches('/').count() == 1 {
        let entry = views.entry(entity.to_string()).or_default();
        let names = chunk.iter_component::<rerun::components::Name>(ViewBlueprint::descriptor_display_name().component);
        for row in names {
            if let Some(name) = row.as_slice().first() {
                entry.name = name.to_string();
            }
        }
        let origins = chunk.iter_component::<ViewOrigin>(ViewBlueprint::descriptor_space_origin().component);
        for row in origins {
            if let Some(origin) = row.as_slice().first() {
                entry.origin = origin.0.to_string();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use envs::{EnvOptions, OwnedAction};

    #[test]
    fn a_recorded_episode_reads_back_with_its_scene_and_speeds() {
        let path = std::env::temp_dir().join(format!("deconfound-rec-{}.rrd", std::process::id()));
        let mut rec = Recording::create(&path, EnvKind::HalfCheetahSpeed, "", "test").unwrap();
        rec.properties(&[("env", "halfcheetah-speed".into())]).unwrap();
        rec.summary("| learner | score |\n| --- | --- |\n| a | 1 |").unwrap();
        let options = EnvOptions {
            horizon: Some(5),
            ..Default::default()
        };
        rec.curve(
            "a/seed0",
            &[
                CurvePoint::new(0, 1).with("loss", 1.0),
                CurvePoint::new(1, 2).with("loss", 0.5),
            ],
        )
        .unwrap();
        let returns = rec
            .episodes("a/seed0", EnvKind::HalfCheetahSpeed, &options, &[3, 4], |obs, _| {
                Ok((
                    obs.iter().map(|_| OwnedAction::Continuous(vec![0.1; 6])).collect(),
                    Some(vec![vec![0.5], vec![-0.5]]),
                ))
            })
            .unwrap();
        assert_eq!(returns.len(), 2);
        // A curve logged after an episode must not carry the episode's step.
        rec.curve("b/seed0", &[CurvePoint::new(0, 1).with("loss", 2.0)])
            .unwrap();
        assert!(!path.exists(), "the file appears only when finished");
        rec.finish().unwrap();
        let contents = read_back(&path).unwrap();
        for entity in [
            "/train/a/seed0/loss",
            "/eval/episode0/a/seed0/scene/robot/capsules",
            "/eval/episode0/a/seed0/scene/marks",
            "/eval/episode1/a/seed0/speed",
            "/eval/episode1/target_speed",
            "/eval/episode0/theta/target_speed",
            "/eval/episode0/a/seed0/belief/target_speed",
        ] {
            assert!(
                contents.entities.contains(entity),
                "{entity} missing: {:?}",
                contents.entities
            );
        }
        assert!(contents.has_layout, "the recording carries its layout");
        // The episodes and the curves: two recordings, each with its application's layout.
        let apps: Vec<&str> = contents.application_ids.iter().map(String::as_str).collect();
        assert_eq!(
            apps,
            ["deconfound-halfcheetah-speed", "deconfound-halfcheetah-speed-training"]
        );
        assert_eq!(contents.recording_ids.len(), 2);
        for property in ["/__properties/deconfound", "/summary"] {
            assert!(
                contents.entities.contains(property),
                "{property}: {:?}",
                contents.entities
            );
        }
        assert_eq!(markdown::check_tables(&contents.texts["/summary"]), Ok(()));
        for (entity, timelines) in &contents.timelines {
            let expected: &[&str] = if entity.starts_with("/train/") {
                &["iteration"]
            } else if entity.starts_with("/__properties") || entity == "/summary" {
                &[] // static: the properties and scores do not change
            } else {
                &["step"]
            };
            // No wall-clock timeline of the SDK's beside them.
            let names: Vec<&str> = timelines.iter().map(String::as_str).collect();
            assert_eq!(names, expected, "{entity}");
        }
        std::fs::write(&path, b"garbage").unwrap();
        assert!(read_back(&path).is_err());
        let _ = std::fs::remove_file(path);
    }
}
