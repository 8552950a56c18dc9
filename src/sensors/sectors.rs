//! Reduction of a range scan to the observation's angular sectors.

use std::f64::consts::{PI, TAU};

/// Beams closer than this to a sector boundary (rad, about 0.0006 deg) count as on it, so that
/// beams meant to sit on a boundary (the LiDAR's +-135 deg edges) are not split by rounding.
const BOUNDARY_TOL_RAD: f64 = 1e-5;

/// Assigns a sensor's beams to `n` equal sectors around the heading and reduces scans to one
/// normalised range per sector.
///
/// Sector `k` spans `[-pi + k w, -pi + (k + 1) w)` relative to the heading, `w = 2 pi / n`
/// (sector 0 starts straight behind, counter-clockwise positive). A beam on a boundary belongs
/// to the sector nearer the heading, so a sensor's edge beams fall in the sectors inside its
/// field of view; on the boundary through the heading itself (even `n`) a beam belongs to the
/// sector counter-clockwise of it, `[0, w)`; on the one straight behind, to sector 0.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SectorMap {
    /// Shared by clones (one copy for all the envs of a vector env).
    sector_of_beam: std::sync::Arc<[u32]>,
    n_sectors: usize,
}

impl SectorMap {
    /// Maps each beam (angle from the heading, rad, any wrap) to its sector.
    ///
    /// # Panics
    /// If `n_sectors` is 0 (scenes allow 1 to 360).
    pub fn new(beam_angles_rad: &[f32], n_sectors: usize) -> Self {
        assert!(n_sectors > 0, "SectorMap needs at least one sector");
        let sector_of_beam = beam_angles_rad
            .iter()
            .map(|&a| sector_of(a as f64, n_sectors) as u32)
            .collect();
        SectorMap {
            sector_of_beam,
            n_sectors,
        }
    }

    /// Number of sectors.
    pub fn n_sectors(&self) -> usize {
        self.n_sectors
    }

    /// Number of beams the map was built for.
    pub fn n_beams(&self) -> usize {
        self.sector_of_beam.len()
    }

    /// The sector beam `i` belongs to (panics if `i >= n_beams()`).
    pub fn sector_of_beam(&self, i: usize) -> usize {
        self.sector_of_beam[i] as usize
    }

    /// Writes per sector `min(range in the sector) / common_max_m`, clipped to `[0, 1]`.
    /// Sectors no beam falls in read 1.0 (the common maximum); NaN readings are ignored.
    /// `common_max_m` must be positive (scenes validate it).
    ///
    /// # Panics
    /// If `ranges_m` does not have one reading per beam or `out` one slot per sector.
    pub fn reduce(&self, ranges_m: &[f32], common_max_m: f32, out: &mut [f32]) {
        assert_eq!(
            ranges_m.len(),
            self.sector_of_beam.len(),
            "SectorMap::reduce: one range per beam"
        );
        assert_eq!(
            out.len(),
            self.n_sectors,
            "SectorMap::reduce: one output per sector"
        );
        out.fill(f32::INFINITY);
        for (&s, &r) in self.sector_of_beam.iter().zip(ranges_m) {
            let slot = &mut out[s as usize];
            if r < *slot {
                *slot = r;
            }
        }
        let inv_max = 1.0 / common_max_m;
        for v in out.iter_mut() {
            // An empty sector (+inf) reads 1.0.
            *v = (*v * inv_max).clamp(0.0, 1.0);
        }
    }
}

/// The sector an angle (rad, relative to the heading) falls in, with the boundary rule above.
fn sector_of(angle_rad: f64, n: usize) -> usize {
    let w = TAU / n as f64;
    // Into [-pi, pi).
    let a = (angle_rad + PI).rem_euclid(TAU) - PI;
    let u = (a + PI) / w;
    let nearest = u.round();
    if (u - nearest).abs() * w <= BOUNDARY_TOL_RAD {
        let boundary = -PI + nearest * w;
        let k = nearest as usize;
        if k == 0 || k == n {
            0 // straight behind
        } else if boundary > BOUNDARY_TOL_RAD {
            k - 1 // left of the heading: the sector below the boundary is nearer
        } else {
            k // right of the heading, or on it
        }
    } else {
        (u.floor() as usize).min(n - 1)
    }
}
