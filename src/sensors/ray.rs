//! Analytic ray casting against the tank, its floor and its obstacles.
//!
//! The solids are: the floor (everything below `z = 0`), the walls (everything outside the
//! tank's footprint up to the wall top; their inner faces and their top are what a ray can hit,
//! and they reach indefinitely far outwards), and the obstacles (vertical cylinders and yawed
//! vertical boxes from the floor to their height, sides and top caps). Free space is the rest:
//! the inside of the tank and everything above the wall top.
//!
//! A scene with a water level (`tank.water_level_m`) also has the water surface, the plane
//! `z = level`: it is not a solid, but no range sensor sees through it. A ray that reaches it
//! before any solid ends there and reads as no return (the maximum range): the LiDAR's
//! near-infrared light is reflected specularly away from, or absorbed by, the water (LiDARs
//! over water read dropouts), and the sonar's first returns count solid returns only (its image
//! shows the surface's echo: [`crate::sensors::sonar_image`]). A sensor outside its own
//! medium (a LiDAR under water, a sonar in air) sees nothing at all.
//!
//! The per-primitive tests below are written once, as small branch-free functions, and used by
//! both the scalar [`cast_ray`] and the chunked kernels the sensors use, so that both agree.

use rapier3d::glamx::{Mat3, Quat, Vec3};

use crate::scene::{Domain, Obstacle, Scene};

/// Rays per chunk in the batched kernels: a multiple of every SIMD width, small enough that a
/// chunk's directions and ranges stay in L1.
pub(crate) const LANES: usize = 64;

/// One chunk of directions or ranges.
pub(crate) type Lanes = [f32; LANES];

const INF: f32 = f32::INFINITY;

/// `min(a, b)` that keeps `a` when `b` is NaN; compiles to one `minps` lane-wise.
#[inline(always)]
fn fmin(a: f32, b: f32) -> f32 {
    if b < a { b } else { a }
}

/// The scene's primitives in structure-of-arrays form, built once per scene.
#[derive(Clone, Debug, PartialEq)]
pub struct RayScene {
    half_x_m: f32,
    half_y_m: f32,
    wall_top_m: f32,
    /// The water surface's height (m), in a scene with a water level.
    water_level_m: Option<f32>,
    cylinders: Cylinders,
    boxes: Boxes,
    /// Other vehicles' hulls (a team's), which move: set before each scan
    /// ([`RayScene::set_movers`]); none outside a team.
    movers: Movers,
}

/// Oriented boxes that move (other vehicles' hulls), in the scene frame.
#[derive(Clone, Debug, Default, PartialEq)]
struct Movers {
    center_m: Vec<Vec3>,
    /// Scene-to-box rotation.
    inverse_rotation: Vec<Quat>,
    half_m: Vec<Vec3>,
    /// Radius of the sphere around each box, for early outs.
    bound_radius_m: Vec<f32>,
}

/// Where a ray from `o` along `d` enters the box of half sizes `half` at `center` (rotated by
/// the inverse of `inverse_rotation`), +inf if it misses or starts inside (slab test).
#[inline(always)]
fn oriented_box_hit(center: Vec3, inverse_rotation: Quat, half: Vec3, o: Vec3, d: Vec3) -> f32 {
    let to_box = Mat3::from_quat(inverse_rotation);
    box_hit_local(to_box * (o - center), to_box * d, half)
}

/// [`oriented_box_hit`] in the box's frame: the origin `lo` and direction `ld` there.
#[inline(always)]
fn box_hit_local(lo: Vec3, ld: Vec3, half: Vec3) -> f32 {
    let (mut near, mut far) = (f32::NEG_INFINITY, INF);
    for (p, v, h) in [
        (lo.x, ld.x, half.x),
        (lo.y, ld.y, half.y),
        (lo.z, ld.z, half.z),
    ] {
        let (a, b) = ((-h - p) / v, (h - p) / v);
        // f32::min/max ignore a NaN (a ray along a face): that slab does not bound it.
        near = near.max(a.min(b));
        far = far.min(a.max(b));
    }
    if near > 0.0 && near <= far { near } else { INF }
}

/// Vertical cylinders standing on the floor.
#[derive(Clone, Debug, Default, PartialEq)]
struct Cylinders {
    cx_m: Vec<f32>,
    cy_m: Vec<f32>,
    radius_m: Vec<f32>,
    z_top_m: Vec<f32>,
}

/// Vertical boxes standing on the floor, rotated about Z.
#[derive(Clone, Debug, Default, PartialEq)]
struct Boxes {
    cx_m: Vec<f32>,
    cy_m: Vec<f32>,
    half_x_m: Vec<f32>,
    half_y_m: Vec<f32>,
    cos_yaw: Vec<f32>,
    sin_yaw: Vec<f32>,
    /// Radius of the circle around the outline, for early outs.
    bound_radius_m: Vec<f32>,
    z_top_m: Vec<f32>,
}

