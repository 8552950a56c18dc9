// Shared by every range-sensor kernel: the bindings, the scene's primitives, the analytic ray
// tests, `surface_at` and the counter-based hash noise. WGSL has no #include: the Rust side
// (src/sensors/gpu.rs) compiles `common.wgsl` + one sensor file as one module.
//
// Each function mirrors its CPU reference in src/sensors/ray.rs and src/sensors/noise.rs
// (same formulas, same order of operations, same rules); keep them in step.
//
// No infinities or NaNs are ever made here (WGSL lets implementations assume there are none):
// `BIG` stands for "no hit", divisions by a direction component that may be zero are guarded,
// and square roots only see non-negative arguments.

const BIG: f32 = 3.0e38;

const CLASS_TANK: u32 = 0u;
const CLASS_ABOVE: u32 = 1u;
const CLASS_SOLID: u32 = 2u;

const KIND_FLOOR: u32 = 0u;
const KIND_WALL: u32 = 1u;
const KIND_OBSTACLE: u32 = 2u;
const KIND_WATER_SURFACE: u32 = 3u;

// Stream ids of the noise draws (src/sensors/noise.rs).
const STREAM_LIDAR_RANGE_A: u32 = 1u;
const STREAM_LIDAR_RANGE_B: u32 = 2u;
const STREAM_LIDAR_DROPOUT: u32 = 3u;
const STREAM_SONAR_SPECKLE: u32 = 4u;
const STREAM_SONAR_FLOOR: u32 = 5u;

// Params.flags bits.
const FLAG_LIDAR_NOISE: u32 = 1u;
const FLAG_SPECKLE: u32 = 2u;
// The scene has a water surface at Params.surface_z.
const FLAG_SURFACE: u32 = 4u;

// One chunk's settings; the Rust twin is `Params` in gpu.rs (32 words).
struct Params {
    half_x: f32,
    half_y: f32,
    wall_top: f32,
    max_range: f32,
    n_cyl: u32,
    n_box: u32,
    n_beams: u32,
    n_poses: u32,
    rays_per_beam: u32,
    first_pose_id: u32,
    seed: u32,
    flags: u32,
    range_std: f32,
    dropout_p: f32,
    bins: u32,
    bins_per_m: f32,
    bin_m: f32,
    gain: f32,
    absorption: f32,
    weight: f32,
    refl_wall: f32,
    refl_floor: f32,
    refl_obstacle: f32,
    noise_floor: f32,
    threshold: f32,
    // Where the first returns start in `out` (image kernel only).
    first_return_base: u32,
    // The water surface's height (m), with FLAG_SURFACE.
    surface_z: f32,
    refl_surface: f32,
    _pad2: u32,
    _pad3: u32,
    _pad4: u32,
    _pad5: u32,
}

// A pose: the position (w: the origin's class, CLASS_*, from RayScene::classify on the host)
// and the columns of the rotation matrix (sensor x, y, z axes in the scene frame). x_axis.w and
// y_axis.w: the first of the moving boxes this pose meets and how many (whole numbers, exact
// in f32); z_axis.w unused.
struct Pose {
    position: vec4<f32>,
    x_axis: vec4<f32>,
    y_axis: vec4<f32>,
    z_axis: vec4<f32>,
}

@group(0) @binding(0) var<uniform> P: Params;
// Cylinders first, one vec4 each: (cx, cy, radius, z_top); then boxes, two vec4 each:
// (cx, cy, half_x, half_y), (cos_yaw, sin_yaw, z_top, bound_radius).
@group(0) @binding(1) var<storage, read> prims: array<vec4<f32>>;
// The sensor-frame ray table (xyz; w unused).
@group(0) @binding(2) var<storage, read> dirs: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> poses: array<Pose>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

// `min(a, b)` that keeps `a` unless `b` is smaller (ray.rs `fmin`).
fn fmin(a: f32, b: f32) -> f32 {
    return select(a, b, b < a);
}

