//! Dense SH transfer vectors, in blocks of receivers, coefficient-major within a block.
//!
//! SH rows are dense: every receiver has all `(L + 1)²` coefficients, so there are no indices to
//! store and the layout only decides the order of the values. Within a block of `count` receivers
//! the value of coefficient `i` of receiver `first + r` is at `i · count + r`: the evaluation
//! `Σᵢ Lᵢ Tᵢ(r)` then streams each coefficient's values across receivers with one lighting value
//! broadcast (an AXPY over contiguous receivers on the CPU, coalesced loads with one thread per
//! receiver on a GPU), the layout the wavelet mode's column-major blocks have for the same reason.

use protocol::sh::terms;

/// Dense per-receiver SH transfer, scalar or RGB, in blocks.
#[derive(Clone, Debug, PartialEq)]
pub struct ShTransfer {
    /// Order `L` of the basis.
    pub order: u32,
    /// Channels per receiver: 1 (scalar transport, the receiver's tint applies after) or 3.
    pub channels: u32,
    /// Receivers.
    pub receivers: u32,
    /// Receivers per block (the last block may hold fewer).
    pub block_size: u32,
    /// Block after block; within a block of `count` receivers starting at `first`, channel-planar
    /// then coefficient-major: `values[first · C · T + (c · T + i) · count + r]` for channel `c`,
    /// coefficient `i` and receiver `first + r` (`T` terms, `C` channels).
    pub values: Vec<f32>,
}

impl ShTransfer {
    /// Lays out per-receiver rows (`rows[r]`: channel-planar, `channels · terms` values).
    ///
    /// # Panics
    /// If a row has the wrong length or `block_size` is 0.
    pub fn from_rows(order: u32, channels: u32, block_size: u32, rows: &[Vec<f32>]) -> Self {
        assert!(block_size > 0, "empty blocks");
        let per = channels as usize * terms(order);
        let mut values = vec![0f32; rows.len() * per];
        let block = block_size as usize;
        for (b, chunk) in rows.chunks(block).enumerate() {
            let base = b * block * per;
            let count = chunk.len();
            for (r, row) in chunk.iter().enumerate() {
                assert_eq!(row.len(), per, "row of the wrong length");
                for (k, &v) in row.iter().enumerate() {
                    values[base + k * count + r] = v;
                }
            }
        }
        Self {
            order,
            channels,
            receivers: rows.len() as u32,
            block_size,
            values,
        }
    }

    /// Coefficients per channel.
    pub fn terms(&self) -> usize {
        terms(self.order)
    }

    /// The blocks: `(first receiver, receivers, values)`.
    pub fn blocks(&self) -> impl Iterator<Item = (usize, usize, &[f32])> + '_ {
        let n = self.receivers as usize;
        let block = self.block_size as usize;
        let per = self.channels as usize * self.terms();
        (0..n.div_ceil(block)).map(move |b| {
            let first = b * block;
            let count = block.min(n - first);
            (
                first,
                count,
                &self.values[first * per..(first + count) * per],
            )
        })
    }

    /// Receiver `r`'s coefficients of channel `c` (gathered from its block).
    pub fn row(&self, r: usize, c: usize) -> Vec<f32> {
        let block = self.block_size as usize;
        let n = self.receivers as usize;
        let (first, count) = (r / block * block, block.min(n - r / block * block));
        let t = self.terms();
        let base = first * self.channels as usize * t;
        (0..t)
            .map(|i| self.values[base + (c * t + i) * count + r - first])
            .collect()
    }

    /// Bytes of the values.
    pub fn bytes(&self) -> usize {
        self.values.len() * 4
    }
}
