//! `huauv._huauv`: the Rust core of the `huauv` Python package. Each class and function is a
//! thin shell over the `huauv` library, so Python and the CLI can never disagree; the
//! Gymnasium classes, the SB3 adapter and the registrations are Python, in `huauv/`.

mod env;
mod errors;
mod eval;
mod ppo;
mod sense;
mod team;
mod train;
mod vector;

use pyo3::prelude::*;

/// As in the CLI: rapier allocates and frees small buffers every physics substep, and
/// mimalloc serves them from thread-local pages (about 8 % more steps per second here). Only
/// the extension's own Rust allocations use it; Python's and numpy's are untouched.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The embedded scenes' names.
#[pyfunction]
fn builtin_scenes() -> Vec<&'static str> {
    huauv::scene::BUILTIN_SCENES
        .iter()
        .map(|(n, _)| *n)
        .collect()
}

/// The policy names `Policy` and `evaluate` accept.
#[pyfunction]
fn policy_names() -> Vec<&'static str> {
    huauv::agents::POLICY_NAMES.to_vec()
}

/// The names of the `contact` codes of a vector env's info, for a scene with `obstacles`
/// obstacles: index code + 1 (code -1 is no contact).
#[pyfunction]
fn contact_names(obstacles: usize) -> Vec<String> {
    use huauv::physics::Contact;
    let mut names = vec![String::new()];
    for c in [
        Contact::Floor,
        Contact::WallXMinus,
        Contact::WallXPlus,
        Contact::WallYMinus,
        Contact::WallYPlus,
    ] {
        names.push(c.to_string());
    }
    names.extend((0..obstacles).map(|i| Contact::Obstacle(i).to_string()));
    names
}

/// The devices the DSAC learner can use in this build: "cpu", and "wgpu" where the package
/// was built with the `gpu` feature.
#[pyfunction]
fn learner_devices() -> Vec<&'static str> {
    let mut devices = vec!["cpu"];
    if cfg!(feature = "gpu") {
        devices.push("wgpu");
    }
    devices
}

/// The scene, domain and the embedded vehicle of the two benchmarks below.
fn bench_inputs(
    scene: &str,
    domain: &str,
) -> huauv::Result<(
    huauv::scene::Scene,
    huauv::scene::Domain,
    huauv::physics::VehicleParams,
)> {
    Ok((
        env::load_scene(scene, &[])?,
        domain.parse()?,
        env::load_vehicle(None)?,
    ))
}

/// `huauv bench env`'s figure (env steps/s of one env, one thread, `policy`; the physics-alone
/// and sensor-alone parts skipped), measured in this process with the GIL released: benchmarks set the Python envs against it round by round
/// without a process start between them.
#[pyfunction]
#[pyo3(signature = (scene, domain, steps, policy = "random", seed = 0))]
fn bench_env(
    py: Python<'_>,
    scene: &str,
    domain: &str,
    steps: u64,
    policy: &str,
    seed: u64,
) -> PyResult<f64> {
    py.detach(|| {
        errors::guarded(|| {
            let (scene, domain, vehicle) = bench_inputs(scene, domain)?;
            let mut env = huauv::task::MonitoringEnv::new(scene.clone(), domain, vehicle);
            Ok(huauv::bench::time_env_steps(&mut env, &scene, policy, steps, seed)?.0)
        })
    })
}

/// `huauv bench vector`'s figure (env steps/s of the vector env under the native Python one,
/// stepped from Rust with uniform actions), measured in this process with the GIL released.
#[pyfunction]
#[pyo3(signature = (scene, domain, envs, threads, seconds, seed = 0))]
fn bench_vector(
    py: Python<'_>,
    scene: &str,
    domain: &str,
    envs: usize,
    threads: usize,
    seconds: f64,
    seed: u64,
) -> PyResult<f64> {
    py.detach(|| {
        errors::guarded(|| {
            let (scene, domain, vehicle) = bench_inputs(scene, domain)?;
            let rows = huauv::bench::bench_vector_env(
                &scene,
                domain,
                &vehicle,
                &[envs],
                threads,
                seconds,
                seed,
            )?;
            Ok(rows[0].env_steps_per_s)
        })
    })
}

/// Panics inside the extension on purpose, so the tests can check that a Rust panic reaches
/// Python as `huauv.errors.InternalError` (an `Exception`) rather than aborting.
#[pyfunction]
fn _panic_for_tests() -> PyResult<()> {
    errors::guarded(|| -> huauv::Result<()> { panic!("a panic raised on purpose by a test") })
}

#[pymodule]
fn _huauv(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<env::Env>()?;
    m.add_class::<vector::VectorEnv>()?;
    m.add_class::<team::TeamEnv>()?;
    m.add_class::<eval::Policy>()?;
    m.add_class::<train::Trainer>()?;
    m.add_class::<train::TrainWorker>()?;
    m.add_function(wrap_pyfunction!(train::train_run, m)?)?;
    m.add_function(wrap_pyfunction!(train::check_train, m)?)?;
    m.add_class::<ppo::PpoTrainer>()?;
    m.add_class::<ppo::PpoCollector>()?;
    m.add_function(wrap_pyfunction!(ppo::check_train_ppo, m)?)?;
    m.add_function(wrap_pyfunction!(sense::sense, m)?)?;
    m.add_function(wrap_pyfunction!(sense::sonar_images, m)?)?;
    m.add_function(wrap_pyfunction!(eval::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(builtin_scenes, m)?)?;
    m.add_function(wrap_pyfunction!(policy_names, m)?)?;
    m.add_function(wrap_pyfunction!(contact_names, m)?)?;
    m.add_function(wrap_pyfunction!(learner_devices, m)?)?;
    m.add_function(wrap_pyfunction!(bench_env, m)?)?;
    m.add_function(wrap_pyfunction!(bench_vector, m)?)?;
    m.add_function(wrap_pyfunction!(_panic_for_tests, m)?)?;
    Ok(())
}