/// The surface [`RayScene::surface_at`] settled on.
enum Winner {
    /// Floor (0) or a wall face (1..=4: +x, -x, +y, -y).
    Tank(usize),
    CylinderSide(usize),
    BoxSide(Vec3),
    Cap,
}

/// What a ray hit, for the sonar's reflectivity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SurfaceKind {
    Floor,
    Wall,
    Obstacle,
    /// The water surface seen from below (only the sonar's image has its echo).
    WaterSurface,
}

/// Where a ray starts, which decides how the tank is tested.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum OriginClass {
    /// Inside the tank, `0 <= z <= wall top`, outside every obstacle.
    Tank,
    /// Above the wall top, outside every obstacle.
    Above,
    /// Inside (or on the surface of) a solid, or not finite.
    Solid,
}

impl RayScene {
    /// Collects the scene's primitives. Obstacles stand on the floor, from `z = 0` to
    /// [`Obstacle::height_m`].
    pub fn from_scene(scene: &Scene) -> Self {
        let tank = &scene.tank;
        let mut cylinders = Cylinders::default();
        let mut boxes = Boxes::default();
        for o in &scene.obstacles {
            let z_top_m = o.height_m(tank);
            match o {
                Obstacle::Cylinder {
                    center_m, radius_m, ..
                } => {
                    cylinders.cx_m.push(center_m[0]);
                    cylinders.cy_m.push(center_m[1]);
                    cylinders.radius_m.push(*radius_m);
                    cylinders.z_top_m.push(z_top_m);
                }
                Obstacle::Box {
                    center_m,
                    half_extents_m,
                    yaw_rad,
                    ..
                } => {
                    let (s, c) = yaw_rad.sin_cos();
                    boxes.cx_m.push(center_m[0]);
                    boxes.cy_m.push(center_m[1]);
                    boxes.half_x_m.push(half_extents_m[0]);
                    boxes.half_y_m.push(half_extents_m[1]);
                    boxes.cos_yaw.push(c);
                    boxes.sin_yaw.push(s);
                    boxes
                        .bound_radius_m
                        .push(half_extents_m[0].hypot(half_extents_m[1]));
                    boxes.z_top_m.push(z_top_m);
                }
            }
        }
        RayScene {
            half_x_m: tank.half_x_m(),
            half_y_m: tank.half_y_m(),
            wall_top_m: tank.height_m,
            water_level_m: tank.water_level_m,
            cylinders,
            boxes,
            movers: Movers::default(),
        }
    }

    /// Sets the moving boxes the next casts meet (other vehicles' hulls: centre, rotation,
    /// half sizes, m), replacing the last ones.
    pub fn set_movers(&mut self, boxes: impl IntoIterator<Item = (Vec3, Quat, [f32; 3])>) {
        let m = &mut self.movers;
        m.center_m.clear();
        m.inverse_rotation.clear();
        m.half_m.clear();
        m.bound_radius_m.clear();
        for (center, rotation, half) in boxes {
            let half = Vec3::from(half);
            m.center_m.push(center);
            m.inverse_rotation.push(rotation.inverse());
            m.half_m.push(half);
            m.bound_radius_m.push(half.length());
        }
    }

    /// Lowers each lane's `t` to its hit on a moving box, where nearer; the chunk skips a box
    /// none of its rays (within `cone`) can reach, as it does the obstacles.
    fn hit_movers(&self, o: Vec3, cone: &Cone, dx: &Lanes, dy: &Lanes, dz: &Lanes, t: &mut Lanes) {
        let m = &self.movers;
        for k in 0..m.center_m.len() {
            let (c, r) = (m.center_m[k], m.bound_radius_m[k]);
            // The box lies within the vertical column of its bounding sphere's radius.
            if !cone.may_hit_column(c.x - o.x, c.y - o.y, r, chunk_max(t)) {
                continue;
            }
            let to_box = Mat3::from_quat(m.inverse_rotation[k]);
            let lo = to_box * (o - c);
            for i in 0..LANES {
                let ld = to_box * Vec3::new(dx[i], dy[i], dz[i]);
                t[i] = fmin(t[i], box_hit_local(lo, ld, m.half_m[k]));
            }
        }
    }

    /// The water surface's height (m) in a scene with a water level (air above, water below).
    pub fn water_level_m(&self) -> Option<f32> {
        self.water_level_m
    }

    /// Whether a sensor that works in `medium` sees anything from `origin`: always, in a scene
    /// without a water level; otherwise a LiDAR (air) from at or above the surface and a sonar
    /// (water) from at or below it.
    pub fn sees_from(&self, origin: Vec3, medium: Domain) -> bool {
        match (self.water_level_m, medium) {
            (None, _) => true,
            (Some(level), Domain::Air) => !(origin.z < level),
            (Some(level), Domain::Water) => !(origin.z > level),
        }
    }

