//! Moving targets on Lissajous paths and their uncertainty (paper, "Observations and Target
//! Uncertainty" and "Simulated Environments").
//!
//! Path i: `g_i(theta) = c + (A_i sin(a_i theta + phi_i), B_i sin(b_i theta + psi_i))`. The paper
//! gives each target a linear speed *along the curve*, so targets follow the path by arc length:
//! a table of cumulative arc length over one period maps distance travelled to `theta`.

use std::sync::OnceLock;

use rand::RngExt;

use crate::math::Vec2;
use crate::rng::SimRng;
use crate::scene::TargetConfig;

/// Samples of `theta` per period in the arc-length table.
const ARC_TABLE_SAMPLES: usize = 4096;

/// Table intervals added at a time as a target travels: about 3 % of a loop, so a short
/// episode (a collision in early training) builds a few percent of the table, not all of it.
const ARC_TABLE_CHUNK: usize = 128;

/// A closed Lissajous curve with an arc-length parameterisation.
///
/// The table of cumulative arc length is built lazily, in the same order of operations as a
/// whole one, so every lookup gives the same bits whatever has been built: a target's own
/// motion extends it ([`LissajousPath::cover`]); a read-only query beyond it (the oracle's
/// look-ahead) builds the whole table once, aside.
#[derive(Clone, Debug)]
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
    /// Cumulative arc length (m) at `theta_k = k * period / ARC_TABLE_SAMPLES`, for k up to
    /// where the target has travelled (all `ARC_TABLE_SAMPLES + 1` entries once it has looped).
    arc_m: Vec<f64>,
    /// The whole table, built on first need by a query beyond `arc_m`.
    whole_arc_m: OnceLock<Vec<f64>>,
}

/// Two paths are equal when their curves are: the tables are a cache of the parameters.
impl PartialEq for LissajousPath {
    fn eq(&self, other: &Self) -> bool {
        (
            self.center_m,
            self.amplitude_m,
            self.frequency,
            self.phase_rad,
        ) == (
            other.center_m,
            other.amplitude_m,
            other.frequency,
            other.phase_rad,
        )
    }
}

impl LissajousPath {
    pub fn new(center_m: Vec2, amplitude_m: Vec2, frequency: Vec2, phase_rad: Vec2) -> Self {
        let gcd = gcd(frequency.x.round() as u64, frequency.y.round() as u64).max(1);
        let period = std::f64::consts::TAU / gcd as f64;
        let mut arc_m = Vec::with_capacity(ARC_TABLE_CHUNK + 1);
        arc_m.push(0.0);
        let mut path = LissajousPath {
            center_m,
            amplitude_m,
            frequency,
            phase_rad,
            period,
            arc_m,
            whole_arc_m: OnceLock::new(),
        };
        let mut table = std::mem::take(&mut path.arc_m);
        path.extend_table(&mut table, ARC_TABLE_CHUNK);
        path.arc_m = table;
        path
    }

    /// Appends table entries up to index `last` (at most `ARC_TABLE_SAMPLES`). Simpson's rule
    /// on each table interval: the speed |g'| is smooth, so this is exact to well below a
    /// micrometre per interval.
    fn extend_table(&self, table: &mut Vec<f64>, last: usize) {
        let h = self.period / ARC_TABLE_SAMPLES as f64;
        let mut s = *table.last().expect("the table starts at 0");
        for k in table.len() - 1..last.min(ARC_TABLE_SAMPLES) {
            let t0 = k as f64 * h;
            s += h / 6.0
                * (self.param_speed(t0)
                    + 4.0 * self.param_speed(t0 + 0.5 * h)
                    + self.param_speed(t0 + h));
            table.push(s);
        }
    }

    fn table_is_whole(table: &[f64]) -> bool {
        table.len() == ARC_TABLE_SAMPLES + 1
    }

