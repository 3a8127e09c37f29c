struct FrameParams {
    term_count: u32,
    entry_words: u32,
    change_count: u32,
    _pad: u32,
}

// Delta upload: writes `change_count` coefficients into the dense lighting vector.

struct Change {
    index: u32,
    r: f32,
    g: f32,
    b: f32,
}

@group(0) @binding(0) var<uniform> params: FrameParams;
@group(0) @binding(1) var<storage, read> changes: array<Change>;
@group(0) @binding(2) var<storage, read_write> dense: array<vec4<f32>>;

@compute @workgroup_size(64)
fn scatter(@builtin(global_invocation_id) id: vec3<u32>) {
    if id.x < params.change_count {
        let c = changes[id.x];
        dense[c.index] = vec4<f32>(c.r, c.g, c.b, 0.0);
    }
}
