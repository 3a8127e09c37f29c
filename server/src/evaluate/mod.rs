//! CPU relighting: sparse lighting times sparse transport.
//!
//! Each transport block is independent (rayon across blocks). Within a block, for each lighting term
//! `(i, rgb)` in index order, the kernel streams column `i`'s entries once, group by group (bit
//! masks over 16 consecutive receivers, [`scenes::transport::RowGroups`]), and adds `rgb ⊙ value`
//! into a block-local accumulator (three channels of at most 65,536 floats; 48 KiB at the default
//! 4,096 receivers, so it stays in the core's caches while the columns stream past). The work and
//! the bytes read are proportional to the entries of the lit columns only, and each receiver's
//! output is written once. The same kernel evaluates scalar matrices (one value per entry, for
//! every channel) and RGB ones (a value per channel), so a file's indirect matrix is a second pass
//! over the same block into the same accumulator.

mod lanes;

use lanes::{Lanes, Portable, StoredValue};
use protocol::{LightingError, SparseLighting};
use rayon::prelude::*;
use scenes::transport::{BlockValues, SparseTransport, TransportBlock, GROUP, MAX_BLOCK};

/// Why a frame could not be evaluated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RelightError {
    /// The lighting message is invalid for this transport.
    #[error(transparent)]
    Lighting(#[from] LightingError),
    /// `tints` does not have one entry per receiver.
    #[error("{tints} tints for {receivers} receivers")]
    Tints { tints: usize, receivers: usize },
    /// The matrices do not fit together.
    #[error("transport: {0}")]
    Matrices(&'static str),
}

/// [`crate::wavelet::relight`] on the parts of a file: the scalar `direct` matrix with its `tints`, and the RGB
/// `indirect` matrix if any (blocks matching `direct`'s). Validates the lighting against the
/// transport's basis first.
pub fn relight_transport(
    direct: &SparseTransport,
    tints: &[[f32; 3]],
    indirect: Option<&SparseTransport>,
    lighting: &SparseLighting,
) -> Result<Vec<[f32; 3]>, RelightError> {
    relight_transport_with(
        InstructionSet::selected(),
        direct,
        tints,
        indirect,
        lighting,
    )
}

/// [`relight_transport`] with the kernel compiled for `isa` (benchmarks and tests compare them).
///
/// # Panics
/// If this CPU does not support `isa`.
pub fn relight_transport_with(
    isa: InstructionSet,
    direct: &SparseTransport,
    tints: &[[f32; 3]],
    indirect: Option<&SparseTransport>,
    lighting: &SparseLighting,
) -> Result<Vec<[f32; 3]>, RelightError> {
    if tints.len() != direct.receivers as usize {
        return Err(RelightError::Tints {
            tints: tints.len(),
            receivers: direct.receivers as usize,
        });
    }
    relight_matrices(isa, direct, Some(tints), indirect, lighting)
}

/// `Σ_i T_ri L_i` (RGB) of every receiver of a scalar matrix, untinted: the products of a matrix
/// whose rows are not a receiver's radiance but a factor of it (the in–out mode's factor rows).
pub fn relight_untinted(
    direct: &SparseTransport,
    lighting: &SparseLighting,
) -> Result<Vec<[f32; 3]>, RelightError> {
    relight_matrices(InstructionSet::selected(), direct, None, None, lighting)
}

/// [`relight_transport_with`], with `tints` already checked against the receivers (`None`: unit
/// tints).
fn relight_matrices(
    isa: InstructionSet,
    direct: &SparseTransport,
    tints: Option<&[[f32; 3]]>,
    indirect: Option<&SparseTransport>,
    lighting: &SparseLighting,
) -> Result<Vec<[f32; 3]>, RelightError> {
    assert!(isa.is_supported(), "this CPU cannot run {isa:?}");
    lighting.validate_for(direct.layout.resolution())?;
    if direct.channels() != 1 {
        return Err(RelightError::Matrices("the direct matrix must be scalar"));
    }
    if let Some(b) = indirect {
        if b.layout != direct.layout || !b.has_blocks_of(direct) {
            return Err(RelightError::Matrices(
                "the indirect matrix's basis or blocks differ from the direct matrix's",
            ));
        }
    }
    let covered: usize = direct.blocks.iter().map(|b| b.receivers as usize).sum();
    if covered != direct.receivers as usize {
        return Err(RelightError::Matrices(
            "the blocks do not cover the receivers",
        ));
    }
    let mut terms = lighting.terms.clone();
    terms.sort_unstable_by_key(|t| t.index);
    // The output is written once, block by block, without zeroing it first (1.2 MB at 100K
    // receivers: a tenth of a 50-term frame).
    let receivers = direct.receivers as usize;
    let mut out: Vec<[f32; 3]> = Vec::with_capacity(receivers);
    let mut slices = Vec::with_capacity(direct.blocks.len());
    let mut rest = &mut out.spare_capacity_mut()[..receivers];
    for b in &direct.blocks {
        let (head, tail) = rest.split_at_mut(b.receivers as usize);
        slices.push(head);
        rest = tail;
    }
    direct
        .blocks
        .par_iter()
        .enumerate()
        .zip(slices)
        .for_each(|((index, block), out)| {
            ACCUMULATOR.with_borrow_mut(|acc| {
                let n = block.receivers as usize;
                acc.reset(n);
                relight_block(isa, block, &terms, acc);
                let [r, g, b] = [0, 1, 2].map(|c| &acc.channel(c)[..n]);
                match tints {
                    Some(tints) => {
                        let tints = &tints[block.first_receiver as usize..][..n];
                        for (k, (o, t)) in out.iter_mut().zip(tints).enumerate() {
                            o.write([r[k] * t[0], g[k] * t[1], b[k] * t[2]]);
                        }
                    }
                    None => {
                        for (k, o) in out.iter_mut().enumerate() {
                            o.write([r[k], g[k], b[k]]);
                        }
                    }
                }
                // SAFETY: every element was written just above (`out`, the tints and the channels
                // all hold the block's `n` receivers).
                let out = unsafe { &mut *(out as *mut [_] as *mut [[f32; 3]]) };
                if let Some(indirect) = indirect {
                    acc.reset(n);
                    relight_block(isa, &indirect.blocks[index], &terms, acc);
                    let [r, g, b] = [0, 1, 2].map(|c| &acc.channel(c)[..n]);
                    for (k, o) in out.iter_mut().enumerate() {
                        o[0] += r[k];
                        o[1] += g[k];
                        o[2] += b[k];
                    }
                }
            })
        });
    // SAFETY: the blocks cover the receivers (checked above: the slices split off all of `out`'s
    // first `receivers` elements) and each block's task wrote every element of its slice.
    unsafe { out.set_len(receivers) };
    Ok(out)
}

thread_local! {
    /// Each rayon worker keeps its accumulator across frames (allocated once per thread).
    static ACCUMULATOR: std::cell::RefCell<BlockAccumulator> = std::cell::RefCell::new(BlockAccumulator::new());
}

/// One worker's accumulator: one array per colour channel with room for the largest block, so that
/// a group of consecutive receivers is a plain vector multiply-add per channel. 768 KiB per
/// worker; only a block's prefix is read (the kernel may rewrite entries past it unchanged).
///
/// Invariant: each channel starts on a 64-byte boundary and holds a multiple of 16 floats, so the
/// kernel's vectors of `N` receivers (`N` dividing 16) at multiples of `N` are aligned and in bounds.
pub struct BlockAccumulator {
    rgb: [Box<[CacheLine]>; 3],
}

/// Sixteen floats on a 64-byte boundary.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct CacheLine([f32; 16]);

impl BlockAccumulator {
    /// A zeroed accumulator.
    pub fn new() -> Self {
        Self {
            rgb: std::array::from_fn(|_| {
                vec![CacheLine([0.0; 16]); MAX_BLOCK as usize / 16].into_boxed_slice()
            }),
        }
    }

    /// Zeroes the first `receivers` entries of each channel.
    pub fn reset(&mut self, receivers: usize) {
        for c in self.channels_mut() {
            c[..receivers].fill(0.0);
        }
    }

    /// Channel `c` (0 red, 1 green, 2 blue) of every receiver slot.
    pub fn channel(&self, c: usize) -> &[f32] {
        let lines = &self.rgb[c];
        // SAFETY: CacheLine is repr(C) sixteen f32 with no padding (64 bytes, align 64).
        unsafe { std::slice::from_raw_parts(lines.as_ptr() as *const f32, lines.len() * 16) }
    }

    /// The three channels at once, writable.
    fn channels_mut(&mut self) -> [&mut [f32]; 3] {
        self.rgb.each_mut().map(|lines| {
            // SAFETY: as in `channel`.
            unsafe {
                std::slice::from_raw_parts_mut(lines.as_mut_ptr() as *mut f32, lines.len() * 16)
            }
        })
    }
}

impl Default for BlockAccumulator {
    fn default() -> Self {
        Self::new()
    }
}

/// The vector instruction sets the CPU kernel is compiled for (the same generic kernel, see
/// `lanes`). [`InstructionSet::fastest`] is what [`relight_transport`] uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InstructionSet {
    /// Plain Rust, any CPU.
    Portable,
    /// x86-64 AVX2, FMA and POPCNT: 8 receivers per instruction.
    Avx2,
    /// x86-64 AVX-512F: 16 receivers per instruction.
    Avx512,
}