// Scene-frame direction of sensor-frame `v` for pose `ps` (glam's `Mat3 * Vec3` order).
fn rotate(ps: Pose, v: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(
        ps.x_axis.x * v.x + ps.y_axis.x * v.y + ps.z_axis.x * v.z,
        ps.x_axis.y * v.x + ps.y_axis.y * v.y + ps.z_axis.y * v.z,
        ps.x_axis.z * v.x + ps.y_axis.z * v.y + ps.z_axis.z * v.z,
    );
}

// A floor-plane point in box frame: (c dx + s dy, c dy - s dx), relative to the box centre.
fn box_local(b0: vec4<f32>, b1: vec4<f32>, x: f32, y: f32) -> vec2<f32> {
    let dx = x - b0.x;
    let dy = y - b0.y;
    return vec2<f32>(b1.x * dx + b1.y * dy, b1.x * dy - b1.y * dx);
}

// ray.rs `walls_floor`: the wall a ray leaves the footprint through, unless above the wall
// top, and the floor.
fn walls_floor(o: vec3<f32>, d: vec3<f32>) -> f32 {
    var tw = BIG;
    if (d.x != 0.0) {
        tw = fmin(tw, (select(-P.half_x, P.half_x, d.x > 0.0) - o.x) / d.x);
    }
    if (d.y != 0.0) {
        tw = fmin(tw, (select(-P.half_y, P.half_y, d.y > 0.0) - o.y) / d.y);
    }
    if (!(o.z + tw * d.z <= P.wall_top)) {
        tw = BIG;
    }
    var tf = BIG;
    if (d.z < 0.0) {
        tf = -o.z / d.z;
    }
    return fmin(tw, tf);
}

// RayScene::tank_hit: walls and floor for a ray from anywhere in free space.
fn tank_hit(o: vec3<f32>, d: vec3<f32>) -> f32 {
    if (o.z > P.wall_top) {
        if (!(d.z < 0.0)) {
            return BIG;
        }
        let t0 = (P.wall_top - o.z) / d.z;
        let px = o.x + t0 * d.x;
        let py = o.y + t0 * d.y;
        if (!(abs(px) <= P.half_x && abs(py) <= P.half_y)) {
            return t0; // lands on a wall's top
        }
    }
    return walls_floor(o, d);
}

// ray.rs `cylinder_side`: the closest-approach form (no catastrophic cancellation on grazing
// rays). (ocx, ocy) = centre - origin, inv_a = 1 / (dx^2 + dy^2).
fn cylinder_side(ocx: f32, ocy: f32, r2: f32, z_top: f32, oz: f32, d: vec3<f32>, inv_a: f32) -> f32 {
    let tc = (ocx * d.x + ocy * d.y) * inv_a;
    let px = tc * d.x - ocx;
    let py = tc * d.y - ocy;
    let disc = r2 - (px * px + py * py);
    if (!(disc >= 0.0)) {
        return BIG;
    }
    let t = tc - sqrt(disc * inv_a);
    let z = oz + t * d.z;
    if (t >= 0.0 && z >= 0.0 && z <= z_top) {
        return t;
    }
    return BIG;
}

// ray.rs `cylinder_cap`, for an origin above the cap.
fn cylinder_cap(ocx: f32, ocy: f32, r2: f32, z_top: f32, oz: f32, d: vec3<f32>) -> f32 {
    if (!(d.z < 0.0)) {
        return BIG;
    }
    let t = (z_top - oz) / d.z;
    let px = t * d.x - ocx;
    let py = t * d.y - ocy;
    if (px * px + py * py <= r2) {
        return t;
    }
    return BIG;
}

// One slab of the box test: (enter, exit) along the ray for |lo + t ld| <= h. A direction
// parallel to the slab is inside it everywhere (|lo| < h) or nowhere, as the CPU's
// +-inf / NaN arithmetic decides.
fn slab(lo: f32, ld: f32, h: f32) -> vec2<f32> {
    if (ld == 0.0) {
        if (abs(lo) < h) {
            return vec2<f32>(-BIG, BIG);
        }
        return vec2<f32>(BIG, -BIG);
    }
    let i = 1.0 / ld;
    let t1 = (-h - lo) * i;
    let t2 = (h - lo) * i;
    return vec2<f32>(min(t1, t2), max(t1, t2));
}

