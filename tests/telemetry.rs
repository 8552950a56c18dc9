//! Telemetry against the real Rerun client: recordings checked by the wheel's own `rerun rrd
//! verify` / `rrd stats` / `rrd print`, a live stream into a headless `rerun --serve-grpc`, and
//! slow or absent servers that must not stall a run.
//!
//! The `rerun` binary comes from `pip install rerun-sdk==0.36.3` (CI installs it): `RERUN_BIN`
//! names it, else it is looked up in the wheel through `python3`. Without it a test says why and
//! passes, unless `CI=true`, where it fails.

use std::collections::BTreeMap;
use std::io::Read as _;
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use huauv::agents::policy_by_name;
use huauv::eval::{EpisodeSummary, run_episode, run_episode_observed};
use huauv::physics::VehicleParams;
use huauv::render::{CameraView, FrameSequence, Renderer};
use huauv::telemetry::{
    EpisodeLogOptions, EpisodeRecorder, SinkSpec, Telemetry, TelemetryOptions, TelemetryReport,
    partial_name,
};
use huauv::{Domain, MonitoringEnv, Scene};

fn in_ci() -> bool {
    std::env::var("CI").as_deref() == Ok("true")
}

/// The wheel's `rerun` binary (not the Python wrapper, which leaves its child running when
/// killed).
fn rerun_bin(test: &str) -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("RERUN_BIN") {
        return Some(PathBuf::from(p));
    }
    let found = Command::new("python3")
        .args([
            "-c",
            "import os, rerun_cli; print(os.path.join(os.path.dirname(rerun_cli.__file__), 'rerun'))",
        ])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| PathBuf::from(String::from_utf8_lossy(&o.stdout).trim()))
        .filter(|p| p.is_file());
    if found.is_none() {
        let why = "no rerun binary (pip install rerun-sdk==0.36.3, or set RERUN_BIN)";
        if in_ci() {
            panic!("{test}: CI=true and {why}");
        }
        eprintln!("{test}: skipped: {why}");
    }
    found
}

fn tmp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("huauv-telemetry-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Frames on the software adapter where there is one (CI has lavapipe).
fn frames(scene: &Scene, domain: Domain, every: u32) -> Option<FrameSequence> {
    match Renderer::new(scene, domain, 160, 120) {
        Ok(r) => Some(
            FrameSequence::new(r, vec![CameraView::Chase, CameraView::Top], every, None).unwrap(),
        ),
        Err(e) => {
            if in_ci() {
                panic!("CI=true and no render adapter: {e}");
            }
            eprintln!("frames skipped: {e}");
            None
        }
    }
}

struct Recorded {
    summary: EpisodeSummary,
    report: TelemetryReport,
    frames: usize,
}

/// Bug2 for `steps` steps in Env 2, logged to `sinks`.
fn record(
    domain: Domain,
    steps: u32,
    sinks: &[SinkSpec],
    options: TelemetryOptions,
    frame_every: Option<u32>,
) -> Recorded {
    record_in(
        &Scene::builtin("env2").unwrap(),
        domain,
        steps,
        sinks,
        options,
        frame_every,
    )
}

fn record_in(
    scene: &Scene,
    domain: Domain,
    steps: u32,
    sinks: &[SinkSpec],
    options: TelemetryOptions,
    frame_every: Option<u32>,
) -> Recorded {
    let scene = scene.clone();
    let mut telemetry = Telemetry::open("test", sinks, options).unwrap();
    let mut frames = frame_every.and_then(|k| frames(&scene, domain, k));
    let have_frames = frames.is_some();
    let mut env = MonitoringEnv::new(scene.clone(), domain, VehicleParams::builtin());
    let mut policy = policy_by_name("bug2", &scene.task).unwrap();
    let summary = {
        let mut recorder = EpisodeRecorder::new(
            Some(&mut telemetry),
            frames.as_mut(),
            EpisodeLogOptions {
                root: String::new(),
                image_every: 10,
                image_seed: 3,
            },
        );
        let s =
            run_episode_observed(&mut env, policy.as_mut(), 3, Some(steps), &mut recorder).unwrap();
        assert!(recorder.frame_error.is_none(), "{:?}", recorder.frame_error);
        s
    };
    let report = telemetry.finish().unwrap();
    // Frames at steps 0, K, 2K, ... and the last one, per camera.
    let frames = if have_frames {
        let k = frame_every.unwrap();
        let mut n = steps / k + 1;
        if !steps.is_multiple_of(k) {
            n += 1;
        }
        n as usize
    } else {
        0
    };
    Recorded {
        summary,
        report,
        frames,
    }
}

/// Rows per entity path, from `rerun rrd print` (one line per chunk:
/// `Chunk(..) with N rows (..) - /path - data columns: [..]`).
fn rows_per_entity(bin: &Path, rrd: &Path) -> BTreeMap<String, u64> {
    let out = Command::new(bin)
        .args(["rrd", "print"])
        .arg(rrd)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "rrd print failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut rows = BTreeMap::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let Some(rest) = line.strip_prefix("Chunk(") else {
            continue;
        };
        let n: u64 = rest
            .split(" with ")
            .nth(1)
            .and_then(|r| r.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("unexpected rrd print line: {line}"));
        let path = rest
            .split(" - ")
            .nth(1)
            .unwrap_or_else(|| panic!("unexpected rrd print line: {line}"))
            .to_string();
        *rows.entry(path).or_insert(0) += n;
    }
    rows
}

