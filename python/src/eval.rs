//! The project's policies and the paper's evaluation from Python: `_huauv.Policy` acts on
//! observation batches, and `evaluate` runs the same paired trials as `huauv eval` for a named
//! policy or any Python callable from an observation batch to an action batch.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use huauv::agents::{BatchPolicy, policy_by_name};
use huauv::eval::harness::{EvalSpec, TrialRecord};
use huauv::physics::VehicleParams;
use huauv::{Domain, Observation, Scene};

use crate::errors::{bad_argument, guarded, guarded_py};

/// `name` by [`policy_by_name`], readied for `scene` and `vehicle`.
fn prepared_policy(
    name: &str,
    scene: &Scene,
    vehicle: &VehicleParams,
) -> huauv::Result<Box<dyn huauv::agents::Policy>> {
    let mut policy = policy_by_name(name, &scene.task)?;
    policy.prepare(scene, vehicle)?;
    Ok(policy)
}

/// A policy of the project (bug2, oracle, pursuit, dsac, guarded:NAME, dsac:PATH, ...), one
/// instance per row of the batches it is given.
#[pyclass(module = "huauv._huauv")]
pub struct Policy {
    name: String,
    scene: Scene,
    vehicle: VehicleParams,
    n_targets: usize,
    observation_len: usize,
    rows: Mutex<Vec<Box<dyn huauv::agents::Policy>>>,
    seed: Mutex<Option<u64>>,
}

#[pymethods]
impl Policy {
    /// `name` as on the command line; `scene` gives the task (action bounds, observation) and
    /// the tank, `vehicle` (a .toml, default the shipped one) the footprint.
    #[new]
    #[pyo3(signature = (name, scene = "env1", vehicle = None))]
    fn new(name: &str, scene: &str, vehicle: Option<&str>) -> PyResult<Self> {
        guarded(|| {
            let scene = Scene::load(scene)?;
            let vehicle = crate::env::load_vehicle(vehicle)?;
            let first = prepared_policy(name, &scene, &vehicle)?;
            let observation_len = Observation::len_for_task(scene.targets.count, &scene.task);
            Ok(Policy {
                name: name.to_string(),
                n_targets: scene.targets.count,
                observation_len,
                scene,
                vehicle,
                rows: Mutex::new(vec![first]),
                seed: Mutex::new(None),
            })
        })
    }

    #[getter]
    fn name(&self) -> &str {
        &self.name
    }

    /// Starts new episodes: row i's instance is reset with `seed + i`.
    #[pyo3(signature = (seed = 0))]
    fn reset(&self, seed: u64) -> PyResult<()> {
        guarded_py(|| {
            let mut rows = self.rows.lock().unwrap_or_else(|p| p.into_inner());
            for (i, p) in rows.iter_mut().enumerate() {
                p.reset(seed.wrapping_add(i as u64));
            }
            *self.seed.lock().unwrap_or_else(|p| p.into_inner()) = Some(seed);
            Ok(())
        })
    }

    /// Normalised actions `(n, 2)` in [-1, 1] for observations `(n, obs_len)` (float32).
    fn act<'py>(
        &self,
        py: Python<'py>,
        observations: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let shape = observations.shape().to_vec();
        if shape[1] != self.observation_len {
            return Err(bad_argument(format!(
                "observations have shape {shape:?}; expected (n, {}) for this scene",
                self.observation_len
            )));
        }
        let values: Vec<f32> = observations.as_array().iter().copied().collect();
        let out = py.detach(|| {
            guarded(|| {
                let mut rows = self.rows.lock().unwrap_or_else(|p| p.into_inner());
                let seed = *self.seed.lock().unwrap_or_else(|p| p.into_inner());
                while rows.len() < shape[0] {
                    let mut p = prepared_policy(&self.name, &self.scene, &self.vehicle)?;
                    if let Some(s) = seed {
                        p.reset(s.wrapping_add(rows.len() as u64));
                    }
                    rows.push(p);
                }
                let task = &self.scene.task;
                let mut out = Vec::with_capacity(3 * shape[0]);
                for (row, p) in values.chunks(self.observation_len).zip(rows.iter_mut()) {
                    let obs = Observation::from_values_of_task(row.to_vec(), self.n_targets, task)?;
                    out.extend_from_slice(&p.act(&obs).to_unit_for(task));
                }
                Ok(out)
            })
        })?;
        PyArray1::from_vec(py, out)
            .reshape([shape[0], self.scene.task.action_len()])
            .map_err(|e| bad_argument(e.to_string()))
    }
}