// ray.rs `box_side`: the slab test in the box frame. `l` = origin in box frame.
fn box_side(b0: vec4<f32>, b1: vec4<f32>, l: vec2<f32>, oz: f32, d: vec3<f32>) -> f32 {
    let ldx = b1.x * d.x + b1.y * d.y;
    let ldy = b1.x * d.y - b1.y * d.x;
    let sx = slab(l.x, ldx, b0.z);
    let sy = slab(l.y, ldy, b0.w);
    let t_near = max(sx.x, sy.x);
    let t_far = min(sx.y, sy.y);
    let z = oz + t_near * d.z;
    if (t_near <= t_far && t_near >= 0.0 && z >= 0.0 && z <= b1.z) {
        return t_near;
    }
    return BIG;
}

// A moving box (gpu.rs `set_movers`): its centre and half sizes, and the scene-to-box
// rotation's columns.
struct Mover {
    center: vec3<f32>,
    half: vec3<f32>,
    c0: vec3<f32>,
    c1: vec3<f32>,
    c2: vec3<f32>,
}

// The moving boxes pose `ps` meets: (first, count), in `mover`'s numbering.
fn pose_movers(ps: Pose) -> vec2<u32> {
    return vec2<u32>(u32(ps.x_axis.w), u32(ps.y_axis.w));
}

// Moving box `k`, after the cylinders and boxes in `prims`.
fn mover(k: u32) -> Mover {
    let at = P.n_cyl + 2u * P.n_box + 4u * k;
    let m0 = prims[at];
    let m1 = prims[at + 1u];
    let m2 = prims[at + 2u];
    let m3 = prims[at + 3u];
    return Mover(m0.xyz, vec3<f32>(m0.w, m1.w, m2.w), m1.xyz, m2.xyz, m3.xyz);
}

// `v` in the box's frame: glam's `Mat3 * Vec3`, the columns in order.
fn to_mover(m: Mover, v: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(
        m.c0.x * v.x + m.c1.x * v.y + m.c2.x * v.z,
        m.c0.y * v.x + m.c1.y * v.y + m.c2.y * v.z,
        m.c0.z * v.x + m.c1.z * v.y + m.c2.z * v.z,
    );
}

// One slab of ray.rs `box_hit_local`: (min, max) of `(-h - p) / v` and `(h - p) / v`, with
// the CPU's infinities and NaNs (a ray along a face) as `slab` has them.
fn mover_slab(p: f32, v: f32, h: f32) -> vec2<f32> {
    if (v == 0.0) {
        if (abs(p) < h) {
            return vec2<f32>(-BIG, BIG);
        }
        return vec2<f32>(BIG, -BIG);
    }
    let a = (-h - p) / v;
    let b = (h - p) / v;
    return vec2<f32>(min(a, b), max(a, b));
}

// ray.rs `box_hit_local`: where a ray from `lo` along `ld` (in the box frame) enters the box of
// half sizes `half`, BIG if it misses or starts inside.
fn box_hit_local(lo: vec3<f32>, ld: vec3<f32>, half: vec3<f32>) -> f32 {
    let sx = mover_slab(lo.x, ld.x, half.x);
    let sy = mover_slab(lo.y, ld.y, half.y);
    let sz = mover_slab(lo.z, ld.z, half.z);
    let near = max(max(sx.x, sy.x), sz.x);
    let far = min(min(sx.y, sy.y), sz.y);
    if (near > 0.0 && near <= far) {
        return near;
    }
    return BIG;
}

// ray.rs `box_cap`, for an origin above the cap.
fn box_cap(b0: vec4<f32>, b1: vec4<f32>, l: vec2<f32>, oz: f32, d: vec3<f32>) -> f32 {
    if (!(d.z < 0.0)) {
        return BIG;
    }
    let t = (b1.z - oz) / d.z;
    let lx = l.x + t * (b1.x * d.x + b1.y * d.y);
    let ly = l.y + t * (b1.x * d.y - b1.y * d.x);
    if (abs(lx) <= b0.z && abs(ly) <= b0.w) {
        return t;
    }
    return BIG;
}

