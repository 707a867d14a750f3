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

use agents::acting::policy::BatchPolicy;
use agents::orchestration::curve::CurvePoint;
use envs::{EnvKind, EnvOptions, Observation, OwnedAction, VecEnv};
use mujoco_sys::{Data, GeomType};
use rerun::{RecordingStream, RecordingStreamBuilder};
use std::collections::BTreeMap;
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

/// The rerun viewer version that reads these files (the SDK's own version).
pub const RERUN_VERSION: &str = "0.36.3";

mod layout;
pub mod live;

/// Where a recording goes.
enum Target {
    /// A file written whole, at [`Recording::finish`], from the memory sink's `storage`.
    File {
        path: PathBuf,
        storage: rerun::sink::MemorySinkStorage,
    },
    /// A file that every flush extends by a whole stream (header to footer) of what was
    /// logged since the last one (a live `save:`): it always ends complete, and each flush
    /// costs what it adds, however long the run.
    Appended {
        path: PathBuf,
        storage: rerun::sink::MemorySinkStorage,
    },
    /// A viewer, over gRPC.
    Viewer,
}

/// An open recording; [`Recording::finish`] makes the file appear at its path.
pub struct Recording {
    stream: RecordingStream,
    target: Target,
    /// The file or viewer, in messages.
    place: String,
    /// What each run logged, for the layout written at [`Recording::finish`].
    runs: std::sync::Mutex<BTreeMap<String, layout::RunLog>>,
    /// The runs as the layout sent last showed them (live recordings resend it on change).
    laid_out: BTreeMap<String, layout::RunLog>,
    /// Each run's label and colour, in plots and scenes alike.
    styles: BTreeMap<String, (String, [u8; 3])>,
    kind: EnvKind,
    /// A table of scores was logged (`summary`).
    summary: bool,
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

/// A stream of `kind`'s application (each env has its own, so the viewer keeps a layout
/// per env), named `name`, with recording id `id`; `place` names it in errors.
fn builder(kind: EnvKind, name: &str, id: &str, place: &str) -> Result<RecordingStreamBuilder> {
    let app_id = rerun::ApplicationId::try_new(format!("deconfound-{kind}"))
        .map_err(|e| place_err(place, format!("cannot start: {e}")))?;
    Ok(RecordingStreamBuilder::new(app_id)
        .recording_name(name)
        .recording_id(id.to_string()))
}

impl Recording {
    /// Starts a recording of `kind` that will be saved at `path`, named `name` in the
    /// viewer. Each env has its own application id, so the viewer keeps a layout per env.
    pub fn create(path: &Path, kind: EnvKind, name: &str) -> Result<Recording> {
        // Before any work: the target must be one this process may replace.
        check_target(path)?;
        let place = path.display().to_string();
        // A fixed recording id keeps the file's contents a function of the run alone.
        let (stream, storage) = builder(kind, name, name, &place)?
            .memory()
            .map_err(|e| io_err(path, format!("cannot start: {e}")))?;
        let target = Target::File {
            path: path.to_path_buf(),
            storage,
        };
        Recording::open(stream, target, kind, name, &place)
    }

    fn open(stream: RecordingStream, target: Target, kind: EnvKind, name: &str, place: &str) -> Result<Recording> {
        stream
            .send_recording_name(name)
            .map_err(|e| place_err(place, format!("cannot start: {e}")))?;
        Ok(Recording {
            stream,
            target,
            place: place.to_string(),
            runs: Default::default(),
            laid_out: BTreeMap::new(),
            styles: BTreeMap::new(),
            kind,
            summary: false,
        })
    }

    /// Sets the time to `t` on `timeline` alone: a curve never carries an episode's step,
    /// nor an episode a curve's iteration.
    fn at(&self, timeline: &'static str, t: usize) {
        self.stream.reset_time();
        self.stream.set_time_sequence(timeline, t as i64);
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
        self.stream
            .send_property("deconfound", &values)
            .map_err(|e| self.err(e))
    }

