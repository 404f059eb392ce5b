//! The pointer operation's forward and backward passes on plain slices.
//!
//! Layout: the compatibility tables come in head-major rows ([rows, heads, N],
//! as the inference decoder reads them) and the values as [B, heads, N, dk];
//! here both are turned node-major first ([rows, N, heads] and [B, N, d]),
//! so that one feasible node's eight heads are one vector: its glimpse
//! weights are one product of two table rows, the tables' gradients one add,
//! its value row one contiguous d. Gradients are gathered node-major and
//! turned back at the end. Each pass is compiled for the baseline CPU and
//! for AVX2 with FMA (picked at run time); the default shape (8 heads of 16)
//! is inlined with its sizes as constants.

use super::{Dims, Saved};
use crate::fastmath::{
    dot, exp_in_place, exp_rows, has_avx2_fma, head_dots, log_sum_exp, scaled_tanh_in_place, shift_exp, weighted_rows,
};

/// The inputs as slices.
pub(super) struct Slices<'a> {
    pub ta: &'a [f32],
    pub tb: &'a [f32],
    pub v: &'a [f32],
    pub keys: &'a [f32],
    pub bias: &'a [f32],
    pub a_rows: &'a [usize],
    pub b_rows: &'a [usize],
    pub feasible: &'a [f32],
    pub dims: Dims,
    pub clip: f32,
}

/// The five gradients, each the shape (and layout) of its input.
pub(super) struct Grads {
    pub ta: Vec<f32>,
    pub tb: Vec<f32>,
    pub v: Vec<f32>,
    pub keys: Vec<f32>,
    pub bias: Vec<f32>,
}

/// The indices j with `f[j] > 0`, into `list`. Branch-free: every index is
/// written and the count moves on only for feasible ones, since a mask row
/// is too irregular for the branch predictor.
#[inline(always)]
fn gather_feasible(f: &[f32], list: &mut Vec<usize>) {
    list.resize(f.len(), 0);
    let mut count = 0;
    for (j, &a) in f.iter().enumerate() {
        list[count] = j;
        count += (a > 0.0) as usize;
    }
    list.truncate(count);
}

/// Each [rows, cols] block of `t` (elements of `width` floats) transposed
/// to [cols, rows]: the tables [R, heads, N] <-> [R, N, heads] (width 1) and
/// the values [B, heads, N, dk] <-> [B, N, heads, dk] (width dk).
#[inline(always)]
fn transpose_blocks(t: &[f32], rows: usize, cols: usize, width: usize) -> Vec<f32> {
    let block = rows * cols * width;
    let mut out = vec![0f32; t.len()];
    for (src, dst) in t.chunks_exact(block).zip(out.chunks_exact_mut(block)) {
        for r in 0..rows {
            for c in 0..cols {
                let (from, to) = ((r * cols + c) * width, (c * rows + r) * width);
                dst[to..to + width].copy_from_slice(&src[from..from + width]);
            }
        }
    }
    out
}

/// y += a x. Rows of the default head width (16) and model width (128) go
/// through a local copy of x: the compiler could not rule out that y
/// overlaps x (both reached through other buffers) and unrolled the head's
/// update into 16 scalar multiply-adds in order.
#[inline(always)]
fn axpy(a: f32, x: &[f32], y: &mut [f32]) {
    if x.len() == 16 {
        axpy_fixed::<16>(a, x, y);
    } else if x.len() == 128 {
        axpy_fixed::<128>(a, x, y);
    } else {
        for (y, &x) in y.iter_mut().zip(x) {
            *y += a * x;
        }
    }
}

#[inline(always)]
fn axpy_fixed<const W: usize>(a: f32, x: &[f32], y: &mut [f32]) {
    let x: [f32; W] = x.try_into().expect("W values");
    let y: &mut [f32; W] = y.try_into().expect("W values");
    for k in 0..W {
        y[k] += a * x[k];
    }
}

/// log pi into `l` (prefilled with MASKED) and what backward needs into `saved`.
pub(super) fn forward(x: &Slices, l: &mut [f32], saved: &mut Saved) {
    let Dims { n, heads, d, .. } = x.dims;
    // Each (row, head) of the tables shifted by its maximum and exponentiated, then node-major.
    let node_major_exp = |t: &[f32]| transpose_blocks(&exp_rows(t, n), heads, n, 1);
    let (ea, eb) = (node_major_exp(x.ta), node_major_exp(x.tb));
    let v = transpose_blocks(x.v, heads, n, d / heads);
    let feasible_total = x.feasible.iter().filter(|&&a| a > 0.0).count();
    saved.p.reserve_exact(heads * feasible_total);
    forward_pass(
        x,
        &Layouts {
            ea: &ea,
            eb: &eb,
            v: &v,
        },
        l,
        saved,
    );
}

/// The node-major inputs.
struct Layouts<'a> {
    /// [RA, N, heads], [RB, N, heads]: the tables' exponentials.
    ea: &'a [f32],
    eb: &'a [f32],
    /// [B, N, d]
    v: &'a [f32],
}