// ray.rs `cast_ray` for an origin of class `cls` (RayScene::classify, computed on the host
// once per pose and passed in Pose.position.w), meeting the moving boxes `movers` (first,
// count): the distance to the first solid, exactly `max_range` when nothing is hit in range, 0
// from inside a solid or when `max_range` is not positive.
fn cast_ray_from(o: vec3<f32>, cls: u32, d: vec3<f32>, max_range: f32, movers: vec2<u32>) -> f32 {
    if (!(max_range > 0.0) || cls == CLASS_SOLID) {
        return 0.0;
    }
    var best = fmin(max_range, tank_hit(o, d));
    let a = d.x * d.x + d.y * d.y;
    // A (numerically) vertical ray never meets a side (the CPU's 0 * inf is NaN there).
    let has_xy = a > 0.0;
    let inv_a = 1.0 / max(a, 1.0e-30);
    let len_xy = sqrt(a);

    for (var k = 0u; k < P.n_cyl; k++) {
        let c = prims[k];
        let ocx = c.x - o.x;
        let ocy = c.y - o.y;
        let r = c.z;
        let z_top = c.w;
        if (sqrt(ocx * ocx + ocy * ocy) - r > best * len_xy || (o.z > z_top && d.z >= 0.0)) {
            continue;
        }
        let r2 = r * r;
        if (has_xy) {
            best = fmin(best, cylinder_side(ocx, ocy, r2, z_top, o.z, d, inv_a));
        }
        if (o.z > z_top) {
            best = fmin(best, cylinder_cap(ocx, ocy, r2, z_top, o.z, d));
        }
    }

    for (var k = 0u; k < P.n_box; k++) {
        let b0 = prims[P.n_cyl + 2u * k];
        let b1 = prims[P.n_cyl + 2u * k + 1u];
        let l = box_local(b0, b1, o.x, o.y);
        if (sqrt(l.x * l.x + l.y * l.y) - b1.w > best * len_xy || (o.z > b1.z && d.z >= 0.0)) {
            continue;
        }
        best = fmin(best, box_side(b0, b1, l, o.z, d));
        if (o.z > b1.z) {
            best = fmin(best, box_cap(b0, b1, l, o.z, d));
        }
    }
    // ray.rs `oriented_box_hit`: a team's other hulls.
    for (var k = movers.x; k < movers.x + movers.y; k++) {
        let m = mover(k);
        best = fmin(best, box_hit_local(to_mover(m, o - m.center), to_mover(m, d), m.half));
    }
    // ray.rs `end_at_surface`: a ray that meets the water surface first returns nothing.
    if (surface_crossing(o.z, d.z) < best) {
        best = max_range;
    }
    return best;
}

// ray.rs `surface_crossing`: where the ray meets the water surface ahead of its origin, BIG
// when it does not (no surface, parallel to it, leaving it, or from exactly on it).
fn surface_crossing(oz: f32, dz: f32) -> f32 {
    if ((P.flags & FLAG_SURFACE) == 0u || dz == 0.0) {
        return BIG;
    }
    let t = (P.surface_z - oz) / dz;
    return select(BIG, t, t > 0.0);
}

// RayScene::sees_from: whether a sensor of the given medium sees from height `oz`.
fn sees_from(oz: f32, in_water: bool) -> bool {
    if ((P.flags & FLAG_SURFACE) == 0u) {
        return true;
    }
    if (in_water) {
        return !(oz > P.surface_z);
    }
    return !(oz < P.surface_z);
}

// The origin class of a pose.
fn pose_class(ps: Pose) -> u32 {
    return u32(ps.position.w);
}

// RayScene::surface_at: the nearest surface to a hit point (ties to the earlier candidate).
struct Surface {
    dist: f32,
    normal: vec3<f32>,
    kind: u32,
}

fn consider(best: ptr<function, Surface>, dist: f32, normal: vec3<f32>, kind: u32) {
    if (dist < (*best).dist) {
        (*best).dist = dist;
        (*best).normal = normal;
        (*best).kind = kind;
    }
}

// Rust's `f32::signum` (-0.0 gives -1).
fn signum(x: f32) -> f32 {
    return select(1.0, -1.0, (bitcast<u32>(x) & 0x80000000u) != 0u);
}