    /// Where a unit ray from `o` meets the water surface (m along the ray), or +inf when it
    /// does not (no water level, parallel to it, or leaving it).
    pub fn surface_crossing(&self, o: Vec3, d: Vec3) -> f32 {
        self.water_level_m
            .map_or(INF, |level| surface_crossing(level, o.z, d.z))
    }

    /// Half the tank's inner length along x (m).
    pub fn half_x_m(&self) -> f32 {
        self.half_x_m
    }

    /// Half the tank's inner length along y (m).
    pub fn half_y_m(&self) -> f32 {
        self.half_y_m
    }

    /// Height of the wall top above the floor (m).
    pub fn wall_top_m(&self) -> f32 {
        self.wall_top_m
    }

    /// Number of cylinders.
    pub fn cylinder_count(&self) -> usize {
        self.cylinders.cx_m.len()
    }

    /// Number of boxes.
    pub fn box_count(&self) -> usize {
        self.boxes.cx_m.len()
    }

    /// Cylinders as `[cx, cy, radius, z_top]` (m), in scene order; for packing into GPU buffers.
    pub(crate) fn cylinder_params(&self) -> impl Iterator<Item = [f32; 4]> + '_ {
        let c = &self.cylinders;
        (0..c.cx_m.len()).map(|i| [c.cx_m[i], c.cy_m[i], c.radius_m[i], c.z_top_m[i]])
    }

    /// Boxes as `[cx, cy, half_x, half_y, cos_yaw, sin_yaw, z_top]` (m), in scene order.
    pub(crate) fn box_params(&self) -> impl Iterator<Item = [f32; 7]> + '_ {
        let b = &self.boxes;
        (0..b.cx_m.len()).map(|i| {
            [
                b.cx_m[i],
                b.cy_m[i],
                b.half_x_m[i],
                b.half_y_m[i],
                b.cos_yaw[i],
                b.sin_yaw[i],
                b.z_top_m[i],
            ]
        })
    }

    /// The surface a hit point `p` lies on: the nearest of the floor, the four inner wall faces,
    /// and each obstacle's side and top cap, by distance from `p` to each surface (ties go to
    /// the earlier one in that order). Returns the outward unit normal (pointing into free
    /// space) and the surface's kind. Used by the sonar image for the incidence angle and the
    /// reflectivity; the GPU shader applies the same rule.
    pub fn surface_at(&self, p: Vec3) -> (Vec3, SurfaceKind) {
        // Distances only; the normal is built once, for the winner.
        let walls = [
            p.z.abs(),
            (self.half_x_m - p.x).abs(),
            (p.x + self.half_x_m).abs(),
            (self.half_y_m - p.y).abs(),
            (p.y + self.half_y_m).abs(),
        ];
        let mut best_d = walls[0];
        let mut best = Winner::Tank(0);
        for (k, d) in walls.iter().enumerate().skip(1) {
            if *d < best_d {
                best_d = *d;
                best = Winner::Tank(k);
            }
        }
        let c = &self.cylinders;
        for i in 0..c.cx_m.len() {
            let (dx, dy) = (p.x - c.cx_m[i], p.y - c.cy_m[i]);
            let r = c.radius_m[i];
            // Outside the cylinder's bounding square by more than the best distance so far,
            // it cannot win: skip the square root.
            if dx.abs() - r > best_d || dy.abs() - r > best_d {
                continue;
            }
            let rho = (dx * dx + dy * dy).sqrt();
            if (rho - r).abs() < best_d {
                best_d = (rho - r).abs();
                best = Winner::CylinderSide(i);
            }
            if rho <= r && (p.z - c.z_top_m[i]).abs() < best_d {
                best_d = (p.z - c.z_top_m[i]).abs();
                best = Winner::Cap;
            }
        }
        let b = &self.boxes;
        for i in 0..b.cx_m.len() {
            let (lx, ly) = b.to_local(i, p.x, p.y);
            let (hx, hy) = (b.half_x_m[i], b.half_y_m[i]);
            let (cos, sin) = (b.cos_yaw[i], b.sin_yaw[i]);
            if ly.abs() <= hy && (lx.abs() - hx).abs() < best_d {
                best_d = (lx.abs() - hx).abs();
                best = Winner::BoxSide(Vec3::new(cos, sin, 0.0) * lx.signum());
            }
            if lx.abs() <= hx {
                if (ly.abs() - hy).abs() < best_d {
                    best_d = (ly.abs() - hy).abs();
                    best = Winner::BoxSide(Vec3::new(-sin, cos, 0.0) * ly.signum());
                }
                if ly.abs() <= hy && (p.z - b.z_top_m[i]).abs() < best_d {
                    best_d = (p.z - b.z_top_m[i]).abs();
                    best = Winner::Cap;
                }
            }
        }
        // A team's other hulls: each face, where the point lies within its other two extents;
        // its outward normal is the box's axis in the scene frame (a row of the scene-to-box
        // rotation).
        let m = &self.movers;
        for i in 0..m.center_m.len() {
            let to_box = Mat3::from_quat(m.inverse_rotation[i]);
            let l = to_box * (p - m.center_m[i]);
            let h = m.half_m[i];
            let (ax, ay, az) = (l.x.abs(), l.y.abs(), l.z.abs());
            let row = |k: usize| Vec3::new(to_box.x_axis[k], to_box.y_axis[k], to_box.z_axis[k]);
            if ay <= h.y && az <= h.z && (ax - h.x).abs() < best_d {
                best_d = (ax - h.x).abs();
                best = Winner::BoxSide(row(0) * l.x.signum());
            }
            if ax <= h.x && az <= h.z && (ay - h.y).abs() < best_d {
                best_d = (ay - h.y).abs();
                best = Winner::BoxSide(row(1) * l.y.signum());
            }
            if ax <= h.x && ay <= h.y && (az - h.z).abs() < best_d {
                best_d = (az - h.z).abs();
                best = Winner::BoxSide(row(2) * l.z.signum());
            }
        }
        match best {
            Winner::Tank(0) => (Vec3::Z, SurfaceKind::Floor),
            Winner::Tank(1) => (-Vec3::X, SurfaceKind::Wall),
            Winner::Tank(2) => (Vec3::X, SurfaceKind::Wall),
            Winner::Tank(3) => (-Vec3::Y, SurfaceKind::Wall),
            Winner::Tank(_) => (Vec3::Y, SurfaceKind::Wall),
            Winner::CylinderSide(i) => {
                let (dx, dy) = (p.x - c.cx_m[i], p.y - c.cy_m[i]);
                let rho = (dx * dx + dy * dy).sqrt();
                let n = if rho > 0.0 {
                    Vec3::new(dx / rho, dy / rho, 0.0)
                } else {
                    Vec3::X
                };
                (n, SurfaceKind::Obstacle)
            }
            Winner::BoxSide(n) => (n, SurfaceKind::Obstacle),
            Winner::Cap => (Vec3::Z, SurfaceKind::Obstacle),
        }
    }

    /// Whether `p` (m, scene frame) is in free space: inside the tank or above the wall top,
    /// and not inside or on the surface of an obstacle.
    pub fn is_free(&self, p: Vec3) -> bool {
        self.classify(p) != OriginClass::Solid
    }

    pub(crate) fn classify(&self, o: Vec3) -> OriginClass {
        if !o.is_finite() {
            return OriginClass::Solid;
        }
        let class = if o.z > self.wall_top_m {
            OriginClass::Above
        } else if o.z >= 0.0 && o.x.abs() <= self.half_x_m && o.y.abs() <= self.half_y_m {
            OriginClass::Tank
        } else {
            return OriginClass::Solid;
        };
        let c = &self.cylinders;
        for i in 0..c.cx_m.len() {
            let (dx, dy) = (o.x - c.cx_m[i], o.y - c.cy_m[i]);
            if o.z <= c.z_top_m[i] && dx * dx + dy * dy <= c.radius_m[i] * c.radius_m[i] {
                return OriginClass::Solid;
            }
        }
        let b = &self.boxes;
        for i in 0..b.cx_m.len() {
            let (lx, ly) = b.to_local(i, o.x, o.y);
            if o.z <= b.z_top_m[i] && lx.abs() <= b.half_x_m[i] && ly.abs() <= b.half_y_m[i] {
                return OriginClass::Solid;
            }
        }
        class
    }

    /// Walls and floor for a ray from anywhere in free space.
    fn tank_hit(&self, o: Vec3, d: Vec3) -> f32 {
        if o.z > self.wall_top_m {
            // Above the open top: the ray reaches the tank only by coming down through the
            // plane of the wall top; outside the footprint it lands on top of a wall.
            if d.z.is_nan() || d.z >= 0.0 {
                return INF;
            }
            let t0 = (self.wall_top_m - o.z) / d.z;
            let (px, py) = (o.x + t0 * d.x, o.y + t0 * d.y);
            if !(px.abs() <= self.half_x_m && py.abs() <= self.half_y_m) {
                return t0;
            }
        }
        // The ray is (now) inside the footprint, so the first wall plane it reaches in its
        // direction of travel is where it leaves the footprint.
        walls_floor(
            self.half_x_m,
            self.half_y_m,
            self.wall_top_m,
            o,
            d.x,
            d.y,
            d.z,
        )
    }

    /// Casts one chunk of level rays (`dz = 0`, unit horizontal directions, all within
    /// `cone`) from `o`, which must be [`OriginClass::Tank`]. Writes `min(max, hit)` per lane
    /// into `t`.
    pub(crate) fn cast_chunk_level(
        &self,
        o: Vec3,
        cone: &Cone,
        dx: &Lanes,
        dy: &Lanes,
        max_range_m: f32,
        t: &mut Lanes,
    ) {
        let (hx, hy) = (self.half_x_m, self.half_y_m);
        for i in 0..LANES {
            // Level rays never meet the floor, and stay below the wall top.
            let tx = (hx.copysign(dx[i]) - o.x) / dx[i];
            let ty = (hy.copysign(dy[i]) - o.y) / dy[i];
            t[i] = fmin(fmin(max_range_m, tx), ty);
        }
        let mut reach = chunk_max(t);

        let c = &self.cylinders;
        for k in 0..c.cx_m.len() {
            if o.z > c.z_top_m[k] {
                continue; // a level ray passes over it
            }
            let (ocx, ocy, r) = (c.cx_m[k] - o.x, c.cy_m[k] - o.y, c.radius_m[k]);
            if !cone.may_hit_column(ocx, ocy, r, reach) {
                continue;
            }
            let r2 = r * r;
            for i in 0..LANES {
                t[i] = fmin(t[i], cylinder_side_level(ocx, ocy, r2, dx[i], dy[i]));
            }
            reach = chunk_max(t);
        }

        let b = &self.boxes;
        for k in 0..b.cx_m.len() {
            let (ocx, ocy) = (b.cx_m[k] - o.x, b.cy_m[k] - o.y);
            if o.z > b.z_top_m[k] || !cone.may_hit_column(ocx, ocy, b.bound_radius_m[k], reach) {
                continue;
            }
            let (lox, loy) = b.to_local(k, o.x, o.y);
            let bx = b.prim(k, lox, loy);
            for i in 0..LANES {
                t[i] = fmin(t[i], box_side(&bx, o.z, dx[i], dy[i], 0.0));
            }
            reach = chunk_max(t);
        }
        if !self.movers.center_m.is_empty() {
            self.hit_movers(o, cone, dx, dy, &[0.0; LANES], t);
        }
    }

    /// Casts one chunk of unit rays in any direction (all within `cone`) from `o`, which must
    /// be [`OriginClass::Tank`]. Writes `min(max, hit)` per lane into `t`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn cast_chunk(
        &self,
        o: Vec3,
        cone: &Cone,
        dx: &Lanes,
        dy: &Lanes,
        dz: &Lanes,
        max_range_m: f32,
        t: &mut Lanes,
    ) {
        let (hx, hy, top) = (self.half_x_m, self.half_y_m, self.wall_top_m);
        for i in 0..LANES {
            t[i] = fmin(
                max_range_m,
                walls_floor(hx, hy, top, o, dx[i], dy[i], dz[i]),
            );
        }
        let mut reach = chunk_max(t);
        // 1 / |d_xy|^2, shared by every cylinder test; computed for the first cylinder the
        // chunk cannot rule out.
        let mut inv_a = [0.0f32; LANES];
        let mut have_inv_a = false;

        let c = &self.cylinders;
        for k in 0..c.cx_m.len() {
            let (ocx, ocy, r) = (c.cx_m[k] - o.x, c.cy_m[k] - o.y, c.radius_m[k]);
            if !cone.may_hit_column(ocx, ocy, r, reach) {
                continue;
            }
            if !have_inv_a {
                for i in 0..LANES {
                    inv_a[i] = 1.0 / (dx[i] * dx[i] + dy[i] * dy[i]);
                }
                have_inv_a = true;
            }
            let cyl = CylPrim {
                ocx,
                ocy,
                r2: r * r,
                z_top: c.z_top_m[k],
            };
            if o.z <= cyl.z_top {
                // From below the top a ray can only meet the side.
                for i in 0..LANES {
                    let s = cylinder_side(&cyl, o.z, dx[i], dy[i], dz[i], inv_a[i]);
                    t[i] = fmin(t[i], s);
                }
            } else {
                for i in 0..LANES {
                    let s = cylinder_side(&cyl, o.z, dx[i], dy[i], dz[i], inv_a[i]);
                    let cap = cylinder_cap(&cyl, o.z, dx[i], dy[i], dz[i]);
                    t[i] = fmin(fmin(t[i], s), cap);
                }
            }
            reach = chunk_max(t);
        }

        let b = &self.boxes;
        for k in 0..b.cx_m.len() {
            let (ocx, ocy) = (b.cx_m[k] - o.x, b.cy_m[k] - o.y);
            if !cone.may_hit_column(ocx, ocy, b.bound_radius_m[k], reach) {
                continue;
            }
            let (lox, loy) = b.to_local(k, o.x, o.y);
            let bx = b.prim(k, lox, loy);
            if o.z <= bx.z_top {
                for i in 0..LANES {
                    t[i] = fmin(t[i], box_side(&bx, o.z, dx[i], dy[i], dz[i]));
                }
            } else {
                for i in 0..LANES {
                    let s = box_side(&bx, o.z, dx[i], dy[i], dz[i]);
                    let cap = box_cap(&bx, o.z, dx[i], dy[i], dz[i]);
                    t[i] = fmin(fmin(t[i], s), cap);
                }
            }
            reach = chunk_max(t);
        }
        if !self.movers.center_m.is_empty() {
            self.hit_movers(o, cone, dx, dy, dz, t);
        }

        if let Some(level) = self.water_level_m {
            for i in 0..LANES {
                t[i] = end_at_surface(t[i], surface_crossing(level, o.z, dz[i]), max_range_m);
            }
        }
    }
}

