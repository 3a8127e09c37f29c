//! Per-vertex visibility rows: the triple-product mode's transport.
//!
//! Row `v` is the Haar transform of `V_v(t) = ∫_texel V(x_v, ω) max(n_v · ω, 0) dω` over the texels
//! `t` of the lighting cubemap: the vertex's visibility with the cosine and the texel's solid angle
//! folded in, in the global frame. It is the wavelet mode's diffuse transport without the BRDF; the
//! BRDF comes at run time from a [`crate::brdf::table::LobeTable`], indexed by the reflection
//! direction, which cannot know the normal and so cannot hold the cosine.
//!
//! Rows are stored **row-major** (a vertex's whole sparse row together, indices ascending), not
//! column-major as the wavelet matrix: the triple product of a vertex needs every coefficient of its
//! own row against the lighting-times-BRDF product of that vertex's reflection direction, and the
//! lazy triple product walks a row's support squares in index order, which is this order.

/// Sparse Haar rows of per-vertex visibility, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct VisibilityRows {
    /// The lighting basis.
    pub layout: protocol::CubemapLayout,
    /// `offsets[v] .. offsets[v + 1]` are vertex `v`'s entries.
    pub offsets: Vec<u64>,
    /// Per entry: the Haar coefficient index, ascending within a row.
    pub indices: Vec<u32>,
    /// Per entry: the coefficient (sr).
    pub values: Vec<f32>,
}

impl VisibilityRows {
    /// From sparse rows (ascending indices), one per vertex.
    pub fn from_rows(layout: protocol::CubemapLayout, rows: &[Vec<(u32, f32)>]) -> Self {
        let mut offsets = Vec::with_capacity(rows.len() + 1);
        offsets.push(0);
        let total: usize = rows.iter().map(Vec::len).sum();
        let (mut indices, mut values) = (Vec::with_capacity(total), Vec::with_capacity(total));
        for row in rows {
            debug_assert!(row.windows(2).all(|w| w[0].0 < w[1].0));
            for &(i, v) in row {
                indices.push(i);
                values.push(v);
            }
            offsets.push(indices.len() as u64);
        }
        Self {
            layout,
            offsets,
            indices,
            values,
        }
    }

    /// Number of vertices.
    pub fn vertices(&self) -> usize {
        self.offsets.len() - 1
    }

    /// Vertex `v`'s row: indices and values.
    pub fn row(&self, v: usize) -> (&[u32], &[f32]) {
        let range = self.offsets[v] as usize..self.offsets[v + 1] as usize;
        (&self.indices[range.clone()], &self.values[range])
    }

    /// Bytes in memory (offsets, indices, values).
    pub fn bytes(&self) -> usize {
        8 * self.offsets.len() + 4 * (self.indices.len() + self.values.len())
    }
}