impl InstructionSet {
    /// Every instruction set, slowest first.
    pub const ALL: [Self; 3] = [Self::Portable, Self::Avx2, Self::Avx512];

    /// Whether this CPU can run the kernel for `self`.
    pub fn is_supported(self) -> bool {
        match self {
            Self::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                    && std::arch::is_x86_feature_detected!("popcnt")
            }
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => {
                Self::Avx2.is_supported() && std::arch::is_x86_feature_detected!("avx512f")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The kernel [`relight_transport`] uses: the one [`InstructionSet::select`]
    /// chose for this process, else [`InstructionSet::fastest`].
    pub fn selected() -> Self {
        *SELECTED.get_or_init(Self::fastest)
    }

    /// Makes `self` the kernel of every later [`relight_transport`] in this process (once, before the first
    /// frame: for CPUs where the widest vectors lower the clock, or to compare kernels).
    pub fn select(self) -> Result<(), KernelChoiceError> {
        if !self.is_supported() {
            return Err(KernelChoiceError::Unsupported(self));
        }
        match *SELECTED.get_or_init(|| self) {
            chosen if chosen == self => Ok(()),
            chosen => Err(KernelChoiceError::AlreadyChosen(chosen)),
        }
    }

    /// The widest instruction set this CPU supports (detected once).
    pub fn fastest() -> Self {
        static FASTEST: std::sync::OnceLock<InstructionSet> = std::sync::OnceLock::new();
        *FASTEST.get_or_init(|| {
            Self::ALL
                .into_iter()
                .rev()
                .find(|s| s.is_supported())
                .unwrap_or(Self::Portable)
        })
    }
}

/// The process's kernel, once chosen or first used.
static SELECTED: std::sync::OnceLock<InstructionSet> = std::sync::OnceLock::new();

/// Why [`InstructionSet::select`] refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KernelChoiceError {
    /// This CPU lacks the instructions.
    #[error("this CPU cannot run the {0} kernel (it has: {names})", names = supported_names())]
    Unsupported(InstructionSet),
    /// Another kernel was chosen, or used, first.
    #[error("the {0} kernel is already in use")]
    AlreadyChosen(InstructionSet),
}

fn supported_names() -> String {
    let names: Vec<String> = InstructionSet::ALL
        .into_iter()
        .filter(|s| s.is_supported())
        .map(|s| s.to_string())
        .collect();
    names.join(", ")
}

impl std::fmt::Display for InstructionSet {
    /// `portable`, `avx2` or `avx512`, as [`std::str::FromStr`] reads them.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Portable => "portable",
            Self::Avx2 => "avx2",
            Self::Avx512 => "avx512",
        })
    }
}

