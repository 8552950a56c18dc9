// The off-screen renderer's one shader module (see `src/render/mod.rs`): triangles with a
// per-vertex colour and normal, lit by a constant ambient term plus Lambert from a fixed sun.
// Alpha passes through untouched, so the same code draws opaque surfaces (alpha 1, blending
// off) and translucent ones (water surface, sensor wedge, sensing ring; blending on).
//
// The lighting must stay the exact twin of `render::shade_rgb8` on the host, which tests use
// to predict the colour of a pixel. Under water (the camera below the surface) colours also
// fade into the fog's with distance; above it there is no fog and the colour is the lit one.

struct Globals {
    // Scene frame (metres, Z up) to clip space, wgpu conventions (depth in [0, 1]).
    view_proj: mat4x4<f32>,
    // xyz: unit vector pointing towards the sun; w: unused.
    sun_dir: vec4<f32>,
    // x: ambient factor, y: diffuse (Lambert) factor; zw: unused.
    light: vec4<f32>,
    // The camera's position (m); w: unused.
    eye: vec4<f32>,
    // rgb: the fog's colour; w: its extinction per metre (0: no fog, the colour untouched).
    fog: vec4<f32>,
};

@group(0) @binding(0) var<uniform> globals: Globals;

struct VertexIn {
    @location(0) position_m: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) color: vec4<f32>,
};

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) normal: vec3<f32>,
    @location(1) color: vec4<f32>,
    @location(2) position_m: vec3<f32>,
};

@vertex
fn vs_main(v: VertexIn) -> VertexOut {
    var out: VertexOut;
    out.clip = globals.view_proj * vec4<f32>(v.position_m, 1.0);
    out.normal = v.normal;
    out.color = v.color;
    out.position_m = v.position_m;
    return out;
}

@fragment
fn fs_main(in: VertexOut, @builtin(front_facing) front: bool) -> @location(0) vec4<f32> {
    // Interpolation shortens smooth normals (cylinder sides) between vertices.
    var n = normalize(in.normal);
    // Double-sided translucent surfaces seen from behind (the water surface from below) are
    // lit on the side the camera sees; opaque meshes are back-face culled and never get here.
    if (!front) {
        n = -n;
    }
    let lambert = max(dot(n, globals.sun_dir.xyz), 0.0);
    let k = globals.light.x + globals.light.y * lambert;
    var rgb = clamp(in.color.rgb * k, vec3<f32>(0.0), vec3<f32>(1.0));
    // Under water: fog towards the water's colour with the distance from the camera.
    if (globals.fog.w > 0.0) {
        let seen = exp(-globals.fog.w * distance(in.position_m, globals.eye.xyz));
        rgb = mix(globals.fog.rgb, rgb, seen);
    }
    return vec4<f32>(rgb, in.color.a);
}
