// Rasterizes per-vertex radiance with the protocol camera (protocol/src/camera.rs): clip x and y are
// the camera's sx, sy, and w is the view depth, so the perspective divide gives exactly
// Camera::project. Depth is reversed (near/depth), cleared to 0 and tested with Greater.
// Back faces are drawn black but still occlude and cover, as on the CPU (server/src/raster).
//
// Antialiasing is one pass per sample (server/src/raster: Samples::positions), each into its own
// layer: the geometry is shifted so that the pixel centre, where the rasterizer samples, sees the
// film point (i + x, j + y) of the sample. Alpha 1 marks a covered sample (the target is cleared to
// 0), which the resolve in display.wgsl turns into coverage.

struct CameraUniform {
    origin: vec4<f32>,
    right: vec4<f32>,   // right / tan(fov_x / 2)
    up: vec4<f32>,      // image_up / (tan(fov_x / 2) · H / W)
    forward: vec4<f32>, // w: near distance
    jitter: vec4<f32>,  // xy: the sample's shift in NDC
}

@group(0) @binding(0) var<uniform> camera: CameraUniform;

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) radiance: vec3<f32>,
}

@vertex
fn vs(@location(0) position: vec3<f32>, @location(1) radiance: vec4<f32>) -> VertexOut {
    let rel = position - camera.origin.xyz;
    let w = dot(rel, camera.forward.xyz);
    var out: VertexOut;
    out.clip = vec4<f32>(
        dot(rel, camera.right.xyz) + camera.jitter.x * w,
        dot(rel, camera.up.xyz) + camera.jitter.y * w,
        camera.forward.w,
        w,
    );
    out.radiance = radiance.xyz;
    return out;
}

@fragment
fn fs(in: VertexOut, @builtin(front_facing) front: bool) -> @location(0) vec4<f32> {
    if front {
        return vec4<f32>(in.radiance, 1.0);
    }
    return vec4<f32>(0.0, 0.0, 0.0, 1.0);
}
