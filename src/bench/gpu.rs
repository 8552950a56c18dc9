//! `huauv bench gpu`: every GPU path (bulk LiDAR and sonar, the renderer, DSAC's learner on
//! wgpu) against the CPU on the same machine, in one table naming each row's adapter, also
//! written as CSV. `benches/gpu.sh` builds with the `gpu` feature and runs it.

use std::fmt;
use std::time::Instant;

use super::*;
use crate::error::Result;

/// What `huauv bench gpu` measures, and at which sizes.
#[derive(Clone, Debug)]
pub struct GpuBenchPlan {
    pub scene: String,
    /// Poses per call of the bulk LiDAR and sonar (sonar images: at most 64 of them).
    pub sensor_poses: Vec<usize>,
    /// Minimum time per sensor measurement (s), after one untimed call.
    pub sensor_seconds: f64,
    /// Image size of the renderer (px).
    pub render_size: (u32, u32),
    /// Timed and untimed frames per camera.
    pub render_frames: usize,
    pub render_warmup: usize,
    /// The learner updates to time, each on the CPU and on wgpu.
    pub learner: Vec<LearnerCell>,
}

/// One DSAC learner configuration of [`GpuBenchPlan`].
#[derive(Clone, Copy, Debug)]
pub struct LearnerCell {
    pub batch_size: usize,
    pub hidden: usize,
    pub quantiles: usize,
    pub fractions: crate::agents::dsac::QuantileFractions,
    /// Timed updates (after `bench_dsac`'s three warm-up ones).
    pub updates: usize,
}

impl GpuBenchPlan {
    /// The sizes for a machine with a GPU: 1,024 to 65,536 poses, 640 x 480 frames, DSAC's
    /// default update (and its IQN variant). The measurements take about a minute on 16 cores
    /// and a GPU (each cell has a fixed minimum time, and the learner a fixed update count),
    /// so that they fit beside a cold build in a short lease of a GPU machine.
    pub fn full(scene: &str) -> GpuBenchPlan {
        use crate::agents::dsac::QuantileFractions::{Fixed, Iqn};
        GpuBenchPlan {
            scene: scene.to_string(),
            sensor_poses: vec![1024, 4096, 16384, 65536],
            sensor_seconds: 0.3,
            render_size: (640, 480),
            render_frames: 200,
            render_warmup: 10,
            learner: vec![
                LearnerCell {
                    batch_size: 256,
                    hidden: 256,
                    quantiles: 64,
                    fractions: Fixed,
                    updates: 20,
                },
                LearnerCell {
                    batch_size: 256,
                    hidden: 256,
                    quantiles: 64,
                    fractions: Iqn,
                    updates: 5,
                },
            ],
        }
    }

    /// Small sizes that run every path in seconds on a software adapter (lavapipe on 2
    /// cores): a check that each one runs and gives a figure, not a measurement.
    pub fn smoke(scene: &str) -> GpuBenchPlan {
        use crate::agents::dsac::QuantileFractions::{Fixed, Iqn};
        GpuBenchPlan {
            scene: scene.to_string(),
            sensor_poses: vec![64, 1024],
            sensor_seconds: 0.0,
            render_size: (640, 480),
            render_frames: 5,
            render_warmup: 2,
            learner: vec![
                LearnerCell {
                    batch_size: 64,
                    hidden: 64,
                    quantiles: 16,
                    fractions: Fixed,
                    updates: 1,
                },
                LearnerCell {
                    batch_size: 32,
                    hidden: 32,
                    quantiles: 8,
                    fractions: Iqn,
                    updates: 1,
                },
            ],
        }
    }
}

/// The unit of a [`GpuBenchRow`]'s figure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BenchUnit {
    MraysPerS,
    FramesPerS,
    MsPerUpdate,
}

impl BenchUnit {
    pub fn label(self) -> &'static str {
        match self {
            BenchUnit::MraysPerS => "Mrays/s",
            BenchUnit::FramesPerS => "frames/s",
            BenchUnit::MsPerUpdate => "ms/update",
        }
    }

    fn higher_is_faster(self) -> bool {
        !matches!(self, BenchUnit::MsPerUpdate)
    }
}

