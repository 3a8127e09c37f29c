// From rasterized samples (or pixel receivers' radiance) to displayed pixels, the GPU twin of
// server/src/raster (resolve), server/src/tonemap.rs (exposure, curves) and
// server/src/background.rs (the background), in four dispatches:
//
//   resolve_vertices / resolve_pixels   premultiplied radiance and coverage per pixel into `linear`,
//                                       and per workgroup the exposure sums (Σ α, Σ α·log2 Y)
//   reduce                              one workgroup: the sums, the key, the exposure multiplier
//   display                             the background under the coverage, then either linear
//                                       radiance back into `linear` or 8-bit sRGB into `display`
//
// The curves' constants come in `params` from the Rust definitions, so there is one source.

struct DisplayParams {
    width: u32,
    height: u32,
    samples: u32,
    // bits 0-1: background (0 transparent, 1 black, 2 lat-long, 3 cubemap); bit 2: clamp curve
    // (else filmic); bit 3: linear output (else 8-bit); bit 4: auto exposure; bit 5: keep alpha
    mode: u32,
    // x: 2^exposure_ev, y: middle grey
    exposure: vec4<f32>,
    // Camera: ray through film (sx, sy) ∝ forward + sx · right + sy · up (tangents folded in).
    forward: vec4<f32>,
    right: vec4<f32>,
    up: vec4<f32>,
    // x: map width or cube resolution, y: map height; z: workgroups along x; w: workgroups in all
    sizes: vec4<u32>,
    // x: rotation / 360 added to u, y: background radiance scale
    environment: vec4<f32>,
    inset: array<vec4<f32>, 3>,
    outset: array<vec4<f32>, 3>,
    // The sigmoid's coefficients, t⁶ t⁵ t⁴ t³ | t² t¹ t⁰
    sigmoid: array<vec4<f32>, 2>,
    // x, y: the log encoding's min and max EV
    ev_range: vec4<f32>,
    luminance: vec4<f32>,
}

@group(0) @binding(0) var<uniform> params: DisplayParams;
@group(0) @binding(1) var samples: texture_2d_array<f32>;
@group(0) @binding(2) var<storage, read> radiance: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> coverage: array<f32>;
@group(0) @binding(4) var<storage, read_write> linear: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> partials: array<vec2<f32>>;
@group(0) @binding(6) var<storage, read_write> exposure: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read> background: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> display: array<u32>;

var<workgroup> shared_sums: array<vec2<f32>, 256>;

// This pixel's part of the frame key: (α, α · log2 Y) where it is covered and lit.
fn key_terms(c: vec4<f32>) -> vec2<f32> {
    let y = dot(params.luminance.xyz, c.xyz);
    if c.w > 0.0 && y > 0.0 {
        return vec2<f32>(c.w, c.w * log2(max(y / c.w, 1.17549435e-38)));
    }
    return vec2<f32>(0.0, 0.0);
}

// Sums `mine` over the workgroup (256 invocations) into shared_sums[0].
fn workgroup_sum(index: u32, mine: vec2<f32>) {
    shared_sums[index] = mine;
    workgroupBarrier();
    for (var stride = 128u; stride > 0u; stride = stride / 2u) {
        if index < stride {
            shared_sums[index] = shared_sums[index] + shared_sums[index + stride];
        }
        workgroupBarrier();
    }
}

fn finish_resolve(id: vec3<u32>, local: u32, group: vec3<u32>, c: vec4<f32>, inside: bool) {
    var terms = vec2<f32>(0.0, 0.0);
    if inside {
        linear[id.y * params.width + id.x] = c;
        terms = key_terms(c);
    }
    workgroup_sum(local, terms);
    if local == 0u {
        partials[group.y * params.sizes.z + group.x] = shared_sums[0];
    }
}

@compute @workgroup_size(16, 16)
fn resolve_vertices(
    @builtin(global_invocation_id) id: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
    @builtin(workgroup_id) group: vec3<u32>,
) {
    let inside = id.x < params.width && id.y < params.height;
    var c = vec4<f32>(0.0);
    if inside {
        for (var s = 0u; s < params.samples; s = s + 1u) {
            c = c + textureLoad(samples, vec2<i32>(id.xy), i32(s), 0);
        }
        c = c / f32(params.samples);
    }
    finish_resolve(id, local, group, c, inside);
}

@compute @workgroup_size(16, 16)
fn resolve_pixels(
    @builtin(global_invocation_id) id: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
    @builtin(workgroup_id) group: vec3<u32>,
) {
    let inside = id.x < params.width && id.y < params.height;
    var c = vec4<f32>(0.0);
    if inside {
        let k = id.y * params.width + id.x;
        c = vec4<f32>(radiance[k].xyz, coverage[k]);
    }
    finish_resolve(id, local, group, c, inside);
}

@compute @workgroup_size(256)
fn reduce(@builtin(local_invocation_index) local: u32) {
    var mine = vec2<f32>(0.0, 0.0);
    for (var i = local; i < params.sizes.w; i = i + 256u) {
        mine = mine + partials[i];
    }
    workgroup_sum(local, mine);
    if local == 0u {
        let total = shared_sums[0];
        var scale = params.exposure.x;
        if (params.mode & 16u) != 0u && total.x > 0.0 {
            scale = params.exposure.y / exp2(total.y / total.x) * params.exposure.x;
        }
        exposure[0] = vec4<f32>(scale, total.x, total.y, 0.0);
    }
}