fn verify(bin: &Path, rrd: &Path) {
    let out = Command::new(bin)
        .args(["rrd", "verify"])
        .arg(rrd)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "rrd verify failed: {text}");
    assert!(text.contains("verified without error"), "{text}");
}

/// A saved live stream has no footer (the server never finalises it); all else must verify.
fn verify_stream(bin: &Path, rrd: &Path) {
    let out = Command::new(bin)
        .args(["rrd", "verify", "--check-footers", "false"])
        .arg(rrd)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success() && text.contains("verified without error"),
        "{text}"
    );
}

/// `rrd stats`: the entity paths it counts chunks for.
fn stats_entities(bin: &Path, rrd: &Path) -> Vec<String> {
    let out = Command::new(bin)
        .args(["rrd", "stats"])
        .arg(rrd)
        .output()
        .unwrap();
    assert!(out.status.success(), "rrd stats failed");
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let section = text
        .split("Num chunks per entity")
        .nth(1)
        .expect("rrd stats lists chunks per entity");
    section
        .lines()
        .skip(2) // the dashes
        .take_while(|l| !l.trim().is_empty())
        .filter_map(|l| l.rsplit_once(':').map(|(p, _)| p.trim().to_string()))
        .collect()
}

fn assert_episode_rows(rows: &BTreeMap<String, u64>, domain: Domain, steps: u64, frames: usize) {
    let get = |p: &str| rows.get(p).copied().unwrap_or(0);
    // Every step plus the state at reset.
    for p in [
        "/world/vehicle",
        "/world/sensor/hits",
        "/world/targets/1",
        "/world/targets/2",
        "/world/targets/3",
        "/metrics/sigma/target_1",
        "/metrics/sigma/target_2",
        "/metrics/sigma/target_3",
        "/metrics/sigma/mean",
    ] {
        assert_eq!(get(p), steps + 1, "{p}: {rows:?}");
    }
    for p in [
        "/metrics/reward",
        "/metrics/return",
        "/metrics/action/v_m_s",
        "/metrics/action/w_rad_s",
    ] {
        assert_eq!(get(p), steps, "{p}");
    }
    // Static, once each.
    for p in [
        "/world",
        "/world/tank",
        "/world/floor",
        "/world/obstacles",
        "/world/vehicle/body",
        "/world/vehicle/coverage",
        "/world/vehicle/sense_radius",
    ] {
        assert_eq!(get(p), 1, "{p}");
    }
    for i in 1..=3 {
        assert_eq!(get(&format!("/world/targets/{i}/path")), 1);
    }
    assert_eq!(
        get("/world/trail"),
        steps / huauv::telemetry::TRAIL_EVERY as u64 + 1
    );
    match domain {
        Domain::Water => {
            assert_eq!(get("/world/water_surface"), 1);
            // Every 10 steps from step 0.
            assert_eq!(get("/sonar/image"), steps / 10 + 1);
            assert_eq!(get("/sonar/fan"), steps / 10 + 1);
        }
        Domain::Air => {
            assert!(!rows.contains_key("/world/water_surface"));
            assert!(!rows.contains_key("/sonar/image"));
        }
    }
    assert_eq!(get("/camera/chase"), frames as u64);
    assert_eq!(get("/camera/top"), frames as u64);
}

