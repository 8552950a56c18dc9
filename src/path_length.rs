//! Path lengths through the tank's free floor plane: the shortest way (m) from one point to
//! another for a footprint that keeps a clearance from every obstacle (the geodesic distance
//! that Habitat's PointNav reward measures progress along, Savva et al. 2019). It is for the
//! training-only approach shaping (`task.approach_geodesic`): measured in straight lines, the
//! progress towards a target behind a riser pays for driving into the riser; measured along the
//! free paths, it pays for going round it, with the clearance.
//!
//! How: the obstacles are inflated by the footprint's radius plus the clearance (the walls are
//! not: the tank is convex, so they never stand between two points). Where the straight segment
//! between the two points misses every inflated obstacle, the length is that segment's, exactly.
//! Otherwise it is read from a table of shortest paths between the nodes of a grid over the
//! tank (Dijkstra over 16 neighbours, each edge's segment checked against the inflated
//! obstacles; a node inside one takes the nearest free node's paths plus the step to it),
//! interpolated bilinearly over both points' cells: a path of the 16-neighbour grid is at most
//! about 3 % longer than the any-angle one. Points the free space does not connect get the
//! straight length. The table is built once per geometry and shared ([`PathLengths::shared`]).

use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::sync::{Arc, Mutex};

use rayon::prelude::*;

use crate::math::Vec2;
use crate::scene::{Obstacle, Scene};

/// The clearance (m) beyond the footprint that the paths keep unless a scene or run says
/// otherwise (`task.approach_geodesic_clearance_m`).
pub const DEFAULT_CLEARANCE_M: f32 = 0.15;
/// Grid spacing (m) unless the tank is large: then coarser, to hold the table's size.
const CELL_M: f32 = 0.25;
/// At most this many grid nodes (the table holds their square: 4,096 nodes are 64 MiB).
const MAX_NODES: usize = 4096;
/// The 16 grid moves: the 8 neighbours (the oracle's A* takes these) and the 8 knight's moves.
pub(crate) const GRID_MOVES: [(isize, isize); 16] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (1, -1),
    (-1, 1),
    (-1, -1),
    (2, 1),
    (2, -1),
    (-2, 1),
    (-2, -1),
    (1, 2),
    (1, -2),
    (-1, 2),
    (-1, -2),
];

/// Shortest free path lengths of one scene's floor plane for one inflation.
pub struct PathLengths {
    obstacles: Vec<Obstacle>,
    /// Footprint radius plus clearance (m): how far every obstacle is inflated.
    inflation_m: f32,
    x0_m: f32,
    y0_m: f32,
    cell_m: f32,
    nx: usize,
    ny: usize,
    /// `nodes x nodes`, row: from node; `f32::INFINITY` where the free space does not connect.
    table: Vec<f32>,
}

impl PathLengths {
    /// The table for `scene`'s obstacles inflated by `inflation_m`, built now.
    pub fn build(scene: &Scene, inflation_m: f32) -> PathLengths {
        let (sx, sy) = (2.0 * scene.tank.half_x_m(), 2.0 * scene.tank.half_y_m());
        let mut cell_m = CELL_M;
        while ((sx / cell_m).ceil() as usize + 1) * ((sy / cell_m).ceil() as usize + 1) > MAX_NODES
        {
            cell_m *= 1.25;
        }
        let nx = (sx / cell_m).ceil() as usize + 1;
        let ny = (sy / cell_m).ceil() as usize + 1;
        let mut paths = PathLengths {
            obstacles: scene.obstacles.clone(),
            inflation_m,
            x0_m: -scene.tank.half_x_m(),
            y0_m: -scene.tank.half_y_m(),
            cell_m: (sx / (nx - 1) as f32).max(sy / (ny - 1) as f32),
            nx,
            ny,
            table: Vec::new(),
        };
        paths.table = paths.shortest_paths();
        paths
    }

    /// The table for `scene` and `inflation_m`, built on first use and then shared by every
    /// env of the same geometry (a vector env's hundreds would otherwise build one each).
    pub fn shared(scene: &Scene, inflation_m: f32) -> Arc<PathLengths> {
        static BUILT: Mutex<Vec<(String, Arc<PathLengths>)>> = Mutex::new(Vec::new());
        let key = format!(
            "{:?}|{}|{}|{}",
            scene.obstacles,
            scene.tank.half_x_m(),
            scene.tank.half_y_m(),
            inflation_m
        );
        let mut built = BUILT
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        if let Some((_, paths)) = built.iter().find(|(k, _)| *k == key) {
            return paths.clone();
        }
        let paths = Arc::new(PathLengths::build(scene, inflation_m));
        // A handful of geometries per process; the oldest goes first past that.
        if built.len() >= 8 {
            built.remove(0);
        }
        built.push((key, paths.clone()));
        paths
    }

