//! Recordings that stream while a run trains (`--rerun`): to an `.rrd` file that every
//! flush rewrites whole with everything logged so far (so that the file is always one
//! complete recording, which `rerun rrd verify` accepts), to a running viewer, or to a
//! viewer started for the run. The curves are logged with the labels and colours of the
//! recordings written after the fact, per seed on the `iteration` timeline (the length
//! of training is not known while it runs), under a layout of their own.
//!
//! The logging runs on a thread of its own, fed through a channel: training only queues
//! its points, so a slow disk or a vanished viewer never holds it up. The first failure
//! is one warning line, and the run goes on without streaming.

use crate::{layout, Recording, Result, Target};
use agents::records::curve::CurvePoint;
use agents::records::lock::FileLock;
use envs::EnvKind;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{mpsc, Mutex};
use std::time::{Duration, Instant};

/// How often a live recording reaches its sink (the file extended, the viewer flushed).
pub const FLUSH_EVERY: Duration = Duration::from_secs(2);
/// The longest a flush to a viewer may take before the viewer counts as gone.
const VIEWER_FLUSH_TIMEOUT: Duration = Duration::from_secs(10);
/// The longest the end of a run waits for its recording's last flush.
const CLOSE_TIMEOUT: Duration = Duration::from_secs(15);

/// Where `--rerun` streams.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Sink {
    /// `save:FILE.rrd`: the file, rewritten at every flush. A recording that is there
    /// already is kept: the new one follows it (a resumed run appends).
    Save(PathBuf),
    /// `connect[:HOST:PORT]`: a running viewer, by the URL of its gRPC proxy.
    Connect(String),
    /// `spawn`: the `rerun` viewer on PATH, started for the run (or the one already
    /// listening on the default port).
    Spawn,
}

const SINK_USAGE: &str = "expected save:FILE.rrd, connect, connect:HOST:PORT or spawn";

impl std::str::FromStr for Sink {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Sink, String> {
        match s.split_once(':') {
            None if s == "spawn" => Ok(Sink::Spawn),
            None if s == "connect" => Ok(Sink::Connect(rerun::DEFAULT_CONNECT_URL.to_string())),
            Some(("save", file)) if file.ends_with(".rrd") && file.len() > 4 => Ok(Sink::Save(PathBuf::from(file))),
            Some(("save", file)) => Err(format!("`{file}` is not a file name ending in .rrd; {SINK_USAGE}")),
            Some(("connect", url)) if url.starts_with("rerun") => Ok(Sink::Connect(url.to_string())),
            Some(("connect", address)) => match address.rsplit_once(':') {
                Some((host, port)) if !host.is_empty() && port.parse::<u16>().is_ok() => {
                    Ok(Sink::Connect(format!("rerun+http://{address}/proxy")))
                }
                _ => Err(format!("`{address}` is not HOST:PORT; {SINK_USAGE}")),
            },
            _ => Err(format!("`{s}`: {SINK_USAGE}")),
        }
    }
}

impl std::fmt::Display for Sink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Sink::Save(path) => write!(f, "{}", path.display()),
            Sink::Connect(url) => write!(f, "the viewer at {url}"),
            Sink::Spawn => write!(f, "the spawned viewer"),
        }
    }
}

impl Recording {
    /// Starts a recording of `kind`, named `name` in the viewer, that streams to `sink`.
    /// Each start is a recording of its own (a resumed run is a new recording).
    fn live(sink: &Sink, kind: EnvKind, name: &str) -> Result<Recording> {
        let since_epoch = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        let id = format!("{name} {}.{}", since_epoch.as_millis(), std::process::id());
        let builder = crate::builder(kind, "-live", name, &id, &sink.to_string())?;
        // The SDK's messages may run over several lines (install hints): the first says it.
        let started = |e: rerun::RecordingStreamError| {
            let text = e.to_string();
            let first = text.lines().next().unwrap_or_default().trim().to_string();
            let hint = match sink {
                Sink::Spawn => format!(
                    " (the viewer comes with `pip install rerun-sdk=={}`)",
                    crate::RERUN_VERSION
                ),
                _ => String::new(),
            };
            crate::place_err(&sink.to_string(), format!("cannot start: {first}{hint}"))
        };
        let (stream, target) = match sink {
            Sink::Save(path) => {
                // Never replaced: a recording there is kept and followed; anything else is refused.
                let messages = match std::fs::symlink_metadata(path) {
                    Ok(_) => crate::read_messages(path)?,
                    Err(_) => Vec::new(),
                };
                let (stream, storage) = builder.memory().map_err(started)?;
                let target = Target::Rewritten {
                    path: path.clone(),
                    storage,
                    messages,
                };
                (stream, target)
            }
            Sink::Connect(url) => (builder.connect_grpc_opts(url.clone()).map_err(started)?, Target::Viewer),
            Sink::Spawn => (builder.spawn().map_err(started)?, Target::Viewer),
        };
        Recording::open(stream, target, kind, name, &id, &sink.to_string())
    }

