//! Plain-Rust LSTM arithmetic for the filter-side step: no burn, no allocation per call.
//!
//! Everything is generic over [`Real`] (`f32` or `f64`) so both precisions can be measured; loops
//! run over contiguous slices with independent lanes so the compiler vectorizes them, and the
//! exponential is a branch-free polynomial (the library `exp` is a scalar call and would cost more
//! than the matrix products at hidden size 64).

use std::fmt::Debug;
use std::ops::{Add, Mul, Sub};

mod products;

pub(crate) use products::{dot, dots, rows_times};

/// Floating-point element of the plain-Rust kernel: `f32` or `f64` (sealed, no other type can
/// implement it). The precision of a [`SurrogateStep`](crate::SurrogateStep) and its scratch.
pub trait Real:
    sealed::Sealed
    + Copy
    + Debug
    + Default
    + Send
    + Sync
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + std::ops::Div<Output = Self>
    + 'static
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// The machine epsilon.
    const EPSILON: Self;
    /// Conversion from `f64` (rounding for `f32`).
    fn from_f64(v: f64) -> Self;
    /// Conversion to `f64` (exact).
    fn to_f64(self) -> f64;
    /// `e^x` for `x` in about `[-80, 80]`, relative error near the type's epsilon, branch-free.
    fn exp(self) -> Self;
    /// Columns accumulated together in the forward product: four [`Real::Vector`]s (32 `f32`
    /// or 16 `f64` lanes).
    const BLOCK: usize;
    /// The explicit SIMD vector of a quarter block, for the batched forward product.
    type Vector: Copy + Add<Output = Self::Vector> + Mul<Output = Self::Vector>;
    /// A vector from the first `BLOCK / 4` values of `s`.
    fn load(s: &[Self]) -> Self::Vector;
    /// A vector with every lane `self`.
    fn splat(self) -> Self::Vector;
    /// Writes `v` into the first `BLOCK / 4` values of `out`.
    fn store(v: Self::Vector, out: &mut [Self]);
}

mod sealed {
    /// Keeps [`Real`](super::Real) to the two types the kernel is written and measured for.
    pub trait Sealed {}
    impl Sealed for f32 {}
    impl Sealed for f64 {}
}

const LN2_HI: f64 = 0.693_147_180_369_123_8;
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;

impl Real for f64 {
    const BLOCK: usize = 16;
    type Vector = wide::f64x4;
    #[inline(always)]
    fn load(s: &[Self]) -> Self::Vector {
        wide::f64x4::new(s[..4].try_into().expect("4 lanes"))
    }
    #[inline(always)]
    fn splat(self) -> Self::Vector {
        wide::f64x4::splat(self)
    }
    #[inline(always)]
    fn store(v: Self::Vector, out: &mut [Self]) {
        out[..4].copy_from_slice(&v.to_array());
    }
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    const EPSILON: Self = f64::EPSILON;
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn exp(self) -> Self {
        // x = n ln2 + r, |r| <= ln2/2; e^r by its Taylor series to r^13 (error < 2e-16).
        const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52: adding it rounds to an integer
        let x = if self < -700.0 { -700.0 } else { self };
        let x = if x > 700.0 { 700.0 } else { x };
        let t = x * std::f64::consts::LOG2_E + MAGIC;
        let n = t - MAGIC;
        let r = x - n * LN2_HI - n * LN2_LO;
        let mut p = 1.0 / 6_227_020_800.0;
        p = p * r + 1.0 / 479_001_600.0;
        p = p * r + 1.0 / 39_916_800.0;
        p = p * r + 1.0 / 3_628_800.0;
        p = p * r + 1.0 / 362_880.0;
        p = p * r + 1.0 / 40_320.0;
        p = p * r + 1.0 / 5_040.0;
        p = p * r + 1.0 / 720.0;
        p = p * r + 1.0 / 120.0;
        p = p * r + 1.0 / 24.0;
        p = p * r + 1.0 / 6.0;
        p = p * r + 0.5;
        p = p * r + 1.0;
        p = p * r + 1.0;
        // The low mantissa bits of t hold 2^51 + n; shifting them into the exponent field gives
        // 2^n once the bias is added (n + 1023 lies in 1..=2046 for the clamped range).
        let scale = f64::from_bits(t.to_bits().wrapping_add(1023) << 52);
        p * scale
    }
}