/// One row of `huauv bench gpu`'s table.
#[derive(Clone, Debug)]
pub struct GpuBenchRow {
    /// What was measured: `lidar`, `sonar first returns`, `sonar image`, `render chase`,
    /// `dsac update fixed`, ...
    pub path: String,
    /// Its size: poses per call, image size, learner shape.
    pub size: String,
    /// `cpu` or `gpu`.
    pub backend: &'static str,
    /// The CPU or the adapter, in words.
    pub adapter: String,
    /// Whether a `gpu` row ran on a software rasteriser (lavapipe, llvmpipe).
    pub software: bool,
    /// NaN when the measurement failed (`error` says why).
    pub figure: f64,
    pub unit: BenchUnit,
    /// Speed against the `cpu` row of the same path and size on this machine (2.0: twice
    /// as fast); `None` for `cpu` rows and for paths without a CPU counterpart.
    pub vs_cpu: Option<f64>,
    pub error: Option<String>,
}

/// `huauv bench gpu`'s table: every row measured, and each failure as a row with its error.
#[derive(Clone, Debug, Default)]
pub struct GpuBenchTable {
    pub rows: Vec<GpuBenchRow>,
    /// Wall time of all the measurements (s).
    pub seconds: f64,
}

impl GpuBenchTable {
    /// The rows that failed or gave no figure (not finite, or not above zero).
    pub fn failures(&self) -> Vec<&GpuBenchRow> {
        self.rows
            .iter()
            .filter(|r| r.error.is_some() || !(r.figure.is_finite() && r.figure > 0.0))
            .collect()
    }

    /// Fills `vs_cpu` of every `gpu` row from the `cpu` row of the same path and size.
    fn compare_with_cpu(&mut self) {
        let cpu: Vec<(String, String, f64)> = self
            .rows
            .iter()
            .filter(|r| r.backend == "cpu" && r.error.is_none())
            .map(|r| (r.path.clone(), r.size.clone(), r.figure))
            .collect();
        for r in self.rows.iter_mut().filter(|r| r.backend == "gpu") {
            r.vs_cpu = cpu
                .iter()
                .find(|(p, s, _)| *p == r.path && *s == r.size)
                .map(|&(_, _, c)| {
                    if r.unit.higher_is_faster() {
                        r.figure / c
                    } else {
                        c / r.figure
                    }
                })
                .filter(|v| v.is_finite());
        }
    }

    /// The distinct adapters of the `gpu` rows, in order of appearance, with their software
    /// flag: the legend of the table's `gpu [k]` labels.
    fn adapters(&self) -> Vec<(&str, bool)> {
        let mut seen: Vec<(&str, bool)> = Vec::new();
        for r in self.rows.iter().filter(|r| r.backend == "gpu") {
            if !seen.iter().any(|(a, _)| *a == r.adapter) {
                seen.push((&r.adapter, r.software));
            }
        }
        seen
    }

    fn backend_label(&self, r: &GpuBenchRow) -> String {
        if r.backend != "gpu" {
            return r.adapter.clone();
        }
        let k = self
            .adapters()
            .iter()
            .position(|(a, _)| *a == r.adapter)
            .map_or(0, |i| i + 1);
        if r.software {
            format!("gpu [{k}] SOFTWARE")
        } else {
            format!("gpu [{k}]")
        }
    }

    /// The table as CSV: `path,size,backend,adapter,software,figure,unit,vs_cpu,error`, one
    /// line per row, fields quoted where they hold a comma or a quote (RFC 4180).
    pub fn to_csv(&self) -> Result<String> {
        crate::csv_io::to_text(
            &GPU_BENCH_HEADER,
            self.rows.iter().map(GpuBenchRowOut::from),
        )
    }

    /// Writes [`GpuBenchTable::to_csv`] to `path` atomically.
    pub fn write_csv(&self, path: &std::path::Path) -> Result<()> {
        crate::csv_io::write_atomically(
            path,
            &GPU_BENCH_HEADER,
            self.rows.iter().map(GpuBenchRowOut::from),
        )
    }
}

const GPU_BENCH_HEADER: [&str; 9] = [
    "path", "size", "backend", "adapter", "software", "figure", "unit", "vs_cpu", "error",
];

/// A row of `gpu_bench.csv`: empty fields where a measurement gave no figure.
#[derive(serde::Serialize)]
struct GpuBenchRowOut<'a> {
    path: &'a str,
    size: &'a str,
    backend: &'a str,
    adapter: &'a str,
    software: bool,
    figure: Option<crate::csv_io::Fixed<4>>,
    unit: &'a str,
    vs_cpu: Option<crate::csv_io::Fixed<3>>,
    error: &'a str,
}

