//! Triangle lists built on the host: the static scene once, the moving parts every frame.
//!
//! Everything is a non-indexed triangle list of [`Vertex`]. Each triangle is wound
//! counter-clockwise as seen from the side its face normal points to, so back-face culling
//! keeps exactly the sides meant to be seen (the tank's walls face inwards only, which cuts
//! away the near walls when the camera is outside the tank).

use std::f32::consts::TAU;

use rapier3d::glamx::{Quat, Vec3};

use super::palette;
use super::{FrameState, MAX_TARGETS, MAX_TRAIL_POINTS};
use crate::scene::{Domain, Obstacle, Scene};

/// Linear RGBA in [0, 1]; alpha < 1 only on translucent surfaces.
pub(crate) type Rgba = [f32; 4];

/// One vertex: the twin of `VertexIn` in `shaders/render.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct Vertex {
    /// Scene frame (m).
    pub position_m: [f32; 3],
    /// Unit normal for the lighting (smooth on cylinder sides, flat elsewhere).
    pub normal: [f32; 3],
    pub color: Rgba,
}

/// Sides of a cylinder obstacle: enough for a round silhouette at 640 px across the tank.
const CYLINDER_SEGMENTS: usize = 48;
/// Width of the grid lines on the floor (m), drawn every metre as a depth cue.
const GRID_LINE_WIDTH_M: f32 = 0.04;
/// Height of the grid lines above the floor (m): enough to win the depth test at 60 m.
const GRID_LIFT_M: f32 = 0.003;
/// Width of the rim on top of the walls (m): the tank's outline in the top view, where the
/// walls themselves are seen edge-on.
const RIM_WIDTH_M: f32 = 0.15;
/// Target markers: half width and half height of the diamond (m), and of its pole.
const MARKER_HALF_WIDTH_M: f32 = 0.15;
const MARKER_HALF_HEIGHT_M: f32 = 0.22;
const POLE_HALF_WIDTH_M: f32 = 0.02;
/// The pursued target's marker is this much larger, inside a ring of these radii (m).
const PURSUED_SCALE: f32 = 1.4;
const PURSUED_RING_M: [f32; 2] = [0.30, 0.38];
const PURSUED_RING_LIFT_M: f32 = 0.01;
const RING_SEGMENTS: usize = 48;
/// Half width of the sensing-radius ring (m).
const SENSE_RING_HALF_WIDTH_M: f32 = 0.03;
/// The multirotor's hull across, as a fraction of the collision box (the rest is arms and
/// rotors).
pub const HULL_FRACTION: f32 = 0.4;
/// A rotor disc's radius as a fraction of the box's smaller half size.
const ROTOR_FRACTION: f32 = 0.36;
const ROTOR_SEGMENTS: usize = 20;
const ARM_HALF_WIDTH_M: f32 = 0.012;
const TRAIL_HALF_WIDTH_M: f32 = 0.02;
/// Each crossing of the water surface on the trail is a ring on the surface of these radii
/// (m), the latest one the larger; the latest [`MAX_CROSSING_RINGS`] are drawn.
const CROSSING_RING_M: [f32; 2] = [0.10, 0.15];
const LATEST_CROSSING_RING_M: [f32; 2] = [0.32, 0.42];
const MAX_CROSSING_RINGS: usize = 32;
const CROSSING_RING_LIFT_M: f32 = 0.01;
/// Arc segments of the sensor's coverage wedge, whatever its field of view.
const WEDGE_SEGMENTS: usize = 96;

/// Each wedge segment's radius (m): the nearest reading of the `scan`'s beams (angle from the
/// heading, rad; range, m) that fall in it, so the wedge covers only what the sensor saw (it
/// stops at walls and obstacles); `radius_m` for a segment no beam falls in, and for all of
/// them with no scan.
fn segment_radii(half_angle_rad: f32, radius_m: f32, scan: &[[f32; 2]]) -> [f32; WEDGE_SEGMENTS] {
    if scan.is_empty() {
        return [radius_m; WEDGE_SEGMENTS];
    }
    let mut radii = [f32::INFINITY; WEDGE_SEGMENTS];
    let width = 2.0 * half_angle_rad;
    for &[angle_rad, range_m] in scan {
        let u = (angle_rad + half_angle_rad) / width;
        // A NaN or out-of-view beam falls in no segment (`as` saturates; the range check drops
        // it).
        if !(0.0..=1.0).contains(&u) || !range_m.is_finite() {
            continue;
        }
        let s = ((u * WEDGE_SEGMENTS as f32) as usize).min(WEDGE_SEGMENTS - 1);
        radii[s] = radii[s].min(range_m.clamp(0.0, radius_m));
    }
    radii.map(|r| if r.is_finite() { r } else { radius_m })
}

