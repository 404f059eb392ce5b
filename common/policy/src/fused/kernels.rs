//! The row kernels on plain slices, one row of `n` at a time, each compiled
//! for the baseline CPU and for AVX2 with FMA (picked at run time); and the
//! batched matrix product on gemm (which picks its own kernels).

use crate::fastmath::{dot, exp_in_place, masked_max, masked_shifted_exp_in_place, scaled_tanh_in_place, sum};
use crate::numerics::MASKED;

/// x <- masked softmax of x; `rows[r]` is row r's row of `allowed`.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
pub fn softmax(x: &mut [f32], allowed: &[f32], rows: &[usize], n: usize) {
    for (r, y) in x.chunks_exact_mut(n).enumerate() {
        let a = &allowed[rows[r] * n..][..n];
        let max = finite_or_zero(masked_max(y, a));
        masked_shifted_exp_in_place(y, a, max);
        let total = sum(y);
        let inv = if total > 0.0 { 1.0 / total } else { 0.0 };
        y.iter_mut().for_each(|v| *v *= inv);
    }
}

/// dy <- dx = y (dy - sum dy y), row-wise.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
pub fn softmax_backward(y: &[f32], dy: &mut [f32], n: usize) {
    for (y, g) in y.chunks_exact(n).zip(dy.chunks_exact_mut(n)) {
        let d = dot(y, g);
        for (g, &y) in g.iter_mut().zip(y) {
            *g = y * (*g - d);
        }
    }
}

/// x <- masked log-softmax of C tanh(x) (of x when `clip` is 0).
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
pub fn log_softmax(x: &mut [f32], allowed: &[f32], rows: &[usize], n: usize, clip: f32) {
    let mut e = vec![0f32; n];
    for (r, row) in x.chunks_exact_mut(n).enumerate() {
        let a = &allowed[rows[r] * n..][..n];
        if clip > 0.0 {
            scaled_tanh_in_place(row, clip);
        }
        let max = finite_or_zero(masked_max(row, a));
        e.copy_from_slice(row);
        masked_shifted_exp_in_place(&mut e, a, max);
        let lse = max + sum(&e).ln();
        for (v, &a) in row.iter_mut().zip(a) {
            *v = if a > 0.0 { *v - lse } else { MASKED };
        }
    }
}

/// dl <- dx of [`log_softmax`], from its output `l` and its input `x`.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
pub fn log_softmax_backward(
    l: &[f32],
    x: &[f32],
    allowed: &[f32],
    rows: &[usize],
    n: usize,
    clip: f32,
    dl: &mut [f32],
) {
    let mut p = vec![0f32; n];
    let mut t = vec![0f32; n];
    for (r, dx) in dl.chunks_exact_mut(n).enumerate() {
        let a = &allowed[rows[r] * n..][..n];
        let l = &l[r * n..][..n];
        for ((p, &l), &a) in p.iter_mut().zip(l).zip(a) {
            *p = if a > 0.0 { l } else { -100.0 };
        }
        exp_in_place(&mut p);
        let total = dot(dx, a);
        for ((dx, &p), &a) in dx.iter_mut().zip(&p).zip(a) {
            *dx = a * (*dx - p * total);
        }
        if clip > 0.0 {
            // d(C tanh x)/dx = C (1 - tanh^2 x).
            t.copy_from_slice(&x[r * n..][..n]);
            scaled_tanh_in_place(&mut t, 1.0);
            for (dx, &t) in dx.iter_mut().zip(&t) {
                *dx *= clip * (1.0 - t * t);
            }
        }
    }
}

/// A row with nothing allowed has max -inf: shift by 0 instead (its output is all masked anyway).
#[inline(always)]
fn finite_or_zero(max: f32) -> f32 {
    if max.is_finite() { max } else { 0.0 }
}

/// One factor of a batch of matrix products as gemm reads it: matrix `i`
/// of the batch starts at `offsets[i]` in `data`, and its element (row, col)
/// of op(x) (x or its transpose) sits `row * rs + col * cs` further on. So
/// transposes, and burn's views (`swap_dims`, heads split by a reshape and a
/// swap), are only offsets and strides: nothing is copied.
pub struct Operand<'a> {
    pub data: &'a [f32],
    pub offsets: Vec<usize>,
    /// op(x)'s rows and columns.
    pub dims: [usize; 2],
    pub rs: usize,
    pub cs: usize,
}

/// The products op(a_i) op(b_i) for each matrix i of the batch, row-major
/// [batch, M, N] in one vector.
///
/// The output is written by gemm into a vector that nothing zeroed first,
/// which is the point of this function (see `super::FusedOps::matmul`).
pub fn matmul(a: &Operand, b: &Operand) -> Vec<f32> {
    let ([m, k], [k_b, n]) = (a.dims, b.dims);
    assert_eq!(k, k_b, "matmul: inner dimensions of [{m}, {k}] x [{k_b}, {n}]");
    let batch = a.offsets.len();
    assert_eq!(batch, b.offsets.len(), "matmul: batches of one size");
    for (x, what) in [(a, "a"), (b, "b")] {
        let [r, c] = x.dims;
        if r > 0 && c > 0 {
            let reach = (r - 1) * x.rs + (c - 1) * x.cs;
            assert!(
                x.offsets.iter().all(|&o| o + reach < x.data.len()),
                "matmul: {what}'s strides reach past its storage"
            );
        }
    }
    let size = m * n;
    if k == 0 {
        return vec![0.0; batch * size];
    }
    let mut out: Vec<f32> = Vec::with_capacity(batch * size);
    let c = out.as_mut_ptr();
    for i in 0..batch {
        // SAFETY: the asserts above keep every element each operand's strides
        // reach inside its storage; c's matrix i is its own m n elements. With
        // read_dst false gemm writes every element of c and reads none, so the
        // length can be set once all are written.
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                c.add(i * size),
                1,
                n as isize,
                false,
                a.data.as_ptr().add(a.offsets[i]),
                a.cs as isize,
                a.rs as isize,
                b.data.as_ptr().add(b.offsets[i]),
                b.cs as isize,
                b.rs as isize,
                0.0,
                1.0,
                false,
                false,
                false,
                // One thread: the learner and the rollouts already run one batch chunk per thread.
                gemm::Parallelism::None,
            );
        }
    }
    // SAFETY: all batch matrices were written above.
    unsafe { out.set_len(batch * size) };
    out
}
