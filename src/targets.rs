//! Moving targets on Lissajous paths and their uncertainty (paper, "Observations and Target
//! Uncertainty" and "Simulated Environments").
//!
//! Path i: `g_i(theta) = c + (A_i sin(a_i theta + phi_i), B_i sin(b_i theta + psi_i))`. The paper
//! gives each target a linear speed *along the curve*, so targets follow the path by arc length:
//! a table of cumulative arc length over one period maps distance travelled to `theta`.

use rand::RngExt;

use crate::math::Vec2;
use crate::rng::SimRng;
use crate::scene::TargetConfig;

/// Samples of `theta` per period in the arc-length table.
const ARC_TABLE_SAMPLES: usize = 4096;

/// A closed Lissajous curve with an arc-length parameterisation.
#[derive(Clone, Debug, PartialEq)]
pub struct LissajousPath {
    pub center_m: Vec2,
    /// (A, B) (m).
    pub amplitude_m: Vec2,
    /// (a, b), whole numbers so that the curve closes.
    pub frequency: Vec2,
    /// (phi, psi) (rad).
    pub phase_rad: Vec2,
    /// Parameter period: 2 pi / gcd(a, b).
    period: f64,
    /// Cumulative arc length (m) at `theta_k = k * period / ARC_TABLE_SAMPLES`.
    arc_m: Vec<f64>,
}

impl LissajousPath {
    pub fn new(center_m: Vec2, amplitude_m: Vec2, frequency: Vec2, phase_rad: Vec2) -> Self {
        let gcd = gcd(frequency.x.round() as u64, frequency.y.round() as u64).max(1);
        let period = std::f64::consts::TAU / gcd as f64;
        let mut path = LissajousPath {
            center_m,
            amplitude_m,
            frequency,
            phase_rad,
            period,
            arc_m: Vec::with_capacity(ARC_TABLE_SAMPLES + 1),
        };
        // Simpson's rule on each table interval: the speed |g'| is smooth, so this is exact
        // to well below a micrometre per interval.
        let h = period / ARC_TABLE_SAMPLES as f64;
        let mut s = 0.0;
        path.arc_m.push(0.0);
        for k in 0..ARC_TABLE_SAMPLES {
            let t0 = k as f64 * h;
            s += h / 6.0
                * (path.param_speed(t0)
                    + 4.0 * path.param_speed(t0 + 0.5 * h)
                    + path.param_speed(t0 + h));
            path.arc_m.push(s);
        }
        path
    }

    /// |dg/dtheta| (m/rad).
    fn param_speed(&self, theta: f64) -> f64 {
        let (a, b) = (self.frequency.x as f64, self.frequency.y as f64);
        let dx = self.amplitude_m.x as f64 * a * (a * theta + self.phase_rad.x as f64).cos();
        let dy = self.amplitude_m.y as f64 * b * (b * theta + self.phase_rad.y as f64).cos();
        dx.hypot(dy)
    }

    /// The point at parameter `theta`.
    pub fn point_at_param(&self, theta: f64) -> Vec2 {
        let x = (self.frequency.x as f64 * theta + self.phase_rad.x as f64).sin();
        let y = (self.frequency.y as f64 * theta + self.phase_rad.y as f64).sin();
        self.center_m + Vec2::new(self.amplitude_m.x * x as f32, self.amplitude_m.y * y as f32)
    }

    /// Length of one loop (m).
    pub fn length_m(&self) -> f64 {
        self.arc_m[ARC_TABLE_SAMPLES]
    }

    /// The parameter reached after travelling `arc_m` metres from `theta = 0` (loops for ever).
    pub fn param_at_arc(&self, arc_m: f64) -> f64 {
        let length = self.length_m();
        if length <= 0.0 {
            return 0.0;
        }
        let laps = (arc_m / length).floor();
        let s = arc_m - laps * length;
        // First table entry at or beyond s.
        let k = self
            .arc_m
            .partition_point(|&a| a < s)
            .clamp(1, ARC_TABLE_SAMPLES);
        let (s0, s1) = (self.arc_m[k - 1], self.arc_m[k]);
        let frac = if s1 > s0 { (s - s0) / (s1 - s0) } else { 0.0 };
        let h = self.period / ARC_TABLE_SAMPLES as f64;
        laps * self.period + (k as f64 - 1.0 + frac) * h
    }

