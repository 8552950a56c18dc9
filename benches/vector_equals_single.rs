//! The native vector env against stand-alone envs on the same seeds, at length: every
//! observation (final ones included), reward and flag, in the four cells, the vehicles driven
//! mostly full ahead so that they hit walls and obstacles often. Exits non-zero on a mismatch.
//!
//!     cargo bench --bench vector_equals_single -- [ENVS] [STEPS]   (default 64 5000)

mod common;
use huauv::physics::VehicleParams;
use huauv::scene::{Domain, Scene};
use huauv::task::MonitoringEnv;
use huauv::vector::{AutoReset, SeededEnv, StepBuffers, VectorEnv};
fn main() {
    let (n, steps) = (common::arg(1, 64), common::arg(2, 5000));
    let mut any_mismatch = false;
    for scene_name in ["env1", "env2"] {
        for domain in [Domain::Air, Domain::Water] {
            let scene = Scene::builtin(scene_name).unwrap();
            let vehicle = VehicleParams::builtin();
            let mut venv =
                VectorEnv::new(&scene, domain, &vehicle, n, AutoReset::SameStep, 1).unwrap();
            let mut buf = StepBuffers::for_env(&venv);
            let seeds: Vec<Option<u64>> = (0..n as u64).map(|i| Some(1000 + i)).collect();
            venv.reset(&seeds, buf.rows()).unwrap();
            let mut singles: Vec<SeededEnv> = (0..n)
                .map(|_| SeededEnv::new(MonitoringEnv::new(scene.clone(), domain, vehicle.clone())))
                .collect();
            for (i, s) in singles.iter_mut().enumerate() {
                s.reset(Some(1000 + i as u64)).unwrap();
            }
            let o = venv.observation_len();
            let (mut mism, mut coll, mut first) = (0, 0, None);
            for k in 0..steps {
                let actions: Vec<f32> = (0..2 * n)
                    .map(|j| {
                        if j % 2 == 0 {
                            if (k / 7 + j) % 4 == 0 { 0.2 } else { 1.0 }
                        } else {
                            (((k / 3) * 7 + j * 13) % 17) as f32 / 8.0 - 1.0
                        }
                    })
                    .collect();
                venv.step(&actions, buf.rows()).unwrap();
                for (i, s) in singles.iter_mut().enumerate() {
                    let r = s.step_unit(&actions[2 * i..2 * i + 2]).unwrap();
                    coll += r.info.collided as usize;
                    let ok = if r.terminated || r.truncated {
                        let fo = r.observation.values == buf.final_observations[i * o..(i + 1) * o];
                        let obs = s.reset(None).unwrap();
                        fo && obs.values == buf.observations[i * o..(i + 1) * o]
                    } else {
                        r.observation.values == buf.observations[i * o..(i + 1) * o]
                    };
                    if !ok || r.reward != buf.rewards[i] {
                        mism += 1;
                        if first.is_none() {
                            first = Some((k, i, r.info.collided));
                        }
                    }
                }
            }
            println!(
                "{scene_name} {domain:?}: {n} envs x {steps} steps, {coll} collisions, {mism} mismatching env steps (first: {first:?})"
            );
            any_mismatch |= mism > 0;
        }
    }
    if any_mismatch {
        std::process::exit(1);
    }
}