    /// The whole table (built aside on first need when the motion has not built it yet).
    fn whole_table(&self) -> &[f64] {
        if Self::table_is_whole(&self.arc_m) {
            return &self.arc_m;
        }
        self.whole_arc_m.get_or_init(|| {
            let mut table = Vec::with_capacity(ARC_TABLE_SAMPLES + 1);
            table.extend_from_slice(&self.arc_m);
            self.extend_table(&mut table, ARC_TABLE_SAMPLES);
            table
        })
    }

    /// Extends the table far enough that a lookup at `arc_m` needs nothing more.
    pub fn cover(&mut self, arc_m: f64) {
        if self.covers(arc_m) {
            return;
        }
        // A look-ahead already built the whole table aside (the same bits): lookups beyond
        // the prefix read it, so there is nothing to build twice.
        if self.whole_arc_m.get().is_some() {
            return;
        }
        let mut table = std::mem::take(&mut self.arc_m);
        while !Self::table_is_whole(&table) && !(arc_m < *table.last().unwrap_or(&0.0)) {
            let last = table.len() - 1 + ARC_TABLE_CHUNK;
            self.extend_table(&mut table, last);
        }
        self.arc_m = table;
    }

    fn covers(&self, arc_m: f64) -> bool {
        Self::table_is_whole(&self.arc_m) || arc_m < *self.arc_m.last().unwrap_or(&0.0)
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
        self.whole_table()[ARC_TABLE_SAMPLES]
    }

    /// The parameter reached after travelling `arc_m` metres from `theta = 0` (loops for ever).
    pub fn param_at_arc(&self, arc_m: f64) -> f64 {
        self.param_at_arc_hinted(arc_m, &mut SearchHint::default())
    }

    /// [`LissajousPath::param_at_arc`], searching the table from where `hint` says the last
    /// lookup ended: a target moves a fraction of a table interval per step, so this reads a
    /// cache line or two instead of a binary search's dozen (which miss the cache once a
    /// vector env holds more worlds than the cache does).
    fn param_at_arc_hinted(&self, arc_m: f64, hint: &mut SearchHint) -> f64 {
        // Within the built prefix of an unfinished table the target has not looped: the
        // loop count is 0 and the offset the distance itself, as the whole table would give.
        let (table, laps, s) = if self.covers(arc_m) && !Self::table_is_whole(&self.arc_m) {
            (&self.arc_m[..], 0.0, arc_m)
        } else {
            let table = self.whole_table();
            let length = table[ARC_TABLE_SAMPLES];
            if length <= 0.0 {
                return 0.0;
            }
            let laps = (arc_m / length).floor();
            (table, laps, arc_m - laps * length)
        };
        // First table entry at or beyond s.
        let k = hint
            .first_at_or_beyond(table, s)
            .clamp(1, ARC_TABLE_SAMPLES);
        let (s0, s1) = (table[k - 1], table[k]);
        let frac = if s1 > s0 { (s - s0) / (s1 - s0) } else { 0.0 };
        let h = self.period / ARC_TABLE_SAMPLES as f64;
        laps * self.period + (k as f64 - 1.0 + frac) * h
    }

    /// The point reached after travelling `arc_m` metres from `theta = 0`.
    pub fn point_at_arc(&self, arc_m: f64) -> Vec2 {
        self.point_at_param(self.param_at_arc(arc_m))
    }
}

/// Where the last table lookup ended; a cache, so two hints always compare equal.
#[derive(Clone, Copy, Debug, Default)]
struct SearchHint(usize);