impl std::str::FromStr for InstructionSet {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|k| k.to_string() == s)
            .ok_or_else(|| format!("unknown CPU kernel {s:?} (portable, avx2, avx512)"))
    }
}

/// Accumulates one block's radiance (before tints) into `acc` for sorted, validated `terms`, with
/// the kernel compiled for `isa`. Entries past the block's receivers are never touched. The sums are
/// the same for every instruction set, in the same order per receiver except that full columns are
/// summed four or eight at a time (`Lanes::FULL_COLUMNS`); fused multiply-adds round once, so
/// results may differ in the last bits.
///
/// # Panics
/// If this CPU does not support `isa`.
pub fn relight_block(
    isa: InstructionSet,
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut BlockAccumulator,
) {
    assert!(isa.is_supported(), "this CPU cannot run {isa:?}");
    match isa {
        // SAFETY: the portable lanes are plain Rust.
        InstructionSet::Portable => unsafe { relight_block_with::<Portable>(block, terms, acc) },
        // SAFETY: the CPU supports the instruction set, asserted above.
        #[cfg(target_arch = "x86_64")]
        InstructionSet::Avx2 => unsafe { relight_block_avx2(block, terms, acc) },
        #[cfg(target_arch = "x86_64")]
        InstructionSet::Avx512 => unsafe { relight_block_avx512(block, terms, acc) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => unreachable!("not supported off x86-64"),
    }
}

/// The kernel compiled with AVX2, FMA and POPCNT.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,popcnt")]
unsafe fn relight_block_avx2(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut BlockAccumulator,
) {
    relight_block_with::<lanes::Avx2>(block, terms, acc);
}

/// The kernel compiled with AVX-512F (and AVX2, FMA and POPCNT).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma,popcnt")]
unsafe fn relight_block_avx512(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut BlockAccumulator,
) {
    relight_block_with::<lanes::Avx512>(block, terms, acc);
}

/// # Safety
/// The CPU must support `L`'s instruction set.
#[inline(always)]
unsafe fn relight_block_with<L: Lanes>(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut BlockAccumulator,
) {
    match (&block.values, block.channels) {
        (BlockValues::F32(values), 1) => {
            accumulate::<L, _, false>(block, terms, acc, values, |_| 1.0)
        }
        (BlockValues::F32(values), _) => {
            accumulate::<L, _, true>(block, terms, acc, values, |_| 1.0)
        }
        // The column scale is folded into the lighting value once per column.
        (BlockValues::I16 { scales, codes }, 1) => {
            accumulate::<L, _, false>(block, terms, acc, codes, |i| scales[i])
        }
        (BlockValues::I16 { scales, codes }, _) => {
            accumulate::<L, _, true>(block, terms, acc, codes, |k| scales[k])
        }
    }
}

/// The one kernel, for every instruction set, value encoding and channel count: for each term, add
/// `rgb ⊙ scale ⊙ value` over the column's entries, one group of 16 consecutive receivers at a time
/// ([`add_group`]: no row index is read, `L::N` receivers per instruction). Columns that cover the
/// whole block are gathered [`Lanes::FULL_COLUMNS`] at a time, four or eight ([`add_columns`]: the
/// accumulators are then loaded and stored once per four or eight terms); columns of mostly
/// isolated entries are scattered by row index.
///
/// `values` holds the block's channel planes ([`BlockValues`]); with `RGB` false there is one
/// plane, shared by the three channels. `scale(c · 6N² + i)` is channel `c`'s scale of column `i`
/// (only `c` = 0 when scalar).
///
/// # Safety
/// The CPU must support `L`'s instruction set.
#[inline(always)]
unsafe fn accumulate<L: Lanes, V: StoredValue, const RGB: bool>(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut BlockAccumulator,
    values: &[V],
    scale: impl Fn(usize) -> f32,
) {
    let [acc_r, acc_g, acc_b] = acc.channels_mut();
    let (entries, coeffs) = (block.entries(), block.column_offsets.len() - 1);
    // Channel c's plane; a scalar block's three channels share one.
    let planes: [&[V]; 3] = if RGB {
        [
            &values[..entries],
            &values[entries..2 * entries],
            &values[2 * entries..3 * entries],
        ]
    } else {
        [&values[..entries]; 3]
    };
    let receivers = block.receivers as usize;
    // The gathered columns are summed by add_full_columns::<4> or ::<8> below, and nothing else.
    const { assert!(L::FULL_COLUMNS == 4 || L::FULL_COLUMNS == 8) };
    let mut full = [(0usize, [0f32; 3]); 8];
    let mut gathered = 0;
    for t in terms {
        let i = t.index as usize;
        let column = block.column(i);
        let rgb: [f32; 3] = if RGB {
            std::array::from_fn(|c| t.rgb[c] * scale(c * coeffs + i))
        } else {
            let s = scale(i);
            t.rgb.map(|c| c * s)
        };
        if column.len() == receivers {
            full[gathered] = (column.start, rgb);
            gathered += 1;
            if gathered == L::FULL_COLUMNS {
                if L::FULL_COLUMNS == 8 {
                    add_full_columns::<L, V, RGB, 8>(
                        [acc_r, acc_g, acc_b],
                        planes,
                        &full,
                        receivers,
                    );
                } else {
                    add_full_columns::<L, V, RGB, 4>(
                        [acc_r, acc_g, acc_b],
                        planes,
                        &full,
                        receivers,
                    );
                }
                gathered = 0;
            }
            continue;
        }
        let (s, e) = (column.start, column.end);
        // Groups read GROUP values from each group's first (see add_group): a column that ends
        // closer than that to the end of the values is scattered too.
        if block.column_is_scattered(i) || e + GROUP > entries {
            // Mostly isolated entries: per-entry row indices beat a vector per group.
            let rows = &block.rows[s..e];
            let [vr, vg, vb] = [&planes[0][s..e], &planes[1][s..e], &planes[2][s..e]];
            let [r, g, b] = rgb;
            let mut add = |row: u16, x: f32, y: f32, z: f32| {
                let row = row as usize;
                acc_r[row] += r * x;
                acc_g[row] += g * y;
                acc_b[row] += b * z;
            };
            if RGB {
                for ((&row, &x), (&y, &z)) in rows.iter().zip(vr).zip(vg.iter().zip(vb)) {
                    add(row, x.into(), y.into(), z.into());
                }
            } else {
                for (&row, &x) in rows.iter().zip(vr) {
                    let x: f32 = x.into();
                    add(row, x, x, x);
                }
            }
            continue;
        }
        let l = [L::splat(rgb[0]), L::splat(rgb[1]), L::splat(rgb[2])];
        let acc = [acc_r.as_mut_ptr(), acc_g.as_mut_ptr(), acc_b.as_mut_ptr()];
        let src = [planes[0].as_ptr(), planes[1].as_ptr(), planes[2].as_ptr()];
        // Every group is in bounds: rows are u16, so a group's receivers end by MAX_BLOCK, the
        // accumulators' length; and its values start before `e` (checked above).
        assert!(acc_r.len() >= MAX_BLOCK as usize && acc_g.len() >= MAX_BLOCK as usize);
        assert!(acc_b.len() >= MAX_BLOCK as usize && e + GROUP <= entries);
        let mut at = s;
        for (first, mask) in block.groups.column(i) {
            add_group::<L, V, RGB>(
                [acc[0].add(first), acc[1].add(first), acc[2].add(first)],
                [src[0].add(at), src[1].add(at), src[2].add(at)],
                mask,
                rgb,
                l,
            );
            at += mask.count_ones() as usize;
        }
    }
    // The last full columns, fewer than four, one by one.
    for &(start, rgb) in &full[..gathered] {
        add_columns::<L, V, RGB, 1>([acc_r, acc_g, acc_b], planes, [start], receivers, [rgb]);
    }
}

/// One group of a column: `acc[c][b] += rgb[c] · v` for each bit `b` set in `mask`, `v` the group's
/// next value (`src[c]`: its first, in channel `c`'s plane; the same plane thrice when `RGB` is
/// false), `L::N` receivers per vector operation, the values moved into their lanes by
/// [`Lanes::expand`] (`l`: `rgb` splat). Reads `GROUP` values from `src[c]` at most.
///
/// # Safety
/// The CPU must support `L`'s instruction set; `acc[c] .. acc[c] + GROUP` must be writable and
/// `src[c] .. src[c] + GROUP` readable.
#[inline(always)]
unsafe fn add_group<L: Lanes, V: StoredValue, const RGB: bool>(
    acc: [*mut f32; 3],
    src: [*const V; 3],
    mask: u32,
    rgb: [f32; 3],
    l: [L::F; 3],
) {
    if L::N == 1 && mask == 0xffff {
        // One lane, a full group: plain loops over slices, which the compiler vectorizes for
        // whatever the target has.
        let mut values = [0f32; 3 * GROUP];
        for c in 0..3 {
            let from = std::slice::from_raw_parts(src[c], GROUP);
            for (v, &x) in values[c * GROUP..][..GROUP].iter_mut().zip(from) {
                *v = x.into();
            }
        }
        for c in 0..3 {
            let a = std::slice::from_raw_parts_mut(acc[c], GROUP);
            for (a, &v) in a.iter_mut().zip(&values[c * GROUP..][..GROUP]) {
                *a += rgb[c] * v;
            }
        }
        return;
    }
    if L::N == 1 {
        // One lane: visit the set bits only.
        let (mut bits, mut offset) = (mask, 0);
        while bits != 0 {
            let b = bits.trailing_zeros() as usize;
            let vr: f32 = (*src[0].add(offset)).into();
            let (vg, vb): (f32, f32) = if RGB {
                ((*src[1].add(offset)).into(), (*src[2].add(offset)).into())
            } else {
                (vr, vr)
            };
            for (c, v) in [vr, vg, vb].into_iter().enumerate() {
                let a = acc[c].add(b);
                L::store(a, L::mul_add(l[c], L::splat(v), L::load(a)));
            }
            offset += 1;
            bits &= bits - 1;
        }
        return;
    }
    let lanes = (1u32 << L::N) - 1;
    let mut offset = 0;
    for part in 0..GROUP / L::N {
        let bits = (mask >> (part * L::N)) & lanes;
        if bits != 0 {
            let vr = L::expand(bits, V::load::<L>(src[0].add(offset)));
            let (vg, vb) = if RGB {
                (
                    L::expand(bits, V::load::<L>(src[1].add(offset))),
                    L::expand(bits, V::load::<L>(src[2].add(offset))),
                )
            } else {
                (vr, vr)
            };
            let k = part * L::N;
            L::store(acc[0].add(k), L::mul_add(l[0], vr, L::load(acc[0].add(k))));
            L::store(acc[1].add(k), L::mul_add(l[1], vg, L::load(acc[1].add(k))));
            L::store(acc[2].add(k), L::mul_add(l[2], vb, L::load(acc[2].add(k))));
            offset += bits.count_ones() as usize;
        }
    }
}

/// [`add_columns`] for the first `J` of the gathered full columns `(first value, rgb)`.
///
/// # Safety
/// The CPU must support `L`'s instruction set.
#[inline(always)]
unsafe fn add_full_columns<L: Lanes, V: StoredValue, const RGB: bool, const J: usize>(
    acc: [&mut [f32]; 3],
    planes: [&[V]; 3],
    full: &[(usize, [f32; 3])],
    len: usize,
) {
    // Loops, not `array::from_fn`: a closure would be a function of its own, without the
    // caller's target features.
    let (mut at, mut rgb) = ([0usize; J], [[0f32; 3]; J]);
    for j in 0..J {
        (at[j], rgb[j]) = full[j];
    }
    add_columns::<L, V, RGB, J>(acc, planes, at, len, rgb);
}

/// Adds `J` columns that each cover every receiver `0 .. len` of the block:
/// `acc[c][k] += Σ_j rgb[j][c] · planes[c][at[j] + k]` for `k < len` (`planes[c]`: channel `c`'s
/// values, the same plane thrice when `RGB` is false), `L::N` receivers per step, the accumulators
/// loaded and stored once per step for all `J` columns.
///
/// The last, partial step is a whole one too, with the values past the column zeroed, so those
/// receivers get `+ 0`: whole, aligned accesses let the next column's load of the same receivers
/// take its values straight from this store, where a masked store would make it wait for the
/// store to retire (`vmaskmovps` cannot forward). That step reads `L::N` values (the next column's,
/// multiplied by zero); where that would leave a plane, the column is added one receiver at a time.
///
/// # Safety
/// The CPU must support `L`'s instruction set.
#[inline(always)]
unsafe fn add_columns<L: Lanes, V: StoredValue, const RGB: bool, const J: usize>(
    acc: [&mut [f32]; 3],
    planes: [&[V]; 3],
    at: [usize; J],
    len: usize,
    rgb: [[f32; 3]; J],
) {
    let steps_end = len.div_ceil(L::N) * L::N;
    // Plain loops and indexing below, not array maps or closures: those would be functions of
    // their own, without the caller's target features.
    let mut fits =
        steps_end <= acc[0].len() && steps_end <= acc[1].len() && steps_end <= acc[2].len();
    for &a in &at {
        for p in &planes {
            fits &= a + steps_end <= p.len();
        }
    }
    if !fits {
        assert!(len <= acc[0].len() && len <= acc[1].len() && len <= acc[2].len());
        for j in 0..J {
            for k in 0..len {
                for c in 0..3 {
                    acc[c][k] += rgb[j][c] * planes[c][at[j] + k].into();
                }
            }
        }
        return;
    }
    let mut src = [[std::ptr::null::<V>(); 3]; J];
    for j in 0..J {
        for c in 0..3 {
            src[j][c] = planes[c].as_ptr().add(at[j]);
        }
    }
    let (ar, ag, ab) = (
        acc[0].as_mut_ptr(),
        acc[1].as_mut_ptr(),
        acc[2].as_mut_ptr(),
    );
    let mut l = [[L::splat(0.0); 3]; J];
    for (l, rgb) in l.iter_mut().zip(&rgb) {
        for (l, &x) in l.iter_mut().zip(rgb) {
            *l = L::splat(x);
        }
    }
    // acc ← acc + Σ_j l[j] v_j for the L::N receivers from `k`, each value through `$keep`.
    macro_rules! step {
        ($k:expr, $keep:expr) => {{
            let k = $k;
            let (mut r, mut g, mut b) =
                (L::load(ar.add(k)), L::load(ag.add(k)), L::load(ab.add(k)));
            for j in 0..J {
                let vr = $keep(V::load::<L>(src[j][0].add(k)));
                let (vg, vb) = if RGB {
                    (
                        $keep(V::load::<L>(src[j][1].add(k))),
                        $keep(V::load::<L>(src[j][2].add(k))),
                    )
                } else {
                    (vr, vr)
                };
                r = L::mul_add(l[j][0], vr, r);
                g = L::mul_add(l[j][1], vg, g);
                b = L::mul_add(l[j][2], vb, b);
            }
            L::store(ar.add(k), r);
            L::store(ag.add(k), g);
            L::store(ab.add(k), b);
        }};
    }
    let mut k = 0;
    while k + L::N <= len {
        step!(k, |v| v);
        k += L::N;
    }
    if k < len {
        let m = L::range(0, (len - k) as isize);
        step!(k, |v| L::select(m, v));
    }
}

/// Bytes of transport a frame with these lighting indices reads (entries, offsets), for benchmarks.
pub fn bytes_read(transport: &SparseTransport, lighting: &SparseLighting) -> usize {
    transport
        .blocks
        .iter()
        .map(|b| {
            lighting
                .terms
                .iter()
                .map(|t| b.column_bytes(t.index as usize))
                .sum::<usize>()
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{CubemapLayout, LightingTerm};
    use rand::{Rng, SeedableRng};
    use scenes::transport::Quantization;

    /// Every supported instruction set's [`relight_block`] against the block's entries summed one
    /// by one in f64, within `tolerance` relative (of the larger of the sum and 1).
    fn agrees_with_a_plain_sum(block: &TransportBlock, terms: &[LightingTerm], tolerance: f64) {
        let coeffs = block.column_offsets.len() - 1;
        let entries = block.entries();
        let value = |c: usize, i: usize, k: usize| -> f64 {
            let c = if block.channels == 1 { 0 } else { c };
            match &block.values {
                BlockValues::F32(v) => v[c * entries + k] as f64,
                BlockValues::I16 { scales, codes } => {
                    codes[c * entries + k] as f64 * scales[c * coeffs + i] as f64
                }
            }
        };
        let mut want = [
            vec![0f64; block.receivers as usize],
            vec![0f64; block.receivers as usize],
            vec![0f64; block.receivers as usize],
        ];
        for t in terms {
            let i = t.index as usize;
            for k in block.column(i) {
                for (c, w) in want.iter_mut().enumerate() {
                    w[block.rows[k] as usize] += t.rgb[c] as f64 * value(c, i, k);
                }
            }
        }
        for isa in InstructionSet::ALL.into_iter().filter(|s| s.is_supported()) {
            let mut acc = BlockAccumulator::new();
            relight_block(isa, block, terms, &mut acc);
            for (c, w) in want.iter().enumerate() {
                for (r, (&got, &w)) in acc.channel(c).iter().zip(w).enumerate() {
                    assert!(
                        (got as f64 - w).abs() <= tolerance * w.abs().max(1.0),
                        "{isa:?} receiver {r} channel {c}: {got} vs {w}"
                    );
                }
                // Nothing past the block's receivers changes.
                assert!(
                    acc.channel(c)[w.len()..].iter().all(|&x| x == 0.0),
                    "{isa:?}"
                );
            }
        }
    }

    #[test]
    fn kernel_names_round_trip() {
        for isa in InstructionSet::ALL {
            assert_eq!(isa.to_string().parse::<InstructionSet>(), Ok(isa));
        }
        assert!("sse9"
            .parse::<InstructionSet>()
            .unwrap_err()
            .contains("unknown CPU kernel"));
        assert!(InstructionSet::Portable.is_supported());
        assert!(InstructionSet::fastest().is_supported());
    }

    #[test]
    fn full_grouped_and_scattered_columns_match_a_plain_sum() {
        // Columns of three shapes: every receiver (full columns), scattered receivers (scatter
        // path), and bands of 20 consecutive receivers (a full group and a partial one each); a
        // scalar direct matrix with tints plus an RGB indirect one, f32 and i16, on every
        // instruction set this CPU supports.
        let layout = CubemapLayout::new(8).unwrap();
        let (n, c) = (3_000usize, layout.texel_count());
        let mut rng = rand_pcg::Pcg64::seed_from_u64(9);
        let mut pattern = |r: usize| -> Vec<(u32, [f32; 3])> {
            let mut row = Vec::new();
            for i in 0..c {
                let present = match i % 3 {
                    0 => true,
                    1 => rng.gen_bool(0.1),
                    _ => r % 100 < 20,
                };
                if present {
                    row.push((i as u32, std::array::from_fn(|_| rng.gen_range(-1.0..1.0))));
                }
            }
            row
        };
        let rgb_rows: Vec<Vec<(u32, [f32; 3])>> = (0..n).map(&mut pattern).collect();
        let rows: Vec<Vec<(u32, f32)>> = (0..n)
            .map(|r| pattern(r).into_iter().map(|(i, v)| (i, v[0])).collect())
            .collect();
        let lighting = SparseLighting {
            resolution: 8,
            terms: (0..c as u32)
                .step_by(2)
                .map(|index| LightingTerm {
                    index,
                    rgb: [1.0, -0.5, 0.25 + index as f32 * 1e-3],
                })
                .collect(),
        };
        let tints: Vec<[f32; 3]> = (0..n)
            .map(|r| [1.0, 0.5 + (r % 5) as f32 * 0.1, 2.0])
            .collect();
        let light = |i: u32| lighting.terms.iter().find(|l| l.index == i).map(|l| l.rgb);
        for (q, tolerance) in [(Quantization::F32, 1e-4), (Quantization::I16, 2e-3)] {
            let t = SparseTransport::from_rows(layout, &rows, 1_024, q);
            let b = SparseTransport::from_rows(layout, &rgb_rows, 1_024, q);
            assert_eq!((t.channels(), b.channels()), (1, 3));
            for m in [&t, &b] {
                let kinds: Vec<bool> = (0..c).map(|i| m.blocks[0].column_is_scattered(i)).collect();
                assert!(kinds.iter().any(|&k| k) && kinds.iter().any(|&k| !k));
            }
            for isa in InstructionSet::ALL.into_iter().filter(|s| s.is_supported()) {
                let got = relight_transport_with(isa, &t, &tints, Some(&b), &lighting).unwrap();
                let direct_only = relight_transport_with(isa, &t, &tints, None, &lighting).unwrap();
                for r in 0..n {
                    let (mut want, mut direct) = ([0f64; 3], [0f64; 3]);
                    for &(i, v) in &rows[r] {
                        if let Some(l) = light(i) {
                            for k in 0..3 {
                                direct[k] += (l[k] * v * tints[r][k]) as f64;
                            }
                        }
                    }
                    for (i, v) in &rgb_rows[r] {
                        if let Some(l) = light(*i) {
                            for k in 0..3 {
                                want[k] += (l[k] * v[k]) as f64;
                            }
                        }
                    }
                    for k in 0..3 {
                        let w = want[k] + direct[k];
                        let close =
                            |a: f32, b: f64| (a as f64 - b).abs() < tolerance * b.abs().max(1.0);
                        assert!(
                            close(got[r][k], w),
                            "{isa:?} {q:?} receiver {r}: {} vs {w}",
                            got[r][k]
                        );
                        assert!(close(direct_only[r][k], direct[k]), "{q:?} receiver {r}");
                    }
                }
            }
            // Untinted: what unit tints give, exactly.
            let ones = vec![[1.0f32; 3]; n];
            assert_eq!(
                relight_untinted(&t, &lighting).unwrap(),
                relight_transport(&t, &ones, None, &lighting).unwrap()
            );
            // Every instruction set against an f64 sum on every block, every column lit, the last
            // column's last group included.
            let all: Vec<LightingTerm> = (0..c as u32)
                .map(|index| LightingTerm {
                    index,
                    rgb: [0.5, -1.0, 0.25],
                })
                .collect();
            for m in [&t, &b] {
                for block in &m.blocks {
                    agrees_with_a_plain_sum(block, &all, 1e-5);
                }
            }
            // Every column full and a receiver count that is not a multiple of eight or sixteen:
            // the last columns' tails run into the end of the values (the one-by-one fallback).
            let dense: Vec<Vec<(u32, [f32; 3])>> = (0..1_003)
                .map(|r| {
                    (0..c as u32)
                        .map(|i| (i, [1.0 + r as f32 * 1e-3, -0.5, i as f32 * 1e-2]))
                        .collect()
                })
                .collect();
            let dense_scalar: Vec<Vec<(u32, f32)>> = dense
                .iter()
                .map(|row| row.iter().map(|&(i, v)| (i, v[0])).collect())
                .collect();
            let d3 = SparseTransport::from_rows(layout, &dense, 1_024, q);
            let d1 = SparseTransport::from_rows(layout, &dense_scalar, 1_024, q);
            for m in [&d1, &d3] {
                // 384 terms summed in another order (four or eight full columns at a time, fused
                // multiply-adds): agreement to f32 rounding of the sum. With 381 terms, the last
                // full columns (fewer than four or eight) are added one by one.
                agrees_with_a_plain_sum(&m.blocks[0], &all, 1e-4);
                agrees_with_a_plain_sum(&m.blocks[0], &all[..381], 1e-4);
            }
            // Matrices that do not fit together are refused.
            let other = SparseTransport::from_rows(layout, &rgb_rows, 512, q);
            assert!(matches!(
                relight_transport(&t, &tints, Some(&other), &lighting),
                Err(RelightError::Matrices(_))
            ));
            assert!(matches!(
                relight_transport(&b, &tints, None, &lighting),
                Err(RelightError::Matrices(_))
            ));
            // So is a matrix whose blocks do not cover its receivers.
            let mut short = t.clone();
            short.receivers += 1;
            let more_tints = [&tints[..], &[[1.0; 3]]].concat();
            assert_eq!(
                relight_transport(&short, &more_tints, None, &lighting),
                Err(RelightError::Matrices(
                    "the blocks do not cover the receivers"
                ))
            );
        }
    }
}