/// A growing triangle list.
#[derive(Clone, Debug, Default)]
pub(crate) struct Mesh {
    pub vertices: Vec<Vertex>,
}

fn vertex(p: Vec3, n: Vec3, color: Rgba) -> Vertex {
    Vertex {
        position_m: p.to_array(),
        normal: n.to_array(),
        color,
    }
}

fn rgba(rgb: [f32; 3], alpha: f32) -> Rgba {
    [rgb[0], rgb[1], rgb[2], alpha]
}

impl Mesh {
    pub fn len(&self) -> usize {
        self.vertices.len()
    }

    pub fn clear(&mut self) {
        self.vertices.clear();
    }

    /// One triangle with per-vertex normals, wound so that `face` is its front.
    pub fn triangle(&mut self, p: [Vec3; 3], n: [Vec3; 3], face: Vec3, color: Rgba) {
        let ccw = (p[1] - p[0]).cross(p[2] - p[0]).dot(face) >= 0.0;
        let order = if ccw { [0, 1, 2] } else { [0, 2, 1] };
        for i in order {
            self.vertices.push(vertex(p[i], n[i], color));
        }
    }

    pub fn flat_triangle(&mut self, p: [Vec3; 3], n: Vec3, color: Rgba) {
        self.triangle(p, [n; 3], n, color);
    }

    /// A planar quad given by its corners in order around it (either direction).
    pub fn quad(&mut self, p: [Vec3; 4], n: [Vec3; 4], face: Vec3, color: Rgba) {
        self.triangle([p[0], p[1], p[2]], [n[0], n[1], n[2]], face, color);
        self.triangle([p[0], p[2], p[3]], [n[0], n[2], n[3]], face, color);
    }

    pub fn flat_quad(&mut self, p: [Vec3; 4], n: Vec3, color: Rgba) {
        self.quad(p, [n; 4], n, color);
    }

    /// A box turned by `rotation` about its centre; the face towards its own +x is `front`.
    pub fn cuboid(&mut self, center: Vec3, rotation: Quat, half: Vec3, body: Rgba, front: Rgba) {
        let axes = [rotation * Vec3::X, rotation * Vec3::Y, rotation * Vec3::Z];
        let h = half.to_array();
        for i in 0..3 {
            let (j, k) = ((i + 1) % 3, (i + 2) % 3);
            for sign in [1.0f32, -1.0] {
                let n = axes[i] * sign;
                let c = center + n * h[i];
                let (u, v) = (axes[j] * h[j], axes[k] * h[k]);
                let color = if i == 0 && sign > 0.0 { front } else { body };
                self.flat_quad([c + u + v, c - u + v, c - u - v, c + u - v], n, color);
            }
        }
    }

