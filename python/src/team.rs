//! `TeamEnv`: several vehicles on one set of targets in one tank (`huauv::team::TeamEnv`), one
//! row of the observation and action arrays per vehicle; the PettingZoo `ParallelEnv` in
//! `huauv/team.py` wraps it. Steps run with the GIL released.

use std::sync::Mutex;

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use huauv::scene::Domain;
use huauv::task::Action;
use huauv::team::TeamEnv as RustTeam;

use crate::env::{load_scene, load_vehicle};
use crate::errors::{bad_argument, guarded};

struct Inner {
    team: RustTeam,
    /// Each member's latest observation (a finished member keeps its last).
    observations: Vec<Vec<f32>>,
    /// The seed of the next unseeded reset (the last seed + 1).
    next_seed: u64,
}

/// A team of `vehicles` vehicles in `scene` starting in `domain`.
#[pyclass(module = "huauv._huauv")]
pub struct TeamEnv {
    inner: Mutex<Inner>,
    vehicles: usize,
    observation_len: usize,
    action_len: usize,
    bounds: (Vec<f32>, Vec<f32>),
}

impl TeamEnv {
    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }
}

fn rows<'py>(
    py: Python<'py>,
    values: &[Vec<f32>],
    width: usize,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let flat: Vec<f32> = values.iter().flat_map(|v| v.iter().copied()).collect();
    PyArray1::from_vec(py, flat).reshape([values.len(), width])
}

#[pymethods]
impl TeamEnv {
    /// `settings`: task settings by field name, as `Env` takes them; `vehicles` overrides the
    /// scene's `task.vehicles`.
    #[new]
    #[pyo3(signature = (scene, domain, vehicles, settings = Vec::new(), vehicle = None))]
    fn new(
        scene: &str,
        domain: &str,
        vehicles: u32,
        settings: Vec<(String, f64)>,
        vehicle: Option<&str>,
    ) -> PyResult<Self> {
        guarded(|| {
            let mut settings = settings;
            settings.push(("vehicles".into(), vehicles as f64));
            let scene = load_scene(scene, &settings)?;
            let domain: Domain = domain.parse()?;
            let vehicle = load_vehicle(vehicle)?;
            let team = RustTeam::new(scene, domain, vehicle)?;
            let bounds = team
                .member(0)
                .map(|m| m.observation_bounds())
                .unwrap_or_default();
            Ok(TeamEnv {
                vehicles: team.len(),
                observation_len: team.observation_len(),
                action_len: team.action_len(),
                bounds,
                inner: Mutex::new(Inner {
                    observations: Vec::new(),
                    team,
                    next_seed: 0,
                }),
            })
        })
    }

    #[getter]
    fn vehicles(&self) -> usize {
        self.vehicles
    }
    #[getter]
    fn observation_len(&self) -> usize {
        self.observation_len
    }
    #[getter]
    fn action_len(&self) -> usize {
        self.action_len
    }

    /// `(low, high)`: every member's observation lies within them, index by index.
    fn observation_bounds<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>) {
        (
            PyArray1::from_slice(py, &self.bounds.0),
            PyArray1::from_slice(py, &self.bounds.1),
        )
    }

    /// Starts an episode: `(observations (vehicles, obs_len), info)`. Without a seed, the
    /// last one's successor (0 first).
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(
        &self,
        py: Python<'py>,
        seed: Option<u64>,
    ) -> PyResult<(Bound<'py, PyArray2<f32>>, Bound<'py, PyDict>)> {
        let mut inner = self.lock();
        let inner = &mut *inner;
        let seed = seed.unwrap_or(inner.next_seed);
        inner.next_seed = seed.wrapping_add(1);
        let observations = py.detach(|| inner.team.reset(seed));
        inner.observations = observations.into_iter().map(|o| o.values).collect();
        let info = PyDict::new(py);
        info.set_item("seed", seed)?;
        Ok((rows(py, &inner.observations, self.observation_len)?, info))
    }

    /// One step of every running vehicle with its row of `actions` (`(vehicles, action_len)`,
    /// normalised as `Env.step` takes them; a finished vehicle's row is ignored). Returns
    /// `(observations, rewards, terminated, truncated, info)`, one row or value per vehicle; a
    /// finished vehicle repeats its last observation with reward 0, and `info["running"]`
    /// says which stepped.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<f32>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyDict>,
    )> {
        let (n, a) = (self.vehicles, self.action_len);
        if actions.shape() != [n, a] {
            return Err(bad_argument(format!(
                "actions of shape {:?}: expected ({n}, {a}), one row per vehicle",
                actions.shape()
            )));
        }
        let flat = actions.as_slice()?.to_vec();
        let mut inner = self.lock();
        let inner = &mut *inner;
        let running: Vec<bool> = (0..n).map(|k| inner.team.is_running(k)).collect();
        let task = &inner.team.scene().task;
        let team_actions = guarded(|| {
            (0..n)
                .map(|k| match running[k] {
                    true => Action::from_unit_for(&flat[k * a..(k + 1) * a], task),
                    false => Ok(Action::IDLE),
                })
                .collect::<huauv::Result<Vec<Action>>>()
        })?;
        let step = py.detach(|| guarded(|| inner.team.step(&team_actions)))?;
        let mut rewards = vec![0.0f32; n];
        let mut terminated = vec![false; n];
        let mut truncated = vec![false; n];
        let mut collided = vec![false; n];
        let mut visited: Vec<Vec<usize>> = vec![Vec::new(); n];
        for (k, r) in step.results.iter().enumerate() {
            if let Some(r) = r {
                inner.observations[k] = r.observation.values.clone();
                rewards[k] = r.reward;
                terminated[k] = r.terminated;
                truncated[k] = r.truncated;
                collided[k] = r.info.collided;
                visited[k] = r.info.visits.iter().map(|v| v.target).collect();
            }
        }
        let info = PyDict::new(py);
        info.set_item("running", PyArray1::from_vec(py, running))?;
        info.set_item("collided", PyArray1::from_vec(py, collided))?;
        info.set_item("visited", visited)?;
        info.set_item("done", step.done)?;
        Ok((
            rows(py, &inner.observations, self.observation_len)?,
            PyArray1::from_vec(py, rewards),
            PyArray1::from_vec(py, terminated),
            PyArray1::from_vec(py, truncated),
            info,
        ))
    }

    /// The team's episode so far: steps, mean and largest sigma, visits per target and per
    /// vehicle, the longest time each target went unwatched (s), collisions per vehicle.
    fn team_stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let inner = self.lock();
        let d = PyDict::new(py);
        if let Some(s) = inner.team.stats() {
            d.set_item("steps", s.steps)?;
            d.set_item("time_s", s.time_s)?;
            d.set_item("mean_sigma", s.mean_sigma())?;
            d.set_item("max_sigma", s.max_sigma)?;
            d.set_item("visits", s.visits.clone())?;
            d.set_item("visits_by_vehicle", s.visits_by_vehicle.clone())?;
            d.set_item("max_gap_s", s.max_gap_s.clone())?;
            d.set_item("collided", s.collided.clone())?;
        }
        Ok(d)
    }
}
