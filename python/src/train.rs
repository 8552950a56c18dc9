//! DSAC training from Python, one round at a time: `_huauv.Trainer` is the learner's side of a
//! run (networks, shared buffer, logs, checkpoints) and `_huauv.TrainWorker` one worker. The
//! Python package's Ray trainer puts them in Ray actors; driven round by round in worker order
//! they write the same run as `huauv train`, bit for bit. The actor goes out as raw f32 bytes; rounds come back as
//! JSON (floats written so that they read back to the same bits).

use std::path::PathBuf;

use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use huauv::agents::dsac::DsacConfig;
use huauv::agents::dsac::nets::InferenceActor;
use huauv::learn::dsac::train::{
    NoTrainObserver, RoundOutput, TrainOptions, TrainWorker as RustTrainWorker,
    Trainer as RustTrainer, WorkerSpec,
};

use crate::errors::{bad_argument, guarded, guarded_py, to_py};

fn json_error(what: &str, e: serde_json::Error) -> PyErr {
    bad_argument(format!("{what}: {e}"))
}

/// `huauv train`'s settings from keyword arguments (the flags' names, with underscores).
fn options(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<TrainOptions> {
    let mut o = TrainOptions {
        command: "python: huauv.train".into(),
        ..TrainOptions::default()
    };
    let Some(kwargs) = kwargs else {
        return Ok(o);
    };
    for (key, value) in kwargs.iter() {
        let key: String = key.extract()?;
        let bad = |e: PyErr| bad_argument(format!("train: `{key}`: {e}"));
        match key.as_str() {
            "scene" => o.scene = value.extract().map_err(bad)?,
            "domain" => o.domain = value.extract().map_err(bad)?,
            "episodes" => o.episodes = value.extract().map_err(bad)?,
            "out" => o.out = Some(value.extract::<PathBuf>().map_err(bad)?),
            "resume" => o.resume = Some(value.extract::<PathBuf>().map_err(bad)?),
            "config" => o.config = Some(value.extract::<PathBuf>().map_err(bad)?),
            "workers" => o.workers = Some(value.extract().map_err(bad)?),
            "seed" => o.seed = Some(value.extract().map_err(bad)?),
            "episode_steps" => o.episode_steps = Some(value.extract().map_err(bad)?),
            "updates_per_step" => o.updates_per_step = Some(value.extract().map_err(bad)?),
            "warmup_steps" => o.warmup_steps = Some(value.extract().map_err(bad)?),
            "batch_size" => o.batch_size = Some(value.extract().map_err(bad)?),
            "hidden" => o.hidden = Some(value.extract().map_err(bad)?),
            "quantiles" => o.quantiles = Some(value.extract().map_err(bad)?),
            "fractions" => o.fractions = Some(value.extract().map_err(bad)?),
            "guarded" => o.guarded = Some(value.extract().map_err(bad)?),
            "guard_action" => o.guard_action = Some(value.extract().map_err(bad)?),
            "guard_penalty" => o.guard_penalty = Some(value.extract().map_err(bad)?),
            "guard_imitation" => o.guard_imitation = Some(value.extract().map_err(bad)?),
            "range_memory" => o.range_memory = Some(value.extract().map_err(bad)?),
            "range_memory_reach" => o.range_memory_reach = Some(value.extract().map_err(bad)?),
            "range_memory_fill" => o.range_memory_fill = Some(value.extract().map_err(bad)?),
            "episode_end" => o.episode_end = Some(value.extract().map_err(bad)?),
            "residual" => o.residual = Some(value.extract().map_err(bad)?),
            "checkpoint_every" => o.checkpoint_every = Some(value.extract().map_err(bad)?),
            "approach_reward" => o.approach_reward = Some(value.extract().map_err(bad)?),
            "behaviour_imitation" => o.behaviour_imitation = Some(value.extract().map_err(bad)?),
            "init_actor" => o.init_actor = Some(value.extract::<PathBuf>().map_err(bad)?),
            "init_log_std" => o.init_log_std = Some(value.extract().map_err(bad)?),
            "actor_frozen_updates" => o.actor_frozen_updates = Some(value.extract().map_err(bad)?),
            "device" => o.device = value.extract().map_err(bad)?,
            "command" => o.command = value.extract().map_err(bad)?,
            _ => {
                return Err(bad_argument(format!(
                    "train: unknown setting `{key}` (the `huauv train` flags, with underscores)"
                )));
            }
        }
    }
    Ok(o)
}

/// The learner's side of a run (see the module docs).
#[pyclass(module = "huauv._huauv")]
pub struct Trainer {
    inner: Option<RustTrainer>,
}

impl Trainer {
    fn get(&self) -> PyResult<&RustTrainer> {
        self.inner
            .as_ref()
            .ok_or_else(|| bad_argument("this trainer has finished"))
    }
}

#[pymethods]
impl Trainer {
    /// Opens a run, new (`out=`) or resumed (`resume=`), with `huauv train`'s settings.
    #[new]
    #[pyo3(signature = (**kwargs))]
    fn new(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let options = options(kwargs)?;
        guarded(|| {
            let spec = options.spec()?;
            Ok(Trainer {
                inner: Some(RustTrainer::open(&spec)?),
            })
        })
    }

    /// One JSON `WorkerSpec` per worker, in worker order: what `TrainWorker` is built from.
    fn worker_specs(&self) -> PyResult<Vec<String>> {
        self.get()?
            .worker_specs()
            .iter()
            .map(|s| serde_json::to_string(s).map_err(|e| json_error("worker spec", e)))
            .collect()
    }

    /// The JSON spec that restarts worker `id` after it was lost (see `huauv.train`).
    fn respawn_spec(&self, id: usize) -> PyResult<String> {
        let spec = self
            .get()?
            .respawn_spec(id)
            .ok_or_else(|| bad_argument(format!("no worker {id} in this run")))?;
        serde_json::to_string(&spec).map_err(|e| json_error("worker spec", e))
    }

    fn done(&self) -> PyResult<bool> {
        Ok(self.get()?.done())
    }

    /// This round's workers act at random (the warm-up).
    fn random_round(&self) -> PyResult<bool> {
        Ok(self.get()?.random_round())
    }

    /// The actor the workers act with this round, as bytes (`InferenceActor::to_bytes`).
    fn actor_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        Ok(PyBytes::new(py, &self.get()?.actor().to_bytes()))
    }

    /// Where the learner computes: "cpu (burn flex)" or "wgpu (burn cubecl-wgpu)".
    fn device(&self) -> PyResult<&'static str> {
        Ok(self.get()?.device().name())
    }

    /// Progress so far: episodes, env_steps, updates, rounds.
    fn progress<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let p = self.get()?.progress();
        let d = PyDict::new(py);
        d.set_item("episodes", p.episodes)?;
        d.set_item("env_steps", p.env_steps)?;
        d.set_item("updates", p.updates)?;
        d.set_item("rounds", p.rounds)?;
        Ok(d)
    }

    /// One round from the workers' JSON `RoundOutput`s (any order; they are taken in worker
    /// order): into the buffer, the updates due, a checkpoint when due. Releases the GIL.
    fn round(&mut self, py: Python<'_>, outputs: Vec<String>) -> PyResult<()> {
        let outputs = outputs
            .iter()
            .map(|o| serde_json::from_str::<RoundOutput>(o))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| json_error("round output", e))?;
        let trainer = self
            .inner
            .as_mut()
            .ok_or_else(|| bad_argument("this trainer has finished"))?;
        py.detach(|| guarded(|| trainer.round(outputs, &mut NoTrainObserver)))
    }

    /// Writes a checkpoint now; returns its folder.
    fn checkpoint(&self) -> PyResult<String> {
        let trainer = self.get()?;
        guarded(|| trainer.checkpoint()).map(|p| p.display().to_string())
    }

    /// The final checkpoint; returns its folder. The trainer is finished after it.
    fn finish(&mut self, py: Python<'_>) -> PyResult<String> {
        let trainer = self
            .inner
            .take()
            .ok_or_else(|| bad_argument("this trainer has finished"))?;
        let summary =
            py.detach(|| guarded_py(|| trainer.finish(&mut NoTrainObserver).map_err(to_py)))?;
        Ok(summary.checkpoint.display().to_string())
    }
}