    /// The scores table (Markdown), shown beside the episodes.
    pub fn summary(&mut self, markdown: &str) -> Result<()> {
        self.summary = true;
        self.stream
            .log_static("summary", &rerun::TextDocument::from_markdown(markdown))
            .map_err(|e| self.err(e))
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

    /// The first time `entity` of `run` is logged: its line's name and colour.
    fn series_style(&self, run: &str, entity: &str, name: &str) -> Result<()> {
        // Units of the episode quantities: speeds in m/s, the Ant's goal in m.
        let unit = match (self.kind, name) {
            (EnvKind::HalfCheetahSpeed, "speed" | "target_speed") => " (m/s)",
            (EnvKind::HalfCheetahSpeed, n) if n.starts_with("belief/") => " (m/s)",
            (EnvKind::AntGoal, n) if n.starts_with("belief/") => " (m)",
            _ => "",
        };
        let (label, color) = match self.styles.get(run) {
            Some((label, color)) => (format!("{label}: {name}{unit}"), Some(*color)),
            None => (format!("{run}: {name}{unit}"), None),
        };
        let color = color.map(|[r, g, b]| rerun::Color::from_rgb(r, g, b));
        // A cell's final scores are single values: points, which a line would not show.
        let logged = if name.starts_with("eval_") {
            let mut points = rerun::SeriesPoints::new().with_names([label]).with_marker_sizes([6.0]);
            if let Some(c) = color {
                points = points.with_colors([c]);
            }
            self.stream.log_static(entity, &points)
        } else {
            let mut lines = rerun::SeriesLines::new().with_names([label]);
            if let Some(c) = color {
                lines = lines.with_colors([c]);
            }
            self.stream.log_static(entity, &lines)
        };
        logged.map_err(|e| self.err(e))
    }

    /// Logs a learning curve: every named value on the `iteration` timeline.
    pub fn curve(&self, run: &str, curve: &[CurvePoint]) -> Result<()> {
        for p in curve {
            for name in p.values.keys() {
                if self.logged(run, |r| r.values.insert(name.clone())) {
                    self.series_style(run, &format!("train/{run}/{name}"), name)?;
                }
            }
            self.at("iteration", p.iteration);
            for (name, value) in &p.values {
                self.stream
                    .log(format!("train/{run}/{name}"), &rerun::Scalars::single(*value))
                    .map_err(|e| self.err(e))?;
            }
        }
        Ok(())
    }

    /// Logs the scalar `eval/<run>/<name>` at `step` on the `step` timeline.
    fn scalar(&self, run: &str, name: &str, step: usize, value: f64) -> Result<()> {
        let entity = format!("eval/{run}/{name}");
        if self.logged(run, |r| r.eval.insert(name.to_string())) {
            self.series_style(run, &entity, name)?;
        }
        self.at("step", step);
        self.stream
            .log(entity, &rerun::Scalars::single(value))
            .map_err(|e| self.err(e))
    }

    /// Runs `policy` on one episode per seed as evaluation does (Gaussian heads act with
    /// their means, categorical heads sample, seeded by the first episode's seed) and
    /// records them as [`Recording::episodes`] does.
    pub fn policy_episodes(
        &self,
        run: &str,
        kind: EnvKind,
        options: &EnvOptions,
        seeds: &[u64],
        policy: &mut dyn BatchPolicy,
    ) -> Result<Vec<f64>> {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seeds.first().copied().unwrap_or(0));
        self.episodes(run, kind, options, seeds, |obs, envs| {
            let rows: Vec<&[f64]> = obs.iter().map(|o| o.imitator.as_slice()).collect();
            let latents: Vec<Vec<f64>> = envs.envs().iter().map(|e| e.latent()).collect();
            let dists = policy.distributions(&rows, &latents)?;
            let actions = dists
                .iter()
                .map(|d| agents::acting::head::sample_action(policy.head(), d, None, &mut rng))
                .collect::<agents::Result<Vec<OwnedAction>>>()?;
            policy.taken(&actions);
            Ok((actions, policy.beliefs()))
        })
    }

