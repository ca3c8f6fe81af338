//! Matrix products on row-major buffers, through nalgebra's `gemm` (matrixmultiply's kernels).

use nalgebra::{Dyn, MatrixView, MatrixViewMut};

/// `c = beta c + A B` on row-major buffers: `A` is `r x k` (`a` holds `A^T`, `k x r`, when `ta`),
/// `B` is `k x q` (`b` holds `B^T` when `tb`), `c` is `r x q`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm(
    c: &mut [f32],
    a: &[f32],
    ta: bool,
    b: &[f32],
    tb: bool,
    r: usize,
    k: usize,
    q: usize,
) {
    gemm_beta(c, a, ta, b, tb, r, k, q, 1.0);
}

/// [`gemm`] with `c` scaled by `beta` first (`0`: overwritten, not read).
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm_beta(
    c: &mut [f32],
    a: &[f32],
    ta: bool,
    b: &[f32],
    tb: bool,
    r: usize,
    k: usize,
    q: usize,
    beta: f32,
) {
    let (ars, acs) = if ta { (1, r) } else { (k, 1) };
    let (brs, bcs) = if tb { (1, k) } else { (q, 1) };
    // nalgebra 0.35 hands a product to matrixmultiply only when `r`, `q` and `k` all exceed 5;
    // its own path for smaller ones ignores a row stride other than 1 and writes outside the
    // view (seen under valgrind), so those are summed here.
    if r <= 5 || q <= 5 || k <= 5 {
        for i in 0..r {
            for j in 0..q {
                let sum: f32 = (0..k)
                    .map(|t| a[i * ars + t * acs] * b[t * brs + j * bcs])
                    .sum();
                c[i * q + j] = if beta == 0.0 {
                    sum
                } else {
                    beta * c[i * q + j] + sum
                };
            }
        }
        return;
    }
    let a =
        MatrixView::<f32, Dyn, Dyn, Dyn, Dyn>::from_slice_with_strides(&a[..r * k], r, k, ars, acs);
    let b =
        MatrixView::<f32, Dyn, Dyn, Dyn, Dyn>::from_slice_with_strides(&b[..k * q], k, q, brs, bcs);
    let mut c = MatrixViewMut::<f32, Dyn, Dyn, Dyn, Dyn>::from_slice_with_strides_mut(
        &mut c[..r * q],
        r,
        q,
        q,
        1,
    );
    c.gemm(1.0, &a, &b, beta);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plain(a: &[f32], b: &[f32], r: usize, k: usize, q: usize) -> Vec<f32> {
        let mut c = vec![0.0; r * q];
        for i in 0..r {
            for j in 0..q {
                c[i * q + j] = (0..k).map(|t| a[i * k + t] * b[t * q + j]).sum();
            }
        }
        c
    }

    fn transpose(a: &[f32], r: usize, c: usize) -> Vec<f32> {
        let mut t = vec![0.0; r * c];
        for i in 0..r {
            for j in 0..c {
                t[j * r + i] = a[i * c + j];
            }
        }
        t
    }

    #[test]
    fn products_of_row_major_buffers_match_a_plain_loop_with_every_transpose() {
        // matrixmultiply's path, and the plain sums for a dimension of 5 or less.
        for (r, k, q) in [(9, 7, 11), (3, 7, 11), (9, 2, 11), (9, 7, 4)] {
            check_products(r, k, q);
        }
    }

    fn check_products(r: usize, k: usize, q: usize) {
        let a: Vec<f32> = (0..r * k).map(|i| ((i * 37) % 17) as f32 - 8.0).collect();
        let b: Vec<f32> = (0..k * q).map(|i| ((i * 11) % 13) as f32 - 6.0).collect();
        let want = plain(&a, &b, r, k, q);
        for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
            let aa = if ta { transpose(&a, r, k) } else { a.clone() };
            let bb = if tb { transpose(&b, k, q) } else { b.clone() };
            let mut c = vec![1.0; r * q];
            gemm(&mut c, &aa, ta, &bb, tb, r, k, q);
            let shifted: Vec<f32> = want.iter().map(|v| v + 1.0).collect();
            assert_eq!(c, shifted, "ta {ta} tb {tb}");
        }
    }
}
