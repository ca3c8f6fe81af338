//! The kernel's products in explicit SIMD: dot products of one weight row with many rows, and
//! rows times a matrix, each sum in a fixed order so results are the same bit for bit whatever
//! the grouping.

use super::Real;

/// `out[d] = sum_j a[d][j] w[j]` for each row `d` of `a: [rows, k]`, with `w: [k, n]` and
/// `out: [rows, n]`: every element summed over `j` in order from zero, the same sums as one
/// `y <- y + a_j w_j` per `j` into a zeroed row, but with the sums held in registers (four rows
/// and two vectors of columns at a time), so each weight is read once per four rows and no sum
/// is stored and reloaded per `j`.
#[inline]
pub(crate) fn rows_times<T: Real>(a: &[T], w: &[T], k: usize, n: usize, out: &mut [T]) {
    let rows = out.len() / n;
    let mut d = 0;
    while d + 4 <= rows {
        rows_times_group::<T, 4>(a, w, k, n, d, out);
        d += 4;
    }
    match rows - d {
        0 => {}
        1 => rows_times_group::<T, 1>(a, w, k, n, d, out),
        2 => rows_times_group::<T, 2>(a, w, k, n, d, out),
        _ => rows_times_group::<T, 3>(a, w, k, n, d, out),
    }
}

/// [`rows_times`] for the `K` rows from `d0`.
#[inline(always)]
fn rows_times_group<T: Real, const K: usize>(
    a: &[T],
    w: &[T],
    k: usize,
    n: usize,
    d0: usize,
    out: &mut [T],
) {
    let lanes = T::BLOCK / 4;
    let tile = 2 * lanes;
    let body = n - n % tile;
    let zero = T::ZERO.splat();
    for col in (0..body).step_by(tile) {
        let mut acc = [[zero; 2]; K];
        for j in 0..k {
            let w0 = T::load(&w[j * n + col..]);
            let w1 = T::load(&w[j * n + col + lanes..]);
            for (q, acc) in acc.iter_mut().enumerate() {
                let s = a[(d0 + q) * k + j].splat();
                acc[0] = acc[0] + s * w0;
                acc[1] = acc[1] + s * w1;
            }
        }
        for (q, acc) in acc.iter().enumerate() {
            let at = (d0 + q) * n + col;
            T::store(acc[0], &mut out[at..]);
            T::store(acc[1], &mut out[at + lanes..]);
        }
    }
    for col in body..n {
        for q in 0..K {
            let mut s = T::ZERO;
            for j in 0..k {
                s = s + a[(d0 + q) * k + j] * w[j * n + col];
            }
            out[(d0 + q) * n + col] = s;
        }
    }
}

/// `x . y` with eight independent partial sums (vectorizes without reassociating a single sum).
#[inline(always)]
pub(crate) fn dot<T: Real>(x: &[T], y: &[T]) -> T {
    let mut out = [T::ZERO];
    dots_group::<T, 1>(x, [y], &mut out);
    out[0]
}

/// `out[d] = w . rows[d]` for every `H`-long row of `rows`, four rows at a time so the
/// accumulators form independent chains (one dot product at a time is add-latency bound).
#[inline]
pub(crate) fn dots<T: Real>(w: &[T], rows: &[T], out: &mut [T]) {
    let h = w.len();
    let row = |d: usize| &rows[d * h..(d + 1) * h];
    let mut d = 0;
    while d + 4 <= out.len() {
        dots_group::<T, 4>(w, std::array::from_fn(|q| row(d + q)), &mut out[d..d + 4]);
        d += 4;
    }
    match out.len() - d {
        0 => {}
        1 => dots_group::<T, 1>(w, [row(d)], &mut out[d..]),
        2 => dots_group::<T, 2>(w, [row(d), row(d + 1)], &mut out[d..]),
        _ => dots_group::<T, 3>(w, [row(d), row(d + 1), row(d + 2)], &mut out[d..]),
    }
}