    /// Runs one episode per seed in lockstep, `act` choosing every step's actions (and
    /// optionally reporting the policy's beliefs θ̂), and records the first episode: its 3D
    /// scene at every step, speed against target speed or the goal, and the belief through
    /// a linear probe θ ≈ W·θ̂ + b fitted on all the episodes. Returns every episode's return.
    pub fn episodes<F>(
        &self,
        run: &str,
        kind: EnvKind,
        options: &EnvOptions,
        seeds: &[u64],
        mut act: F,
    ) -> Result<Vec<f64>>
    where
        F: FnMut(&[Observation], &VecEnv) -> agents::Result<(Vec<OwnedAction>, Option<Vec<Vec<f32>>>)>,
    {
        let mut latents: Option<Vec<Vec<f64>>> = None;
        // (episode, step, θ̂ₜ), for the probe.
        let mut beliefs: Vec<(usize, usize, Vec<f32>)> = Vec::new();
        let mut previous_x: Option<f64> = None;
        let as_agent = |e: RecordingError| agents::AgentError::Config(e.to_string());
        // Each call sees the state before step t: the scene of step t is logged then.
        let rollouts = agents::acting::eval::rollout_lockstep(kind, options, seeds, |obs, envs| {
            let first = &envs.envs()[0];
            let t = first.t();
            let theta = latents.get_or_insert_with(|| envs.envs().iter().map(|e| e.latent()).collect());
            if t == 0 {
                self.static_scene(run, kind, envs, &theta[0]).map_err(as_agent)?;
            }
            if let Some(data) = first.physics() {
                self.scene(run, t, data).map_err(as_agent)?;
                let x = data.qpos()[0];
                if let (EnvKind::HalfCheetahSpeed, Some(x0)) = (kind, previous_x) {
                    let dt = first.spec().frame_skip as f64 * data.model().timestep();
                    self.scalar(run, "speed", t - 1, (x - x0) / dt).map_err(as_agent)?;
                    self.scalar(run, "target_speed", t - 1, theta[0][0]).map_err(as_agent)?;
                }
                previous_x = Some(x);
            }
            let (actions, b) = act(obs, envs)?;
            // The bandit has no scene: its record is the arm pulled beside the best arm.
            if let (Some(OwnedAction::Discrete(arm)), None) = (actions.first(), first.physics()) {
                self.scalar(run, "arm", t, *arm as f64).map_err(as_agent)?;
                // θ is the best arm, one-hot.
                let best = theta[0].iter().position(|&x| x == 1.0).unwrap_or(0);
                self.scalar(run, "best_arm", t, best as f64).map_err(as_agent)?;
            }
            if let Some(b) = b {
                beliefs.extend(b.into_iter().enumerate().map(|(i, mu)| (i, t, mu)));
            }
            Ok(actions)
        })?;
        if let Some(theta) = &latents {
            self.probe(run, &beliefs, theta)?;
        }
        Ok(rollouts.results.iter().map(|r| r.ret).collect())
    }

    /// The floor and, for `ant-goal`, the goal marker: logged once.
    fn static_scene(&self, run: &str, kind: EnvKind, envs: &VecEnv, latent: &[f64]) -> Result<()> {
        if envs.envs()[0].physics().is_none() {
            return Ok(());
        }
        if kind == EnvKind::AntGoal && latent.len() >= 2 {
            self.stream
                .log_static(
                    format!("eval/{run}/scene/goal"),
                    &rerun::Ellipsoids3D::from_centers_and_radii([(latent[0] as f32, latent[1] as f32, 0.0)], [0.4])
                        .with_colors([rerun::Color::from_rgb(230, 40, 40)]),
                )
                .map_err(|e| self.err(e))?;
        }
        Ok(())
    }