impl PartialEq for SearchHint {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl SearchHint {
    /// The first index of the non-decreasing `table` whose entry is not below `s` (what
    /// `partition_point(|a| a < s)` returns), found by walking on from the hint.
    fn first_at_or_beyond(&mut self, table: &[f64], s: f64) -> usize {
        let n = table.len();
        let mut k = self.0.min(n);
        if k > 0 && table[k - 1] >= s {
            // Behind the hint (a new lap): search it all.
            k = table.partition_point(|&a| a < s);
        } else {
            // Every entry before k is below s; walk a few, then search the rest.
            let mut walked = 0;
            while k < n && table[k] < s {
                k += 1;
                walked += 1;
                if walked == 8 {
                    k += table[k..].partition_point(|&a| a < s);
                    break;
                }
            }
        }
        self.0 = k;
        k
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
    /// The height path, for targets on 3-D paths (`targets.heights_m`).
    pub height: Option<HeightPath>,
    /// True height above the floor (m), for targets on 3-D paths.
    pub height_m: Option<f32>,
    search_hint: SearchHint,
}

/// A target's height along its curve: `z = mid + half sin(theta + phase)` (m), theta the
/// curve's parameter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeightPath {
    pub mid_m: f32,
    pub half_m: f32,
    pub phase_rad: f32,
}

impl HeightPath {
    pub fn at_param(&self, theta: f64) -> f32 {
        self.mid_m + self.half_m * (theta + self.phase_rad as f64).sin() as f32
    }
}

impl Target {
    /// Where the target will be `dt_s` seconds from now (its path is known in advance).
    pub fn position_after_m(&self, dt_s: f64) -> Vec2 {
        self.path
            .point_at_arc(self.arc_m + self.speed_m_s as f64 * dt_s)
    }