/// Where a ray from height `oz` (m) with vertical component `dz` meets the plane
/// `z = level` ahead of its origin, +inf otherwise (also from exactly on it).
#[inline(always)]
fn surface_crossing(level: f32, oz: f32, dz: f32) -> f32 {
    let t = (level - oz) / dz;
    if t > 0.0 { t } else { INF }
}

/// A ray's reading when the water surface is `t_surface` along it: its solid hit `t` if nearer,
/// otherwise no return (`max_range_m`).
#[inline(always)]
fn end_at_surface(t: f32, t_surface: f32, max_range_m: f32) -> f32 {
    if t_surface < t { max_range_m } else { t }
}

/// A cone that holds every direction of a chunk: unit `axis` (scene frame) and the sine of
/// the half-angle. Lets a chunk skip the obstacles none of its rays can point at.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Cone {
    pub axis: Vec3,
    /// `sin(half angle)`, or [`Cone::ANY`] when the half-angle exceeds 90 deg.
    pub sin_half: f32,
}

impl Cone {
    /// A `sin_half` that makes every test pass (no culling).
    pub const ANY: f32 = 2.0;

    /// Whether a ray in the cone, from the origin, could meet the vertical column of radius
    /// `r` around the floor-plane offset `(vx, vy)` (column centre minus origin, m) within
    /// `reach` (m). Conservative: `true` when unsure.
    ///
    /// A ray meets the column only if its direction's floor-plane azimuth is within
    /// `alpha = asin(r / l)` of the offset's (`l = |v|`), i.e. the direction lies in the
    /// vertical wedge between two half-spaces through the Z axis, with inward normals at
    /// `+-(90 deg - alpha)` from `v`; the wedge also lies in the half-space `v . p >= 0`. A cone
    /// reaches a half-space `{n . p >= 0}` only if `n . axis >= -sin(half angle)`; failing any
    /// of the three rules the column out. Scaled by `l^2` so that one square root does.
    #[inline]
    pub(crate) fn may_hit_column(&self, vx: f32, vy: f32, r: f32, reach: f32) -> bool {
        let l2 = vx * vx + vy * vy;
        let r2 = r * r;
        if l2 <= r2 {
            return true; // the origin is over the column (above its top): any azimuth
        }
        // |d_xy| <= 1, so a hit at t is at most t away in the floor plane: the column is out
        // of reach when l - r > reach.
        if l2 > (reach + r) * (reach + r) {
            return false;
        }
        // A little slack for rounding: culling must never drop a real hit.
        let s = self.sin_half + 1e-4;
        let (ax, ay) = (self.axis.x, self.axis.y);
        // l (u . a) and l (u x a).
        let p = vx * ax + vy * ay;
        let q = vx * ay - vy * ax;
        if p < 0.0 && p * p > s * s * l2 {
            return false; // entirely behind
        }
        // l^2 (n . a) for the two edges: r p -+ sqrt(l^2 - r^2) q.
        let (rp, wq) = (r * p, (l2 - r2).sqrt() * q);
        let limit = -s * l2;
        rp - wq >= limit && rp + wq >= limit
    }
}

