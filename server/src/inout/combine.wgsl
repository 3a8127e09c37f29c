// The in–out mode's clustered PCA on a lighting change (server/src/inout/gpu.rs): per vertex v and
// factor k, C_k(v) = P[base + k] + Σ_j w[v · M + j] · P[base + (j + 1) · K + k], with
// base = cluster_of[v] · (M + 1) · K and P the cluster rows' dot products with the lighting, which
// the relight kernel wrote. The sums run in the CPU's order (crate::inout::factor_light).

struct Params {
    vertices: u32,
    factors: u32,
    vectors: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> projected: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> cluster_of: array<u32>;
@group(0) @binding(3) var<storage, read> weights: array<f32>;
// Factor-major: [k · V + v].
@group(0) @binding(4) var<storage, read_write> light: array<vec4<f32>>;

@compute @workgroup_size(64)
fn combine(@builtin(global_invocation_id) id: vec3<u32>) {
    let v = id.x;
    let n = params.vertices;
    if v >= n {
        return;
    }
    let k = params.factors;
    let m = params.vectors;
    let base = cluster_of[v] * (m + 1u) * k;
    for (var f = 0u; f < k; f++) {
        var acc = projected[base + f];
        for (var j = 0u; j < m; j++) {
            acc += weights[v * m + j] * projected[base + (j + 1u) * k + f];
        }
        light[f * n + v] = vec4<f32>(acc.xyz, 0.0);
    }
}
