//! `_huauv.VectorEnv`: many environments stepped in one call, the GIL released, across
//! threads, straight into numpy arrays allocated once (the Gymnasium and SB3 vector envs in
//! `huauv/vector.py` and `huauv/sb3.py` hold one).

use std::sync::Mutex;

use numpy::ndarray::Dimension;
use numpy::{
    Element, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyReadwriteArray,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use huauv::Domain;
use huauv::vector::{AutoReset, InfoRows, StepRows};

use crate::env::{load_scene, load_vehicle};
use crate::errors::{bad_argument, guarded};

/// The per-env info arrays (one set for the step, one for SameStep's final info).
struct InfoArrays {
    sigma: Py<PyArray2<f32>>,
    visit_count: Py<PyArray2<u32>>,
    visited: Py<PyArray2<bool>>,
    pursued: Py<PyArray1<u32>>,
    collided: Py<PyArray1<bool>>,
    near_miss: Py<PyArray1<bool>>,
    contact: Py<PyArray1<i32>>,
    error: Py<PyArray1<bool>>,
    action_clamped: Py<PyArray1<bool>>,
    step: Py<PyArray1<u32>>,
    active: Py<PyArray1<bool>>,
}

fn zeros1<T: Element>(py: Python<'_>, n: usize) -> Py<PyArray1<T>> {
    PyArray1::<T>::zeros(py, [n], false).unbind()
}
fn zeros2<T: Element>(py: Python<'_>, n: usize, m: usize) -> Py<PyArray2<T>> {
    PyArray2::<T>::zeros(py, [n, m], false).unbind()
}

impl InfoArrays {
    fn new(py: Python<'_>, n: usize, t: usize) -> Self {
        InfoArrays {
            sigma: zeros2(py, n, t),
            visit_count: zeros2(py, n, t),
            visited: zeros2(py, n, t),
            pursued: zeros1(py, n),
            collided: zeros1(py, n),
            near_miss: zeros1(py, n),
            contact: zeros1(py, n),
            error: zeros1(py, n),
            action_clamped: zeros1(py, n),
            step: zeros1(py, n),
            active: zeros1(py, n),
        }
    }

    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("sigma", self.sigma.bind(py))?;
        d.set_item("visit_count", self.visit_count.bind(py))?;
        d.set_item("visited", self.visited.bind(py))?;
        d.set_item("pursued", self.pursued.bind(py))?;
        d.set_item("collided", self.collided.bind(py))?;
        d.set_item("near_miss", self.near_miss.bind(py))?;
        d.set_item("contact", self.contact.bind(py))?;
        d.set_item("error", self.error.bind(py))?;
        d.set_item("action_clamped", self.action_clamped.bind(py))?;
        d.set_item("step", self.step.bind(py))?;
        d.set_item("active", self.active.bind(py))?;
        Ok(d)
    }
}

/// Write access to an array's data for the length of one call.
struct Borrowed<'py, T: Element, D: Dimension>(PyReadwriteArray<'py, T, D>);

impl<'py, T: Element, D: Dimension> Borrowed<'py, T, D> {
    fn of(py: Python<'py>, a: &Py<numpy::PyArray<T, D>>) -> PyResult<Self> {
        Ok(Borrowed(a.bind(py).try_readwrite().map_err(|e| {
            bad_argument(format!("a vector env buffer is in use elsewhere: {e}"))
        })?))
    }
    fn slice(&mut self) -> PyResult<&mut [T]> {
        self.0
            .as_slice_mut()
            .map_err(|e| bad_argument(format!("a vector env buffer is not contiguous: {e}")))
    }
}

struct InfoBorrow<'py> {
    sigma: Borrowed<'py, f32, numpy::Ix2>,
    visit_count: Borrowed<'py, u32, numpy::Ix2>,
    visited: Borrowed<'py, bool, numpy::Ix2>,
    pursued: Borrowed<'py, u32, numpy::Ix1>,
    collided: Borrowed<'py, bool, numpy::Ix1>,
    near_miss: Borrowed<'py, bool, numpy::Ix1>,
    contact: Borrowed<'py, i32, numpy::Ix1>,
    error: Borrowed<'py, bool, numpy::Ix1>,
    action_clamped: Borrowed<'py, bool, numpy::Ix1>,
    step: Borrowed<'py, u32, numpy::Ix1>,
    active: Borrowed<'py, bool, numpy::Ix1>,
}

