// The SH mode's glossy path (server/src/sh/gpu.rs), as crate::sh::glossy::exit does on the CPU:
// per vertex, with ω_o read above its horizon, r the view mirrored about the normal and μ_o the
// view's cosine,
//
//     B = d(μ_o) √(4π) F₀₀ + s(μ_o) ⊙ Σ_i λ_l(i) Y_i(r) F_i,    F = M L,
//
// in one pass over the packed upper triangle of the vertex's symmetric transfer matrix M, without
// F: with g_i = λ_l(i) Y_i(r), Σ_i g_i F_i = Σ_{i≤j} M_ij (g_i L_j + g_j L_i) (once on the
// diagonal), and F₀₀ is row 0 of the triangle.
//
// Matrices are stored in groups of WORKGROUP vertices, entry-major within a group
// ([group · P + k] · WORKGROUP + lane), so the threads of a workgroup read consecutive words of
// each entry. WORKGROUP, VIEW_BINS, MIN_VIEW_COS, MAX_BANDS and MAX_TERMS are prepended from the Rust
// constants (gpu.rs, glossy_source).

struct Params {
    // The camera (world space; w unused).
    eye: vec4<f32>,
    // First vertex of the chunk (a group boundary), vertices in it.
    first: u32,
    vertices: u32,
    // The matrices' order and the floats of one packed matrix, (L+1)²((L+1)² + 1) / 2.
    order: u32,
    packed: u32,
}