impl<'a> From<&'a GpuBenchRow> for GpuBenchRowOut<'a> {
    fn from(r: &'a GpuBenchRow) -> Self {
        GpuBenchRowOut {
            path: &r.path,
            size: &r.size,
            backend: r.backend,
            adapter: &r.adapter,
            software: r.software,
            figure: r
                .figure
                .is_finite()
                .then_some(crate::csv_io::Fixed(r.figure)),
            unit: r.unit.label(),
            vs_cpu: r.vs_cpu.map(crate::csv_io::Fixed),
            error: r.error.as_deref().unwrap_or(""),
        }
    }
}

impl fmt::Display for GpuBenchTable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let adapters = self.adapters();
        writeln!(
            f,
            "bench gpu: {} rows in {:.1} s",
            self.rows.len(),
            self.seconds
        )?;
        for (i, (a, software)) in adapters.iter().enumerate() {
            let kind = if *software {
                format!("SOFTWARE ({SOFTWARE_MARK}: these rows are no GPU figures)")
            } else {
                "hardware".to_string()
            };
            writeln!(f, "  gpu [{}] = {a}: {kind}", i + 1)?;
        }
        writeln!(
            f,
            "  vs CPU: speed against the cpu row of the same path and size (2.00 = twice as fast)"
        )?;
        let labels: Vec<String> = self.rows.iter().map(|r| self.backend_label(r)).collect();
        let w_path = self
            .rows
            .iter()
            .map(|r| r.path.len())
            .chain([4])
            .max()
            .unwrap_or(4);
        let w_size = self
            .rows
            .iter()
            .map(|r| r.size.len())
            .chain([4])
            .max()
            .unwrap_or(4);
        let w_back = labels
            .iter()
            .map(|l| l.len())
            .chain([15])
            .max()
            .unwrap_or(15);
        writeln!(
            f,
            "{:<w_path$}  {:<w_size$}  {:<w_back$}  {:>12}  {:<9}  {:>7}",
            "path", "size", "backend/adapter", "figure", "unit", "vs CPU"
        )?;
        for (r, label) in self.rows.iter().zip(&labels) {
            let figure = match &r.error {
                Some(_) => "FAILED".to_string(),
                None => format!("{:.3}", r.figure),
            };
            let vs = r.vs_cpu.map_or("-".to_string(), |v| format!("{v:.2}"));
            writeln!(
                f,
                "{:<w_path$}  {:<w_size$}  {:<w_back$}  {:>12}  {:<9}  {:>7}",
                r.path,
                r.size,
                label,
                figure,
                r.unit.label(),
                vs
            )?;
        }
        for r in self.failures() {
            writeln!(
                f,
                "FAILED: {} {} on {}: {}",
                r.path,
                r.size,
                r.backend,
                r.error.as_deref().unwrap_or("no figure")
            )?;
        }
        Ok(())
    }
}

/// A failed measurement as a row of the table.
fn failed_row(
    path: &str,
    size: &str,
    backend: &'static str,
    unit: BenchUnit,
    error: String,
) -> GpuBenchRow {
    GpuBenchRow {
        path: path.to_string(),
        size: size.to_string(),
        backend,
        adapter: String::new(),
        software: false,
        figure: f64::NAN,
        unit,
        vs_cpu: None,
        error: Some(error),
    }
}

/// Runs `f`, turning a panic (burn's runtime panics on some device failures) into an error,
/// so that one failing path leaves the others' figures.
fn catching<T>(f: impl FnOnce() -> Result<T>) -> Result<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|panic| {
        let why = panic
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "a panic".to_string());
        Err(crate::Error::State(format!("panicked: {why}")))
    })
}