impl Boxes {
    /// A floor-plane point in box `k`'s own frame, relative to its centre.
    #[inline(always)]
    fn to_local(&self, k: usize, x: f32, y: f32) -> (f32, f32) {
        let (dx, dy) = (x - self.cx_m[k], y - self.cy_m[k]);
        let (c, s) = (self.cos_yaw[k], self.sin_yaw[k]);
        (c * dx + s * dy, c * dy - s * dx)
    }

    fn prim(&self, k: usize, lox: f32, loy: f32) -> BoxPrim {
        BoxPrim {
            lox,
            loy,
            c: self.cos_yaw[k],
            s: self.sin_yaw[k],
            hx: self.half_x_m[k],
            hy: self.half_y_m[k],
            z_top: self.z_top_m[k],
        }
    }
}

/// A cylinder as seen from one ray origin.
struct CylPrim {
    /// Centre minus origin, floor plane (m).
    ocx: f32,
    ocy: f32,
    /// Radius squared (m^2).
    r2: f32,
    z_top: f32,
}

/// A box as seen from one ray origin, in the box's own frame.
struct BoxPrim {
    /// Origin minus centre, rotated into the box frame (m).
    lox: f32,
    loy: f32,
    c: f32,
    s: f32,
    hx: f32,
    hy: f32,
    z_top: f32,
}

