//! PPO training from Python, one iteration at a time: `_huauv.PpoTrainer` is the learner's
//! side of a run (`huauv::learn::ppo::PpoRun`: networks, reward scale, GAE and updates, the
//! log and the checkpoints) and `_huauv.PpoCollector` one collector (a block of the run's
//! envs). The Python package's Ray trainer puts them in Ray actors; driven in lock-step they
//! write the run `huauv train --algo ppo` writes. The weights go out and the rollouts come back
//! as bytes (f32s little-endian, `ActingWeights::to_bytes`, `CollectedRollout::to_bytes`).

use std::path::PathBuf;

use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use huauv::learn::ppo::{
    ActingWeights, CollectedRollout, CollectorSpec, IterationRecord, PpoCollector as RustCollector,
    PpoRun, PpoSettings,
};

use crate::errors::{bad_argument, guarded};

/// `huauv train --algo ppo`'s settings from keyword arguments (the flags' names, with
/// underscores).
fn settings(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<PpoSettings> {
    let mut s = PpoSettings::default();
    let Some(kwargs) = kwargs else {
        return Ok(s);
    };
    for (key, value) in kwargs.iter() {
        let key: String = key.extract()?;
        let bad = |e: PyErr| bad_argument(format!("train --algo ppo: `{key}`: {e}"));
        match key.as_str() {
            "scene" => s.scene = Some(value.extract().map_err(bad)?),
            "domain" => s.domain = Some(value.extract().map_err(bad)?),
            "out" => s.out = Some(value.extract::<PathBuf>().map_err(bad)?),
            "resume" => s.resume = Some(value.extract::<PathBuf>().map_err(bad)?),
            "config" => s.config = Some(value.extract::<PathBuf>().map_err(bad)?),
            "envs" => s.envs = Some(value.extract().map_err(bad)?),
            "seed" => s.seed = Some(value.extract().map_err(bad)?),
            "episode_steps" => s.episode_steps = Some(value.extract().map_err(bad)?),
            "hidden" => s.hidden = Some(value.extract().map_err(bad)?),
            "env_steps" => s.env_steps = Some(value.extract().map_err(bad)?),
            "snapshot_every" => s.snapshot_every = Some(value.extract().map_err(bad)?),
            "checkpoint_every" => s.checkpoint_every = Some(value.extract().map_err(bad)?),
            _ => {
                return Err(bad_argument(format!(
                    "train --algo ppo: unknown setting `{key}` (the `huauv train --algo ppo` flags, with underscores)"
                )));
            }
        }
    }
    Ok(s)
}

/// The learner's side of a PPO run (see the module docs).
#[pyclass(module = "huauv._huauv")]
pub struct PpoTrainer {
    inner: PpoRun,
    last: Option<IterationRecord>,
}

fn record_dict<'py>(py: Python<'py>, r: &IterationRecord) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("iteration", r.iteration)?;
    d.set_item("episodes", r.episodes)?;
    d.set_item("mean_return", r.mean_return)?;
    d.set_item("collisions", r.collisions)?;
    d.set_item("policy_loss", r.update.policy_loss)?;
    d.set_item("value_loss", r.update.value_loss)?;
    d.set_item("approx_kl", r.update.approx_kl)?;
    d.set_item("env_s", r.env_s)?;
    d.set_item("inference_s", r.inference_s)?;
    d.set_item("update_s", r.update_s)?;
    d.set_item("wall_s", r.wall_s)?;
    d.set_item("cost_value_loss", r.update.cost_value_loss)?;
    d.set_item("collision_multiplier", r.collision_multiplier)?;
    Ok(d)
}

#[pymethods]
impl PpoTrainer {
    /// Opens a run, new (`out=`) or resumed (`resume=`), with `huauv train --algo ppo`'s
    /// settings.
    #[new]
    #[pyo3(signature = (**kwargs))]
    fn new(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let settings = settings(kwargs)?;
        guarded(|| {
            Ok(PpoTrainer {
                inner: PpoRun::open(&settings.options()?)?,
                last: None,
            })
        })
    }

    /// One JSON `CollectorSpec` per collector, in env order: the run's envs cut into
    /// `collectors` equal blocks.
    fn collector_specs(&self, collectors: usize) -> PyResult<Vec<String>> {
        let specs = guarded(|| self.inner.collector_specs(collectors))?;
        specs
            .iter()
            .map(|s| {
                serde_json::to_string(s).map_err(|e| bad_argument(format!("collector spec: {e}")))
            })
            .collect()
    }