/// A Python callable from an observation batch `(n, obs_len)` float32 to an action batch
/// `(n, 2)` in [-1, 1] (`(n, 3)` in the 3-D task). A Python exception inside it is kept and re-raised as it was.
struct CallablePolicy {
    callable: Py<PyAny>,
    name: String,
    error: Option<PyErr>,
}

impl BatchPolicy for CallablePolicy {
    fn name(&self) -> &str {
        &self.name
    }

    fn act_batch(
        &mut self,
        observations: &[f32],
        obs_len: usize,
        actions_unit: &mut [f32],
    ) -> huauv::Result<()> {
        let rows = observations.len() / obs_len.max(1);
        let outcome = Python::attach(|py| -> PyResult<()> {
            let obs = PyArray1::from_slice(py, observations).reshape([rows, obs_len])?;
            let returned = self.callable.bind(py).call1((obs,))?;
            let np = py.import("numpy")?;
            let actions = np.call_method1("asarray", (returned, "float32"))?;
            let shape: Vec<usize> = actions.getattr("shape")?.extract()?;
            // The task's action length: 2, or 3 in the 3-D task (its climb).
            let a = actions_unit.len() / rows.max(1);
            if shape.iter().product::<usize>() != a * rows || (shape.len() == 2 && shape[1] != a) {
                return Err(bad_argument(format!(
                    "the policy returned actions of shape {shape:?} for {rows} observations; expected ({rows}, {a})"
                )));
            }
            let flat: Vec<f32> = actions.call_method0("ravel")?.extract()?;
            actions_unit.copy_from_slice(&flat);
            Ok(())
        });
        outcome.map_err(|e| {
            let message = format!("the policy callable raised: {e}");
            self.error = Some(e);
            huauv::Error::State(message)
        })
    }
}

fn record_dict<'py>(py: Python<'py>, r: &TrialRecord) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("policy", &r.policy)?;
    d.set_item("scene", &r.scene)?;
    d.set_item("domain", r.domain.as_str())?;
    d.set_item("trial", r.trial)?;
    d.set_item("seed", r.seed)?;
    d.set_item("steps", r.steps)?;
    d.set_item("collided", r.collided)?;
    d.set_item("ending", &r.ending)?;
    d.set_item("horizon_steps", r.horizon_steps)?;
    d.set_item("mean_sigma", r.mean_sigma.clone())?;
    d.set_item("first_visit_s", r.first_visit_s.clone())?;
    d.set_item("max_revisit_s", r.max_revisit_s.clone())?;
    d.set_item("visits", r.visits.clone())?;
    // A crossing scene's: surface crossings and the time spent crossing (s); None elsewhere.
    d.set_item("crossings", r.crossings.map(|(n, _)| n))?;
    d.set_item("crossing_time_s", r.crossings.map(|(_, t)| t))?;
    Ok(d)
}