impl Real for f32 {
    const BLOCK: usize = 32;
    type Vector = wide::f32x8;
    #[inline(always)]
    fn load(s: &[Self]) -> Self::Vector {
        wide::f32x8::new(s[..8].try_into().expect("8 lanes"))
    }
    #[inline(always)]
    fn splat(self) -> Self::Vector {
        wide::f32x8::splat(self)
    }
    #[inline(always)]
    fn store(v: Self::Vector, out: &mut [Self]) {
        out[..8].copy_from_slice(&v.to_array());
    }
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    const EPSILON: Self = f32::EPSILON;
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn exp(self) -> Self {
        // Same scheme in single precision: Taylor series to r^7 (error < 1.3e-7 relative).
        const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23
        let x = if self < -80.0 { -80.0 } else { self };
        let x = if x > 80.0 { 80.0 } else { x };
        let t = x * std::f32::consts::LOG2_E + MAGIC;
        let n = t - MAGIC;
        // Cephes' split of ln 2 for single precision.
        let r = x - n * 0.693_359_4 - n * -2.121_944_4e-4;
        let mut p = 1.0 / 5_040.0;
        p = p * r + 1.0 / 720.0;
        p = p * r + 1.0 / 120.0;
        p = p * r + 1.0 / 24.0;
        p = p * r + 1.0 / 6.0;
        p = p * r + 0.5;
        p = p * r + 1.0;
        p = p * r + 1.0;
        let scale = f32::from_bits(t.to_bits().wrapping_add(127) << 23);
        p * scale
    }
}

/// `z <- sigmoid(z)` elementwise.
#[inline]
pub(crate) fn sigmoid_in_place<T: Real>(z: &mut [T]) {
    for v in z {
        *v = T::ONE / (T::ONE + (T::ZERO - *v).exp());
    }
}

/// `z <- tanh(z)` elementwise, as `1 - 2 / (1 + e^{2z})`.
#[inline]
pub(crate) fn tanh_in_place<T: Real>(z: &mut [T]) {
    let two = T::ONE + T::ONE;
    for v in z {
        *v = T::ONE - two / (T::ONE + (two * *v).exp());
    }
}

/// The weights of one LSTM layer, laid out for the kernel.
#[derive(Debug, Clone)]
pub(crate) struct CellWeights<T> {
    /// Input size.
    pub d_in: usize,
    /// Hidden size `H`.
    pub hidden: usize,
    /// `d_in` rows of `4H` (row `j` is the effect of input `j` on the gates `[i, f, g, o]`):
    /// the Jacobian's directions.
    pub w_ih: Vec<T>,
    /// `[W_hh; W_ih]` and the bias in column blocks of [`Real::BLOCK`]: for each block, its bias, then
    /// the `H` recurrent rows, then the `d_in` input rows, each `BLOCK` wide (zero-padded), so
    /// the forward product streams through memory once with its sums in registers.
    blocked: Vec<T>,
}

impl<T: Real> CellWeights<T> {
    /// From row-major `w_ih: [d_in, 4H]`, `w_hh: [H, 4H]` and `bias: [4H]`.
    pub(crate) fn new(d_in: usize, hidden: usize, w_ih: Vec<T>, w_hh: &[T], bias: &[T]) -> Self {
        const { assert!(T::BLOCK == 16 || T::BLOCK == 32) };
        let width = 4 * hidden;
        let block = T::BLOCK;
        let blocks = width.div_ceil(block);
        let rows = 1 + hidden + d_in;
        let mut blocked = vec![T::ZERO; blocks * rows * block];
        for b in 0..blocks {
            for l in 0..block {
                let col = b * block + l;
                if col >= width {
                    continue;
                }
                let base = b * rows * block + l;
                blocked[base] = bias[col];
                for r in 0..hidden {
                    blocked[base + (1 + r) * block] = w_hh[r * width + col];
                }
                for r in 0..d_in {
                    blocked[base + (1 + hidden + r) * block] = w_ih[r * width + col];
                }
            }
        }
        Self {
            d_in,
            hidden,
            w_ih,
            blocked,
        }
    }