/// Every GPU path against its CPU counterpart on this machine, at `plan`'s sizes: the bulk
/// LiDAR and sonar (rays/s), the off-screen renderer (frames/s; it has no CPU counterpart) and
/// the DSAC learner (ms per update, on burn's `flex` CPU backend and on wgpu). A path that
/// fails becomes a row with its error and the others still run; [`GpuBenchTable::failures`]
/// lists them. Each row is also reported on stderr as it is measured.
pub fn bench_gpu(plan: &GpuBenchPlan) -> Result<GpuBenchTable> {
    use crate::learn::dsac::algorithm::LearnerDevice;
    use crate::render::CameraView;
    use crate::sensors::bulk::{BackendChoice, SensorConfig};

    let scene = Scene::load(&plan.scene)?;
    let t0 = Instant::now();
    let mut table = GpuBenchTable::default();
    let push = |table: &mut GpuBenchTable, row: GpuBenchRow| {
        match &row.error {
            None => eprintln!(
                "  [{:6.1} s] {} | {} | {} | {:.3} {}",
                t0.elapsed().as_secs_f64(),
                row.path,
                row.size,
                row.adapter,
                row.figure,
                row.unit.label()
            ),
            Some(e) => eprintln!(
                "  [{:6.1} s] {} | {} | {} | FAILED: {e}",
                t0.elapsed().as_secs_f64(),
                row.path,
                row.size,
                row.backend
            ),
        }
        table.rows.push(row);
    };

    // Bulk sensors: the CPU back end on every core, then the GPU one.
    let config = SensorConfig::paper(0);
    for (backend, choice) in [("cpu", BackendChoice::Cpu), ("gpu", BackendChoice::Gpu)] {
        eprintln!(
            "bench gpu: bulk sensors on {backend}, {:?} poses",
            plan.sensor_poses
        );
        let measured = catching(|| {
            let adapter = if backend == "gpu" {
                // The adapter `BulkSensors` picks: the same ranking, asked once more for its kind.
                let probe = crate::sensors::gpu::GpuSensors::new(
                    &crate::sensors::RayScene::from_scene(&scene),
                    config.lidar,
                    config.sonar,
                    config.sonar_image,
                )?;
                Some((probe.adapter_description(), probe.is_software()))
            } else {
                None
            };
            let rows = bench_sensors(&scene, &[choice], &plan.sensor_poses, plan.sensor_seconds)?;
            Ok((adapter, rows))
        });
        match measured {
            Ok((adapter, rows)) => {
                for r in rows {
                    let (adapter, software) = adapter
                        .clone()
                        .unwrap_or_else(|| (r.backend.clone(), false));
                    let images = if r.sensor == "sonar image" {
                        " (images)"
                    } else {
                        ""
                    };
                    push(
                        &mut table,
                        GpuBenchRow {
                            path: r.sensor.to_string(),
                            size: format!("{} poses{images}", r.poses),
                            backend,
                            adapter,
                            software,
                            figure: r.rays_per_s() / 1e6,
                            unit: BenchUnit::MraysPerS,
                            vs_cpu: None,
                            error: None,
                        },
                    );
                }
            }
            Err(e) => push(
                &mut table,
                failed_row(
                    "bulk sensors",
                    "all sizes",
                    backend,
                    BenchUnit::MraysPerS,
                    e.to_string(),
                ),
            ),
        }
    }

    // The off-screen renderer (wgpu only), both cameras, in water (the translucent surface
    // is drawn there).
    let (w, h) = plan.render_size;
    eprintln!(
        "bench gpu: renderer, {w}x{h}, {} frames per camera",
        plan.render_frames
    );
    match catching(|| {
        bench_render(
            &scene,
            Domain::Water,
            w,
            h,
            plan.render_frames,
            plan.render_warmup,
            &[CameraView::Chase, CameraView::Top],
            0,
        )
    }) {
        Ok(rows) => {
            for r in rows {
                push(
                    &mut table,
                    GpuBenchRow {
                        path: format!("render {}", r.view.name()),
                        size: format!("{}x{}", r.width, r.height),
                        backend: "gpu",
                        adapter: r.adapter.clone(),
                        software: r.software,
                        figure: r.frames_per_s(),
                        unit: BenchUnit::FramesPerS,
                        vs_cpu: None,
                        error: None,
                    },
                );
            }
        }
        Err(e) => push(
            &mut table,
            failed_row(
                "render",
                &format!("{w}x{h}"),
                "gpu",
                BenchUnit::FramesPerS,
                e.to_string(),
            ),
        ),
    }

    // The DSAC learner: one full update on a random batch, CPU then wgpu.
    for cell in &plan.learner {
        let fractions = match cell.fractions {
            crate::agents::dsac::QuantileFractions::Fixed => "fixed",
            crate::agents::dsac::QuantileFractions::Iqn => "iqn",
        };
        let path = format!("dsac update {fractions}");
        let size = format!(
            "batch {}, hidden {}, {} quantiles",
            cell.batch_size, cell.hidden, cell.quantiles
        );
        let config = crate::agents::dsac::DsacConfig {
            batch_size: cell.batch_size,
            hidden: cell.hidden,
            quantiles: cell.quantiles,
            fractions: cell.fractions,
            ..Default::default()
        };
        for (backend, device) in [("cpu", LearnerDevice::Cpu), ("gpu", LearnerDevice::Wgpu)] {
            eprintln!(
                "bench gpu: {path} ({size}) on {}, {} updates",
                device.name(),
                cell.updates
            );
            match catching(|| bench_dsac(&config, 45, cell.updates, device)) {
                Ok(report) => {
                    let software = report.software;
                    push(
                        &mut table,
                        GpuBenchRow {
                            path: path.clone(),
                            size: size.clone(),
                            backend,
                            adapter: report.adapter,
                            software: backend == "gpu" && software,
                            figure: report.ms_per_update,
                            unit: BenchUnit::MsPerUpdate,
                            vs_cpu: None,
                            error: None,
                        },
                    );
                }
                Err(e) => push(
                    &mut table,
                    failed_row(&path, &size, backend, BenchUnit::MsPerUpdate, e.to_string()),
                ),
            }
        }
    }
    table.compare_with_cpu();
    table.seconds = t0.elapsed().as_secs_f64();
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(path: &str, backend: &'static str, figure: f64, unit: BenchUnit) -> GpuBenchRow {
        GpuBenchRow {
            path: path.into(),
            size: "1024 poses".into(),
            backend,
            adapter: if backend == "cpu" {
                "cpu: 16 threads".into()
            } else {
                "llvmpipe (LLVM 15.0.6, 256 bits) (vulkan, Cpu)".into()
            },
            software: backend == "gpu",
            figure,
            unit,
            vs_cpu: None,
            error: None,
        }
    }

    #[test]
    fn the_gpu_rows_are_compared_with_the_cpu_row_of_their_path_and_size() {
        let mut t = GpuBenchTable {
            rows: vec![
                row("lidar", "cpu", 100.0, BenchUnit::MraysPerS),
                row("lidar", "gpu", 400.0, BenchUnit::MraysPerS),
                row("dsac update fixed", "cpu", 8.0, BenchUnit::MsPerUpdate),
                row("dsac update fixed", "gpu", 2.0, BenchUnit::MsPerUpdate),
                row("render chase", "gpu", 150.0, BenchUnit::FramesPerS),
            ],
            seconds: 1.0,
        };
        t.compare_with_cpu();
        let vs: Vec<Option<f64>> = t.rows.iter().map(|r| r.vs_cpu).collect();
        // Rays/s: more is faster; ms/update: less is faster; the renderer has no CPU row.
        assert_eq!(vs, [None, Some(4.0), None, Some(4.0), None]);
        assert!(t.failures().is_empty());
        let text = t.to_string();
        assert!(text.contains("gpu [1] SOFTWARE"), "{text}");
        assert!(text.contains(SOFTWARE_MARK), "{text}");
    }

    #[test]
    fn a_failed_or_empty_measurement_is_a_failure_and_a_csv_row_with_its_error() {
        let mut t = GpuBenchTable {
            rows: vec![
                row("lidar", "cpu", 100.0, BenchUnit::MraysPerS),
                failed_row(
                    "bulk sensors",
                    "all sizes",
                    "gpu",
                    BenchUnit::MraysPerS,
                    "no adapter, \"none\"".into(),
                ),
                row("render top", "gpu", 0.0, BenchUnit::FramesPerS),
            ],
            seconds: 1.0,
        };
        t.compare_with_cpu();
        let failed: Vec<&str> = t.failures().iter().map(|r| r.path.as_str()).collect();
        assert_eq!(failed, ["bulk sensors", "render top"]);
        let csv = t.to_csv().unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "path,size,backend,adapter,software,figure,unit,vs_cpu,error"
        );
        assert_eq!(
            lines[1],
            "lidar,1024 poses,cpu,cpu: 16 threads,false,100.0000,Mrays/s,,"
        );
        // A comma or a quote in a field quotes it; a failed row has no figure.
        assert_eq!(
            lines[2],
            "bulk sensors,all sizes,gpu,,false,,Mrays/s,,\"no adapter, \"\"none\"\"\""
        );
        assert!(
            t.to_string()
                .contains("FAILED: bulk sensors all sizes on gpu")
        );
    }
}