#[test]
fn sink_specs_parse_and_bad_ones_are_named() {
    assert_eq!(
        "save:out/a.rrd".parse::<SinkSpec>().unwrap(),
        SinkSpec::Save("out/a.rrd".into())
    );
    let c = "connect:10.0.0.7:9877".parse::<SinkSpec>().unwrap();
    assert_eq!(
        c,
        SinkSpec::Connect {
            host: "10.0.0.7".into(),
            port: 9877
        }
    );
    assert_eq!(c.url().unwrap(), "rerun+http://10.0.0.7:9877/proxy");
    assert_eq!(
        "connect".parse::<SinkSpec>().unwrap().url().unwrap(),
        "rerun+http://127.0.0.1:9876/proxy"
    );
    assert_eq!(
        "connect:[::1]:9876"
            .parse::<SinkSpec>()
            .unwrap()
            .url()
            .unwrap(),
        "rerun+http://[::1]:9876/proxy"
    );
    for bad in [
        "save:",
        "save:a.txt",
        "connect:host",
        "connect:host:0",
        "connect:h:99999",
        "file:x.rrd",
        "",
    ] {
        let e = bad.parse::<SinkSpec>().unwrap_err().to_string();
        assert!(
            e.contains("--rerun") && e.contains("save:PATH.rrd"),
            "{bad}: {e}"
        );
    }
}

#[test]
fn an_unwritable_recording_is_an_error_naming_the_file() {
    let dir = tmp_dir("unwritable");
    let blocker = dir.join("file");
    std::fs::write(&blocker, b"x").unwrap();
    let path = blocker.join("rec.rrd");
    let e = Telemetry::open("t", &[SinkSpec::Save(path)], TelemetryOptions::default())
        .err()
        .expect("a folder under a file cannot be created")
        .to_string();
    assert!(e.contains("file"), "{e}");
}

#[test]
fn water_recording_passes_rerun_verify_with_the_documented_entities() {
    let Some(bin) = rerun_bin("water_recording") else {
        return;
    };
    let dir = tmp_dir("water");
    let rrd = dir.join("episode.rrd");
    let steps = 60;
    let rec = record(
        Domain::Water,
        steps,
        &[SinkSpec::Save(rrd.clone())],
        TelemetryOptions::default(),
        Some(25),
    );
    assert_eq!(rec.summary.steps, steps);
    assert_eq!(rec.report.files, vec![rrd.clone()]);
    assert!(!partial_name(&rrd).exists(), "the partial file was renamed");
    verify(&bin, &rrd);
    let entities = stats_entities(&bin, &rrd);
    for p in [
        "/world",
        "/world/obstacles",
        "/world/vehicle",
        "/sonar/fan",
        "/metrics/sigma/target_1",
    ] {
        assert!(
            entities.iter().any(|e| e == p),
            "{p} not in rrd stats: {entities:?}"
        );
    }
    assert_episode_rows(
        &rows_per_entity(&bin, &rrd),
        Domain::Water,
        steps as u64,
        rec.frames,
    );
}

/// The 3-D crossing task's recording: the surface, the height and the medium every step, the
/// climb command, a crossing as an event, and the trail in one strip per medium.
#[test]
fn crossing_recording_has_the_surface_the_medium_and_the_crossings() {
    let Some(bin) = rerun_bin("crossing_recording") else {
        return;
    };
    let dir = tmp_dir("crossing");
    let rrd = dir.join("crossing.rrd");
    let steps = 1500;
    let rec = record_in(
        &Scene::builtin("crossing3d").unwrap(),
        Domain::Water,
        steps,
        &[SinkSpec::Save(rrd.clone())],
        TelemetryOptions::default(),
        None,
    );
    verify(&bin, &rrd);
    let (crossings, _) = rec.summary.crossings.expect("a crossing scene");
    assert!(
        crossings >= 1,
        "Bug2 crossed the surface: {:?}",
        rec.summary
    );
    let rows = rows_per_entity(&bin, &rrd);
    let get = |p: &str| rows.get(p).copied().unwrap_or(0);
    assert_eq!(get("/world/water_surface"), 1);
    for p in ["/metrics/height_m", "/metrics/medium"] {
        assert_eq!(get(p), steps as u64 + 1, "{p}: {rows:?}");
    }
    assert_eq!(get("/metrics/action/climb_m_s"), steps as u64);
    // Each visit and each crossing is an event.
    let visits: u32 = rec.summary.visits.iter().sum();
    assert!(get("/events") >= (visits + crossings) as u64, "{rows:?}");
}