fn surface_at(p: vec3<f32>, movers: vec2<u32>) -> Surface {
    var best = Surface(abs(p.z), vec3<f32>(0.0, 0.0, 1.0), KIND_FLOOR);
    consider(&best, abs(P.half_x - p.x), vec3<f32>(-1.0, 0.0, 0.0), KIND_WALL);
    consider(&best, abs(p.x + P.half_x), vec3<f32>(1.0, 0.0, 0.0), KIND_WALL);
    consider(&best, abs(P.half_y - p.y), vec3<f32>(0.0, -1.0, 0.0), KIND_WALL);
    consider(&best, abs(p.y + P.half_y), vec3<f32>(0.0, 1.0, 0.0), KIND_WALL);
    for (var k = 0u; k < P.n_cyl; k++) {
        let c = prims[k];
        let dx = p.x - c.x;
        let dy = p.y - c.y;
        let rho = sqrt(dx * dx + dy * dy);
        var n = vec3<f32>(1.0, 0.0, 0.0);
        if (rho > 0.0) {
            n = vec3<f32>(dx / rho, dy / rho, 0.0);
        }
        consider(&best, abs(rho - c.z), n, KIND_OBSTACLE);
        if (rho <= c.z) {
            consider(&best, abs(p.z - c.w), vec3<f32>(0.0, 0.0, 1.0), KIND_OBSTACLE);
        }
    }
    for (var k = 0u; k < P.n_box; k++) {
        let b0 = prims[P.n_cyl + 2u * k];
        let b1 = prims[P.n_cyl + 2u * k + 1u];
        let dx = p.x - b0.x;
        let dy = p.y - b0.y;
        let c = b1.x;
        let s = b1.y;
        let lx = c * dx + s * dy;
        let ly = -s * dx + c * dy;
        let ax = vec3<f32>(c, s, 0.0);
        let ay = vec3<f32>(-s, c, 0.0);
        if (abs(ly) <= b0.w) {
            consider(&best, abs(abs(lx) - b0.z), ax * signum(lx), KIND_OBSTACLE);
        }
        if (abs(lx) <= b0.z) {
            consider(&best, abs(abs(ly) - b0.w), ay * signum(ly), KIND_OBSTACLE);
            if (abs(ly) <= b0.w) {
                consider(&best, abs(p.z - b1.z), vec3<f32>(0.0, 0.0, 1.0), KIND_OBSTACLE);
            }
        }
    }
    // ray.rs `surface_at`: a team's other hulls, each face within its other two extents; its
    // normal is a row of the scene-to-box rotation.
    for (var k = movers.x; k < movers.x + movers.y; k++) {
        let m = mover(k);
        let l = to_mover(m, p - m.center);
        let h = m.half;
        let a = abs(l);
        if (a.y <= h.y && a.z <= h.z) {
            consider(&best, abs(a.x - h.x), vec3<f32>(m.c0.x, m.c1.x, m.c2.x) * signum(l.x), KIND_OBSTACLE);
        }
        if (a.x <= h.x && a.z <= h.z) {
            consider(&best, abs(a.y - h.y), vec3<f32>(m.c0.y, m.c1.y, m.c2.y) * signum(l.y), KIND_OBSTACLE);
        }
        if (a.x <= h.x && a.y <= h.y) {
            consider(&best, abs(a.z - h.z), vec3<f32>(m.c0.z, m.c1.z, m.c2.z) * signum(l.z), KIND_OBSTACLE);
        }
    }
    return best;
}

// noise.rs: PCG's RXS-M-XS permutation (u32 arithmetic wraps in WGSL, as wrapping_* in Rust).
fn hash32(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

// noise.rs `key`: h(h(h(h(seed ^ stream) ^ pose) ^ beam) ^ bin).
fn noise_key(seed: u32, stream: u32, pose: u32, beam: u32, bin: u32) -> u32 {
    return hash32(hash32(hash32(hash32(seed ^ stream) ^ pose) ^ beam) ^ bin);
}

// noise.rs `unit`: the top 24 bits as a uniform draw in [0, 1), exact in f32.
fn unit(h: u32) -> f32 {
    return f32(h >> 8u) * (1.0 / 16777216.0);
}