    /// Every geom at its current pose: capsules, boxes and spheres/ellipsoids; the plane as
    /// a thin box.
    fn scene(&self, run: &str, t: usize, data: &Data) -> Result<()> {
        let model = data.model();
        let (sizes, rgba) = (model.geom_size(), model.geom_rgba());
        let (pos, mat) = (data.geom_xpos(), data.geom_xmat());
        let mut capsules = (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut boxes = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut balls = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut floor = (Vec::new(), Vec::new(), Vec::new());
        // A styled run's robot takes its learner's colour, as in the plots.
        let own = self
            .styles
            .get(run)
            .map(|(_, [r, g, b])| rerun::Color::from_rgb(*r, *g, *b));
        for g in 0..model.ngeom() {
            let q = quat_from_mat(&mat[g]);
            let c = rgba[g].map(|x| (x.clamp(0.0, 1.0) * 255.0) as u8);
            let color = own.unwrap_or(rerun::Color::from_unmultiplied_rgba(c[0], c[1], c[2], c[3]));
            let p = pos[g].map(|x| x as f32);
            let s = sizes[g].map(|x| x as f32);
            match model.geom_type(g) {
                GeomType::Capsule | GeomType::Cylinder => {
                    // rerun's capsule runs from its translation along local +z; MuJoCo's is
                    // centred with half-length s[1] along its local z.
                    let axis = [mat[g][2], mat[g][5], mat[g][8]].map(|x| x as f32);
                    let start = [0, 1, 2].map(|k| p[k] - axis[k] * s[1]);
                    capsules.0.push(2.0 * s[1]);
                    capsules.1.push(s[0]);
                    capsules.2.push(start);
                    capsules.3.push(rerun::Quaternion::from_xyzw(q));
                    capsules.4.push(color);
                }
                GeomType::Box => {
                    boxes.0.push(p);
                    boxes.1.push(s);
                    boxes.2.push(rerun::Quaternion::from_xyzw(q));
                    boxes.3.push(color);
                }
                GeomType::Sphere | GeomType::Ellipsoid => {
                    let radii = if model.geom_type(g) == GeomType::Sphere {
                        [s[0]; 3]
                    } else {
                        s
                    };
                    balls.0.push(p);
                    balls.1.push(radii);
                    balls.2.push(rerun::Quaternion::from_xyzw(q));
                    balls.3.push(color);
                }
                GeomType::Plane => {
                    // A plane of size 0 is infinite in MuJoCo: draw 20 m around the origin.
                    let half = |x: f32| if x > 0.0 { x } else { 20.0 };
                    floor.0.push([p[0], p[1], p[2] - 0.01]);
                    floor.1.push([half(s[0]), half(s[1]), 0.01]);
                    floor.2.push(rerun::Quaternion::from_xyzw(q));
                }
                GeomType::Other => {}
            }
        }
        self.at("step", t);
        let base = format!("eval/{run}/scene");
        // The floor does not move: logged once, without time.
        if self.logged(run, |r| !std::mem::replace(&mut r.scene, true)) && !floor.0.is_empty() {
            self.stream
                .log_static(
                    format!("{base}/floor"),
                    &rerun::Boxes3D::from_centers_and_half_sizes(floor.0, floor.1)
                        .with_quaternions(floor.2)
                        .with_colors([rerun::Color::from_rgb(200, 200, 200)])
                        .with_fill_mode(rerun::FillMode::Solid),
                )
                .map_err(|e| self.err(e))?;
        }
        let log =
            |entity: String, value: &dyn rerun::AsComponents| self.stream.log(entity, value).map_err(|e| self.err(e));
        if !capsules.0.is_empty() {
            log(
                format!("{base}/capsules"),
                &rerun::Capsules3D::from_lengths_and_radii(capsules.0, capsules.1)
                    .with_translations(capsules.2)
                    .with_quaternions(capsules.3)
                    .with_colors(capsules.4),
            )?;
        }
        if !boxes.0.is_empty() {
            log(
                format!("{base}/boxes"),
                &rerun::Boxes3D::from_centers_and_half_sizes(boxes.0, boxes.1)
                    .with_quaternions(boxes.2)
                    .with_colors(boxes.3)
                    .with_fill_mode(rerun::FillMode::Solid),
            )?;
        }
        if !balls.0.is_empty() {
            log(
                format!("{base}/spheres"),
                &rerun::Ellipsoids3D::from_centers_and_half_sizes(balls.0, balls.1)
                    .with_quaternions(balls.2)
                    .with_colors(balls.3)
                    .with_fill_mode(rerun::FillMode::Solid),
            )?;
        }
        Ok(())
    }

    /// Fits θ ≈ W·θ̂ + b by least squares over every (episode, step) and logs the probe's
    /// reading of the first episode's belief against its true θ.
    fn probe(&self, run: &str, beliefs: &[(usize, usize, Vec<f32>)], latents: &[Vec<f64>]) -> Result<()> {
        let x: Vec<Vec<f64>> = beliefs
            .iter()
            .map(|b| b.2.iter().map(|&v| f64::from(v)).collect())
            .collect();
        let y: Vec<Vec<f64>> = beliefs.iter().map(|b| latents[b.0].clone()).collect();
        if x.is_empty() {
            return Ok(());
        }
        let probe = agents::numerics::probe::LinearProbe::fit(&x, &y);
        for ((episode, t, _), xi) in beliefs.iter().zip(&x).filter(|(b, _)| b.0 == 0) {
            for (k, guess) in probe.predict(xi).into_iter().enumerate() {
                self.scalar(run, &format!("belief/theta_{k}_probe"), *t, guess)?;
                self.scalar(run, &format!("belief/theta_{k}_true"), *t, latents[*episode][k])?;
            }
        }
        Ok(())
    }

    /// Writes the viewer layout, flushes the recording and moves it to its final path.
    pub fn finish(mut self) -> Result<()> {
        self.flush(true)
    }
}

/// Unit quaternion `[x, y, z, w]` of a row-major 3×3 rotation matrix (MuJoCo's `xmat`).
fn quat_from_mat(m: &[f64; 9]) -> [f32; 4] {
    let rotation = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_row_slice(m));
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&rotation);
    [q.i as f32, q.j as f32, q.k as f32, q.w as f32]
}