    /// `z = b + W_hh h + W_ih x` (`z`: `4H` padded to whole blocks).
    #[inline]
    fn preactivations(&self, x: &[T], h: &[T], z: &mut [T]) {
        match T::BLOCK {
            16 => self.preactivations_in::<16>(x, h, z),
            _ => self.preactivations_in::<32>(x, h, z),
        }
    }

    #[inline(always)]
    fn preactivations_in<const B: usize>(&self, x: &[T], h: &[T], z: &mut [T]) {
        let rows = 1 + self.hidden + self.d_in;
        for (block, zb) in self
            .blocked
            .chunks_exact(rows * B)
            .zip(z.chunks_exact_mut(B))
        {
            let mut acc = [T::ZERO; B];
            let mut it = block.chunks_exact(B);
            let bias = it.next().expect("a bias row");
            acc.copy_from_slice(bias);
            for (&a, row) in h.iter().chain(x).zip(it) {
                for l in 0..B {
                    acc[l] = acc[l] + a * row[l];
                }
            }
            zb.copy_from_slice(&acc);
        }
    }

    /// [`preactivations`](Self::preactivations) of several steps at once: `acts[o]` is `[h; x]`
    /// of step `o` (`H + d_in`), `outs[o]` receives its `z` (padded). At hidden size 64 the
    /// weights (77 KB in `f32`) do not fit the L1 cache and a single step waits for them to
    /// stream in; here every weight vector loaded serves up to [`BATCH`] steps, whose sums are
    /// held in SIMD registers. The steps are split into groups of as equal size as can be (a
    /// group of one is a chain of dependent additions, about half as fast per step). Each
    /// lane's sum is formed exactly as in `preactivations` (bias, then `+ a·w` row by row,
    /// unfused), so every `z` is bit-for-bit the same whatever the grouping.
    pub(crate) fn preactivations_batch(&self, acts: &[&[T]], outs: &mut [&mut [T]]) {
        assert_eq!(acts.len(), outs.len(), "one output per step");
        let (mut acts, mut outs) = (acts, outs);
        let mut groups = acts.len().div_ceil(BATCH);
        while groups > 0 {
            let size = acts.len().div_ceil(groups);
            let (a, rest) = acts.split_at(size);
            let (z, rest_z) = std::mem::take(&mut outs).split_at_mut(size);
            match size {
                1 => self.preactivations_group::<1>(a, z),
                2 => self.preactivations_group::<2>(a, z),
                3 => self.preactivations_group::<3>(a, z),
                4 => self.preactivations_group::<4>(a, z),
                5 => self.preactivations_group::<5>(a, z),
                _ => self.preactivations_group::<6>(a, z),
            }
            (acts, outs, groups) = (rest, rest_z, groups - 1);
        }
    }

    /// One group of `K` steps. Each block of `BLOCK` gates is formed in two passes of two SIMD
    /// vectors: up to `K = 6` steps of two vectors are 12 accumulators, which with the two
    /// weight vectors and the broadcast input fit AVX2's 16 registers (four vectors per step
    /// spilled half of the accumulators of four steps to the stack at every row). Each weight vector is still loaded
    /// once per group, and each lane's sum is formed in the same order as before.
    #[inline(always)]
    fn preactivations_group<const K: usize>(&self, acts: &[&[T]], outs: &mut [&mut [T]]) {
        let b = T::BLOCK;
        let w = b / 4;
        let rows = 1 + self.hidden + self.d_in;
        let acts: [&[T]; K] = std::array::from_fn(|o| &acts[o][..rows - 1]);
        let half = |s: &[T], at: usize| [T::load(&s[at..]), T::load(&s[at + w..])];
        for (bi, block) in self.blocked.chunks_exact(rows * b).enumerate() {
            let (bias, weights) = block.split_at(b);
            for at in [0, 2 * w] {
                let mut acc = [half(bias, at); K];
                for (row, a) in weights.chunks_exact(b).zip(0..) {
                    let wv = half(row, at);
                    for (acc, act) in acc.iter_mut().zip(&acts) {
                        let x = act[a].splat();
                        for (s, &wq) in acc.iter_mut().zip(&wv) {
                            *s = *s + x * wq;
                        }
                    }
                }
                for (z, acc) in outs.iter_mut().zip(&acc) {
                    let zb = &mut z[bi * b + at..];
                    T::store(acc[0], zb);
                    T::store(acc[1], &mut zb[w..]);
                }
            }
        }
    }
}

