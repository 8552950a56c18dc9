use huauv::physics::VehicleParams;
use huauv::task::Action;
use huauv::{Domain, MonitoringEnv, Scene};

#[test]
#[ignore]
fn probe() {
    for domain in Domain::ALL {
        let mut env = MonitoringEnv::new(
            Scene::builtin("env1").unwrap(),
            domain,
            VehicleParams::builtin(),
        );
        // find a seed starting near center
        let mut obs = env.reset(3);
        println!("{domain}: start {:?}", &obs.values[..6]);
        let mut prev = obs.values.clone();
        for k in 0..80 {
            let a = if k < 40 {
                Action {
                    v_m_s: 0.5,
                    w_rad_s: 0.0,
                }
            } else {
                Action {
                    v_m_s: 0.0,
                    w_rad_s: 0.5,
                }
            };
            let r = env.step(a).unwrap();
            obs = r.observation;
            if k % 4 == 0 || k == 41 || k == 42 {
                let b = env.world().unwrap().body_state();
                println!(
                    "{k:3} u={:.3} r={:.3} pos=({:.2},{:.2}) coll={}",
                    obs.values[4] * 0.5,
                    obs.values[5] * 0.5,
                    b.position.x,
                    b.position.y,
                    r.info.collided
                );
            }
            if r.terminated {
                break;
            }
            prev = obs.values.clone();
        }
        let _ = prev;
    }
}