/// The largest lane of a chunk (for early outs); eight running maxima so that the loop
/// vectorises instead of forming one long dependency chain.
#[inline(always)]
fn chunk_max(t: &Lanes) -> f32 {
    let mut m = [0.0f32; 8];
    for group in t.chunks_exact(8) {
        for (m, &v) in m.iter_mut().zip(group) {
            *m = if v > *m { v } else { *m };
        }
    }
    m.iter().fold(0.0, |a, &v| if v > a { v } else { a })
}

/// First wall or floor hit for a ray inside the tank's footprint (or entering it from above).
/// The wall a ray leaves through is the one its direction points at on each axis:
/// `(+-half - o) / d` with the sign of `d` (a zero component gives +inf, which `fmin` drops).
/// A wall hit above the wall top means the ray left through the open top.
#[inline(always)]
fn walls_floor(hx: f32, hy: f32, top: f32, o: Vec3, dx: f32, dy: f32, dz: f32) -> f32 {
    let tx = (hx.copysign(dx) - o.x) / dx;
    let ty = (hy.copysign(dy) - o.y) / dy;
    let tw = fmin(fmin(INF, tx), ty);
    let tw = if o.z + tw * dz <= top { tw } else { INF };
    let tf = if dz < 0.0 { -o.z / dz } else { INF };
    fmin(tw, tf)
}

