// The forward-looking sonar: one invocation per (beam, pose), x = beam (workgroups of 64),
// y = pose within the chunk. Appended to common.wgsl.
//
// sonar_first_main: dirs = CpuSonar's table (P.rays_per_beam rays per beam, beam-major);
//   out[pose * n_beams + beam] = the nearest of the beam's rays' hits (CpuSonar::first_returns).
// sonar_image_main: dirs = CpuSonarImager's table; the invocation owns its beam's row of bins,
//   out[(pose * n_beams + beam) * bins + bin], and writes its first return to
//   out[first_return_base + pose * n_beams + beam] (CpuSonarImager::render).

@compute @workgroup_size(64, 1, 1)
fn sonar_first_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let beam = gid.x;
    let pose = gid.y;
    if (beam >= P.n_beams || pose >= P.n_poses) {
        return;
    }
    let ps = poses[pose];
    let o = ps.position.xyz;
    let cls = pose_class(ps);
    let movers = pose_movers(ps);
    let max_range = P.max_range;
    var best = select(0.0, max_range, max_range > 0.0);
    let base = beam * P.rays_per_beam;
    // From above the water surface: no return (from inside a solid the rays read 0).
    let blind = cls != CLASS_SOLID && !sees_from(o.z, true);
    for (var r = 0u; r < P.rays_per_beam && !blind; r++) {
        let d = rotate(ps, dirs[base + r].xyz);
        best = min(best, cast_ray_from(o, cls, d, max_range, movers));
    }
    out[pose * P.n_beams + beam] = best;
}

fn reflectivity(kind: u32) -> f32 {
    if (kind == KIND_WALL) {
        return P.refl_wall;
    }
    if (kind == KIND_FLOOR) {
        return P.refl_floor;
    }
    if (kind == KIND_WATER_SURFACE) {
        return P.refl_surface;
    }
    return P.refl_obstacle;
}

@compute @workgroup_size(64, 1, 1)
fn sonar_image_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let beam = gid.x;
    let pose = gid.y;
    if (beam >= P.n_beams || pose >= P.n_poses) {
        return;
    }
    let ps = poses[pose];
    let o = ps.position.xyz;
    let cls = pose_class(ps);
    let movers = pose_movers(ps);
    let max_range = P.max_range;
    let bins = P.bins;
    let row = (pose * P.n_beams + beam) * bins;
    for (var b = 0u; b < bins; b++) {
        out[row + b] = 0.0;
    }

    // Echoes, ray by ray in table order (the CPU's summation order).
    let base = beam * P.rays_per_beam;
    // CpuSonarImager::render: from above the surface nothing; from below, a ray that returns
    // nothing may have ended on the surface, and its echo is the surface's.
    let blind = cls != CLASS_SOLID && !sees_from(o.z, true);
    let surface_echoes = (P.flags & FLAG_SURFACE) != 0u && cls != CLASS_SOLID && !blind;
    for (var r = 0u; r < P.rays_per_beam && !blind; r++) {
        let d = rotate(ps, dirs[base + r].xyz);
        var t = cast_ray_from(o, cls, d, max_range, movers);
        var s: Surface;
        if (surface_echoes && t >= max_range) {
            t = surface_crossing(o.z, d.z);
            if (!(t < max_range)) {
                continue;
            }
            s = Surface(0.0, vec3<f32>(0.0, 0.0, -1.0), KIND_WATER_SURFACE);
        } else {
            if (!(t < max_range) || t <= 0.0) {
                continue;
            }
            s = surface_at(o + t * d, movers);
        }
        let cos_inc = min(abs(s.normal.x * d.x + s.normal.y * d.y + s.normal.z * d.z), 1.0);
        let echo = ((reflectivity(s.kind) * cos_inc) * exp(P.absorption * t)) * P.weight;
        let b = min(u32(t * P.bins_per_m), bins - 1u);
        out[row + b] += echo;
    }

    // Gain, speckle, noise floor; the first bin above the threshold.
    let pose_id = P.first_pose_id + pose;
    let speckle_pose = hash32(hash32(P.seed ^ STREAM_SONAR_SPECKLE) ^ pose_id);
    let floor_pose = hash32(hash32(P.seed ^ STREAM_SONAR_FLOOR) ^ pose_id);
    let speckle_beam = hash32(speckle_pose ^ beam);
    let floor_beam = hash32(floor_pose ^ beam);
    let speckle = (P.flags & FLAG_SPECKLE) != 0u;
    var first = max_range;
    for (var b = 0u; b < bins; b++) {
        var value = P.gain * out[row + b];
        if (speckle && value > 0.0) {
            value *= -log(1.0 - unit(hash32(speckle_beam ^ b)));
        }
        if (P.noise_floor > 0.0) {
            value += P.noise_floor * unit(hash32(floor_beam ^ b));
        }
        out[row + b] = value;
        if (first == max_range && value > P.threshold) {
            first = (f32(b) + 0.5) * P.bin_m;
        }
    }
    out[P.first_return_base + pose * P.n_beams + beam] = first;
}
