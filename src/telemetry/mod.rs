//! Telemetry: episodes, rendered frames and training metrics streamed to Rerun, live to a
//! viewer (local or remote) and/or into `.rrd` files, with no screen needed.
//!
//! # Sinks
//!
//! A [`SinkSpec`] is written `save:PATH.rrd` or `connect:HOST:PORT` (the viewer's gRPC proxy,
//! `rerun+http://HOST:PORT/proxy`; plain `connect` means `127.0.0.1:9876`, the viewer's default).
//! Give several to record and stream at once. A file is written to `PATH.partial` and renamed to
//! `PATH` when the recording is finished, so a reader never sees a truncated recording under the
//! final name; a run that dies leaves only the `.partial` file.
//!
//! A live stream never stalls the simulation ([`sink::NonBlockingSink`]): messages wait in a
//! queue of at most [`TelemetryOptions::queue_limit_bytes`]; what does not fit is dropped and
//! counted, [`Telemetry::finish`] reports it, and a server that never answers costs at most
//! [`TelemetryOptions::shutdown_grace`] at the end.
//!
//! # Entity paths
//!
//! Stable and documented here (also in the README); `ROOT` is empty for `huauv run`, and
//! `eval/<scene>/<domain>/` for the trials `huauv eval` records.
//!
//! | path | archetype | when |
//! |---|---|---|
//! | `ROOT/world` | `ViewCoordinates` (right-handed, Z up; metres) | static |
//! | `ROOT/world/tank` | `LineStrips3D`: the walls' edges | static |
//! | `ROOT/world/floor` | `Mesh3D` | static |
//! | `ROOT/world/water_surface` | `Mesh3D`, translucent (water only) | static |
//! | `ROOT/world/obstacles` | `Cylinders3D` (risers) | static |
//! | `ROOT/world/obstacles/boxes` | `Boxes3D` (box obstacles, if any) | static |
//! | `ROOT/world/vehicle` | `Transform3D`: the body's pose | every step |
//! | `ROOT/world/vehicle/body` | `Boxes3D`: the collision box | static |
//! | `ROOT/world/trail` | `LineStrips3D`: the last [`TRAIL_POINTS`] positions | every [`TRAIL_EVERY`] steps |
//! | `ROOT/world/vehicle/coverage` | `LineStrips3D`: the sensor's field-of-view wedge out to its range, in the body frame | static |
//! | `ROOT/world/vehicle/sense_radius` | `LineStrips3D`: the sensing circle, in the body frame | static |
//! | `ROOT/world/sensor/hits` | `Points3D`: LiDAR hits (air), sonar first returns (water) | every step |
//! | `ROOT/world/targets/<i>` | `Points3D` with the label `T<i> σ=...`, coloured by sigma | every step |
//! | `ROOT/world/targets/<i>/path` | `LineStrips3D`: the target's closed Lissajous path | at reset |
//! | `ROOT/sonar/image` | `Image` (L8): rows are range bins (far at the top), columns beams | every `image_every` steps (water) |
//! | `ROOT/sonar/fan` | `Image` (L8): the same frame in Cartesian, apex at the bottom | every `image_every` steps (water) |
//! | `ROOT/camera/chase`, `ROOT/camera/top` | `EncodedImage` (PNG) from [`crate::render`] | every `frame_every` steps |
//! | `ROOT/metrics/sigma/target_<i>` | `Scalars`: target i's uncertainty | every step |
//! | `ROOT/metrics/sigma/mean` | `Scalars` | every step |
//! | `ROOT/metrics/reward`, `ROOT/metrics/return` | `Scalars` | every step |
//! | `ROOT/metrics/action/v_m_s`, `ROOT/metrics/action/w_rad_s` | `Scalars`: the commanded set-points | every step |
//! | `ROOT/events` | `TextLog`: visits, collisions, errors, the episode's end | when they happen |
//!
//! Timelines: `step` (control steps since reset) and `sim_time` (simulated seconds).
//! Colours of targets follow [`crate::render::palette::sigma_rgb`].

mod episode;
mod record;
mod recorder;
pub mod sink;
mod team;
mod training;

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

