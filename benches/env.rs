//! `cargo bench --bench env`: environment steps per second on one thread, both domains of
//! both paper scenes. The same figures as `huauv bench env`; no timing is asserted anywhere.

use huauv::bench::bench_env;
use huauv::physics::VehicleParams;
use huauv::{Domain, Scene};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let steps = std::env::var("HUAUV_BENCH_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    let vehicle = VehicleParams::builtin();
    for scene in ["env1", "env2"] {
        let scene = Scene::builtin(scene)?;
        for domain in Domain::ALL {
            print!(
                "{}",
                bench_env(&scene, domain, &vehicle, "random", steps, 0)?
            );
        }
    }
    Ok(())
}