/// Side of a vertical cylinder, any direction (`inv_a = 1 / (dx^2 + dy^2)`). Closest-approach
/// form: `t_c` is the parameter of the ray's closest approach to the axis in the floor plane,
/// `h^2` the squared distance there, and the entry is half a chord `sqrt((r^2 - h^2) / a)`
/// before `t_c`. Unlike `b^2 - a c`, nothing here cancels catastrophically on grazing rays.
/// The origin must be outside the cylinder, so an entry behind it means no hit.
#[inline(always)]
fn cylinder_side(c: &CylPrim, oz: f32, dx: f32, dy: f32, dz: f32, inv_a: f32) -> f32 {
    let tc = (c.ocx * dx + c.ocy * dy) * inv_a;
    let px = tc * dx - c.ocx;
    let py = tc * dy - c.ocy;
    let disc = c.r2 - (px * px + py * py);
    let t = tc - (disc * inv_a).sqrt();
    let z = oz + t * dz;
    if disc >= 0.0 && t >= 0.0 && z >= 0.0 && z <= c.z_top {
        t
    } else {
        INF
    }
}

/// [`cylinder_side`] for a level unit ray from a height within the cylinder (`a = 1`).
#[inline(always)]
fn cylinder_side_level(ocx: f32, ocy: f32, r2: f32, dx: f32, dy: f32) -> f32 {
    let tc = ocx * dx + ocy * dy;
    let px = tc * dx - ocx;
    let py = tc * dy - ocy;
    let disc = r2 - (px * px + py * py);
    let t = tc - disc.sqrt();
    if disc >= 0.0 && t >= 0.0 { t } else { INF }
}

/// Top cap of a cylinder, for an origin above it.
#[inline(always)]
fn cylinder_cap(c: &CylPrim, oz: f32, dx: f32, dy: f32, dz: f32) -> f32 {
    let t = (c.z_top - oz) / dz;
    let px = t * dx - c.ocx;
    let py = t * dy - c.ocy;
    if dz < 0.0 && px * px + py * py <= c.r2 {
        t
    } else {
        INF
    }
}

/// Side of a yawed vertical box: the slab test in the box's frame (a zero direction
/// component gives +-inf slab bounds, or NaN on a face's plane, which `min`/`max` drop).
#[inline(always)]
fn box_side(b: &BoxPrim, oz: f32, dx: f32, dy: f32, dz: f32) -> f32 {
    let ldx = b.c * dx + b.s * dy;
    let ldy = b.c * dy - b.s * dx;
    let (ix, iy) = (1.0 / ldx, 1.0 / ldy);
    let tx1 = (-b.hx - b.lox) * ix;
    let tx2 = (b.hx - b.lox) * ix;
    let ty1 = (-b.hy - b.loy) * iy;
    let ty2 = (b.hy - b.loy) * iy;
    let t_near = tx1.min(tx2).max(ty1.min(ty2));
    let t_far = tx1.max(tx2).min(ty1.max(ty2));
    let z = oz + t_near * dz;
    if t_near <= t_far && t_near >= 0.0 && z >= 0.0 && z <= b.z_top {
        t_near
    } else {
        INF
    }
}