/// What a recording file holds, read back with rerun's decoder.
#[derive(Debug, Clone, Default)]
pub struct Contents {
    pub messages: usize,
    pub entities: std::collections::BTreeSet<String>,
    /// The recording carries its viewer layout (a blueprint).
    pub has_layout: bool,
    /// The recording's application id.
    pub application_id: Option<String>,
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
    agents::orchestration::checkpoint::check_replaceable(path)?;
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

fn decode(path: &Path, bytes: &[u8]) -> Result<Contents> {
    use rerun::log::LogMsg;
    let decoder = re_log_encoding::DecoderApp::decode_eager(bytes)
        .map_err(|e| io_err(path, format!("not a readable recording: {e}")))?;
    let mut contents = Contents::default();
    for msg in decoder {
        let msg = msg.map_err(|e| io_err(path, format!("is damaged: {e}")))?;
        contents.messages += 1;
        if let LogMsg::ArrowMsg(store, _) = &msg {
            if store.kind() == rerun::StoreKind::Blueprint {
                // The viewer layout, not recorded data.
                contents.has_layout = true;
                continue;
            }
            contents.application_id = Some(store.application_id().to_string());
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternions_match_their_rotation_matrices() {
        // 90° about z: x → y.
        let q = quat_from_mat(&[0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        let h = std::f32::consts::FRAC_1_SQRT_2;
        for (a, b) in q.iter().zip([0.0, 0.0, h, h]) {
            assert!((a - b).abs() < 1e-6, "{q:?}");
        }
        // 180° about x exercises the non-positive-trace branch.
        let q = quat_from_mat(&[1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0]);
        assert!((q[0].abs() - 1.0).abs() < 1e-6, "{q:?}");
    }

    #[test]
    fn a_recorded_episode_reads_back_with_its_scene_and_speeds() {
        let path = std::env::temp_dir().join(format!("deconfound-rec-{}.rrd", std::process::id()));
        let mut rec = Recording::create(&path, EnvKind::HalfCheetahSpeed, "test").unwrap();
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
            "/eval/a/seed0/scene/capsules",
            "/eval/a/seed0/speed",
            "/eval/a/seed0/target_speed",
            "/eval/a/seed0/belief/theta_0_probe",
        ] {
            assert!(
                contents.entities.contains(entity),
                "{entity} missing: {:?}",
                contents.entities
            );
        }
        assert!(contents.has_layout, "the recording carries its layout");
        assert_eq!(contents.application_id.as_deref(), Some("deconfound-halfcheetah-speed"));
        for property in ["/__properties/deconfound", "/summary"] {
            assert!(
                contents.entities.contains(property),
                "{property}: {:?}",
                contents.entities
            );
        }
        assert!(contents.entities.contains("/eval/a/seed0/scene/floor"));
        for (entity, timelines) in &contents.timelines {
            let expected: &[&str] = if entity.starts_with("/train/") {
                &["iteration"]
            } else if entity.ends_with("/scene/floor") || entity.starts_with("/__properties") || entity == "/summary" {
                &[] // static: the floor never moves, the properties and scores do not change
            } else {
                &["step"]
            };
            // rerun's own wall-clock timeline aside.
            let names: Vec<&str> = timelines
                .iter()
                .map(String::as_str)
                .filter(|t| *t != "log_time")
                .collect();
            assert_eq!(names, expected, "{entity}");
        }
        std::fs::write(&path, b"garbage").unwrap();
        assert!(read_back(&path).is_err());
        let _ = std::fs::remove_file(path);
    }
}
