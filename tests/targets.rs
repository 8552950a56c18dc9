//! Lissajous targets: true speed along the path, closure, and the uncertainty reset rule.

use huauv::math::Vec2;
use huauv::rng;
use huauv::scene::TargetConfig;
use huauv::targets::{LissajousPath, TargetSet};

#[test]
fn targets_move_at_their_drawn_speed_along_the_path() {
    let mut rng = rng::stream(7, "targets");
    let config = TargetConfig::default();
    for _ in 0..20 {
        let mut set = TargetSet::sample(&config, 0.01, &mut rng);
        let dt = 0.1f32;
        for _ in 0..2000 {
            let before: Vec<f64> = set.targets.iter().map(|t| t.arc_m).collect();
            set.advance(dt);
            for (t, arc0) in set.targets.iter().zip(&before) {
                // The length of the true curve between the two parameters, by a fine polyline.
                let (th0, th1) = (t.path.param_at_arc(*arc0), t.path.param_at_arc(t.arc_m));
                let mut travelled = 0.0f64;
                let mut prev = t.path.point_at_param(th0);
                for k in 1..=200 {
                    let p = t.path.point_at_param(th0 + (th1 - th0) * k as f64 / 200.0);
                    travelled += prev.distance(p) as f64;
                    prev = p;
                }
                assert!(th1 > th0, "targets only move forward");
                assert!((t.position_m - prev).length() < 1e-6);
                let speed = travelled as f32 / dt;
                assert!(
                    (speed - t.speed_m_s).abs() <= 0.01 * t.speed_m_s,
                    "speed {speed} vs drawn {}",
                    t.speed_m_s
                );
            }
        }
    }
}

#[test]
fn drawn_parameters_respect_the_configured_ranges() {
    let mut rng = rng::stream(3, "targets");
    let config = TargetConfig::default();
    for _ in 0..200 {
        let set = TargetSet::sample(&config, 0.01, &mut rng);
        assert_eq!(set.targets.len(), 3);
        for (t, s) in set.targets.iter().zip(&set.sigma) {
            assert!((2.0..=5.0).contains(&t.path.amplitude_m.x));
            assert!((2.0..=5.0).contains(&t.path.amplitude_m.y));
            assert!((0.0..std::f32::consts::TAU).contains(&t.path.phase_rad.x));
            assert!(t.speed_m_s >= 0.1 && t.speed_m_s < 0.25);
            assert!((0.0..=0.01).contains(s));
            // g(0) = (A sin phi, B sin psi), as in the paper.
            let g0 = Vec2::new(
                t.path.amplitude_m.x * t.path.phase_rad.x.sin(),
                t.path.amplitude_m.y * t.path.phase_rad.y.sin(),
            );
            assert!(t.position_m.distance(g0) < 1e-5);
        }
    }
}

#[test]
fn arc_length_table_matches_a_fine_polyline_and_the_path_loops() {
    let path = LissajousPath::new(
        Vec2::ZERO,
        Vec2::new(4.0, 2.5),
        Vec2::new(2.0, 3.0),
        Vec2::new(0.3, 1.9),
    );
    let n = 2_000_000;
    let period = std::f64::consts::TAU; // gcd(2, 3) = 1
    let mut length = 0.0f64;
    let mut prev = path.point_at_param(0.0);
    for k in 1..=n {
        let p = path.point_at_param(period * k as f64 / n as f64);
        length += prev.distance(p) as f64;
        prev = p;
    }
    assert!(
        (path.length_m() - length).abs() < 1e-4 * length,
        "{} vs {length}",
        path.length_m()
    );
    // After one full loop the target is back where it started, and keeps going.
    let start = path.point_at_arc(0.0);
    assert!(path.point_at_arc(path.length_m()).distance(start) < 1e-4);
    assert!(path.point_at_arc(7.0 * path.length_m()).distance(start) < 1e-3);
    let quarter = path.point_at_arc(0.25 * path.length_m());
    assert!(path.point_at_arc(3.25 * path.length_m()).distance(quarter) < 1e-3);
}

#[test]
fn uncertainty_grows_linearly_and_resets_within_the_sensing_radius() {
    let mut rng = rng::stream(1, "targets");
    let config = TargetConfig {
        count: 1,
        ..TargetConfig::default()
    };
    let mut set = TargetSet::sample(&config, 0.0, &mut rng);
    set.sigma[0] = 0.0;
    let mut visits = Vec::new();
    let far = set.targets[0].position_m + Vec2::new(3.0, 0.0);
    for k in 1..=10 {
        set.update_uncertainty(far, None, 1.0, 0.001, &mut visits);
        assert!(visits.is_empty());
        assert!((set.sigma[0] - 0.001 * k as f32).abs() < 1e-7);
    }
    // Exactly on the radius counts as within it (||s - g|| <= r_sense).
    let edge = set.targets[0].position_m + Vec2::new(0.0, 1.0);
    let before = set.sigma[0];
    set.update_uncertainty(edge, None, 1.0, 0.001, &mut visits);
    assert_eq!(set.sigma[0], 0.0);
    assert_eq!(visits.len(), 1);
    assert_eq!(visits[0].target, 0);
    assert_eq!(visits[0].sigma_before, before);
    // Staying in range keeps sigma at 0 and is not a new visit.
    set.update_uncertainty(edge, None, 1.0, 0.001, &mut visits);
    assert_eq!(set.sigma[0], 0.0);
    assert!(visits.is_empty());
    // Just outside: grows again.
    let outside = set.targets[0].position_m + Vec2::new(0.0, 1.001);
    set.update_uncertainty(outside, None, 1.0, 0.001, &mut visits);
    assert!((set.sigma[0] - 0.001).abs() < 1e-7);
}

#[test]
fn pursued_target_is_the_most_uncertain() {
    let mut rng = rng::stream(2, "targets");
    let mut set = TargetSet::sample(&TargetConfig::default(), 0.01, &mut rng);
    set.sigma = vec![0.3, 0.9, 0.5];
    assert_eq!(set.pursued(), 1);
    set.sigma = vec![0.7, 0.2, 0.7];
    assert_eq!(set.pursued(), 0, "ties go to the lowest index");
}
