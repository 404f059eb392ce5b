//! The row kernels on plain slices, one row of `n` at a time, each compiled
//! for the baseline CPU and for AVX2 with FMA (picked at run time).

use crate::model::attention::MASKED;
use crate::model::fastmath::{dot, exp_in_place, masked_max, scaled_tanh_in_place, sum};

/// x <- masked softmax of x; `rows[r]` is row r's row of `allowed`.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
pub fn softmax(x: &mut [f32], allowed: &[f32], rows: &[usize], n: usize) {
    for (r, y) in x.chunks_exact_mut(n).enumerate() {
        let a = &allowed[rows[r] * n..][..n];
        let max = finite_or_zero(masked_max(y, a));
        // Masked entries enter exp as -100 (e^-100 is 0 here, without libm's slow underflow path).
        for (y, &a) in y.iter_mut().zip(a) {
            *y = if a > 0.0 { *y - max } else { -100.0 };
        }
        exp_in_place(y);
        for (y, &a) in y.iter_mut().zip(a) {
            *y *= a;
        }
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
        for ((e, &v), &a) in e.iter_mut().zip(row.iter()).zip(a) {
            *e = if a > 0.0 { v - max } else { -100.0 };
        }
        exp_in_place(&mut e);
        let lse = max + dot(&e, a).ln();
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

/// p [B, heads, Q, N] <- the glimpse weights of [`FusedOps::glimpse_weights`].
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
#[allow(clippy::too_many_arguments)]
pub fn glimpse_weights(
    ta: &[f32],
    tb: &[f32],
    a_rows: &[usize],
    b_rows: &[usize],
    feasible: &[f32],
    [batch, heads, queries, n]: [usize; 4],
    p: &mut [f32],
) {
    let exp_rows = |t: &[f32]| {
        let mut e = t.to_vec();
        for row in e.chunks_exact_mut(n) {
            let max = row.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
            row.iter_mut().for_each(|v| *v -= max);
            exp_in_place(row);
        }
        e
    };
    let (ea, eb) = (exp_rows(ta), exp_rows(tb));
    let row_of = |table: usize, h: usize| (table * heads + h) * n;
    for (k, out) in p.chunks_exact_mut(n).enumerate() {
        let (q, h, b) = (k % queries, (k / queries) % heads, k / (queries * heads));
        let r = b * queries + q;
        let f = &feasible[r * n..][..n];
        let (ia, ib) = (row_of(a_rows[r], h), row_of(b_rows[r], h));
        let total = product_sum(&ea[ia..][..n], &eb[ib..][..n], f, out);
        if total > 1e-20 {
            let inv = 1.0 / total;
            out.iter_mut().for_each(|v| *v *= inv);
        } else {
            // Underflow (or nothing feasible): the exact softmax of this row's scores.
            for ((o, &x), &y) in out.iter_mut().zip(&ta[ia..][..n]).zip(&tb[ib..][..n]) {
                *o = x + y;
            }
            softmax(out, f, &[0], n);
        }
    }
    debug_assert_eq!(p.len(), batch * heads * queries * n);
}

/// (da, db) <- [`FusedOps::glimpse_weights_backward`] from p and dp, both
/// [B, heads, Q, N]; da [RA, heads N] and db [RB, heads N] start zeroed.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
#[allow(clippy::too_many_arguments)]
pub fn glimpse_weights_backward(
    p: &[f32],
    dp: &[f32],
    a_rows: &[usize],
    b_rows: &[usize],
    [heads, queries, n]: [usize; 3],
    da: &mut [f32],
    db: &mut [f32],
) {
    for (k, (p, g)) in p.chunks_exact(n).zip(dp.chunks_exact(n)).enumerate() {
        let (q, h, b) = (k % queries, (k / queries) % heads, k / (queries * heads));
        let r = b * queries + q;
        let d = dot(p, g);
        let ra = &mut da[(a_rows[r] * heads + h) * n..][..n];
        let rb = &mut db[(b_rows[r] * heads + h) * n..][..n];
        for j in 0..n {
            let ds = p[j] * (g[j] - d);
            ra[j] += ds;
            rb[j] += ds;
        }
    }
}

/// out <- a b f element-wise; returns its sum (eight accumulators, as [`dot`]).
#[inline(always)]
fn product_sum(a: &[f32], b: &[f32], f: &[f32], out: &mut [f32]) -> f32 {
    let mut acc = [0f32; 8];
    let mut tail = 0.0;
    let n8 = out.len() / 8 * 8;
    for c in (0..n8).step_by(8) {
        for l in 0..8 {
            let v = a[c + l] * b[c + l] * f[c + l];
            out[c + l] = v;
            acc[l] += v;
        }
    }
    for j in n8..out.len() {
        let v = a[j] * b[j] * f[j];
        out[j] = v;
        tail += v;
    }
    acc.iter().sum::<f32>() + tail
}

/// A row with nothing allowed has max -inf: shift by 0 instead (its output is all masked anyway).
#[inline(always)]
fn finite_or_zero(max: f32) -> f32 {
    if max.is_finite() { max } else { 0.0 }
}

/// `op(a) op(b)` for row-major `a` [a_dims] and `b` [b_dims], each used as
/// given or transposed (`ta`, `tb`: the transpose is only a choice of
/// strides, nothing is copied). Returns the row-major product and its [M, N].
///
/// The output is written by gemm into a vector that nothing zeroed first,
/// which is the point of this function (see `super::FusedOps::matmul_2d`).
pub fn matmul(
    a: &[f32],
    a_dims: [usize; 2],
    ta: bool,
    b: &[f32],
    b_dims: [usize; 2],
    tb: bool,
) -> (Vec<f32>, [usize; 2]) {
    // op(x)'s element (i, l) of a row-major [r, c] x sits at i c + l, or at l c + i transposed.
    let operand = |[r, c]: [usize; 2], t: bool| {
        if t {
            ([c, r], (1, c as isize))
        } else {
            ([r, c], (c as isize, 1))
        }
    };
    let ([m, k], (a_rs, a_cs)) = operand(a_dims, ta);
    let ([k_b, n], (b_rs, b_cs)) = operand(b_dims, tb);
    assert_eq!(
        k,
        k_b,
        "matmul: inner dimensions {a_dims:?}{} x {b_dims:?}{}",
        if ta { "^T" } else { "" },
        if tb { "^T" } else { "" }
    );
    assert_eq!(a.len(), a_dims[0] * a_dims[1], "matmul: a holds {a_dims:?}");
    assert_eq!(b.len(), b_dims[0] * b_dims[1], "matmul: b holds {b_dims:?}");
    if k == 0 {
        return (vec![0.0; m * n], [m, n]);
    }
    let mut c: Vec<f32> = Vec::with_capacity(m * n);
    // SAFETY: the pointers cover a, b and c's m n elements with the strides
    // given; with read_dst false gemm writes every element of c and reads
    // none, so the length can then be set.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            false,
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
            b_cs,
            b_rs,
            0.0,
            1.0,
            false,
            false,
            false,
            // One thread: the learner and the rollouts already run one batch chunk per thread.
            gemm::Parallelism::None,
        );
        c.set_len(m * n);
    }
    (c, [m, n])
}