    /// The point reached after travelling `arc_m` metres from `theta = 0`.
    pub fn point_at_arc(&self, arc_m: f64) -> Vec2 {
        self.point_at_param(self.param_at_arc(arc_m))
    }
}

fn gcd(mut a: u64, mut b: u64) -> u64 {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

/// One moving target.
#[derive(Clone, Debug, PartialEq)]
pub struct Target {
    pub path: LissajousPath,
    /// Speed along the path (m/s).
    pub speed_m_s: f32,
    /// Distance travelled along the path since the episode began (m).
    pub arc_m: f64,
    /// True position (m).
    pub position_m: Vec2,
}

impl Target {
    /// Where the target will be `dt_s` seconds from now (its path is known in advance).
    pub fn position_after_m(&self, dt_s: f64) -> Vec2 {
        self.path
            .point_at_arc(self.arc_m + self.speed_m_s as f64 * dt_s)
    }
}

/// A target's uncertainty was reset this step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Visit {
    pub target: usize,
    /// Uncertainty just before the reset.
    pub sigma_before: f32,
}

/// All targets of an episode and their uncertainties.
#[derive(Clone, Debug, PartialEq)]
pub struct TargetSet {
    pub targets: Vec<Target>,
    /// sigma_i, one per target.
    pub sigma: Vec<f32>,
}

impl TargetSet {
    /// Draws the paths and speeds of an episode (amplitudes U[lo, hi], phases U[0, 2 pi),
    /// speeds U(lo, hi)) and initial uncertainties U[0, initial_sigma_max].
    pub fn sample(config: &TargetConfig, initial_sigma_max: f32, rng: &mut SimRng) -> TargetSet {
        let uniform = |rng: &mut SimRng, [lo, hi]: [f32; 2]| {
            if hi > lo {
                rng.random_range(lo..hi)
            } else {
                lo
            }
        };
        let mut targets = Vec::with_capacity(config.count);
        let mut sigma = Vec::with_capacity(config.count);
        for _ in 0..config.count {
            let amplitude = Vec2::new(
                uniform(rng, config.amplitude_m),
                uniform(rng, config.amplitude_m),
            );
            let phase = Vec2::new(
                rng.random_range(0.0..std::f32::consts::TAU),
                rng.random_range(0.0..std::f32::consts::TAU),
            );
            let speed = uniform(rng, config.speed_m_s);
            let path = LissajousPath::new(
                Vec2::from(config.center_m),
                amplitude,
                Vec2::from(config.frequency),
                phase,
            );
            let position_m = path.point_at_arc(0.0);
            targets.push(Target {
                path,
                speed_m_s: speed,
                arc_m: 0.0,
                position_m,
            });
            sigma.push(uniform(rng, [0.0, initial_sigma_max]));
        }
        TargetSet { targets, sigma }
    }

    /// Moves every target `dt_s` along its path.
    pub fn advance(&mut self, dt_s: f32) {
        for t in &mut self.targets {
            t.arc_m += t.speed_m_s as f64 * dt_s as f64;
            t.position_m = t.path.point_at_arc(t.arc_m);
        }
    }

    /// The paper's update: sigma_i resets to 0 when the vehicle is within `sense_radius_m` of
    /// the true target position, and grows by `growth_per_step` otherwise. Returns the resets
    /// (a target already at 0 that stays in range is not a new visit).
    pub fn update_uncertainty(
        &mut self,
        vehicle_xy_m: Vec2,
        sense_radius_m: f32,
        growth_per_step: f32,
        visits: &mut Vec<Visit>,
    ) {
        visits.clear();
        for (i, t) in self.targets.iter().enumerate() {
            if t.position_m.distance(vehicle_xy_m) <= sense_radius_m {
                if self.sigma[i] > 0.0 {
                    visits.push(Visit {
                        target: i,
                        sigma_before: self.sigma[i],
                    });
                }
                self.sigma[i] = 0.0;
            } else {
                self.sigma[i] += growth_per_step;
            }
        }
    }

    /// The target to pursue: the highest sigma (the lowest index on ties).
    pub fn pursued(&self) -> usize {
        let mut best = 0;
        for (i, s) in self.sigma.iter().enumerate() {
            if *s > self.sigma[best] {
                best = i;
            }
        }
        best
    }
}