#[test]
fn air_recording_has_lidar_hits_and_no_water() {
    let Some(bin) = rerun_bin("air_recording") else {
        return;
    };
    let dir = tmp_dir("air");
    let rrd = dir.join("air.rrd");
    let steps = 40;
    let rec = record(
        Domain::Air,
        steps,
        &[SinkSpec::Save(rrd.clone())],
        TelemetryOptions::default(),
        None,
    );
    verify(&bin, &rrd);
    let rows = rows_per_entity(&bin, &rrd);
    assert_episode_rows(&rows, Domain::Air, steps as u64, rec.frames);
}

#[test]
fn telemetry_does_not_change_the_episode() {
    let dir = tmp_dir("same");
    let rec = record(
        Domain::Water,
        120,
        &[SinkSpec::Save(dir.join("a.rrd"))],
        TelemetryOptions::default(),
        None,
    );
    let scene = Scene::builtin("env2").unwrap();
    let mut env = MonitoringEnv::new(scene.clone(), Domain::Water, VehicleParams::builtin());
    let mut policy = policy_by_name("bug2", &scene.task).unwrap();
    let plain = run_episode(&mut env, policy.as_mut(), 3, Some(120)).unwrap();
    assert_eq!(format!("{plain:?}"), format!("{:?}", rec.summary));
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A headless `rerun --serve-grpc` saving what it receives; killed on drop.
struct Server {
    child: Child,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start_server(bin: &Path, port: u16, save: &Path) -> Server {
    let child = Command::new(bin)
        .args(["--serve-grpc", "--bind", "127.0.0.1", "--port"])
        .arg(port.to_string())
        .arg("--save")
        .arg(save)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start rerun --serve-grpc");
    let server = Server { child };
    let deadline = Instant::now() + Duration::from_secs(60);
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            Instant::now() < deadline,
            "rerun server did not listen on {port}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    server
}

/// Waits until the server has written everything it received (the file stops growing), then
/// stops it. (It ignores SIGINT and SIGTERM while it serves; a streamed save has no footer.)
fn stop_server_when_written(server: Server, saved: &Path) {
    let size = || std::fs::metadata(saved).map(|m| m.len()).unwrap_or(0);
    let deadline = Instant::now() + Duration::from_secs(30);
    let (mut last, mut stable) = (size(), 0);
    while stable < 5 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
        let now = size();
        if now == last && now > 0 {
            stable += 1;
        } else {
            stable = 0;
        }
        last = now;
    }
    drop(server);
}

#[test]
fn live_stream_reaches_a_headless_rerun_server() {
    let Some(bin) = rerun_bin("live_stream") else {
        return;
    };
    let dir = tmp_dir("live");
    let port = free_port();
    let saved = dir.join("received.rrd");
    let server = start_server(&bin, port, &saved);
    let local = dir.join("local.rrd");
    let steps = 50;
    let rec = record(
        Domain::Water,
        steps,
        &[
            SinkSpec::Connect {
                host: "127.0.0.1".into(),
                port,
            },
            SinkSpec::Save(local.clone()),
        ],
        TelemetryOptions::default(),
        Some(25),
    );
    let stream = &rec.report.streams[0];
    assert_eq!(stream.dropped, 0, "{stream:?}");
    assert!(stream.flushed, "{stream:?}");
    assert!(stream.delivered > 0);
    stop_server_when_written(server, &saved);
    verify_stream(&bin, &saved);
    let received = rows_per_entity(&bin, &saved);
    assert_episode_rows(&received, Domain::Water, steps as u64, rec.frames);
    // The same rows as the file written beside the stream.
    let local_rows = rows_per_entity(&bin, &local);
    for (path, n) in &local_rows {
        if path.starts_with("/world") || path.starts_with("/metrics") || path.starts_with("/sonar")
        {
            assert_eq!(received.get(path), Some(n), "{path}");
        }
    }
}

/// 300 steps streamed to 127.0.0.1:`port` with a small queue and a short grace period.
fn record_to_port(port: u16) -> Recorded {
    let options = TelemetryOptions {
        queue_limit_bytes: 256 << 10,
        shutdown_grace: Duration::from_millis(500),
    };
    let sink = SinkSpec::Connect {
        host: "127.0.0.1".into(),
        port,
    };
    record(Domain::Water, 300, &[sink], options, None)
}

/// With a tiny queue, a server that is not there makes the recorder drop messages instead of
/// waiting; the episode is the one it would have been, and finishing returns.
#[test]
fn unreachable_server_never_stalls_the_run() {
    let port = free_port(); // nothing listens there
    let rec = record_to_port(port);
    assert_eq!(rec.summary.steps, 300);
    let s = &rec.report.streams[0];
    // Nothing was delivered to a server; the queue's bound is tested in the sink's unit tests.
    assert!(!s.flushed, "{s:?}");
    assert!(rec.report.to_string().contains("slow or unreachable"));
}

/// A server that accepts the connection and then never reads: the same.
#[test]
fn stuck_server_never_stalls_the_run() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    // Accept, hold the sockets open, read nothing.
    let holder = std::thread::spawn(move || {
        let mut held = Vec::new();
        listener.set_nonblocking(true).unwrap();
        let deadline = Instant::now() + Duration::from_secs(120);
        while Instant::now() < deadline {
            if let Ok((s, _)) = listener.accept() {
                held.push(s);
            }
            if held.len() > 4 {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let mut buf = [0u8; 1];
        for mut s in held {
            let _ = s.set_read_timeout(Some(Duration::from_millis(1)));
            let _ = s.read(&mut buf);
        }
    });
    let rec = record_to_port(port);
    assert_eq!(rec.summary.steps, 300);
    let s = &rec.report.streams[0];
    assert!(s.dropped > 0 || !s.flushed, "{s:?}");
    drop(holder);
}

#[test]
fn eval_records_the_chosen_trial_of_every_cell_under_its_root() {
    let Some(bin) = rerun_bin("eval_recording") else {
        return;
    };
    let dir = tmp_dir("eval");
    let rrd = dir.join("eval.rrd");
    let out = Command::new(env!("CARGO_BIN_EXE_huauv"))
        .args([
            "eval",
            "--policy",
            "bug2",
            "--scenes",
            "env1,env2",
            "--domains",
            "air,water",
            "--trials",
            "3",
            "--horizon",
            "40",
            "--rerun-trial",
            "2",
            "--out",
        ])
        .arg(dir.join("results"))
        .arg("--rerun")
        .arg(format!("save:{}", rrd.display()))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    verify(&bin, &rrd);
    let rows = rows_per_entity(&bin, &rrd);
    for cell in ["env1/air", "env1/water", "env2/air", "env2/water"] {
        for (path, n) in [
            ("world/vehicle", 41),
            ("metrics/sigma/target_3", 41),
            ("world", 1),
        ] {
            let p = format!("/eval/{cell}/{path}");
            assert_eq!(rows.get(&p).copied(), Some(n), "{p}");
        }
    }
    assert!(rows.contains_key("/eval/env2/water/sonar/fan"));
    assert!(!rows.contains_key("/eval/env2/air/sonar/fan"));
    // Asking for a trial that was not run is an error.
    let bad = Command::new(env!("CARGO_BIN_EXE_huauv"))
        .args([
            "eval",
            "--policy",
            "bug2",
            "--scenes",
            "env1",
            "--domains",
            "air",
            "--trials",
            "2",
            "--horizon",
            "10",
            "--rerun-trial",
            "5",
            "--force",
            "--out",
        ])
        .arg(dir.join("results2"))
        .arg("--rerun")
        .arg(format!("save:{}", dir.join("x.rrd").display()))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--rerun-trial 5"));
}