    /// A hybrid multirotor inside the collision box of half sizes `half` (body x forward):
    /// a hull of [`HULL_FRACTION`] of the box across and its full height, its front face in
    /// `front`, four arms on the diagonals, and four rotor discs whose tips reach the box's
    /// sides (0.5 m tip to tip for the shipped vehicle), seen from above and from below.
    pub fn multirotor(
        &mut self,
        center: Vec3,
        rotation: Quat,
        half: Vec3,
        hull: Rgba,
        front: Rgba,
    ) {
        let hull_half = Vec3::new(half.x * HULL_FRACTION, half.y * HULL_FRACTION, half.z);
        self.cuboid(center, rotation, hull_half, hull, front);
        let arm = rgba(palette::ARM_RGB, 1.0);
        let rotor = rgba(palette::ROTOR_RGB, 1.0);
        let rotor_radius = ROTOR_FRACTION * half.x.min(half.y);
        let (u, v, up) = (rotation * Vec3::X, rotation * Vec3::Y, rotation * Vec3::Z);
        for (sx, sy) in [(1.0f32, 1.0f32), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)] {
            let hub_body = Vec3::new(
                sx * (half.x - rotor_radius),
                sy * (half.y - rotor_radius),
                0.5 * half.z,
            );
            let hub = center + rotation * hub_body;
            let arm_len = Vec3::new(hub_body.x, hub_body.y, 0.0).length();
            let arm_rotation = rotation * Quat::from_rotation_z(hub_body.y.atan2(hub_body.x));
            self.cuboid(
                center + rotation * Vec3::new(0.5 * hub_body.x, 0.5 * hub_body.y, 0.0),
                arm_rotation,
                Vec3::new(0.5 * arm_len, ARM_HALF_WIDTH_M, ARM_HALF_WIDTH_M),
                arm,
                arm,
            );
            self.annulus(hub, u, v, [0.0, rotor_radius], ROTOR_SEGMENTS, rotor);
            self.annulus(
                hub - up * 1e-3,
                v,
                u,
                [0.0, rotor_radius],
                ROTOR_SEGMENTS,
                rotor,
            );
        }
    }

    /// A vertical cylinder from `z0_m` to `z1_m` with its top cap (it stands on something, so
    /// it needs no bottom), smooth-shaded sides.
    pub fn vertical_cylinder(
        &mut self,
        center_xy_m: [f32; 2],
        radius_m: f32,
        z_m: [f32; 2],
        segments: usize,
        color: Rgba,
    ) {
        let radial = |a: f32| Vec3::new(a.cos(), a.sin(), 0.0);
        let base = Vec3::new(center_xy_m[0], center_xy_m[1], 0.0);
        let at = |a: f32, z: f32| base + radial(a) * radius_m + Vec3::Z * z;
        let top = base + Vec3::Z * z_m[1];
        for s in 0..segments {
            let a0 = s as f32 * TAU / segments as f32;
            let a1 = (s + 1) as f32 * TAU / segments as f32;
            let (n0, n1) = (radial(a0), radial(a1));
            self.quad(
                [
                    at(a0, z_m[0]),
                    at(a1, z_m[0]),
                    at(a1, z_m[1]),
                    at(a0, z_m[1]),
                ],
                [n0, n1, n1, n0],
                radial(0.5 * (a0 + a1)),
                color,
            );
            self.flat_triangle([top, at(a0, z_m[1]), at(a1, z_m[1])], Vec3::Z, color);
        }
    }

    /// A flat ring in the plane spanned by the unit vectors `u` and `v` through `center`.
    pub fn annulus(
        &mut self,
        center: Vec3,
        u: Vec3,
        v: Vec3,
        radii_m: [f32; 2],
        segments: usize,
        color: Rgba,
    ) {
        let n = u.cross(v);
        let at = |a: f32, r: f32| center + (u * a.cos() + v * a.sin()) * r;
        for s in 0..segments {
            let a0 = s as f32 * TAU / segments as f32;
            let a1 = (s + 1) as f32 * TAU / segments as f32;
            self.flat_quad(
                [
                    at(a0, radii_m[0]),
                    at(a0, radii_m[1]),
                    at(a1, radii_m[1]),
                    at(a1, radii_m[0]),
                ],
                n,
                color,
            );
        }
    }

    /// A flat circular sector (fan) from `apex`, centred on the unit vector `forward`,
    /// spanning `half_angle_rad` to each side towards `left`, out to `radius_m`.
    pub fn sector(
        &mut self,
        apex: Vec3,
        forward: Vec3,
        left: Vec3,
        half_angle_rad: f32,
        radius_m: f32,
        scan: &[[f32; 2]],
        color: Rgba,
    ) {
        let n = forward.cross(left);
        // More than a full turn would draw the overlap twice (and blend it twice).
        let half = half_angle_rad.min(0.5 * TAU);
        let radii = segment_radii(half, radius_m, scan);
        for (s, r) in radii.iter().enumerate() {
            let at = |a: f32| apex + (forward * a.cos() + left * a.sin()) * *r;
            let a0 = -half + 2.0 * half * s as f32 / WEDGE_SEGMENTS as f32;
            let a1 = -half + 2.0 * half * (s + 1) as f32 / WEDGE_SEGMENTS as f32;
            if *r > 0.0 {
                self.flat_triangle([apex, at(a0), at(a1)], n, color);
            }
        }
    }

    /// A diamond (octahedron) with vertical axis, flat-shaded.
    pub fn diamond(&mut self, center: Vec3, half_width_m: f32, half_height_m: f32, color: Rgba) {
        let top = center + Vec3::Z * half_height_m;
        let bottom = center - Vec3::Z * half_height_m;
        let side = [Vec3::X, Vec3::Y, -Vec3::X, -Vec3::Y].map(|d| center + d * half_width_m);
        for i in 0..4 {
            let (a, b) = (side[i], side[(i + 1) % 4]);
            for tip in [top, bottom] {
                let n = (b - a).cross(tip - a).normalize_or_zero();
                // Outwards: away from the centre.
                let n = if n.dot((a + b + tip) / 3.0 - center) < 0.0 {
                    -n
                } else {
                    n
                };
                self.flat_triangle([a, b, tip], n, color);
            }
        }
    }
}