/// Steps whose pre-activations [`CellWeights::preactivations_batch`] forms per pass over the
/// weights (in two passes of two vectors per step and block: up to 12 accumulator registers).
pub(crate) const BATCH: usize = 6;

/// Per-layer intermediate values kept for the Jacobian.
#[derive(Debug, Clone, Default)]
pub(crate) struct CellTrace<T> {
    /// Pre-activations, then activations, `[i, f, g, o]` (4H).
    pub gates: Vec<T>,
    /// Pre-activations padded to whole blocks.
    pub padded: Vec<T>,
    /// `tanh(c_new)` (H).
    pub tanh_c: Vec<T>,
    /// The previous cell state (H).
    pub c_prev: Vec<T>,
}

impl<T: Real> CellTrace<T> {
    pub(crate) fn new(hidden: usize) -> Self {
        Self {
            gates: vec![T::ZERO; 4 * hidden],
            padded: vec![T::ZERO; (4 * hidden).div_ceil(T::BLOCK) * T::BLOCK],
            tanh_c: vec![T::ZERO; hidden],
            c_prev: vec![T::ZERO; hidden],
        }
    }
}

impl<T: Real> CellWeights<T> {
    /// One step: reads `input` (d_in) and `h`, `c` (H each), overwrites `h`, `c` with the new
    /// memory and fills `trace`. The recurrent product `W_hh h` is formed once, with the input
    /// product, in one pass over the weights.
    #[inline]
    pub(crate) fn step(&self, input: &[T], h: &mut [T], c: &mut [T], trace: &mut CellTrace<T>) {
        self.preactivations(input, h, &mut trace.padded);
        self.activate(h, c, trace);
    }

    /// The rest of [`step`](Self::step) once `trace.padded` holds the pre-activations.
    #[inline]
    pub(crate) fn activate(&self, h: &mut [T], c: &mut [T], trace: &mut CellTrace<T>) {
        let hs = self.hidden;
        trace.gates.copy_from_slice(&trace.padded[..4 * hs]);
        let z = &mut trace.gates;
        let (ifz, go) = z.split_at_mut(2 * hs);
        let (gz, oz) = go.split_at_mut(hs);
        sigmoid_in_place(ifz);
        tanh_in_place(gz);
        sigmoid_in_place(oz);
        trace.c_prev.copy_from_slice(c);
        let (iz, fz) = ifz.split_at(hs);
        for k in 0..hs {
            c[k] = fz[k] * c[k] + iz[k] * gz[k];
        }
        trace.tanh_c.copy_from_slice(c);
        tanh_in_place(&mut trace.tanh_c);
        for k in 0..hs {
            h[k] = oz[k] * trace.tanh_c[k];
        }
    }

