// The scanning LiDAR: one invocation per (beam, pose). x = beam (workgroups of 64), y = pose
// within the chunk. Appended to common.wgsl.
//
// dirs: the sensor-frame beam table (CpuLidar's). out[pose * n_beams + beam]: the range (m),
// with LidarNoise::apply on top when FLAG_LIDAR_NOISE is set.

// noise.rs `LidarNoise::apply`, keyed by (seed, stream, pose id, beam, 0).
fn lidar_noise(range_m: f32, max_range_m: f32, pose: u32, beam: u32) -> f32 {
    let seed = P.seed;
    if (unit(noise_key(seed, STREAM_LIDAR_DROPOUT, pose, beam, 0u)) < P.dropout_p) {
        return max_range_m;
    }
    if (range_m >= max_range_m || P.range_std == 0.0) {
        return range_m;
    }
    let u1 = unit(noise_key(seed, STREAM_LIDAR_RANGE_A, pose, beam, 0u));
    let u2 = unit(noise_key(seed, STREAM_LIDAR_RANGE_B, pose, beam, 0u));
    let radius = sqrt(-2.0 * log(1.0 - u1));
    // cos(TAU u2) as the CPU has it, with the argument brought into [-pi, pi] first: WGSL
    // bounds `cos`'s error only there (hardware cosines are approximations).
    let x = 6.283185307179586 * u2;
    let gauss = radius * cos(select(x, x - 6.283185307179586, x > 3.141592653589793));
    return clamp(range_m + P.range_std * gauss, 0.0, max_range_m);
}

@compute @workgroup_size(64, 1, 1)
fn lidar_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let beam = gid.x;
    let pose = gid.y;
    if (beam >= P.n_beams || pose >= P.n_poses) {
        return;
    }
    let ps = poses[pose];
    let o = ps.position.xyz;
    let d = rotate(ps, dirs[beam].xyz);
    let cls = pose_class(ps);
    var t = cast_ray_from(o, cls, d, P.max_range, pose_movers(ps));
    if (cls != CLASS_SOLID && !sees_from(o.z, false)) {
        t = select(0.0, P.max_range, P.max_range > 0.0); // under water: no return
    }
    if ((P.flags & FLAG_LIDAR_NOISE) != 0u) {
        t = lidar_noise(t, P.max_range, P.first_pose_id + pose, beam);
    }
    out[pose * P.n_beams + beam] = t;
}