    /// Sends the layout when the runs logged changed since it was last sent, then makes
    /// everything logged so far reach the sink; `layout_anyway` sends the layout though
    /// nothing changed (a finished file's, which always carries one).
    pub(crate) fn flush(&mut self, layout_anyway: bool) -> Result<()> {
        let runs = self.runs.lock().unwrap_or_else(|p| p.into_inner()).clone();
        // A file of episodes alone (a rollout's) holds no recording of curves.
        let has_curves = runs.values().any(|r| !r.values.is_empty());
        if layout_anyway || runs != self.laid_out {
            let shown = self.shown.lock().unwrap_or_else(|p| p.into_inner()).clone();
            let serial = self.layouts_sent;
            let send = |stream, id: &str, part| {
                layout::send(stream, id, serial, self.kind, &runs, &shown, self.summary, part).map_err(|e| self.err(e))
            };
            match &self.curves {
                Some(curves) => {
                    send(&self.stream, &self.id, layout::Part::Episodes)?;
                    if has_curves {
                        send(&curves.stream, &curves.id, layout::Part::Training(crate::PROGRESS))?;
                    }
                }
                None => send(&self.stream, &self.id, layout::Part::Training("iteration"))?,
            }
            self.layouts_sent += 1;
            self.laid_out = runs;
        }
        match &mut self.target {
            Target::File { path, storage } => {
                // The viewer opens on the last recording of a file: the episodes.
                let mut storages: Vec<&rerun::sink::MemorySinkStorage> = self
                    .curves
                    .as_ref()
                    .filter(|_| has_curves)
                    .map(|c| &c.storage)
                    .into_iter()
                    .collect();
                storages.push(storage);
                let bytes = rerun::sink::MemorySinkStorage::concat_memory_sinks_as_bytes(&storages)
                    .map_err(|e| crate::io_err(path, format!("cannot encode: {e}")))?;
                Ok(agents::records::checkpoint::write_atomic(path, &bytes)?)
            }
            Target::Rewritten {
                path,
                storage,
                messages,
            } => {
                let before = messages.len();
                messages.extend(storage.take());
                if messages.len() == before && before > 0 {
                    return Ok(());
                }
                let bytes = re_log_encoding::Encoder::encode(messages.iter().map(Ok))
                    .map_err(|e| crate::io_err(path, format!("cannot encode: {e}")))?;
                Ok(agents::records::checkpoint::write_atomic(path, &bytes)?)
            }
            Target::Viewer => self
                .stream
                .flush_with_timeout(VIEWER_FLUSH_TIMEOUT)
                .map_err(|e| crate::place_err(&self.place, e)),
        }
    }
}

enum Message {
    Begin {
        run: String,
        label: String,
        color: [u8; 3],
        at: Instant,
    },
    Point {
        run: String,
        point: CurvePoint,
        at: Instant,
    },
    Curve {
        run: String,
        curve: Vec<CurvePoint>,
    },
}

/// A live recording that any thread may feed: [`LiveLog::point`] only queues the point;
/// logging, flushing and any waiting on the sink happen on the log's own thread. Dropping
/// the log flushes it, waiting at most [`CLOSE_TIMEOUT`].
pub struct LiveLog {
    queue: Option<mpsc::Sender<Message>>,
    /// Told when the log's thread has made its last flush.
    finished: Option<Mutex<mpsc::Receiver<()>>>,
    sink: String,
}

/// One warning line: streaming stops, training goes on.
fn warn(e: impl std::fmt::Display) {
    let text = e.to_string();
    let lines: Vec<&str> = text.lines().map(str::trim).filter(|l| !l.is_empty()).collect();
    eprintln!(
        "warning: rerun: {}; training goes on without streaming",
        lines.join(" ")
    );
}