/// `out[q] = w . rows[q]` for `K` rows, in explicit SIMD registers. Each dot product is formed
/// in eight lanes (lane `l` sums the products of the indices `≡ l mod 8`, in order), the lanes
/// are added as `((l0 + l4) + (l1 + l5)) + ((l2 + l6) + (l3 + l7))`, then the tail beyond the
/// last multiple of 8 is added one product at a time: the same sums whatever `K` and the
/// vector width.
#[inline(always)]
fn dots_group<T: Real, const K: usize>(w: &[T], rows: [&[T]; K], out: &mut [T]) {
    let lanes = T::BLOCK / 4;
    const { assert!(T::BLOCK / 4 == 8 || T::BLOCK / 4 == 4) };
    let per = 8 / lanes;
    let h = w.len();
    let zero = T::ZERO.splat();
    let mut acc = [[zero; 2]; K];
    for c in 0..h / 8 {
        for j in 0..per {
            let at = 8 * c + j * lanes;
            let wv = T::load(&w[at..]);
            for (acc, r) in acc.iter_mut().zip(&rows) {
                acc[j] = acc[j] + wv * T::load(&r[at..]);
            }
        }
    }
    let tail = h - h % 8;
    for ((acc, r), o) in acc.iter().zip(&rows).zip(out.iter_mut()) {
        let mut a = [T::ZERO; 8];
        for j in 0..per {
            T::store(acc[j], &mut a[j * lanes..]);
        }
        let mut s = ((a[0] + a[4]) + (a[1] + a[5])) + ((a[2] + a[6]) + (a[3] + a[7]));
        for k in tail..h {
            s = s + w[k] * r[k];
        }
        *o = s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // The scalar dot products the kernel had before its explicit SIMD form, kept as the
    // reference the SIMD form must equal bit for bit (the committed results depend on them).
    /// `x . y` with eight independent partial sums (vectorizes without reassociating a single sum).
    #[inline(always)]
    fn dot_reference<T: Real>(x: &[T], y: &[T]) -> T {
        let mut acc = [T::ZERO; 8];
        let xc = x.chunks_exact(8);
        let yc = y.chunks_exact(8);
        let (xr, yr) = (xc.remainder(), yc.remainder());
        for (a, b) in xc.zip(yc) {
            for l in 0..8 {
                acc[l] = acc[l] + a[l] * b[l];
            }
        }
        let mut s =
            ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
        for (&a, &b) in xr.iter().zip(yr) {
            s = s + a * b;
        }
        s
    }

    /// `out[d] = w . rows[d]` for every `H`-long row of `rows`, four rows at a time so the
    /// accumulators form 8 independent chains (one dot product at a time is add-latency bound).
    #[inline]
    fn dots_reference<T: Real>(w: &[T], rows: &[T], out: &mut [T]) {
        let h = w.len();
        let dirs = out.len();
        let mut d = 0;
        while d + 4 <= dirs {
            let (r0, rest) = rows[d * h..(d + 4) * h].split_at(h);
            let (r1, rest) = rest.split_at(h);
            let (r2, r3) = rest.split_at(h);
            let mut acc = [[T::ZERO; 8]; 4];
            let chunks = w
                .chunks_exact(8)
                .zip(r0.chunks_exact(8))
                .zip(r1.chunks_exact(8))
                .zip(r2.chunks_exact(8))
                .zip(r3.chunks_exact(8));
            for ((((wc, c0), c1), c2), c3) in chunks {
                for l in 0..8 {
                    acc[0][l] = acc[0][l] + wc[l] * c0[l];
                    acc[1][l] = acc[1][l] + wc[l] * c1[l];
                    acc[2][l] = acc[2][l] + wc[l] * c2[l];
                    acc[3][l] = acc[3][l] + wc[l] * c3[l];
                }
            }
            let tail = h - h % 8;
            for (q, (a, r)) in acc.iter().zip([r0, r1, r2, r3]).enumerate() {
                let mut s = ((a[0] + a[4]) + (a[1] + a[5])) + ((a[2] + a[6]) + (a[3] + a[7]));
                for k in tail..h {
                    s = s + w[k] * r[k];
                }
                out[d + q] = s;
            }
            d += 4;
        }
        for (dd, o) in out.iter_mut().enumerate().skip(d) {
            *o = dot_reference(w, &rows[dd * h..(dd + 1) * h]);
        }
    }

    fn bits_of_dots<T: Real>(seed: f64) -> Vec<u64> {
        let mut v = Vec::new();
        for h in [64, 37, 8, 5, 1] {
            let w: Vec<T> = (0..h)
                .map(|i| T::from_f64((i as f64 * 0.3 + seed).sin()))
                .collect();
            for dirs in 1..=11 {
                let rows: Vec<T> = (0..h * dirs)
                    .map(|i| T::from_f64((i as f64 * 0.17 - seed).cos() * 3.0))
                    .collect();
                let mut a = vec![T::ZERO; dirs];
                let mut b = vec![T::ZERO; dirs];
                dots(&w, &rows, &mut a);
                dots_reference(&w, &rows, &mut b);
                v.push(u64::from(
                    a.iter()
                        .zip(&b)
                        .all(|(x, y)| x.to_f64().to_bits() == y.to_f64().to_bits()),
                ));
                let single = dot(&w, &rows[..h]).to_f64().to_bits();
                v.push(u64::from(
                    single == dot_reference(&w, &rows[..h]).to_f64().to_bits(),
                ));
            }
        }
        v
    }

    #[test]
    fn register_blocked_row_products_equal_row_by_row_updates_bit_for_bit() {
        fn check<T: Real>(rows: usize, k: usize, n: usize) {
            let val = |i: usize| T::from_f64(((i * 7919) % 1013) as f64 / 97.0 - 5.0);
            let a: Vec<T> = (0..rows * k).map(val).collect();
            let w: Vec<T> = (0..k * n).map(|i| val(i + 31)).collect();
            let mut want = vec![T::ZERO; rows * n];
            for d in 0..rows {
                let y = &mut want[d * n..(d + 1) * n];
                for j in 0..k {
                    for (yi, &wi) in y.iter_mut().zip(&w[j * n..(j + 1) * n]) {
                        *yi = *yi + a[d * k + j] * wi;
                    }
                }
            }
            let mut got = vec![T::ONE; rows * n];
            rows_times(&a, &w, k, n, &mut got);
            let bits = |v: &[T]| v.iter().map(|x| x.to_f64().to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got), bits(&want), "{rows} x {k} x {n}");
        }
        // The surrogate's second layer (11 directions, H = 64), every row-group remainder and
        // a column tail.
        for (rows, k, n) in [
            (11, 64, 256),
            (4, 5, 37),
            (1, 3, 16),
            (2, 9, 7),
            (7, 33, 71),
        ] {
            check::<f32>(rows, k, n);
            check::<f64>(rows, k, n);
        }
    }

    #[test]
    fn simd_dot_products_equal_the_scalar_ones_bit_for_bit() {
        for seed in [0.0, 0.7, 2.9] {
            assert!(
                bits_of_dots::<f32>(seed).iter().all(|&ok| ok == 1),
                "f32, seed {seed}"
            );
            assert!(
                bits_of_dots::<f64>(seed).iter().all(|&ok| ok == 1),
                "f64, seed {seed}"
            );
        }
    }

    #[test]
    fn dots_match_single_dot_products() {
        for (h, dirs) in [(64, 7), (37, 11), (8, 4), (5, 3)] {
            let w: Vec<f64> = (0..h).map(|i| (i as f64 * 0.3).sin()).collect();
            let rows: Vec<f64> = (0..h * dirs).map(|i| (i as f64 * 0.17).cos()).collect();
            let mut out = vec![0.0; dirs];
            dots(&w, &rows, &mut out);
            for (d, o) in out.iter().enumerate() {
                let plain: f64 = w
                    .iter()
                    .zip(&rows[d * h..(d + 1) * h])
                    .map(|(a, b)| a * b)
                    .sum();
                assert!((o - plain).abs() < 1e-12, "h {h} dir {d}");
            }
        }
    }

    #[test]
    fn dot_matches_a_plain_sum() {
        let x: Vec<f64> = (0..37).map(|i| (i as f64 * 0.37).sin()).collect();
        let y: Vec<f64> = (0..37).map(|i| (i as f64 * 0.11).cos()).collect();
        let plain: f64 = x.iter().zip(&y).map(|(a, b)| a * b).sum();
        assert!((dot(&x, &y) - plain).abs() < 1e-13);
    }
}