    /// Forward-mode derivative through the layer whose `trace` was just filled: given `dz`, the
    /// derivative of the pre-activations along one direction (4H), writes `dh` (H). The memory
    /// (`h_prev`, `c_prev`) is held fixed, as in the filter's Jacobian.
    #[inline]
    pub(crate) fn tangent(coef: &TangentCoef<T>, dz: &[T], dh: &mut [T]) {
        let hs = dh.len();
        let (dzi, rest) = dz.split_at(hs);
        let (dzf, rest) = rest.split_at(hs);
        let (dzg, dzo) = rest.split_at(hs);
        // In explicit SIMD vectors, then the remainder one unit at a time: the same expression
        // per unit either way. The vectors come from exact chunks, so no load checks a bound.
        let w = T::BLOCK / 4;
        let body = hs - hs % w;
        fn lanes<T>(v: &[T], body: usize, w: usize) -> std::slice::ChunksExact<'_, T> {
            v[..body].chunks_exact(w)
        }
        let units = dh[..body]
            .chunks_exact_mut(w)
            .zip(lanes(&coef.a_i, body, w).zip(lanes(dzi, body, w)))
            .zip(lanes(&coef.a_f, body, w).zip(lanes(dzf, body, w)))
            .zip(lanes(&coef.a_g, body, w).zip(lanes(dzg, body, w)))
            .zip(lanes(&coef.b_o, body, w).zip(lanes(dzo, body, w)))
            .zip(lanes(&coef.b_c, body, w));
        let ld = T::load;
        for (((((dh, (ai, zi)), (af, zf)), (ag, zg)), (bo, zo)), bc) in units {
            let dc = ld(ai) * ld(zi) + ld(af) * ld(zf) + ld(ag) * ld(zg);
            T::store(ld(bo) * ld(zo) + ld(bc) * dc, dh);
        }
        for k in body..hs {
            let dc = coef.a_i[k] * dzi[k] + coef.a_f[k] * dzf[k] + coef.a_g[k] * dzg[k];
            dh[k] = coef.b_o[k] * dzo[k] + coef.b_c[k] * dc;
        }
    }
}

/// Per-unit coefficients of the tangent map `dz -> dh` at one step:
/// `dc = a_i dz_i + a_f dz_f + a_g dz_g`, `dh = b_o dz_o + b_c dc`.
#[derive(Debug, Clone, Default)]
pub(crate) struct TangentCoef<T> {
    pub a_i: Vec<T>,
    pub a_f: Vec<T>,
    pub a_g: Vec<T>,
    pub b_o: Vec<T>,
    pub b_c: Vec<T>,
}

impl<T: Real> TangentCoef<T> {
    pub(crate) fn new(hidden: usize) -> Self {
        Self {
            a_i: vec![T::ZERO; hidden],
            a_f: vec![T::ZERO; hidden],
            a_g: vec![T::ZERO; hidden],
            b_o: vec![T::ZERO; hidden],
            b_c: vec![T::ZERO; hidden],
        }
    }

    /// Fills the coefficients from a layer's trace (activated gates).
    #[inline]
    pub(crate) fn fill(&mut self, trace: &CellTrace<T>) {
        let hs = self.a_i.len();
        let g = &trace.gates;
        for k in 0..hs {
            let (i, f, gg, o) = (g[k], g[hs + k], g[2 * hs + k], g[3 * hs + k]);
            let tc = trace.tanh_c[k];
            self.a_i[k] = i * (T::ONE - i) * gg;
            self.a_f[k] = f * (T::ONE - f) * trace.c_prev[k];
            self.a_g[k] = i * (T::ONE - gg * gg);
            self.b_o[k] = o * (T::ONE - o) * tc;
            self.b_c[k] = o * (T::ONE - tc * tc);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polynomial_exp_is_accurate_in_both_precisions() {
        let mut worst64 = 0.0f64;
        let mut worst32 = 0.0f64;
        for i in -4000..=4000 {
            let x = i as f64 * 0.02;
            let e = x.exp();
            worst64 = worst64.max(((Real::exp(x) - e) / e).abs());
            let x32 = x as f32;
            let e32 = (x32 as f64).exp();
            worst32 = worst32.max(((Real::exp(x32) as f64 - e32) / e32).abs());
        }
        assert!(worst64 < 1e-14, "f64 exp relative error {worst64:e}");
        assert!(worst32 < 1e-6, "f32 exp relative error {worst32:e}");
        // Saturation instead of overflow for the gates' extreme pre-activations.
        assert!(Real::exp(1000.0f64).is_finite() && Real::exp(-1000.0f64) > 0.0);
    }
}