    /// Its height `dt_s` seconds from now (m), for a target on a 3-D path.
    pub fn height_after_m(&self, dt_s: f64) -> Option<f32> {
        let h = self.height?;
        let arc = self.arc_m + self.speed_m_s as f64 * dt_s;
        Some(h.at_param(self.path.param_at_arc(arc)))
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
                height: None,
                height_m: None,
                search_hint: SearchHint::default(),
            });
            sigma.push(uniform(rng, [0.0, initial_sigma_max]));
        }
        // Drawn after everything else, so that a scene's planar paths are the same with
        // heights or without.
        if !config.heights_m.is_empty() {
            for (i, t) in targets.iter_mut().enumerate() {
                let [lo, hi] = config.heights_m[i % config.heights_m.len()];
                let h = HeightPath {
                    mid_m: 0.5 * (lo + hi),
                    half_m: 0.5 * (hi - lo),
                    phase_rad: rng.random_range(0.0..std::f32::consts::TAU),
                };
                t.height_m = Some(h.at_param(t.path.param_at_arc(0.0)));
                t.height = Some(h);
            }
        }
        TargetSet { targets, sigma }
    }

    /// Prefetches what [`TargetSet::advance`] reads next (see [`crate::prefetch`]).
    pub fn prefetch(&self) {
        crate::prefetch::prefetch(self.targets.as_slice());
        crate::prefetch::prefetch(self.sigma.as_slice());
        // The arc-length entries around the search hint (the table the motion builds, which
        // the lookups use until the target loops).
        for t in &self.targets {
            let table = &t.path.arc_m;
            let k = t.search_hint.0.min(table.len());
            crate::prefetch::prefetch(&table[k.saturating_sub(1)..(k + 2).min(table.len())]);
        }
    }

    /// Moves every target `dt_s` along its path.
    pub fn advance(&mut self, dt_s: f32) {
        for t in &mut self.targets {
            t.arc_m += t.speed_m_s as f64 * dt_s as f64;
            t.path.cover(t.arc_m);
            let theta = t.path.param_at_arc_hinted(t.arc_m, &mut t.search_hint);
            t.position_m = t.path.point_at_param(theta);
            if let Some(h) = &t.height {
                t.height_m = Some(h.at_param(theta));
            }
        }
    }

    /// The paper's update: sigma_i resets to 0 when the vehicle is within `sense_radius_m` of
    /// the true target position, and grows by `growth_per_step` otherwise. Returns the resets
    /// (a target already at 0 that stays in range is not a new visit). With `vehicle_z_m` (the
    /// 3-D task), the distance is in 3-D to a target on a 3-D path (in the floor plane to one
    /// without a height).
    pub fn update_uncertainty(
        &mut self,
        vehicle_xy_m: Vec2,
        vehicle_z_m: Option<f32>,
        sense_radius_m: f32,
        growth_per_step: f32,
        visits: &mut Vec<Visit>,
    ) {
        visits.clear();
        for (i, t) in self.targets.iter().enumerate() {
            let planar_m = t.position_m.distance(vehicle_xy_m);
            let distance_m = match (vehicle_z_m, t.height_m) {
                (Some(z), Some(h)) => planar_m.hypot(h - z),
                _ => planar_m,
            };
            if distance_m <= sense_radius_m {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng;

    /// The eager table and binary search the lazy path replaced, written out again.
    fn eager_param_at_arc(path: &LissajousPath, arc_m: f64) -> f64 {
        let h = path.period / ARC_TABLE_SAMPLES as f64;
        let mut table = vec![0.0];
        let mut s = 0.0;
        for k in 0..ARC_TABLE_SAMPLES {
            let t0 = k as f64 * h;
            s += h / 6.0
                * (path.param_speed(t0)
                    + 4.0 * path.param_speed(t0 + 0.5 * h)
                    + path.param_speed(t0 + h));
            table.push(s);
        }
        let length = table[ARC_TABLE_SAMPLES];
        let laps = (arc_m / length).floor();
        let s = arc_m - laps * length;
        let k = table
            .partition_point(|&a| a < s)
            .clamp(1, ARC_TABLE_SAMPLES);
        let (s0, s1) = (table[k - 1], table[k]);
        let frac = if s1 > s0 { (s - s0) / (s1 - s0) } else { 0.0 };
        laps * path.period + (k as f64 - 1.0 + frac) * h
    }

    /// Lazy building and the hinted search change no bit of where a target is, along its own
    /// motion over several loops, and for look-ahead queries before and after it moved.
    #[test]
    fn lazy_table_and_hinted_search_match_the_eager_table_bit_for_bit() {
        let mut rng = rng::stream(11, "targets/lazy");
        let config = TargetConfig::default();
        for episode in 0..4 {
            let mut set = TargetSet::sample(&config, 0.01, &mut rng);
            let fresh = set.clone();
            // Look-ahead queries on a fresh path (the whole table built aside).
            for t in &fresh.targets {
                for arc in [0.0, 0.37, 5.0, 61.0, 250.0] {
                    assert_eq!(
                        t.path.param_at_arc(arc).to_bits(),
                        eager_param_at_arc(&t.path, arc).to_bits()
                    );
                }
            }
            let steps = if episode == 0 { 6000 } else { 300 };
            for step in 0..steps {
                set.advance(if step % 7 == 0 { 0.35 } else { 0.1 });
                for t in &set.targets {
                    let theta = eager_param_at_arc(&t.path, t.arc_m);
                    assert_eq!(t.position_m, t.path.point_at_param(theta), "step {step}");
                    if step % 97 == 0 {
                        let ahead = t.arc_m + 40.0;
                        assert_eq!(
                            t.path.param_at_arc(ahead).to_bits(),
                            eager_param_at_arc(&t.path, ahead).to_bits()
                        );
                    }
                }
            }
            if episode > 0 {
                // A short episode builds the table only a chunk past where its targets are.
                for t in &set.targets {
                    let built = &t.path.arc_m;
                    assert!(built.len() < ARC_TABLE_SAMPLES + 1);
                    assert!(
                        built.len() <= ARC_TABLE_CHUNK + 1
                            || built[built.len() - 1 - ARC_TABLE_CHUNK] <= t.arc_m
                    );
                }
            }
        }
    }

    #[test]
    fn the_hint_finds_what_a_binary_search_finds() {
        let table: Vec<f64> = (0..200).map(|i| (i / 3) as f64).collect();
        let mut hint = SearchHint::default();
        let mut rng = rng::stream(5, "targets/hint");
        for _ in 0..5000 {
            let s: f64 = rng.random_range(-1.0..70.0);
            let expected = table.partition_point(|&a| a < s);
            assert_eq!(hint.first_at_or_beyond(&table, s), expected, "s = {s}");
        }
    }
}