    /// The shortest free path's length (m) from `from` to `to`, both in the floor plane.
    pub fn length_m(&self, from: Vec2, to: Vec2) -> f32 {
        let straight = from.distance(to);
        if self.segment_is_free(from, to) {
            return straight;
        }
        let (a, b) = (self.corners(from), self.corners(to));
        let n = self.nx * self.ny;
        let mut length = 0.0;
        for &(i, wi) in &a {
            for &(j, wj) in &b {
                let d = self.table[i * n + j];
                if !d.is_finite() {
                    return straight;
                }
                length += wi * wj * d;
            }
        }
        length.max(straight)
    }

    fn node_m(&self, k: usize) -> Vec2 {
        Vec2::new(
            self.x0_m + (k % self.nx) as f32 * self.cell_m,
            self.y0_m + (k / self.nx) as f32 * self.cell_m,
        )
    }

    /// The four grid nodes around `p` with their bilinear weights (clamped into the grid).
    fn corners(&self, p: Vec2) -> [(usize, f32); 4] {
        let fx = ((p.x - self.x0_m) / self.cell_m).clamp(0.0, (self.nx - 1) as f32);
        let fy = ((p.y - self.y0_m) / self.cell_m).clamp(0.0, (self.ny - 1) as f32);
        let (ix, iy) = (
            (fx as usize).min(self.nx - 2),
            (fy as usize).min(self.ny - 2),
        );
        let (tx, ty) = (fx - ix as f32, fy - iy as f32);
        let k = iy * self.nx + ix;
        [
            (k, (1.0 - tx) * (1.0 - ty)),
            (k + 1, tx * (1.0 - ty)),
            (k + self.nx, (1.0 - tx) * ty),
            (k + self.nx + 1, tx * ty),
        ]
    }

    fn is_free(&self, p: Vec2) -> bool {
        self.obstacles
            .iter()
            .all(|o| o.signed_distance_m([p.x, p.y]) >= self.inflation_m)
    }