// Film coordinates to the (unnormalized) direction of the camera ray through them.
fn ray(x: u32, y: u32) -> vec3<f32> {
    let sx = 2.0 * (f32(x) + 0.5) / f32(params.width) - 1.0;
    let sy = 1.0 - 2.0 * (f32(y) + 0.5) / f32(params.height);
    return params.forward.xyz + sx * params.right.xyz + sy * params.up.xyz;
}

// protocol::LatLongImage::radiance: Mitsuba's mapping, bilinear, wrapping in u, clamped in v.
fn lat_long(d: vec3<f32>) -> vec3<f32> {
    let pi = 3.14159265358979;
    let w = params.sizes.x;
    let h = params.sizes.y;
    let u = fract(atan2(d.x, -d.z) / (2.0 * pi) + params.environment.x + 1.0);
    let v = atan2(length(d.xz), d.y) / pi;
    let x = u * f32(w) - 0.5;
    let y = clamp(v * f32(h - 1u), 0.0, f32(h - 1u));
    let xf = floor(x);
    let fx = x - xf;
    let x0 = u32((i32(xf) + i32(w)) % i32(w));
    let x1 = (x0 + 1u) % w;
    let y0 = min(u32(y), h - 2u);
    let fy = y - f32(y0);
    let a = background[y0 * w + x0].xyz;
    let b = background[y0 * w + x1].xyz;
    let c = background[(y0 + 1u) * w + x0].xyz;
    let e = background[(y0 + 1u) * w + x1].xyz;
    let top = a + (b - a) * fx;
    let bottom = c + (e - c) * fx;
    return (top + (bottom - top) * fy) * params.environment.y;
}

// protocol::CubemapLayout::texel_of_direction.
fn cube_texel(d: vec3<f32>) -> u32 {
    let n = params.sizes.x;
    let a = abs(d);
    var face = 0u;
    var u = 0.0;
    var v = 0.0;
    if a.x >= a.y && a.x >= a.z {
        if d.x > 0.0 {
            face = 0u; u = -d.z / a.x; v = -d.y / a.x;
        } else {
            face = 1u; u = d.z / a.x; v = -d.y / a.x;
        }
    } else if a.y >= a.z {
        if d.y > 0.0 {
            face = 2u; u = d.x / a.y; v = d.z / a.y;
        } else {
            face = 3u; u = d.x / a.y; v = -d.z / a.y;
        }
    } else if d.z > 0.0 {
        face = 4u; u = d.x / a.z; v = -d.y / a.z;
    } else {
        face = 5u; u = -d.x / a.z; v = -d.y / a.z;
    }
    let s = u32(clamp(floor((u + 1.0) * 0.5 * f32(n)), 0.0, f32(n - 1u)));
    let t = u32(clamp(floor((v + 1.0) * 0.5 * f32(n)), 0.0, f32(n - 1u)));
    return face * n * n + t * n + s;
}

fn rows(m: array<vec4<f32>, 3>, v: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(dot(m[0].xyz, v), dot(m[1].xyz, v), dot(m[2].xyz, v));
}

fn agx_sigmoid(x: f32) -> f32 {
    let lo = params.ev_range.x;
    let hi = params.ev_range.y;
    let t = clamp((log2(max(x, 1e-10)) - lo) / (hi - lo), 0.0, 1.0);
    let c = params.sigmoid;
    return ((((((c[0].x * t + c[0].y) * t + c[0].z) * t + c[0].w) * t + c[1].x) * t + c[1].y) * t) + c[1].z;
}

fn srgb(x: f32) -> f32 {
    let v = clamp(x, 0.0, 1.0);
    if v <= 0.0031308 {
        return 12.92 * v;
    }
    return 1.055 * pow(v, 1.0 / 2.4) - 0.055;
}

fn code(x: f32) -> u32 {
    return u32(srgb(x) * 255.0 + 0.5);
}

@compute @workgroup_size(16, 16)
fn display_pixels(@builtin(global_invocation_id) id: vec3<u32>) {
    if id.x >= params.width || id.y >= params.height {
        return;
    }
    let k = id.y * params.width + id.x;
    var c = linear[k];
    let background_kind = params.mode & 3u;
    if background_kind != 0u {
        let rest = 1.0 - c.w;
        if rest > 0.0 && background_kind >= 2u {
            let d = ray(id.x, id.y);
            var b = vec3<f32>(0.0);
            if background_kind == 2u {
                b = lat_long(d);
            } else {
                b = background[cube_texel(d)].xyz;
            }
            c = vec4<f32>(c.xyz + rest * b, c.w);
        }
        c.w = 1.0;
    }
    if (params.mode & 8u) != 0u {
        linear[k] = c;
        return;
    }
    var rgb = c.xyz;
    var alpha = 255u;
    if (params.mode & 32u) != 0u {
        if c.w > 0.0 {
            rgb = rgb / c.w;
        } else {
            rgb = vec3<f32>(0.0);
        }
        alpha = u32(clamp(c.w, 0.0, 1.0) * 255.0 + 0.5);
    }
    let exposed = rgb * exposure[0].x;
    var out = vec3<u32>(0u);
    if (params.mode & 4u) != 0u {
        out = vec3<u32>(code(exposed.x), code(exposed.y), code(exposed.z));
    } else {
        let s = rows(params.inset, exposed);
        let o = rows(params.outset, vec3<f32>(agx_sigmoid(s.x), agx_sigmoid(s.y), agx_sigmoid(s.z)));
        let lin = pow(clamp(o, vec3<f32>(0.0), vec3<f32>(1.0)), vec3<f32>(2.2));
        out = vec3<u32>(code(lin.x), code(lin.y), code(lin.z));
    }
    display[k] = out.x | (out.y << 8u) | (out.z << 16u) | (alpha << 24u);
}
