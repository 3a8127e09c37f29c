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
//! lazy triple product walks a row's support squares in index order, which is this order (the
//! scaling coefficients of the faces first, then each level's squares row by row).
//!
//! Each entry is a 16-bit coefficient index (the mode's bases have at most 6×64² = 24,576
//! coefficients) and a 16-bit code; a row's codes share one scale, `value = code · scale`, so a
//! value is within `1/65534` of its row's largest magnitude. Four bytes an entry.

/// Largest cubemap face resolution the triple-product mode bakes (indices are 16-bit).
pub const MAX_RESOLUTION: u32 = 64;

/// Sparse Haar rows of per-vertex visibility, row-major, quantized per row.
#[derive(Clone, Debug, PartialEq)]
pub struct VisibilityRows {
    /// The lighting basis.
    pub layout: protocol::CubemapLayout,
    /// `offsets[v] .. offsets[v + 1]` are vertex `v`'s entries.
    pub offsets: Vec<u64>,
    /// Per entry: the Haar coefficient index, ascending within a row.
    pub indices: Vec<u16>,
    /// Per entry: the coefficient in units of its row's scale.
    pub codes: Vec<i16>,
    /// Per vertex: the value (sr) of code 1.
    pub scales: Vec<f32>,
}

/// One vertex's row.
#[derive(Clone, Copy, Debug)]
pub struct VisibilityRow<'a> {
    /// Coefficient indices, ascending.
    pub indices: &'a [u16],
    /// Codes.
    pub codes: &'a [i16],
    /// The value (sr) of code 1.
    pub scale: f32,
}

impl VisibilityRow<'_> {
    /// `(index, value)` pairs, ascending.
    pub fn entries(&self) -> impl Iterator<Item = (u32, f32)> + '_ {
        self.indices
            .iter()
            .zip(self.codes)
            .map(|(&i, &c)| (i as u32, c as f32 * self.scale))
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.indices.len()
    }

    /// Whether the row has no entries.
    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }
}

impl VisibilityRows {
    /// Quantizes sparse rows (ascending indices), one per vertex. Panics when `layout` has more than
    /// 65,536 coefficients (resolution above [`MAX_RESOLUTION`]).
    pub fn from_rows(layout: protocol::CubemapLayout, rows: &[Vec<(u32, f32)>]) -> Self {
        assert!(
            layout.texel_count() <= 1 << 16,
            "16-bit coefficient indices"
        );
        let mut offsets = Vec::with_capacity(rows.len() + 1);
        offsets.push(0);
        let total: usize = rows.iter().map(Vec::len).sum();
        let (mut indices, mut codes) = (Vec::with_capacity(total), Vec::with_capacity(total));
        let mut scales = Vec::with_capacity(rows.len());
        for row in rows {
            debug_assert!(row.windows(2).all(|w| w[0].0 < w[1].0));
            let max = row.iter().fold(0.0f32, |m, e| m.max(e.1.abs()));
            let scale = if max > 0.0 { max / 32767.0 } else { 1.0 };
            for &(i, v) in row {
                indices.push(i as u16);
                codes.push((v / scale).round().clamp(-32767.0, 32767.0) as i16);
            }
            scales.push(scale);
            offsets.push(indices.len() as u64);
        }
        Self {
            layout,
            offsets,
            indices,
            codes,
            scales,
        }
    }

    /// Number of vertices.
    pub fn vertices(&self) -> usize {
        self.offsets.len() - 1
    }

    /// Vertex `v`'s row.
    pub fn row(&self, v: usize) -> VisibilityRow<'_> {
        let range = self.offsets[v] as usize..self.offsets[v + 1] as usize;
        VisibilityRow {
            indices: &self.indices[range.clone()],
            codes: &self.codes[range],
            scale: self.scales[v],
        }
    }

    /// Entries in all rows.
    pub fn entries(&self) -> usize {
        self.indices.len()
    }

    /// Bytes in memory (offsets, indices, codes, scales).
    pub fn bytes(&self) -> usize {
        8 * self.offsets.len() + 4 * self.indices.len() + 4 * self.scales.len()
    }

    /// Bytes the same rows would take dense (one `f32` per coefficient and vertex).
    pub fn dense_bytes(&self) -> usize {
        4 * self.layout.texel_count() * self.vertices()
    }

    /// The same rows with only each row's `k` largest coefficients (and their original codes'
    /// values, requantized).
    pub fn top_k(&self, k: usize) -> Self {
        let rows: Vec<Vec<(u32, f32)>> = (0..self.vertices())
            .map(|v| {
                let mut e: Vec<(u32, f32)> = self.row(v).entries().collect();
                if e.len() > k {
                    e.select_nth_unstable_by(k, |a, b| b.1.abs().total_cmp(&a.1.abs()));
                    e.truncate(k);
                    e.sort_unstable_by_key(|x| x.0);
                }
                e
            })
            .collect();
        Self::from_rows(self.layout, &rows)
    }

    /// Checks the structure (for rows read from a file): offsets ascending from 0 to the entry
    /// count, indices ascending within each row and inside the basis, finite positive scales.
    pub fn validate(&self) -> Result<(), String> {
        let n = self.layout.texel_count();
        if self.offsets.first() != Some(&0)
            || self.offsets.last().copied() != Some(self.indices.len() as u64)
            || self.offsets.windows(2).any(|w| w[0] > w[1])
        {
            return Err("visibility: inconsistent row offsets".into());
        }
        if self.codes.len() != self.indices.len() {
            return Err(format!(
                "visibility: {} codes for {} indices",
                self.codes.len(),
                self.indices.len()
            ));
        }
        if self.scales.len() != self.vertices() {
            return Err(format!(
                "visibility: {} scales for {} rows",
                self.scales.len(),
                self.vertices()
            ));
        }
        if self.scales.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err("visibility: a row scale is not finite and positive".into());
        }
        for v in 0..self.vertices() {
            let row = self.row(v);
            if row.indices.windows(2).any(|w| w[0] >= w[1])
                || row.indices.last().is_some_and(|&i| i as usize >= n)
            {
                return Err(format!(
                    "visibility: row {v} has indices out of order or outside the basis"
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantized_rows_are_within_a_code_of_their_values() {
        let layout = protocol::CubemapLayout::new(8).unwrap();
        let rows = vec![
            vec![(0u32, 0.5f32), (7, -0.25), (95, 1e-3)],
            vec![],
            vec![(3, -2.0)],
        ];
        let q = VisibilityRows::from_rows(layout, &rows);
        q.validate().unwrap();
        assert_eq!(q.vertices(), 3);
        for (v, row) in rows.iter().enumerate() {
            let got: Vec<(u32, f32)> = q.row(v).entries().collect();
            assert_eq!(got.len(), row.len());
            let max = row.iter().fold(0.0f32, |m, e| m.max(e.1.abs()));
            for (&(i, x), (j, y)) in row.iter().zip(got) {
                assert_eq!(i, j);
                assert!((x - y).abs() <= max / 65534.0 * 1.001, "{x} {y}");
            }
        }
        assert_eq!(q.row(2).entries().next(), Some((3, -2.0)));
    }
}