/// Runs the paired trials of `huauv eval` and writes the same files into `out`. `policy`: a
/// `Policy`, or a callable from observations to actions (then `name` names it in the
/// results). Ctrl-C stops it (KeyboardInterrupt), leaving nothing half-written.
#[pyfunction]
#[pyo3(signature = (policy, out, scenes, domains, trials, horizon, seed, threads = 0, force = false, name = None, progress = true))]
#[allow(clippy::too_many_arguments)]
pub fn evaluate<'py>(
    py: Python<'py>,
    policy: Bound<'py, PyAny>,
    out: PathBuf,
    scenes: Vec<String>,
    domains: Vec<String>,
    trials: u32,
    horizon: u32,
    seed: u64,
    threads: usize,
    force: bool,
    name: Option<String>,
    progress: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let (scenes, domains) = guarded(|| {
        let scenes = scenes
            .iter()
            .map(|s| Scene::load(s))
            .collect::<huauv::Result<Vec<_>>>()?;
        let domains = domains
            .iter()
            .map(|d| d.parse())
            .collect::<huauv::Result<Vec<Domain>>>()?;
        Ok((scenes, domains))
    })?;
    if scenes.is_empty() || domains.is_empty() {
        return Err(bad_argument("give at least one scene and one domain"));
    }
    if trials == 0 || horizon == 0 {
        return Err(bad_argument("trials and horizon must be at least 1"));
    }
    let named: Option<String> = policy
        .cast::<Policy>()
        .ok()
        .map(|p| p.borrow().name.clone());
    let mut callable = match &named {
        Some(_) => None,
        None if policy.is_callable() => Some(CallablePolicy {
            callable: policy.clone().unbind(),
            name: name.clone().unwrap_or_else(|| "python".into()),
            error: None,
        }),
        None => {
            return Err(bad_argument(
                "policy must be a huauv.Policy (huauv.policy(NAME)) or a callable from observations (n, obs_len) to actions (n, 2)",
            ));
        }
    };
    let policy_name = named.clone().or(name).unwrap_or_else(|| "python".into());
    let spec = EvalSpec {
        policy: policy_name.clone(),
        scenes,
        domains,
        trials,
        horizon_steps: horizon,
        seed,
        threads,
    };
    let vehicle = VehicleParams::builtin();
    let total = (spec.scenes.len() * spec.domains.len()) as u64 * trials as u64;
    let bar = if progress {
        let bar = indicatif::ProgressBar::new(total);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "eval {msg} {bar:40} {pos}/{len} trials, {elapsed} elapsed, eta {eta}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar.set_message(policy_name.clone());
        bar
    } else {
        indicatif::ProgressBar::hidden()
    };
    let cancel = AtomicBool::new(false);
    let finished = AtomicBool::new(false);
    let run = || -> huauv::Result<huauv::eval::EvalOutput> {
        let on_trial = |_: &TrialRecord| bar.inc(1);
        match (&named, callable.as_mut()) {
            (Some(n), _) => huauv::eval::evaluate(
                &spec,
                &vehicle,
                &|scene: &Scene| policy_by_name(n, &scene.task),
                &out,
                force,
                &on_trial,
                &cancel,
            ),
            (None, Some(c)) => {
                huauv::eval::evaluate_batched(&spec, &vehicle, c, &out, force, &on_trial, &cancel)
            }
            (None, None) => Err(huauv::Error::State("no policy".into())),
        }
    };
    // The trials run on a worker thread; this one waits with the GIL released and checks for
    // Ctrl-C, which sets `cancel` (the worker stops at its next step and writes nothing).
    let outcome = std::thread::scope(|s| -> PyResult<huauv::eval::EvalOutput> {
        let worker = s.spawn(|| {
            let r = guarded(run);
            finished.store(true, Ordering::Release);
            r
        });
        while !finished.load(Ordering::Acquire) {
            py.detach(|| std::thread::sleep(std::time::Duration::from_millis(20)));
            if let Err(interrupt) = py.check_signals() {
                cancel.store(true, Ordering::Release);
                let _ = py.detach(|| worker.join());
                return Err(interrupt);
            }
        }
        let done = py
            .detach(|| worker.join())
            .unwrap_or_else(|_| Err(bad_argument("the evaluation thread panicked")));
        // A Ctrl-C in the last poll interval still counts.
        py.check_signals()?;
        done
    });
    bar.finish_and_clear();
    if let Some(e) = callable.as_mut().and_then(|c| c.error.take()) {
        return Err(e);
    }
    let output = outcome?;
    let d = PyDict::new(py);
    d.set_item("table", &output.table_md)?;
    d.set_item("out", out.display().to_string())?;
    d.set_item(
        "files",
        output
            .files
            .iter()
            .map(|f| f.display().to_string())
            .collect::<Vec<_>>(),
    )?;
    let records = PyList::empty(py);
    for r in &output.records {
        records.append(record_dict(py, r)?)?;
    }
    d.set_item("trials", records)?;
    let cells = PyList::empty(py);
    for c in &output.cells {
        let cd = PyDict::new(py);
        cd.set_item("scene", &c.cell.scene)?;
        cd.set_item("domain", c.cell.domain.as_str())?;
        cd.set_item("trials", c.trials)?;
        cd.set_item("mean_sigma", c.sigma_all.mean)?;
        cd.set_item("mean_sigma_ci95", c.sigma_all.ci95)?;
        cd.set_item("first_visit_s", c.first_visit_s.mean)?;
        cd.set_item("max_revisit_s", c.max_revisit_s.mean)?;
        cd.set_item("collisions", c.collisions)?;
        cells.append(cd)?;
    }
    d.set_item("cells", cells)?;
    Ok(d)
}
