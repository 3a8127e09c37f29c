// Display encoding: clip(2^ev · radiance) through the sRGB curve to 8-bit codes, packed RGBA (A = 255)
// in a tight width × height buffer. Negatives map to 0, as in server/src/encode.rs.

struct ToneParams {
    width: u32,
    height: u32,
    row_stride: u32, // pixels per input row (padded readback rows)
    scale: f32,      // 2^exposure_ev
}

@group(0) @binding(0) var<uniform> params: ToneParams;
@group(0) @binding(1) var<storage, read> linear: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> display: array<u32>;

fn srgb(x: f32) -> u32 {
    let v = min(max(x, 0.0), 1.0);
    var e: f32;
    if v <= 0.0031308 {
        e = 12.92 * v;
    } else {
        e = 1.055 * pow(v, 1.0 / 2.4) - 0.055;
    }
    return u32(e * 255.0 + 0.5);
}

@compute @workgroup_size(16, 16)
fn tonemap(@builtin(global_invocation_id) id: vec3<u32>) {
    if id.x >= params.width || id.y >= params.height {
        return;
    }
    let c = linear[id.y * params.row_stride + id.x].xyz * params.scale;
    display[id.y * params.width + id.x] = srgb(c.x) | (srgb(c.y) << 8u) | (srgb(c.z) << 16u) | (255u << 24u);
}