/// One training worker, built from a JSON `WorkerSpec` (see the module docs).
#[pyclass(module = "huauv._huauv")]
pub struct TrainWorker {
    /// A Mutex makes the worker Sync (its physics is Send only); Python serialises calls.
    inner: std::sync::Mutex<RustTrainWorker>,
    id: usize,
}

#[pymethods]
impl TrainWorker {
    #[new]
    fn new(spec_json: &str) -> PyResult<Self> {
        let spec: WorkerSpec =
            serde_json::from_str(spec_json).map_err(|e| json_error("worker spec", e))?;
        guarded_py(|| {
            Ok(TrainWorker {
                id: spec.id,
                inner: std::sync::Mutex::new(RustTrainWorker::new(&spec)),
            })
        })
    }

    #[getter]
    fn id(&self) -> usize {
        self.id
    }

    /// One round acting with the actor's bytes (`Trainer.actor_bytes`); returns the JSON
    /// `RoundOutput`. Releases the GIL.
    fn round(&mut self, py: Python<'_>, actor: &[u8], random: bool) -> PyResult<String> {
        let actor = InferenceActor::from_bytes(actor).map_err(to_py)?;
        let worker = self
            .inner
            .get_mut()
            .map_err(|_| bad_argument("this worker failed"))?;
        let output = py.detach(|| guarded(|| worker.round(&actor, random)))?;
        serde_json::to_string(&output).map_err(|e| json_error("round output", e))
    }
}

/// `huauv train` itself (the library function the CLI calls), with its settings as keyword
/// arguments; returns the final checkpoint's folder. Releases the GIL.
#[pyfunction]
#[pyo3(signature = (**kwargs))]
pub fn train_run(py: Python<'_>, kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<String> {
    let options = options(kwargs)?;
    let outcome =
        py.detach(|| guarded(|| huauv::learn::dsac::train::run(&options, &mut NoTrainObserver)))?;
    Ok(outcome.summary.checkpoint.display().to_string())
}

/// Checks `huauv train`'s settings as `Trainer` would (scenes, config, flags), without
/// opening the run: a driver calls it before it starts any actor, so a bad setting raises
/// here, by name, rather than inside a remote actor. Returns the run's number of workers (a
/// resumed run's own, from its `config.toml`), so that the driver can size its actors to the
/// cluster before it starts any.
#[pyfunction]
#[pyo3(signature = (**kwargs))]
pub fn check_train(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<usize> {
    let options = options(kwargs)?;
    guarded(|| {
        let spec = options.spec()?;
        if spec.resume {
            // The run keeps its own workers (`--workers` is refused on resume); Trainer::open
            // rewrites config.toml from the checkpoint's settings, so it holds them.
            Ok(DsacConfig::from_file(&spec.out.join("config.toml"))?.workers)
        } else {
            Ok(spec.config.workers)
        }
    })
}