    /// The weights the next rollouts act with, as bytes.
    fn weights<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let w = guarded(|| self.inner.acting_weights())?;
        Ok(PyBytes::new(py, &w.to_bytes()))
    }

    /// One iteration from one rollout of every collector (bytes from `PpoCollector.rollout`,
    /// any order; taken in env order). Releases the GIL.
    fn iterate(&mut self, py: Python<'_>, rollouts: Vec<Bound<'_, PyBytes>>) -> PyResult<()> {
        // Read with the GIL held (a copy at memory speed), so the bytes need not outlive it.
        let parts = guarded(|| {
            rollouts
                .iter()
                .map(|b| CollectedRollout::from_bytes(b.as_bytes()))
                .collect::<huauv::Result<Vec<_>>>()
        })?;
        let run = &mut self.inner;
        let record = py.detach(|| guarded(|| run.iterate(parts)))?;
        self.last = Some(record);
        Ok(())
    }

    /// One collector's rollout as it comes (async mode); returns whether it completed an
    /// iteration's batch (and the update was made). Releases the GIL.
    fn take(&mut self, py: Python<'_>, rollout: &[u8]) -> PyResult<bool> {
        let run = &mut self.inner;
        let record = py.detach(|| guarded(|| run.take(CollectedRollout::from_bytes(rollout)?)))?;
        let learnt = record.is_some();
        if record.is_some() {
            self.last = record;
        }
        Ok(learnt)
    }

    /// Progress: iterations (done), total_iterations, env_steps, episodes, done,
    /// stale_rollouts, dropped_rollouts, envs, and `last` (the last iteration's figures, or
    /// None).
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let run = &self.inner;
        let p = run.progress();
        let d = PyDict::new(py);
        d.set_item("iterations", p.iterations)?;
        d.set_item("total_iterations", run.iterations())?;
        d.set_item("env_steps", p.env_steps)?;
        d.set_item("episodes", p.episodes)?;
        d.set_item("done", run.done())?;
        d.set_item("stale_rollouts", run.stale_rollouts())?;
        d.set_item("dropped_rollouts", run.dropped_rollouts())?;
        d.set_item("envs", run.config().envs)?;
        match &self.last {
            Some(r) => d.set_item("last", record_dict(py, r)?)?,
            None => d.set_item("last", py.None())?,
        }
        Ok(d)
    }

    /// Writes a checkpoint now; returns its folder.
    fn checkpoint(&self, py: Python<'_>) -> PyResult<String> {
        let run = &self.inner;
        py.detach(|| guarded(|| run.checkpoint()))
            .map(|p| p.display().to_string())
    }
}

/// One collector, built from a JSON `CollectorSpec` (see the module docs).
#[pyclass(module = "huauv._huauv")]
pub struct PpoCollector {
    /// A Mutex makes the collector Sync (its physics is Send only); Python serialises calls.
    inner: std::sync::Mutex<RustCollector>,
    first_env: usize,
    envs: usize,
}

#[pymethods]
impl PpoCollector {
    #[new]
    fn new(py: Python<'_>, spec_json: &str) -> PyResult<Self> {
        let spec: CollectorSpec = serde_json::from_str(spec_json)
            .map_err(|e| bad_argument(format!("collector spec: {e}")))?;
        let collector = py.detach(|| guarded(|| RustCollector::new(&spec)))?;
        Ok(PpoCollector {
            inner: std::sync::Mutex::new(collector),
            first_env: spec.first_env,
            envs: spec.envs,
        })
    }

    /// The first of the run's envs this collector steps.
    #[getter]
    fn first_env(&self) -> usize {
        self.first_env
    }

    #[getter]
    fn envs(&self) -> usize {
        self.envs
    }

    /// One rollout acting with `weights` (`PpoTrainer.weights`); returns its bytes. Releases
    /// the GIL.
    fn rollout<'py>(&mut self, py: Python<'py>, weights: &[u8]) -> PyResult<Bound<'py, PyBytes>> {
        let collector = self
            .inner
            .get_mut()
            .map_err(|_| bad_argument("this collector failed"))?;
        let bytes = py.detach(|| {
            guarded(|| {
                let weights = ActingWeights::from_bytes(weights)?;
                if weights.obs_dim != collector.input_len() {
                    return Err(huauv::Error::State(format!(
                        "ppo: the weights take {} inputs, this collector's envs give {}",
                        weights.obs_dim,
                        collector.input_len()
                    )));
                }
                let nets = weights.nets()?;
                Ok(collector.collect(&nets, weights.iteration)?.to_bytes())
            })
        })?;
        Ok(PyBytes::new(py, &bytes))
    }
}

/// Checks `huauv train --algo ppo`'s settings and the split into `collectors` as
/// `PpoTrainer` would, without opening the run: a driver calls it before it starts any actor,
/// so a bad setting raises here, by name. Returns the run's envs (a resumed run's own).
#[pyfunction]
#[pyo3(signature = (collectors, **kwargs))]
pub fn check_train_ppo(collectors: usize, kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<usize> {
    let settings = settings(kwargs)?;
    guarded(|| {
        let options = settings.options()?;
        let config = huauv::learn::ppo::run::run_config(&options)?;
        if config.overlap_update {
            // The collectors are actors here, and async mode is what overlaps them with the
            // update: the setting would otherwise be silently ignored.
            return Err(huauv::Error::State(
                "ppo: overlap_update is the one-process loop's (huauv train --algo ppo); on Ray give mode='async'".into(),
            ));
        }
        huauv::learn::ppo::collector::collector_envs(&config, collectors)?;
        Ok(config.envs)
    })
}