impl<'py> InfoBorrow<'py> {
    fn of(py: Python<'py>, a: &InfoArrays) -> PyResult<Self> {
        Ok(InfoBorrow {
            sigma: Borrowed::of(py, &a.sigma)?,
            visit_count: Borrowed::of(py, &a.visit_count)?,
            visited: Borrowed::of(py, &a.visited)?,
            pursued: Borrowed::of(py, &a.pursued)?,
            collided: Borrowed::of(py, &a.collided)?,
            near_miss: Borrowed::of(py, &a.near_miss)?,
            contact: Borrowed::of(py, &a.contact)?,
            error: Borrowed::of(py, &a.error)?,
            action_clamped: Borrowed::of(py, &a.action_clamped)?,
            step: Borrowed::of(py, &a.step)?,
            active: Borrowed::of(py, &a.active)?,
        })
    }
    fn rows(&mut self) -> PyResult<InfoRows<'_>> {
        Ok(InfoRows {
            sigma: self.sigma.slice()?,
            visit_count: self.visit_count.slice()?,
            visited: self.visited.slice()?,
            pursued: self.pursued.slice()?,
            collided: self.collided.slice()?,
            near_miss: self.near_miss.slice()?,
            contact: self.contact.slice()?,
            error: self.error.slice()?,
            action_clamped: self.action_clamped.slice()?,
            step: self.step.slice()?,
            active: self.active.slice()?,
        })
    }
}

/// The arrays a step writes.
struct Arrays {
    observations: Py<PyArray2<f32>>,
    rewards: Py<PyArray1<f32>>,
    terminated: Py<PyArray1<bool>>,
    truncated: Py<PyArray1<bool>>,
    info: InfoArrays,
    episode_done: Py<PyArray1<bool>>,
    episode_return: Py<PyArray1<f64>>,
    episode_length: Py<PyArray1<u32>>,
    episode_time_s: Py<PyArray1<f64>>,
    final_observations: Py<PyArray2<f32>>,
    final_info: InfoArrays,
}

/// Environments of one scene and domain, stepped together.
#[pyclass(module = "huauv._huauv")]
pub struct VectorEnv {
    inner: Mutex<huauv::vector::VectorEnv>,
    arrays: Arrays,
    num_envs: usize,
    observation_len: usize,
    action_len: usize,
    n_targets: usize,
    autoreset: AutoReset,
    bounds: (Vec<f32>, Vec<f32>),
}

impl VectorEnv {
    /// Runs `f` on the env and the output rows, the GIL released while it works.
    fn with_rows<R: Send>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&mut huauv::vector::VectorEnv, StepRows<'_>) -> huauv::Result<R> + Send,
    ) -> PyResult<R> {
        let a = &self.arrays;
        let mut obs = Borrowed::of(py, &a.observations)?;
        let mut rew = Borrowed::of(py, &a.rewards)?;
        let mut term = Borrowed::of(py, &a.terminated)?;
        let mut trunc = Borrowed::of(py, &a.truncated)?;
        let mut info = InfoBorrow::of(py, &a.info)?;
        let mut done = Borrowed::of(py, &a.episode_done)?;
        let mut ret = Borrowed::of(py, &a.episode_return)?;
        let mut len = Borrowed::of(py, &a.episode_length)?;
        let mut time = Borrowed::of(py, &a.episode_time_s)?;
        let mut fobs = Borrowed::of(py, &a.final_observations)?;
        let mut finfo = InfoBorrow::of(py, &a.final_info)?;
        let rows = StepRows {
            observations: obs.slice()?,
            rewards: rew.slice()?,
            terminated: term.slice()?,
            truncated: trunc.slice()?,
            info: info.rows()?,
            episode_done: done.slice()?,
            episode_return: ret.slice()?,
            episode_length: len.slice()?,
            episode_time_s: time.slice()?,
            final_observations: fobs.slice()?,
            final_info: finfo.rows()?,
        };
        let mut env = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        let env = &mut *env;
        py.detach(move || guarded(move || f(env, rows)))
    }
}