/// The default shape (8 heads, d 128) with its sizes as constants, so that
/// the per-node loops over heads and head widths unroll into vectors.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn forward_pass(x: &Slices, y: &Layouts, l: &mut [f32], saved: &mut Saved) {
    let Dims { heads, d, .. } = x.dims;
    if heads == 8 && d == 128 {
        forward_inline(x, y, l, saved, 8, 128);
    } else {
        forward_inline(x, y, l, saved, heads, d);
    }
}

#[inline(always)]
fn forward_inline(x: &Slices, y: &Layouts, l: &mut [f32], saved: &mut Saved, heads: usize, d: usize) {
    let Dims { queries, n, .. } = x.dims;
    let dk = d / heads;
    let (mut list, mut z, mut buf) = (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n));
    let (mut total, mut exact) = (vec![0f32; heads], Vec::with_capacity(n));
    for (r, lrow) in l.chunks_exact_mut(n).enumerate() {
        let b = r / queries;
        gather_feasible(&x.feasible[r * n..][..n], &mut list);
        let nf = list.len();
        if nf == 0 {
            continue;
        }
        let start = saved.p.len();
        saved.p.resize(start + nf * heads, 0.0);
        let w = &mut saved.p[start..][..nf * heads];
        let total = &mut total[..heads];
        total.iter_mut().for_each(|t| *t = 0.0);
        let (a, b_row) = (x.a_rows[r], x.b_rows[r]);
        let row = |j: usize| {
            (
                &y.ea[(a * n + j) * heads..][..heads],
                &y.eb[(b_row * n + j) * heads..][..heads],
            )
        };
        if heads == 8 {
            // A local sum, as in `axpy`: one vector per node, not eight scalars in order.
            let mut sum = [0f32; 8];
            for (wi, &j) in w.chunks_exact_mut(8).zip(&list) {
                let (ra, rb) = row(j);
                let prod: [f32; 8] = std::array::from_fn(|h| ra[h] * rb[h]);
                wi.copy_from_slice(&prod);
                for h in 0..8 {
                    sum[h] += prod[h];
                }
            }
            total.copy_from_slice(&sum);
        } else {
            for (wi, &j) in w.chunks_exact_mut(heads).zip(&list) {
                let (ra, rb) = row(j);
                for h in 0..heads {
                    wi[h] = ra[h] * rb[h];
                    total[h] += wi[h];
                }
            }
        }
        for (h, t) in total.iter_mut().enumerate() {
            if *t <= 1e-20 {
                // The two rows' shifts are far from this query's maximum: its exact scores.
                let (ia, ib) = ((a * heads + h) * n, (b_row * heads + h) * n);
                exact.clear();
                exact.extend(list.iter().map(|&j| x.ta[ia + j] + x.tb[ib + j]));
                shift_exp(&mut exact);
                *t = exact.iter().sum();
                for (wi, &e) in w.chunks_exact_mut(heads).zip(&exact) {
                    wi[h] = e;
                }
            }
            *t = 1.0 / *t;
        }
        let inv = &*total;
        for wi in w.chunks_exact_mut(heads) {
            for h in 0..heads {
                wi[h] *= inv[h];
            }
        }
        let g = &mut saved.glimpse[r * d..][..d];
        let v = &y.v[b * n * d..][..n * d];
        for h in 0..heads {
            weighted_rows(&w[h..], heads, &list, &v[h * dk..], d, &mut g[h * dk..][..dk]);
        }
        z.clear();
        for &j in &list {
            z.push(dot(g, &x.keys[(b * n + j) * d..][..d]) + x.bias[b * n + j]);
        }
        if x.clip > 0.0 {
            scaled_tanh_in_place(&mut z, x.clip);
        }
        let lse = log_sum_exp(&z, &mut buf);
        saved.lse[r] = lse;
        for (&z, &j) in z.iter().zip(&list) {
            lrow[j] = z - lse;
        }
    }
}

/// The five gradients from log pi `l`, what forward saved, and `dl`.
pub(super) fn backward(x: &Slices, l: &[f32], saved: &Saved, dl: &[f32]) -> Grads {
    let Dims { n, heads, d, .. } = x.dims;
    let dk = d / heads;
    let v = transpose_blocks(x.v, heads, n, dk);
    // Node-major gradients of the tables and values, turned back below.
    let (mut gta, mut gtb, mut gv) = (vec![0f32; x.ta.len()], vec![0f32; x.tb.len()], vec![0f32; v.len()]);
    let (mut keys, mut bias) = (vec![0f32; x.keys.len()], vec![0f32; x.bias.len()]);
    let mut node = NodeGrads {
        ta: &mut gta,
        tb: &mut gtb,
        v: &mut gv,
        keys: &mut keys,
        bias: &mut bias,
    };
    backward_pass(x, &v, l, saved, dl, &mut node, has_avx2_fma());
    Grads {
        ta: transpose_blocks(&gta, n, heads, 1),
        tb: transpose_blocks(&gtb, n, heads, 1),
        v: transpose_blocks(&gv, n, heads, dk),
        keys,
        bias,
    }
}

