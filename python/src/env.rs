//! `_huauv.Env`: one monitoring environment, driven step by step from Python (the Gymnasium
//! class in `huauv/env.py` holds one).

use std::sync::Mutex;

use numpy::{PyArray1, PyArray3, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use huauv::physics::VehicleParams;
use huauv::render::{CameraView, Renderer, Trail, frame_from_env};
use huauv::vector::SeededEnv;
use huauv::{Domain, MonitoringEnv, Scene, StepResult};

use crate::errors::{bad_argument, guarded, to_py};

/// Loads a scene (a built-in name or a path), its task settings replaced by `settings`.
pub fn load_scene(scene: &str, settings: &[(String, f64)]) -> huauv::Result<Scene> {
    let loaded = Scene::load(scene)?;
    if settings.is_empty() {
        return Ok(loaded);
    }
    loaded.with_task_settings(settings, &format!("{scene} (settings given from Python)"))
}

pub fn load_vehicle(vehicle: Option<&str>) -> huauv::Result<VehicleParams> {
    match vehicle {
        Some(path) => VehicleParams::from_file(std::path::Path::new(path)),
        None => Ok(VehicleParams::builtin()),
    }
}

pub fn parse_camera(camera: &str) -> PyResult<CameraView> {
    match camera {
        "chase" => Ok(CameraView::Chase),
        "top" => Ok(CameraView::Top),
        other => Err(bad_argument(format!(
            "unknown camera `{other}` (expected chase or top)"
        ))),
    }
}

struct Inner {
    env: SeededEnv,
    renderer: Option<Renderer>,
    /// The episode's trail and steps so far, for `render`'s frames.
    trail: Trail,
    steps: u32,
}

/// One environment of a scene in a domain.
#[pyclass(module = "huauv._huauv")]
pub struct Env {
    inner: Mutex<Inner>,
    scene_name: String,
    domain: Domain,
    observation_len: usize,
    n_targets: usize,
    beams: usize,
}

impl Env {
    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        // A panic inside a step is turned into an exception; the env is still usable after.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The info dict of a step or a reset (`step = None` after a reset).
pub fn info_dict<'py>(
    py: Python<'py>,
    env: &MonitoringEnv,
    seed: Option<u64>,
    step: Option<&StepResult>,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let (sigma, visits): (Vec<f32>, Vec<u32>) = match (env.targets(), env.stats()) {
        (Some(t), Some(s)) => (t.sigma.clone(), s.visits.clone()),
        _ => (Vec::new(), Vec::new()),
    };
    d.set_item("sigma", PyArray1::from_vec(py, sigma))?;
    d.set_item("visit_count", PyArray1::from_vec(py, visits))?;
    let visited: Vec<usize> = step
        .map(|s| s.info.visits.iter().map(|v| v.target).collect())
        .unwrap_or_default();
    d.set_item("visited", visited)?;
    d.set_item("pursued", env.targets().map_or(0, |t| t.pursued()))?;
    d.set_item("step", env.stats().map_or(0, |s| s.steps))?;
    d.set_item("time_s", env.stats().map_or(0.0, |s| s.time_s))?;
    d.set_item("collided", step.is_some_and(|s| s.info.collided))?;
    d.set_item("near_miss", step.is_some_and(|s| s.info.near_miss))?;
    d.set_item(
        "collision",
        step.and_then(|s| s.info.contact).map(|c| c.to_string()),
    )?;
    d.set_item("error", step.and_then(|s| s.info.error.clone()))?;
    d.set_item(
        "action_clamped",
        step.is_some_and(|s| s.info.action_clamped),
    )?;
    if step.is_none() {
        // The reset's seed only: a step's info stays fixed-size for vector wrappers.
        d.set_item("seed", seed)?;
    }
    Ok(d)
}

#[pymethods]
impl Env {
    /// `scene`: env1, env2 or a .toml path; `domain`: air or water; `settings`: task settings
    /// by field name (horizon_steps, approach_reward_per_m, ...); `vehicle`: a vehicle .toml.
    #[new]
    #[pyo3(signature = (scene, domain, settings = Vec::new(), vehicle = None))]
    fn new(
        scene: &str,
        domain: &str,
        settings: Vec<(String, f64)>,
        vehicle: Option<&str>,
    ) -> PyResult<Self> {
        guarded(|| {
            let scene = load_scene(scene, &settings)?;
            let domain: Domain = domain.parse()?;
            let vehicle = load_vehicle(vehicle)?;
            let env = MonitoringEnv::new(scene, domain, vehicle);
            Ok(Env {
                scene_name: env.scene().name.clone(),
                domain,
                observation_len: env.observation_len(),
                n_targets: env.scene().targets.count,
                beams: env.beam_angles_rad().len(),
                inner: Mutex::new(Inner {
                    env: SeededEnv::new(env),
                    renderer: None,
                    trail: Trail::default(),
                    steps: 0,
                }),
            })
        })
    }

    #[getter]
    fn scene_name(&self) -> &str {
        &self.scene_name
    }
    #[getter]
    fn domain(&self) -> &'static str {
        self.domain.as_str()
    }
    #[getter]
    fn observation_len(&self) -> usize {
        self.observation_len
    }
    #[getter]
    fn n_targets(&self) -> usize {
        self.n_targets
    }
    /// Beams of the domain's sensor.
    #[getter]
    fn beams(&self) -> usize {
        self.beams
    }
    /// Values of an action: 2 (speed, yaw rate), 3 in the 3-D task (and climb).
    #[getter]
    fn action_len(&self) -> usize {
        self.lock().env.env().action_len()
    }
    /// The scene's task settings as a dict (after the settings given).
    fn task_settings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let text = serde_json::to_string(&self.lock().env.env().scene().task)
            .map_err(|e| bad_argument(e.to_string()))?;
        py.import("json")?.call_method1("loads", (text,))
    }

    /// `(low, high)` float32 arrays bounding every observation.
    fn observation_bounds<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>) {
        let (low, high) = self.lock().env.env().observation_bounds();
        (PyArray1::from_vec(py, low), PyArray1::from_vec(py, high))
    }

    /// Starts an episode; `seed` None plays the next episode of the last seed's sequence.
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(
        &self,
        py: Python<'py>,
        seed: Option<u64>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, Bound<'py, PyDict>)> {
        let mut inner = self.lock();
        let obs = guarded(|| inner.env.reset(seed))?;
        let inner = &mut *inner;
        inner.steps = 0;
        inner.trail.follow(inner.env.env(), 0);
        let info = info_dict(py, inner.env.env(), inner.env.episode_seed(), None)?;
        Ok((PyArray1::from_vec(py, obs.values), info))
    }

    /// One step with a normalised action `(a0, a1)` in [-1, 1]: speed `(a0 + 1) / 2 * v_max`,
    /// yaw rate `a1 * w_max`; in the 3-D task `(a0, a1, a2)`, climb `a2 * climb_max`. Returns
    /// `(obs, reward, terminated, truncated, info)`.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        action: Vec<f32>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f32>>,
        f64,
        bool,
        bool,
        Bound<'py, PyDict>,
    )> {
        let mut inner = self.lock();
        let result = guarded(|| inner.env.step_unit(&action))?;
        let inner = &mut *inner;
        inner.steps += 1;
        inner.trail.follow(inner.env.env(), inner.steps);
        let info = info_dict(py, inner.env.env(), inner.env.episode_seed(), Some(&result))?;
        Ok((
            PyArray1::from_slice(py, &result.observation.values),
            result.reward as f64,
            result.terminated,
            result.truncated,
            info,
        ))
    }

    /// The episode so far: steps, return, mean sigma per target, visits, collisions.
    fn episode_stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let inner = self.lock();
        let d = PyDict::new(py);
        if let Some(s) = inner.env.env().stats() {
            d.set_item("steps", s.steps)?;
            d.set_item("time_s", s.time_s)?;
            d.set_item("return", s.total_reward)?;
            d.set_item("collisions", s.collisions)?;
            d.set_item("mean_sigma", s.mean_sigma())?;
            d.set_item("visits", s.visits.clone())?;
            d.set_item("first_visit_s", s.first_visit_s.clone())?;
        }
        Ok(d)
    }

    /// A frame of the off-screen renderer, `(height, width, 3)` uint8, from the `chase` or
    /// `top` camera. The renderer (a wgpu adapter, lavapipe included) is made on first use.
    #[pyo3(signature = (camera = "chase", width = 640, height = 480))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        camera: &str,
        width: u32,
        height: u32,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let view = parse_camera(camera)?;
        if width == 0 || height == 0 || width > 8192 || height > 8192 {
            return Err(bad_argument(format!(
                "render size {width}x{height} is not in 1..=8192 pixels"
            )));
        }
        let mut inner = self.lock();
        let inner = &mut *inner;
        let rgba = py.detach(move || {
            // The whole `&mut Inner` moves in (the env is Send, not Sync).
            let inner: &mut Inner = inner;
            guarded(|| {
                let env = inner.env.env();
                let mut frame = frame_from_env(env)
                    .ok_or_else(|| huauv::Error::State("render called before reset".into()))?;
                inner.trail.draw_into(&mut frame);
                if inner
                    .renderer
                    .as_ref()
                    .is_none_or(|r| r.size() != (width, height))
                {
                    inner.renderer = Some(Renderer::new(env.scene(), env.domain(), width, height)?);
                }
                let renderer = inner
                    .renderer
                    .as_mut()
                    .ok_or_else(|| huauv::Error::State("the renderer could not be made".into()))?;
                renderer.render(&frame, view)
            })
        })?;
        let (w, h) = (rgba.width() as usize, rgba.height() as usize);
        let rgb: Vec<u8> = rgba
            .into_raw()
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect();
        PyArray1::from_vec(py, rgb)
            .reshape([h, w, 3])
            .map_err(|e| to_py(huauv::Error::State(e.to_string())))
    }

    /// Frees the renderer (close may be called any number of times).
    fn close(&self) {
        self.lock().renderer = None;
    }
}