    /// Whether the segment from `a` to `b` stays out of every inflated obstacle. The signed
    /// distance to a convex shape is convex along a line, so its least value on the segment is
    /// found exactly for a cylinder and by ternary search for a box.
    fn segment_is_free(&self, a: Vec2, b: Vec2) -> bool {
        self.obstacles.iter().all(|o| {
            let c = o.center_m();
            let c = Vec2::new(c[0], c[1]);
            let ab = b - a;
            let len2 = ab.dot(ab);
            let t = if len2 > 0.0 {
                ((c - a).dot(ab) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let axis_m = (a + ab * t).distance(c);
            match o {
                Obstacle::Cylinder { radius_m, .. } => axis_m >= radius_m + self.inflation_m,
                Obstacle::Box { half_extents_m, .. } => {
                    let bound_m = half_extents_m[0].hypot(half_extents_m[1]);
                    if axis_m >= bound_m + self.inflation_m {
                        return true;
                    }
                    let sdf = |t: f32| {
                        let p = a + ab * t;
                        o.signed_distance_m([p.x, p.y])
                    };
                    let (mut lo, mut hi) = (0.0f32, 1.0f32);
                    for _ in 0..40 {
                        let (m1, m2) = (lo + (hi - lo) / 3.0, hi - (hi - lo) / 3.0);
                        if sdf(m1) < sdf(m2) {
                            hi = m2;
                        } else {
                            lo = m1;
                        }
                    }
                    sdf(0.5 * (lo + hi)).min(sdf(0.0)).min(sdf(1.0)) >= self.inflation_m
                }
            }
        })
    }

    /// All pairs' shortest paths over the grid (one Dijkstra per free node, in parallel).
    fn shortest_paths(&self) -> Vec<f32> {
        let n = self.nx * self.ny;
        let free: Vec<bool> = (0..n).map(|k| self.is_free(self.node_m(k))).collect();
        // Each free node's edges to free nodes whose segment is free: (node, length m).
        let edges: Vec<Vec<(usize, f32)>> = (0..n)
            .into_par_iter()
            .map(|k| {
                if !free[k] {
                    return Vec::new();
                }
                let (x, y) = ((k % self.nx) as isize, (k / self.nx) as isize);
                GRID_MOVES
                    .iter()
                    .filter_map(|&(dx, dy)| {
                        let (u, v) = (x + dx, y + dy);
                        if u < 0 || v < 0 || u >= self.nx as isize || v >= self.ny as isize {
                            return None;
                        }
                        let j = v as usize * self.nx + u as usize;
                        let (p, q) = (self.node_m(k), self.node_m(j));
                        (free[j] && self.segment_is_free(p, q)).then(|| (j, p.distance(q)))
                    })
                    .collect()
            })
            .collect();
        let mut table = vec![f32::INFINITY; n * n];
        table
            .par_chunks_mut(n)
            .enumerate()
            .filter(|(k, _)| free[*k])
            .for_each(|(k, row)| dijkstra(&edges, k, row));
        // A node inside an inflated obstacle takes its nearest free node's paths plus the step
        // to it (a vehicle or target there is measured from where the free space begins).
        let nearest_free: Vec<Option<(usize, f32)>> = (0..n)
            .map(|k| {
                if free[k] {
                    return Some((k, 0.0));
                }
                let p = self.node_m(k);
                (0..n)
                    .filter(|&j| free[j])
                    .map(|j| (j, p.distance(self.node_m(j))))
                    .min_by(|a, b| a.1.total_cmp(&b.1))
            })
            .collect();
        // Columns first (into free rows), then the blocked rows copy their free node's row.
        let blocked: Vec<(usize, usize, f32)> = (0..n)
            .filter(|&k| !free[k])
            .filter_map(|k| nearest_free[k].map(|(f, step_m)| (k, f, step_m)))
            .collect();
        for row in table.chunks_mut(n) {
            for &(k, f, step_m) in &blocked {
                row[k] = row[f] + step_m;
            }
        }
        for &(k, f, step_m) in &blocked {
            let source: Vec<f32> = table[f * n..(f + 1) * n].to_vec();
            for (d, s) in table[k * n..(k + 1) * n].iter_mut().zip(source) {
                *d = s + step_m;
            }
        }
        table
    }
}

/// Shortest path lengths from `source` over `edges` into `lengths` (infinite where unreached).
fn dijkstra(edges: &[Vec<(usize, f32)>], source: usize, lengths: &mut [f32]) {
    #[derive(PartialEq)]
    struct Open(f32, usize);
    impl Eq for Open {}
    impl Ord for Open {
        fn cmp(&self, other: &Self) -> Ordering {
            other.0.total_cmp(&self.0).then(self.1.cmp(&other.1))
        }
    }
    impl PartialOrd for Open {
        fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
            Some(self.cmp(other))
        }
    }
    lengths[source] = 0.0;
    let mut open = BinaryHeap::from([Open(0.0, source)]);
    while let Some(Open(d, k)) = open.pop() {
        if d > lengths[k] {
            continue;
        }
        for &(j, step_m) in &edges[k] {
            let next = d + step_m;
            if next < lengths[j] {
                lengths[j] = next;
                open.push(Open(next, j));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env2() -> Scene {
        Scene::builtin("env2").unwrap()
    }

    #[test]
    fn a_clear_segment_is_measured_straight_and_a_blocked_one_goes_round() {
        let paths = PathLengths::build(&env2(), 0.5);
        // Clear of every riser: the straight length, exactly.
        let (a, b) = (Vec2::new(-4.0, 0.0), Vec2::new(4.0, 0.5));
        assert_eq!(paths.length_m(a, b), a.distance(b));
        // Through the riser at (2.5, 2.5), inflated to 0.8 m: round it by two tangents and an
        // arc. From 2 m either side of its centre along the diagonal: each tangent is
        // sqrt(2^2 - 0.8^2), the arc 0.8 (pi - 2 acos(0.8 / 2)).
        let c = Vec2::new(2.5, 2.5);
        let u = Vec2::new(1.0, 1.0) * std::f32::consts::FRAC_1_SQRT_2;
        let (a, b) = (c - u * 2.0, c + u * 2.0);
        let r: f32 = 0.8;
        let exact =
            2.0 * (4.0 - r * r).sqrt() + r * (std::f32::consts::PI - 2.0 * (r / 2.0).acos());
        let measured = paths.length_m(a, b);
        assert!(measured > 4.0, "{measured}");
        assert!(
            (measured - exact).abs() < 0.04 * exact,
            "{measured} against {exact}"
        );
        // Symmetric, within the grid's interpolation.
        assert!((paths.length_m(b, a) - measured).abs() < 1e-3);
    }

    #[test]
    fn a_point_inside_an_inflated_riser_is_measured_from_its_edge() {
        let paths = PathLengths::build(&env2(), 0.5);
        let inside = Vec2::new(2.5, 2.0);
        let far = Vec2::new(2.5, 4.5);
        let d = paths.length_m(inside, far);
        assert!(d.is_finite() && d > inside.distance(far), "{d}");
        // No longer than out to the free space's edge and round from there.
        assert!(d < inside.distance(far) + 2.0, "{d}");
    }

    #[test]
    fn an_empty_tank_is_measured_straight_everywhere() {
        let scene = Scene::builtin("env1").unwrap();
        let paths = PathLengths::build(&scene, 0.5);
        for (a, b) in [((-4.9, -4.9), (4.9, 4.9)), ((0.1, 0.2), (0.3, -3.0))] {
            let (a, b) = (Vec2::new(a.0, a.1), Vec2::new(b.0, b.1));
            assert_eq!(paths.length_m(a, b), a.distance(b));
        }
    }
}