impl LiveLog {
    /// A log that drops what it is given (no `--rerun`).
    pub fn off() -> LiveLog {
        LiveLog {
            queue: None,
            finished: None,
            sink: String::new(),
        }
    }

    /// Starts streaming a recording of `kind`, named `name`, with `properties` (as
    /// [`Recording::properties`]), to `sink`. A `save:` file that another run writes, or
    /// that is no file to replace, is refused here, before any work; any other sink that
    /// cannot be opened is a warning, and the log then drops what it is given.
    pub fn start(sink: Sink, kind: EnvKind, name: &str, properties: Vec<(&'static str, String)>) -> Result<LiveLog> {
        // One run streams into a file at a time; what is there now is what it may replace.
        let lock = match &sink {
            Sink::Save(path) => {
                agents::records::checkpoint::check_replaceable(path)?;
                // A path under a file can never be written: the sink's failure, one warning.
                let nearest = path
                    .ancestors()
                    .skip(1)
                    .find(|a| a.as_os_str().is_empty() || a.exists());
                if nearest.is_some_and(|a| !a.as_os_str().is_empty() && !a.is_dir()) {
                    warn(format!("{}: lies under a file, not a folder", path.display()));
                    return Ok(LiveLog::off());
                }
                Some(FileLock::exclusive(path)?)
            }
            _ => None,
        };
        let (queue, inbox) = mpsc::channel();
        let (done, finished) = mpsc::channel();
        let (name, described) = (name.to_string(), sink.to_string());
        let thread = std::thread::Builder::new().name("rerun-live".into()).spawn(move || {
            let mut recording = None;
            if let Err(e) = stream(&sink, kind, &name, &properties, &inbox, &mut recording) {
                warn(e);
            }
            // The file is whole: another run may write it now.
            drop(lock);
            let _ = done.send(());
            // Dropping a viewer's stream may wait on the viewer: nothing waits on this thread now.
            drop(recording);
        });
        if let Err(e) = thread {
            warn(format!("{described}: cannot start its thread: {e}"));
        }
        Ok(LiveLog {
            queue: Some(queue),
            finished: Some(Mutex::new(finished)),
            sink: described,
        })
    }

    fn send(&self, message: Message) {
        if let Some(queue) = &self.queue {
            // A log that stopped after a failure has warned already.
            let _ = queue.send(message);
        }
    }

    /// A run starts training: its label and colour, and the start its wall time counts from.
    pub fn begin(&self, run: &str, label: &str, color: [u8; 3]) {
        self.send(Message::Begin {
            run: run.to_string(),
            label: label.to_string(),
            color,
            at: Instant::now(),
        });
    }

    /// A point of `run`'s learning curve, as it is computed; the log adds the run's wall
    /// time (`wall_s`) and its rate (`env_steps_per_s` from an `env_steps` value,
    /// otherwise `grad_steps_per_s`) since the previous point.
    pub fn point(&self, run: &str, point: &CurvePoint) {
        self.send(Message::Point {
            run: run.to_string(),
            point: point.clone(),
            at: Instant::now(),
        });
    }

    /// Points of `run` computed before this log began (finished bench cells, final
    /// scores), logged as they are.
    pub fn curve(&self, run: &str, curve: &[CurvePoint]) {
        self.send(Message::Curve {
            run: run.to_string(),
            curve: curve.to_vec(),
        });
    }
}

impl Drop for LiveLog {
    fn drop(&mut self) {
        // Closing the queue asks the thread for its last flush.
        self.queue = None;
        if let Some(finished) = self.finished.take() {
            let finished = finished.into_inner().unwrap_or_else(|p| p.into_inner());
            if let Err(mpsc::RecvTimeoutError::Timeout) = finished.recv_timeout(CLOSE_TIMEOUT) {
                warn(format!(
                    "{}: the last flush did not end within {} s",
                    self.sink,
                    CLOSE_TIMEOUT.as_secs()
                ));
            }
        }
    }
}

/// Where a run's wall time counts from, and its step count at its previous point.
struct Clock {
    start: Instant,
    previous: Option<(Instant, f64)>,
}

/// The log's thread: logs what comes through `inbox`, flushing every [`FLUSH_EVERY`] and
/// once more when the queue closes. The recording is left in `recording` for the caller
/// to drop.
fn stream(
    sink: &Sink,
    kind: EnvKind,
    name: &str,
    properties: &[(&'static str, String)],
    inbox: &mpsc::Receiver<Message>,
    recording: &mut Option<Recording>,
) -> Result<()> {
    let rec = recording.insert(Recording::live(sink, kind, name)?);
    rec.properties(properties)?;
    // The file appears (or its path's failure shows) at once.
    rec.flush(false)?;
    let mut clocks: BTreeMap<String, Clock> = BTreeMap::new();
    let mut next_flush = Instant::now() + FLUSH_EVERY;
    loop {
        match inbox.recv_timeout(next_flush.saturating_duration_since(Instant::now())) {
            Ok(Message::Begin { run, label, color, at }) => {
                rec.style(&run, &label, color);
                clocks.insert(
                    run,
                    Clock {
                        start: at,
                        previous: None,
                    },
                );
            }
            Ok(Message::Point { run, mut point, at }) => {
                let clock = clocks.entry(run.clone()).or_insert(Clock {
                    start: at,
                    previous: None,
                });
                let (rate, steps) = match point.values.get("env_steps") {
                    Some(&steps) => ("env_steps_per_s", steps),
                    None => ("grad_steps_per_s", point.grad_steps as f64),
                };
                if let Some((then, before)) = clock.previous {
                    let seconds = at.duration_since(then).as_secs_f64();
                    if seconds > 0.0 {
                        point.values.insert(rate.to_string(), (steps - before) / seconds);
                    }
                }
                clock.previous = Some((at, steps));
                point
                    .values
                    .insert("wall_s".to_string(), at.duration_since(clock.start).as_secs_f64());
                rec.curve(&run, &[point])?;
            }
            Ok(Message::Curve { run, curve }) => rec.curve(&run, &curve)?,
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => return rec.flush(false),
        }
        if Instant::now() >= next_flush {
            rec.flush(false)?;
            next_flush = Instant::now() + FLUSH_EVERY;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sinks_parse_as_the_sdk_names_them() {
        assert_eq!("spawn".parse(), Ok(Sink::Spawn));
        assert_eq!(
            "connect".parse(),
            Ok(Sink::Connect("rerun+http://127.0.0.1:9876/proxy".into()))
        );
        assert_eq!(
            "connect:127.0.0.1:1".parse(),
            Ok(Sink::Connect("rerun+http://127.0.0.1:1/proxy".into()))
        );
        assert_eq!("save:a/b.rrd".parse(), Ok(Sink::Save("a/b.rrd".into())));
        for bad in [
            "save:",
            "save:.rrd",
            "save:run.csv",
            "connect:nohost",
            "connect::9",
            "view",
            "",
        ] {
            assert!(bad.parse::<Sink>().is_err(), "{bad}");
        }
    }

    #[test]
    fn a_live_file_reads_back_after_every_flush_and_a_second_run_follows_the_first() {
        let dir = std::env::temp_dir().join(format!("deconfound-live-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let path = dir.join("live.rrd");
        let points = |from: usize| -> Vec<CurvePoint> {
            (from..from + 3)
                .map(|i| CurvePoint::new(i, 10 * (i + 1)).with("loss", 1.0 / (i + 1) as f64))
                .collect()
        };
        for from in [0, 3] {
            let log = LiveLog::start(
                Sink::Save(path.clone()),
                EnvKind::Bandit,
                "test",
                vec![("env", "bandit".into())],
            )
            .unwrap();
            log.begin("a/seed0", "a seed 0", [10, 20, 30]);
            for p in points(from) {
                log.point("a/seed0", &p);
            }
            drop(log);
        }
        let contents = crate::read_back(&path).unwrap();
        for entity in [
            "/train/a/seed0/loss",
            "/train/a/seed0/wall_s",
            "/train/a/seed0/grad_steps_per_s",
        ] {
            assert!(contents.entities.contains(entity), "{entity}: {:?}", contents.entities);
        }
        assert!(contents.has_layout);
        // Both runs are in the file: the second continues the first's timeline.
        assert_eq!(contents.iterations.get("/train/a/seed0/loss"), Some(&(0, 5)));
        let _ = std::fs::remove_dir_all(dir);
    }
}