/// The static scene, built once: opaque surfaces (floor, grid, walls, obstacles), and the
/// translucent water surface (empty in air).
pub(crate) fn static_scene(scene: &Scene, domain: Domain) -> (Mesh, Mesh) {
    let mut opaque = Mesh::default();
    let (hx, hy, h) = (
        scene.tank.half_x_m(),
        scene.tank.half_y_m(),
        scene.tank.height_m,
    );
    let floor = rgba(palette::FLOOR_RGB, 1.0);
    opaque.flat_quad(
        [
            Vec3::new(-hx, -hy, 0.0),
            Vec3::new(hx, -hy, 0.0),
            Vec3::new(hx, hy, 0.0),
            Vec3::new(-hx, hy, 0.0),
        ],
        Vec3::Z,
        floor,
    );

    // Grid lines every metre, from the centre out, strictly inside the tank.
    let grid = rgba(palette::GRID_RGB, 1.0);
    let w = 0.5 * GRID_LINE_WIDTH_M;
    let z = GRID_LIFT_M;
    let mut k = -hx.floor();
    while k < hx {
        if k > -hx + w && k < hx - w {
            opaque.flat_quad(
                [
                    Vec3::new(k - w, -hy, z),
                    Vec3::new(k + w, -hy, z),
                    Vec3::new(k + w, hy, z),
                    Vec3::new(k - w, hy, z),
                ],
                Vec3::Z,
                grid,
            );
        }
        k += 1.0;
    }
    let mut k = -hy.floor();
    while k < hy {
        if k > -hy + w && k < hy - w {
            opaque.flat_quad(
                [
                    Vec3::new(-hx, k - w, z),
                    Vec3::new(hx, k - w, z),
                    Vec3::new(hx, k + w, z),
                    Vec3::new(-hx, k + w, z),
                ],
                Vec3::Z,
                grid,
            );
        }
        k += 1.0;
    }

    // Walls: inner faces only (see the module docs), each with a rim on top. The rims along
    // x run the full outer length, those along y only between them, so none overlap.
    let wall = rgba(palette::WALL_RGB, 1.0);
    let rim = rgba(palette::RIM_RGB, 1.0);
    let r = RIM_WIDTH_M;
    for sx in [-1.0f32, 1.0] {
        let x = sx * hx;
        opaque.flat_quad(
            [
                Vec3::new(x, -hy, 0.0),
                Vec3::new(x, hy, 0.0),
                Vec3::new(x, hy, h),
                Vec3::new(x, -hy, h),
            ],
            Vec3::new(-sx, 0.0, 0.0),
            wall,
        );
        let xo = sx * (hx + r);
        opaque.flat_quad(
            [
                Vec3::new(x, -hy - r, h),
                Vec3::new(xo, -hy - r, h),
                Vec3::new(xo, hy + r, h),
                Vec3::new(x, hy + r, h),
            ],
            Vec3::Z,
            rim,
        );
    }
    for sy in [-1.0f32, 1.0] {
        let y = sy * hy;
        opaque.flat_quad(
            [
                Vec3::new(-hx, y, 0.0),
                Vec3::new(hx, y, 0.0),
                Vec3::new(hx, y, h),
                Vec3::new(-hx, y, h),
            ],
            Vec3::new(0.0, -sy, 0.0),
            wall,
        );
        let yo = sy * (hy + r);
        opaque.flat_quad(
            [
                Vec3::new(-hx, y, h),
                Vec3::new(hx, y, h),
                Vec3::new(hx, yo, h),
                Vec3::new(-hx, yo, h),
            ],
            Vec3::Z,
            rim,
        );
    }

    let obstacle = rgba(palette::OBSTACLE_RGB, 1.0);
    for o in &scene.obstacles {
        let height = o.height_m(&scene.tank);
        match o {
            Obstacle::Cylinder {
                center_m, radius_m, ..
            } => opaque.vertical_cylinder(
                *center_m,
                *radius_m,
                [0.0, height],
                CYLINDER_SEGMENTS,
                obstacle,
            ),
            Obstacle::Box {
                center_m,
                half_extents_m,
                yaw_rad,
                ..
            } => opaque.cuboid(
                Vec3::new(center_m[0], center_m[1], 0.5 * height),
                Quat::from_rotation_z(*yaw_rad),
                Vec3::new(half_extents_m[0], half_extents_m[1], 0.5 * height),
                obstacle,
                obstacle,
            ),
        }
    }

    let mut water = Mesh::default();
    if let Some(z) = scene.water_surface_m(domain) {
        water.flat_quad(
            [
                Vec3::new(-hx, -hy, z),
                Vec3::new(hx, -hy, z),
                Vec3::new(hx, hy, z),
                Vec3::new(-hx, hy, z),
            ],
            Vec3::Z,
            palette::WATER_RGBA,
        );
    }
    (opaque, water)
}