/// Top cap of a box, for an origin above it.
#[inline(always)]
fn box_cap(b: &BoxPrim, oz: f32, dx: f32, dy: f32, dz: f32) -> f32 {
    let t = (b.z_top - oz) / dz;
    let lx = b.lox + t * (b.c * dx + b.s * dy);
    let ly = b.loy + t * (b.c * dy - b.s * dx);
    if dz < 0.0 && lx.abs() <= b.hx && ly.abs() <= b.hy {
        t
    } else {
        INF
    }
}

/// Distance (m) along a ray to the first solid it meets: a wall's inner face (below the wall
/// top) or top, the floor, an obstacle's side or top cap, or another vehicle's hull (a team's,
/// [`RayScene::set_movers`]).
///
/// * In a scene with a water level, a ray that reaches the water surface before any solid
///   reads `max_range_m` (no return; see the module docs).
/// * `dir_unit` must be a unit vector (the result is the ray parameter otherwise).
/// * No hit within `max_range_m` returns exactly `max_range_m`; the result is never NaN, and
///   finite whenever `max_range_m` is. A `max_range_m` that is not positive (or NaN) gives 0.
/// * An origin inside or on the surface of a solid (below the floor, inside a wall, inside an
///   obstacle) returns 0.0, as does a non-finite origin. An origin above the wall top is free
///   space: its ray may come down into the tank or land on a wall's top.
pub fn cast_ray(scene: &RayScene, origin: Vec3, dir_unit: Vec3, max_range_m: f32) -> f32 {
    if max_range_m.is_nan() || max_range_m <= 0.0 {
        return 0.0;
    }
    if scene.classify(origin) == OriginClass::Solid {
        return 0.0;
    }
    let (o, d) = (origin, dir_unit);
    let mut best = fmin(max_range_m, scene.tank_hit(o, d));
    let a = d.x * d.x + d.y * d.y;
    let inv_a = 1.0 / a;
    // A hit at t lies t * |d_xy| from the origin in the floor plane: primitives further than
    // that from the origin cannot beat `best`.
    let len_xy = a.sqrt();

    let c = &scene.cylinders;
    for k in 0..c.cx_m.len() {
        let (ocx, ocy, r) = (c.cx_m[k] - o.x, c.cy_m[k] - o.y, c.radius_m[k]);
        let z_top = c.z_top_m[k];
        if (ocx * ocx + ocy * ocy).sqrt() - r > best * len_xy || (o.z > z_top && d.z >= 0.0) {
            continue;
        }
        let cyl = CylPrim {
            ocx,
            ocy,
            r2: r * r,
            z_top,
        };
        best = fmin(best, cylinder_side(&cyl, o.z, d.x, d.y, d.z, inv_a));
        if o.z > z_top {
            best = fmin(best, cylinder_cap(&cyl, o.z, d.x, d.y, d.z));
        }
    }

    let b = &scene.boxes;
    for k in 0..b.cx_m.len() {
        let (lox, loy) = b.to_local(k, o.x, o.y);
        let bx = b.prim(k, lox, loy);
        if (lox * lox + loy * loy).sqrt() - b.bound_radius_m[k] > best * len_xy
            || (o.z > bx.z_top && d.z >= 0.0)
        {
            continue;
        }
        best = fmin(best, box_side(&bx, o.z, d.x, d.y, d.z));
        if o.z > bx.z_top {
            best = fmin(best, box_cap(&bx, o.z, d.x, d.y, d.z));
        }
    }
    let m = &scene.movers;
    for k in 0..m.center_m.len() {
        let hit = oriented_box_hit(m.center_m[k], m.inverse_rotation[k], m.half_m[k], o, d);
        best = fmin(best, hit);
    }
    match scene.water_level_m {
        Some(level) => end_at_surface(best, surface_crossing(level, o.z, d.z), max_range_m),
        None => best,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A point on a moving box's face (a team's other hull) gets that face's outward normal,
    /// turned with the box, and the obstacles' kind.
    #[test]
    fn surface_at_knows_the_moving_boxes_faces() {
        let mut scene = RayScene::from_scene(&Scene::builtin("env1").unwrap());
        let rotation = Quat::from_rotation_z(0.7);
        let center = Vec3::new(1.0, -0.5, 1.5);
        scene.set_movers([(center, rotation, [0.3, 0.2, 0.1])]);
        for (local, normal) in [
            (Vec3::new(0.3, 0.05, 0.02), Vec3::X),
            (Vec3::new(-0.1, -0.2, 0.0), -Vec3::Y),
            (Vec3::new(0.1, 0.05, 0.1), Vec3::Z),
        ] {
            let (n, kind) = scene.surface_at(center + rotation * local);
            assert_eq!(kind, SurfaceKind::Obstacle);
            assert!((n - rotation * normal).length() < 1e-5, "{n} for {normal}");
        }
    }
}