use rerun::RecordingStream;
use rerun::sink::LogSink;

use crate::error::{Error, Result};
pub use episode::{EpisodeLogOptions, EpisodeLogger, TRAIL_EVERY, TRAIL_POINTS};
pub use record::{
    OpenedFrames, RecordedEpisode, finish_telemetry, open_frames, open_telemetry, record_episode,
    record_eval_trials,
};
pub use recorder::EpisodeRecorder;
use sink::{NonBlockingSink, SinkCloser, SinkCounters};
pub use team::{RecordedTeamEpisode, record_team_episode};
pub use training::TrainingTelemetry;

/// The application id recordings carry (the viewer groups recordings by it).
pub const APPLICATION_ID: &str = "huauv";
/// The Rerun viewer's default gRPC port.
pub const DEFAULT_PORT: u16 = 9876;

/// Where a recording goes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SinkSpec {
    /// An `.rrd` file.
    Save(PathBuf),
    /// A viewer's (or `rerun --serve-grpc`'s) gRPC proxy.
    Connect { host: String, port: u16 },
}

impl SinkSpec {
    /// The gRPC URL of a `Connect` sink.
    pub fn url(&self) -> Option<String> {
        match self {
            SinkSpec::Connect { host, port } => {
                let host = if host.contains(':') && !host.starts_with('[') {
                    format!("[{host}]") // an IPv6 literal
                } else {
                    host.clone()
                };
                Some(format!("rerun+http://{host}:{port}/proxy"))
            }
            SinkSpec::Save(_) => None,
        }
    }
}

impl std::fmt::Display for SinkSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SinkSpec::Save(p) => write!(f, "save:{}", p.display()),
            SinkSpec::Connect { host, port } => write!(f, "connect:{host}:{port}"),
        }
    }
}

impl FromStr for SinkSpec {
    type Err = Error;

    fn from_str(text: &str) -> Result<SinkSpec> {
        let bad = |why: &str| {
            Error::State(format!(
                "--rerun `{text}`: {why} (expected save:PATH.rrd, connect:HOST:PORT or connect)"
            ))
        };
        if let Some(path) = text.strip_prefix("save:") {
            if path.is_empty() {
                return Err(bad("no file name"));
            }
            let path = PathBuf::from(path);
            if path.extension().is_none_or(|e| e != "rrd") {
                return Err(bad("the file name must end in .rrd"));
            }
            return Ok(SinkSpec::Save(path));
        }
        if text == "connect" {
            return Ok(SinkSpec::Connect {
                host: "127.0.0.1".into(),
                port: DEFAULT_PORT,
            });
        }
        if let Some(address) = text.strip_prefix("connect:") {
            let (host, port) = address
                .rsplit_once(':')
                .ok_or_else(|| bad("no port after the host"))?;
            let host = host.trim_start_matches('[').trim_end_matches(']');
            if host.is_empty() {
                return Err(bad("no host"));
            }
            let port: u16 = port
                .parse()
                .ok()
                .filter(|p| *p > 0)
                .ok_or_else(|| bad("the port must be a number from 1 to 65535"))?;
            return Ok(SinkSpec::Connect {
                host: host.into(),
                port,
            });
        }
        Err(bad("unknown sink"))
    }
}

/// Limits of a [`Telemetry`].
#[derive(Clone, Debug)]
pub struct TelemetryOptions {
    /// Most bytes waiting for a live viewer, per connection; beyond it messages are dropped.
    pub queue_limit_bytes: u64,
    /// How long [`Telemetry::finish`] waits for a live viewer to take what is queued.
    pub shutdown_grace: Duration,
}

impl Default for TelemetryOptions {
    fn default() -> Self {
        TelemetryOptions {
            queue_limit_bytes: 64 << 20,
            shutdown_grace: Duration::from_millis(2800),
        }
    }
}

/// One recording, sent to every sink it was opened with.
pub struct Telemetry {
    rec: RecordingStream,
    sinks: Vec<SinkSpec>,
    /// `(partial, final)` names of the files to rename when finished.
    files: Vec<(PathBuf, PathBuf)>,
    /// Per live connection: its URL, counters, and the handle that bounds its shutdown.
    streams: Vec<(String, Arc<SinkCounters>, SinkCloser)>,
    options: TelemetryOptions,
    /// Roots whose static scene was logged already.
    logged_roots: Vec<String>,
}