/// The moving parts of one frame into `mesh` (cleared first): the opaque ones (vehicle,
/// targets) first, then the translucent ones (coverage wedge, sensing ring). Returns the
/// number of opaque vertices.
/// The frame's geometry; `surface_z_m` is the water surface's height, where the scene has one
/// in view (the crossing rings lie on it).
pub(crate) fn frame_geometry(
    frame: &FrameState,
    domain: Domain,
    surface_z_m: Option<f32>,
    mesh: &mut Mesh,
) -> usize {
    mesh.clear();
    let p = frame.vehicle_position;
    let rotation = frame.vehicle_rotation;
    mesh.multirotor(
        p,
        rotation,
        Vec3::from(frame.vehicle_half_extents_m),
        rgba(palette::VEHICLE_RGB, 1.0),
        rgba(palette::VEHICLE_FRONT_RGB, 1.0),
    );

    // Targets float at their own height (on 3-D paths) or the vehicle's, in the plane the
    // sensor sweeps, each on a pole down to the floor so that the chase view shows where it
    // stands.
    for (i, (xy, sigma)) in frame
        .targets_xy_m
        .iter()
        .zip(&frame.target_sigma)
        .enumerate()
        .take(MAX_TARGETS)
    {
        let marker_z = frame
            .targets_z_m
            .get(i)
            .copied()
            .unwrap_or(p.z)
            .max(MARKER_HALF_HEIGHT_M * PURSUED_SCALE);
        let c = Vec3::new(xy[0], xy[1], marker_z);
        let color = rgba(palette::sigma_rgb(*sigma), 1.0);
        let scale = if i == frame.pursued {
            PURSUED_SCALE
        } else {
            1.0
        };
        mesh.diamond(
            c,
            MARKER_HALF_WIDTH_M * scale,
            MARKER_HALF_HEIGHT_M * scale,
            color,
        );
        mesh.cuboid(
            Vec3::new(xy[0], xy[1], 0.5 * marker_z),
            Quat::IDENTITY,
            Vec3::new(POLE_HALF_WIDTH_M, POLE_HALF_WIDTH_M, 0.5 * marker_z),
            color,
            color,
        );
        if i == frame.pursued {
            // Just above the marker's equator, which is the wedge's plane: the opaque ring
            // must win the depth test over the translucent wedge everywhere. In a team's
            // frame it is vehicle 0's claim, in its colour.
            let ring = if frame.teammates.is_empty() {
                palette::PURSUED_RGB
            } else {
                palette::team_rgb(0)
            };
            mesh.annulus(
                c + Vec3::Z * PURSUED_RING_LIFT_M,
                Vec3::X,
                Vec3::Y,
                PURSUED_RING_M,
                RING_SEGMENTS,
                rgba(ring, 1.0),
            );
        }
        // Each teammate's claim: a ring in its colour, one ring width further out per
        // vehicle, so that two claims on one target both show.
        for (k, t) in frame.teammates.iter().enumerate() {
            if t.claimed == Some(i) {
                let out = (k + 1) as f32 * (PURSUED_RING_M[1] - PURSUED_RING_M[0]);
                mesh.annulus(
                    c + Vec3::Z * PURSUED_RING_LIFT_M,
                    Vec3::X,
                    Vec3::Y,
                    [PURSUED_RING_M[0] + out, PURSUED_RING_M[1] + out],
                    RING_SEGMENTS,
                    rgba(palette::team_rgb(k + 1), 1.0),
                );
            }
        }
    }
    // The other vehicles of a team, each in its colour with its trail.
    for (k, t) in frame.teammates.iter().enumerate() {
        let rgb = palette::team_rgb(k + 1);
        mesh.multirotor(
            t.position,
            t.rotation,
            Vec3::from(t.half_extents_m),
            rgba(rgb, 1.0),
            rgba(palette::VEHICLE_FRONT_RGB, 1.0),
        );
        for pair in t.trail_m.windows(2).take(MAX_TRAIL_POINTS) {
            let (a, b) = (Vec3::from(pair[0]), Vec3::from(pair[1]));
            let Some(dir) = Vec3::new(b.x - a.x, b.y - a.y, 0.0).try_normalize() else {
                continue;
            };
            let side = Vec3::new(-dir.y, dir.x, 0.0) * TRAIL_HALF_WIDTH_M;
            mesh.flat_quad(
                [a - side, b - side, b + side, a + side],
                Vec3::Z,
                rgba(rgb, 1.0),
            );
        }
    }
    // The trail: a flat ribbon facing up, one segment per pair of points, in the colour of
    // the medium at its start.
    for (k, pair) in frame.trail_m.windows(2).enumerate().take(MAX_TRAIL_POINTS) {
        let (a, b) = (Vec3::from(pair[0]), Vec3::from(pair[1]));
        let along = Vec3::new(b.x - a.x, b.y - a.y, 0.0);
        let Some(dir) = along.try_normalize() else {
            continue;
        };
        let side = Vec3::new(-dir.y, dir.x, 0.0) * TRAIL_HALF_WIDTH_M;
        let rgb = if frame.trail_under_water[k] {
            palette::TRAIL_WATER_RGB
        } else {
            palette::TRAIL_AIR_RGB
        };
        mesh.flat_quad(
            [a - side, b - side, b + side, a + side],
            Vec3::Z,
            rgba(rgb, 1.0),
        );
    }
    // Crossing events: where the trail changes medium it passed through the surface, at the
    // point between the two where it meets the surface (halfway without one in view).
    let points = frame.trail_m.len().min(MAX_TRAIL_POINTS);
    let crossings: Vec<usize> = (1..points)
        .filter(|&k| frame.trail_under_water[k] != frame.trail_under_water[k - 1])
        .collect();
    let latest = crossings.last().copied();
    for &k in crossings.iter().rev().take(MAX_CROSSING_RINGS) {
        let (a, b) = (
            Vec3::from(frame.trail_m[k - 1]),
            Vec3::from(frame.trail_m[k]),
        );
        let at = match surface_z_m {
            Some(z) if (b.z - a.z).abs() > 1e-6 => {
                let s = ((z - a.z) / (b.z - a.z)).clamp(0.0, 1.0);
                let p = a + (b - a) * s;
                Vec3::new(p.x, p.y, z + CROSSING_RING_LIFT_M)
            }
            _ => 0.5 * (a + b),
        };
        let radii = if Some(k) == latest {
            LATEST_CROSSING_RING_M
        } else {
            CROSSING_RING_M
        };
        mesh.annulus(
            at,
            Vec3::X,
            Vec3::Y,
            radii,
            RING_SEGMENTS,
            rgba(palette::CROSSING_RGB, 1.0),
        );
    }
    let opaque = mesh.len();

    if frame.sensor_range_m > 0.0 && frame.sensor_half_fov_rad > 0.0 {
        // The sensor's own plane: it turns (and tilts) with the body.
        mesh.sector(
            p,
            rotation * Vec3::X,
            rotation * Vec3::Y,
            frame.sensor_half_fov_rad,
            frame.sensor_range_m,
            &frame.sensor_scan,
            palette::wedge_rgba(domain),
        );
    }
    for t in &frame.teammates {
        if t.sensor_range_m > 0.0 && t.sensor_half_fov_rad > 0.0 {
            mesh.sector(
                t.position,
                t.rotation * Vec3::X,
                t.rotation * Vec3::Y,
                t.sensor_half_fov_rad,
                t.sensor_range_m,
                &t.sensor_scan,
                palette::wedge_rgba(domain),
            );
        }
    }
    if frame.sense_radius_m > 0.0 {
        // The sensing radius is a distance in the floor plane, so its ring stays level.
        let r = frame.sense_radius_m;
        let centres = std::iter::once(p).chain(frame.teammates.iter().map(|t| t.position));
        for c in centres {
            mesh.annulus(
                c,
                Vec3::X,
                Vec3::Y,
                [
                    (r - SENSE_RING_HALF_WIDTH_M).max(0.0),
                    r + SENSE_RING_HALF_WIDTH_M,
                ],
                RING_SEGMENTS,
                palette::SENSE_RING_RGBA,
            );
        }
    }
    opaque
}