struct Material {
    // Where the material's s(μ) table starts in `weights` (VIEW_BINS RGB triples, then d(μ)'s,
    // then VIEW_BINS lobe tilts t(μ)).
    tables: u32,
    // Where its Funk–Hecke coefficients λ_l start in `weights` (order + 1 of them).
    lambda: u32,
    // 1 when the material has a lobe (λ present), 0 for a Lambertian one.
    lobe: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
// The lighting at the matrices' order, RGB per coefficient (w unused).
@group(0) @binding(1) var<storage, read> lighting: array<vec4<f32>>;
// The chunk's packed matrices, grouped as above.
@group(0) @binding(2) var<storage, read> matrices: array<f32>;
// Per vertex of the scene: position, then normal (world space; w unused).
@group(0) @binding(3) var<storage, read> geometry: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> vertex_material: array<u32>;
@group(0) @binding(5) var<storage, read> materials: array<Material>;
@group(0) @binding(6) var<storage, read> weights: array<f32>;
// Per vertex of the scene: exit radiance (w 0), what the rasterizer and display stages read.
@group(0) @binding(7) var<storage, read_write> radiance: array<vec4<f32>>;

const PI: f32 = 3.14159265358979;

fn triple_at(i: u32) -> vec3<f32> {
    return vec3<f32>(weights[i], weights[i + 1u], weights[i + 2u]);
}

// glam's Vec3::any_orthonormal_vector (Pixar's branchless basis), as the CPU uses.
fn any_orthonormal(n: vec3<f32>) -> vec3<f32> {
    var sign = 1.0;
    if n.z < 0.0 {
        sign = -1.0;
    }
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    return vec3<f32>(b, sign + n.y * n.y * a, -n.y);
}

// scenes::brdf::view_above_horizon.
fn view_above_horizon(n: vec3<f32>, wo: vec3<f32>) -> vec3<f32> {
    let mu = dot(n, wo);
    if mu >= MIN_VIEW_COS {
        return wo;
    }
    let along = wo - mu * n;
    var tangent: vec3<f32>;
    if dot(along, along) > 1e-10 {
        tangent = normalize(along);
    } else {
        tangent = any_orthonormal(n);
    }
    return tangent * sqrt(1.0 - MIN_VIEW_COS * MIN_VIEW_COS) + n * MIN_VIEW_COS;
}

// g[l² + l ± m] for band l, order m, from q(l, m) times the band's weight.
fn put(g: ptr<function, array<f32, MAX_TERMS>>, l: u32, m: u32, q: f32, cm: f32, sm: f32) {
    let at = l * l + l;
    if m == 0u {
        (*g)[at] = q;
    } else {
        (*g)[at + m] = sqrt(2.0) * q * cm;
        (*g)[at - m] = sqrt(2.0) * q * sm;
    }
}

@compute @workgroup_size(WORKGROUP)
fn exit(@builtin(global_invocation_id) id: vec3<u32>) {
    let local = id.x;
    if local >= params.vertices {
        return;
    }
    let v = params.first + local;
    let p = geometry[2u * v].xyz;
    let n = geometry[2u * v + 1u].xyz;
    let to_eye = params.eye.xyz - p;
    var wo = vec3<f32>(0.0);
    if dot(to_eye, to_eye) > 0.0 {
        wo = normalize(to_eye);
    }
    wo = view_above_horizon(n, wo);
    let mu = dot(n, wo);
    let mat = materials[vertex_material[v]];

    // s(μ_o), d(μ_o): scenes::brdf::lobe::ReflectionBrdf::weights.
    let x = clamp(mu, 0.0, 1.0) * f32(VIEW_BINS - 1u);
    let bin = min(u32(x), VIEW_BINS - 2u);
    let t = x - f32(bin);
    let s_at = mat.tables + 3u * bin;
    let d_at = mat.tables + 3u * (VIEW_BINS + bin);
    let s = triple_at(s_at) * (1.0 - t) + triple_at(s_at + 3u) * t;
    let d = triple_at(d_at) * (1.0 - t) + triple_at(d_at + 3u) * t;

    // g_i = λ_l Y_i(r): protocol::sh::evaluate's recurrence; zero without a lobe (function
    // variables start at zero).
    let order = params.order;
    let terms = (order + 1u) * (order + 1u);
    var g: array<f32, MAX_TERMS>;
    if mat.lobe != 0u {
        // The lobe's axis: the mirror direction leaned away from n by t(μ_o),
        // scenes::brdf::lobe::ReflectionBrdf::axis.
        let t_at = mat.tables + 6u * VIEW_BINS + bin;
        let tilt = weights[t_at] * (1.0 - t) + weights[t_at + 1u] * t;
        var r = 2.0 * mu * n - wo;
        let tangent = r - mu * n;
        let sin_theta = length(tangent);
        if tilt != 0.0 && sin_theta >= 1e-6 {
            let u = tangent / sin_theta;
            r = n * (mu * cos(tilt) - sin_theta * sin(tilt)) + u * (sin_theta * cos(tilt) + mu * sin(tilt));
        }
        r = normalize(r);
        // cos(mφ) sinᵐθ and sin(mφ) sinᵐθ: the real and imaginary parts of (x + i y)^m.
        var cm: array<f32, MAX_BANDS>;
        var sm: array<f32, MAX_BANDS>;
        cm[0] = 1.0;
        for (var m = 1u; m <= order; m = m + 1u) {
            cm[m] = r.x * cm[m - 1u] - r.y * sm[m - 1u];
            sm[m] = r.x * sm[m - 1u] + r.y * cm[m - 1u];
        }
        // q(l, m) = K_lm P_l^m(z) / sinᵐθ, upward in l for each m.
        var qmm = sqrt(0.25 / PI);
        for (var m = 0u; m <= order; m = m + 1u) {
            if m > 0u {
                qmm = qmm * sqrt(f32(2u * m + 1u) / f32(2u * m));
            }
            put(&g, m, m, weights[mat.lambda + m] * qmm, cm[m], sm[m]);
            if m == order {
                break;
            }
            var prev = qmm;
            var cur = r.z * sqrt(f32(2u * m + 3u)) * qmm;
            put(&g, m + 1u, m, weights[mat.lambda + m + 1u] * cur, cm[m], sm[m]);
            for (var l = m + 2u; l <= order; l = l + 1u) {
                let lf = f32(l);
                let mf = f32(m);
                let a = sqrt((4.0 * lf * lf - 1.0) / (lf * lf - mf * mf));
                let b = sqrt(((lf - 1.0) * (lf - 1.0) - mf * mf) / (4.0 * (lf - 1.0) * (lf - 1.0) - 1.0));
                let next = a * (r.z * cur - b * prev);
                put(&g, l, m, weights[mat.lambda + l] * next, cm[m], sm[m]);
                prev = cur;
                cur = next;
            }
        }
    }

    // One pass over the packed triangle.
    let group = local / WORKGROUP;
    let lane = local % WORKGROUP;
    var at = group * params.packed * WORKGROUP + lane;
    var lobe = vec3<f32>(0.0);
    var f0 = vec3<f32>(0.0);
    for (var i = 0u; i < terms; i = i + 1u) {
        let li = lighting[i].xyz;
        let gi = g[i];
        let diagonal = matrices[at];
        at = at + WORKGROUP;
        lobe = lobe + diagonal * gi * li;
        var row = diagonal * li;
        for (var j = i + 1u; j < terms; j = j + 1u) {
            let w = matrices[at];
            at = at + WORKGROUP;
            let lj = lighting[j].xyz;
            lobe = lobe + w * (gi * lj + g[j] * li);
            row = row + w * lj;
        }
        if i == 0u {
            f0 = row;
        }
    }
    let out = d * sqrt(4.0 * PI) * f0 + s * lobe;
    radiance[v] = vec4<f32>(out, 0.0);
}