/// What a finished recording delivered.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TelemetryReport {
    /// The `.rrd` files written.
    pub files: Vec<PathBuf>,
    /// Per live connection: its URL, messages delivered and dropped, and whether everything
    /// queued was handed over before the end.
    pub streams: Vec<StreamReport>,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct StreamReport {
    pub url: String,
    pub delivered: u64,
    pub dropped: u64,
    pub dropped_bytes: u64,
    pub flushed: bool,
}

impl std::fmt::Display for TelemetryReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for p in &self.files {
            writeln!(
                f,
                "rerun: wrote {} (view it: rerun {})",
                p.display(),
                p.display()
            )?;
        }
        for s in &self.streams {
            if s.dropped == 0 && s.flushed {
                writeln!(f, "rerun: streamed {} messages to {}", s.delivered, s.url)?;
            } else {
                writeln!(
                    f,
                    "warning: rerun: {} was slow or unreachable: {} messages delivered, {} dropped ({:.1} MB){}",
                    s.url,
                    s.delivered,
                    s.dropped,
                    s.dropped_bytes as f64 / 1e6,
                    if s.flushed {
                        ""
                    } else {
                        ", the rest abandoned at the end"
                    }
                )?;
            }
        }
        Ok(())
    }
}

impl Telemetry {
    /// Opens one recording named `recording_name` on every sink. Files are created now (an
    /// unwritable folder is an error now); connections are made in the background and never
    /// fail here.
    pub fn open(
        recording_name: &str,
        sinks: &[SinkSpec],
        options: TelemetryOptions,
    ) -> Result<Telemetry> {
        if sinks.is_empty() {
            return Err(Error::State("telemetry: no sink given".into()));
        }
        let mut boxed: Vec<Box<dyn LogSink>> = Vec::new();
        let mut files = Vec::new();
        let mut streams = Vec::new();
        for spec in sinks {
            match spec {
                SinkSpec::Save(path) => {
                    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                        std::fs::create_dir_all(dir).map_err(|source| Error::Io {
                            path: dir.to_path_buf(),
                            action: "create folder",
                            source,
                        })?;
                    }
                    let partial = partial_name(path);
                    let sink = rerun::sink::FileSink::new(&partial).map_err(|e| Error::Io {
                        path: partial.clone(),
                        action: "create recording",
                        source: std::io::Error::other(e.to_string()),
                    })?;
                    boxed.push(Box::new(sink));
                    files.push((partial, path.clone()));
                }
                SinkSpec::Connect { .. } => {
                    let url = spec.url().unwrap_or_default();
                    let uri: rerun::external::re_uri::ProxyUri = url
                        .parse()
                        .map_err(|e| Error::State(format!("--rerun {spec}: {e}")))?;
                    let counters = Arc::new(SinkCounters::default());
                    let sink = NonBlockingSink::new(
                        Box::new(rerun::sink::GrpcSink::new(uri)),
                        options.queue_limit_bytes,
                        options.shutdown_grace,
                        Arc::clone(&counters),
                    )
                    .map_err(|e| Error::State(format!("telemetry: cannot start a thread: {e}")))?;
                    streams.push((url, counters, sink.closer()));
                    boxed.push(Box::new(sink));
                }
            }
        }
        let rec = rerun::RecordingStreamBuilder::new(APPLICATION_ID)
            .recording_name(recording_name)
            .set_sinks(boxed)
            .map_err(|e| Error::State(format!("telemetry: cannot open the recording: {e}")))?;
        Ok(Telemetry {
            rec,
            sinks: sinks.to_vec(),
            files,
            streams,
            options,
            logged_roots: Vec::new(),
        })
    }

    /// The underlying stream, for logging anything else.
    pub fn stream(&self) -> &RecordingStream {
        &self.rec
    }

    pub fn sinks(&self) -> &[SinkSpec] {
        &self.sinks
    }

    /// Where the recording goes, one line per sink (`rerun: recording to SINK`).
    pub fn opening_note(&self) -> String {
        self.sinks
            .iter()
            .map(|s| format!("rerun: recording to {s}\n"))
            .collect()
    }

    /// Sets the `step` and `sim_time` timelines for what is logged next.
    pub fn set_time(&self, step: u64, sim_time_s: f64) {
        self.rec.set_time_sequence("step", step as i64);
        self.rec.set_duration_secs("sim_time", sim_time_s);
    }

    /// Logs one number at `path` (a `Scalars` series) at the current time.
    pub fn scalar(&self, path: &str, value: f64) {
        self.log(path, &rerun::Scalars::single(value));
    }

    /// Logs an already PNG-encoded image at `path`.
    pub fn png(&self, path: &str, png_bytes: Vec<u8>) {
        self.log(
            path,
            &rerun::EncodedImage::from_file_contents(png_bytes)
                .with_media_type(rerun::MediaType::PNG),
        );
    }

    /// Logs anything; a logging failure (only possible for malformed data) is reported once
    /// on stderr and the run goes on.
    pub fn log<AS: ?Sized + rerun::AsComponents>(&self, path: &str, what: &AS) {
        if let Err(e) = self.rec.log(path, what) {
            warn_once(&format!("rerun: cannot log {path}: {e}"));
        }
    }

    pub fn log_static<AS: ?Sized + rerun::AsComponents>(&self, path: &str, what: &AS) {
        if let Err(e) = self.rec.log_static(path, what) {
            warn_once(&format!("rerun: cannot log {path}: {e}"));
        }
    }

    /// Whether `root`'s static scene still has to be logged; marks it logged.
    fn first_time_for(&mut self, root: &str) -> bool {
        if self.logged_roots.iter().any(|r| r == root) {
            return false;
        }
        self.logged_roots.push(root.to_string());
        true
    }

    /// Ends the recording: flushes every sink, closes the files and renames them into place.
    /// A live stream costs at most `shutdown_grace` in all, the final flush and the closing of
    /// its connection together, whether its server is there, slow, or absent.
    pub fn finish(self) -> Result<TelemetryReport> {
        let Telemetry {
            rec,
            files,
            streams,
            options,
            ..
        } = self;
        // One deadline for everything a live stream may still wait for: the flush below and
        // the sinks' closing when `rec` is dropped.
        let deadline = std::time::Instant::now() + options.shutdown_grace;
        for (_, _, closer) in &streams {
            closer.close_by(deadline);
        }
        let flushed = rec.flush_with_timeout(options.shutdown_grace).is_ok();
        // Dropping the last handle closes the file sinks (footer written) and stops the
        // forwarding threads (by the deadline; a stuck one is abandoned).
        drop(rec);
        let mut report = TelemetryReport::default();
        for (partial, path) in files {
            std::fs::rename(&partial, &path).map_err(|source| Error::Io {
                path: path.clone(),
                action: "move the finished recording into place",
                source,
            })?;
            report.files.push(path);
        }
        for (url, c, _) in streams {
            use std::sync::atomic::Ordering::Relaxed;
            report.streams.push(StreamReport {
                url,
                delivered: c.delivered.load(Relaxed),
                dropped: c.dropped.load(Relaxed),
                dropped_bytes: c.dropped_bytes.load(Relaxed),
                flushed,
            });
        }
        Ok(report)
    }

    /// Messages dropped so far on live connections (a slow or absent viewer).
    pub fn dropped_messages(&self) -> u64 {
        self.streams.iter().map(|(_, c, _)| c.dropped()).sum()
    }
}

/// `PATH.partial`, the name a recording has until it is finished.
pub fn partial_name(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".partial");
    PathBuf::from(name)
}

fn warn_once(message: &str) {
    static WARNED: std::sync::Once = std::sync::Once::new();
    WARNED.call_once(|| eprintln!("warning: {message}"));
}

/// `root` joined with `path` (`root` empty or ending in `/`).
pub(crate) fn join(root: &str, path: &str) -> String {
    format!("{root}{path}")
}