#[pymethods]
impl VectorEnv {
    #[new]
    #[pyo3(signature = (scene, domain, num_envs, autoreset = "next_step", threads = 0, settings = Vec::new(), vehicle = None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        scene: &str,
        domain: &str,
        num_envs: usize,
        autoreset: &str,
        threads: usize,
        settings: Vec<(String, f64)>,
        vehicle: Option<&str>,
    ) -> PyResult<Self> {
        let (venv, mode) = guarded(|| {
            let scene = load_scene(scene, &settings)?;
            let domain: Domain = domain.parse()?;
            let vehicle = load_vehicle(vehicle)?;
            let mode: AutoReset = autoreset.parse()?;
            let venv =
                huauv::vector::VectorEnv::new(&scene, domain, &vehicle, num_envs, mode, threads)?;
            Ok((venv, mode))
        })?;
        let (n, o, t) = (venv.len(), venv.observation_len(), venv.n_targets());
        let venv_action_len = venv.action_len();
        let bounds = venv
            .env(0)
            .map(|e| e.observation_bounds())
            .unwrap_or_default();
        Ok(VectorEnv {
            arrays: Arrays {
                observations: zeros2(py, n, o),
                rewards: zeros1(py, n),
                terminated: zeros1(py, n),
                truncated: zeros1(py, n),
                info: InfoArrays::new(py, n, t),
                episode_done: zeros1(py, n),
                episode_return: zeros1(py, n),
                episode_length: zeros1(py, n),
                episode_time_s: zeros1(py, n),
                final_observations: zeros2(py, n, o),
                final_info: InfoArrays::new(py, n, t),
            },
            inner: Mutex::new(venv),
            num_envs: n,
            observation_len: o,
            action_len: venv_action_len,
            n_targets: t,
            autoreset: mode,
            bounds,
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }
    #[getter]
    fn observation_len(&self) -> usize {
        self.observation_len
    }
    #[getter]
    fn n_targets(&self) -> usize {
        self.n_targets
    }
    /// Values of each env's action: 2, 3 in the 3-D task.
    #[getter]
    fn action_len(&self) -> usize {
        self.action_len
    }
    #[getter]
    fn autoreset(&self) -> &'static str {
        self.autoreset.as_str()
    }
    #[getter]
    fn threads(&self) -> usize {
        self.inner
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .threads()
    }

    fn observation_bounds<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>) {
        (
            PyArray1::from_slice(py, &self.bounds.0),
            PyArray1::from_slice(py, &self.bounds.1),
        )
    }

    /// The arrays every call writes into (the same objects every time): observations,
    /// rewards, terminated, truncated, info (a dict of arrays), episode_done, episode_return,
    /// episode_length, episode_time_s, final_observations, final_info.
    fn buffers<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let a = &self.arrays;
        let d = PyDict::new(py);
        d.set_item("observations", a.observations.bind(py))?;
        d.set_item("rewards", a.rewards.bind(py))?;
        d.set_item("terminated", a.terminated.bind(py))?;
        d.set_item("truncated", a.truncated.bind(py))?;
        d.set_item("info", a.info.to_dict(py)?)?;
        d.set_item("episode_done", a.episode_done.bind(py))?;
        d.set_item("episode_return", a.episode_return.bind(py))?;
        d.set_item("episode_length", a.episode_length.bind(py))?;
        d.set_item("episode_time_s", a.episode_time_s.bind(py))?;
        d.set_item("final_observations", a.final_observations.bind(py))?;
        d.set_item("final_info", a.final_info.to_dict(py)?)?;
        Ok(d)
    }

    /// Resets env i with `seeds[i]` (None: its next episode).
    fn reset(&self, py: Python<'_>, seeds: Vec<Option<u64>>) -> PyResult<()> {
        if seeds.len() != self.num_envs {
            return Err(bad_argument(format!(
                "reset: {} seeds for {} envs",
                seeds.len(),
                self.num_envs
            )));
        }
        self.with_rows(py, move |env, rows| env.reset(&seeds, rows))
    }

    /// Steps every env with its row of `actions`, a float32 array of shape (num_envs,
    /// action_len) in [-1, 1].
    fn step(&self, py: Python<'_>, actions: PyReadonlyArray2<'_, f32>) -> PyResult<()> {
        let shape = actions.shape();
        if shape != [self.num_envs, self.action_len] {
            return Err(bad_argument(format!(
                "actions have shape {shape:?}; expected ({}, {})",
                self.num_envs, self.action_len
            )));
        }
        let actions = actions
            .as_slice()
            .map(|s| s.to_vec())
            .unwrap_or_else(|_| actions.as_array().iter().copied().collect());
        self.with_rows(py, move |env, rows| env.step(&actions, rows))
    }
}