/// The gradients as the backward pass accumulates them: tables [rows, N,
/// heads] and values [B, N, d] node-major, keys and bias as their inputs.
struct NodeGrads<'a> {
    ta: &'a mut [f32],
    tb: &'a mut [f32],
    v: &'a mut [f32],
    keys: &'a mut [f32],
    bias: &'a mut [f32],
}

/// As [`forward_pass`]: the default shape with constant sizes.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn backward_pass(x: &Slices, v: &[f32], l: &[f32], saved: &Saved, dl: &[f32], out: &mut NodeGrads, avx2: bool) {
    let Dims { heads, d, .. } = x.dims;
    if heads == 8 && d == 128 {
        backward_inline(x, v, l, saved, dl, out, 8, 128, avx2);
    } else {
        backward_inline(x, v, l, saved, dl, out, heads, d, avx2);
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn backward_inline(
    x: &Slices,
    v: &[f32],
    l: &[f32],
    saved: &Saved,
    dl: &[f32],
    out: &mut NodeGrads,
    heads: usize,
    d: usize,
    avx2: bool,
) {
    let Dims { queries, n, .. } = x.dims;
    let dk = d / heads;
    let (mut list, mut du, mut dp) = (
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n * heads),
    );
    let (mut dg, mut c) = (vec![0f32; d], vec![0f32; heads]);
    let mut start = 0;
    for r in 0..l.len() / n {
        let b = r / queries;
        gather_feasible(&x.feasible[r * n..][..n], &mut list);
        let nf = list.len();
        if nf == 0 {
            continue;
        }
        let (lrow, dlrow) = (&l[r * n..][..n], &dl[r * n..][..n]);
        // dz = dl - p sum dl, then through C tanh.
        du.clear();
        let mut sum_dl = 0.0;
        for &j in &list {
            du.push(lrow[j]);
            sum_dl += dlrow[j];
        }
        exp_in_place(&mut du);
        let lse = saved.lse[r];
        for (du, &j) in du.iter_mut().zip(&list) {
            let dz = dlrow[j] - *du * sum_dl;
            *du = if x.clip > 0.0 {
                let t = (lrow[j] + lse) / x.clip;
                dz * x.clip * (1.0 - t * t)
            } else {
                dz
            };
        }
        // Through the logits u_j = g . keys_j + bias_j.
        let g = &saved.glimpse[r * d..][..d];
        weighted_rows(&du, 1, &list, &x.keys[b * n * d..][..n * d], d, &mut dg);
        for (&du, &j) in du.iter().zip(&list) {
            axpy(du, g, &mut out.keys[(b * n + j) * d..][..d]);
            out.bias[b * n + j] += du;
        }
        // Through the glimpse: dp_hj = dg_h . v_hj, dv_hj += p_hj dg_h.
        let w = &saved.p[start..][..nf * heads];
        dp.resize(nf * heads, 0.0);
        let c = &mut c[..heads];
        c.iter_mut().for_each(|c| *c = 0.0);
        for ((wi, dpi), &j) in w.chunks_exact(heads).zip(dp.chunks_exact_mut(heads)).zip(&list) {
            let row = (b * n + j) * d;
            head_dots(&dg, &v[row..][..d], heads, dk, avx2, dpi);
            let dv = &mut out.v[row..][..d];
            for h in 0..heads {
                axpy(wi[h], &dg[h * dk..][..dk], &mut dv[h * dk..][..dk]);
                c[h] += wi[h] * dpi[h];
            }
        }
        // Through each head's softmax into both tables' rows: ds = p (dp - sum p dp).
        let (a, b_row) = (x.a_rows[r], x.b_rows[r]);
        for ((wi, dpi), &j) in w.chunks_exact(heads).zip(dp.chunks_exact(heads)).zip(&list) {
            let (ta, tb) = (
                &mut out.ta[(a * n + j) * heads..][..heads],
                &mut out.tb[(b_row * n + j) * heads..][..heads],
            );
            if heads == 8 {
                // Local copies, as in `axpy`: one vector each, not eight scalars in order.
                let (w, dp, c): ([f32; 8], [f32; 8], [f32; 8]) = (
                    wi.try_into().expect("8 heads"),
                    dpi.try_into().expect("8 heads"),
                    (&*c).try_into().expect("8 heads"),
                );
                let ds: [f32; 8] = std::array::from_fn(|h| w[h] * (dp[h] - c[h]));
                for h in 0..8 {
                    ta[h] += ds[h];
                    tb[h] += ds[h];
                }
            } else {
                for h in 0..heads {
                    let ds = wi[h] * (dpi[h] - c[h]);
                    ta[h] += ds;
                    tb[h] += ds;
                }
            }
        }
        start += nf * heads;
    }
}
