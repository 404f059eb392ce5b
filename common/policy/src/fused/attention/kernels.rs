//! The attention's passes on plain slices, one instance at a time and all
//! heads together, compiled for the baseline CPU and for AVX2 with FMA
//! (picked at run time).
//!
//! Layouts: q [B, S, d], k and v [B, T, d] (head h is columns h dk..(h+1) dk;
//! the forward pass reads rows at a [`Rows`] stride, so they may be column
//! blocks of one projection; backward reads them contiguous), the weights w [B, S, T, heads] (node-major: a key's heads side by side).
//! For a query s and key t, the heads' scores are one [`head_dots`] of the
//! two d-rows (8 heads of 16: multiply-adds, then one transposing tree of
//! horizontal adds); the softmax over t runs for all heads at once, a key's
//! heads one vector; the weighted sums scale each head's slice of a row.
//!
//! Why not a pass per (instance, head), as the composed path's products
//! are: at 11 or 21 keys of 16 columns, every such pass is mostly set-up,
//! remainders and scalar work around a few hundred multiply-adds. A first
//! version of this kernel did exactly that and ran no faster than a gemm
//! call per head; this one's forward takes 0.19 of the composed path's time
//! at 11 nodes and 0.6-0.8 at 21-81 (`cargo bench -p policy --bench
//! attention`). Its backward, three scaled row updates per (query, key),
//! wins at 11 nodes only: see `FUSED_BACKWARD_MAX_KEYS`.

use crate::fastmath::{exp_in_place, has_avx2_fma, head_dots};

/// The sizes: `mask_rows` is 1 when one mask row serves every query.
#[derive(Clone, Copy, Debug)]
pub struct Dims {
    pub batch: usize,
    pub queries: usize,
    pub keys: usize,
    pub d: usize,
    pub heads: usize,
    pub mask_rows: usize,
}

impl Dims {
    /// Query s's row of the mask.
    fn mask_row<'a>(&self, allowed: &'a [f32], s: usize) -> &'a [f32] {
        let r = if self.mask_rows == 1 { 0 } else { s };
        &allowed[r * self.keys..][..self.keys]
    }
}

/// `$f::<H, DK>(args)` for the shape (heads, d / heads) = `($heads, $dk)`,
/// `$other` for a shape the kernels are not compiled for: the one list of
/// those shapes (the default model has 8 heads of 16), which [`supported`],
/// [`forward`] and [`backward`] all read. With H and DK constants, a key's
/// heads and a head's slice of a row are vectors of a constant length.
macro_rules! by_shape {
    ($heads:expr, $dk:expr, $f:ident($($arg:expr),*), $other:expr) => {
        match ($heads, $dk) {
            (4, 8) => $f::<4, 8>($($arg),*),
            (4, 16) => $f::<4, 16>($($arg),*),
            (4, 32) => $f::<4, 32>($($arg),*),
            (8, 8) => $f::<8, 8>($($arg),*),
            (8, 16) => $f::<8, 16>($($arg),*),
            (8, 32) => $f::<8, 32>($($arg),*),
            _ => $other,
        }
    };
}

/// Whether the kernels are compiled for `heads` heads of `dk` columns
/// (see [`by_shape`]); others take the composed path.
pub fn supported(heads: usize, dk: usize) -> bool {
    fn compiled<const H: usize, const DK: usize>() -> bool {
        true
    }
    by_shape!(heads, dk, compiled(), false)
}

/// A [rows, d] operand of the forward pass (the heads side by side in
/// each row) inside a slice: row r is `data[r stride..][..d]`. The stride
/// is d for a tensor of its own, more for one of several projections side
/// by side (the encoder's joint Q/K/V projection of its branches).
#[derive(Clone, Copy, Debug)]
pub struct Rows<'a> {
    pub data: &'a [f32],
    pub stride: usize,
}

impl<'a> Rows<'a> {
    #[inline(always)]
    fn row(&self, r: usize, d: usize) -> &'a [f32] {
        &self.data[r * self.stride..][..d]
    }

    /// The first `rows` rows as one contiguous [rows, d] vector (what the backward pass reads).
    pub fn contiguous(&self, rows: usize, d: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(rows * d);
        for r in 0..rows {
            out.extend_from_slice(self.row(r, d));
        }
        out
    }
}

/// `y[h dk + c] += a[h] x[h dk + c]`: each head's slice of row x scaled by its own factor.
#[inline(always)]
fn heads_axpy<const DK: usize>(a: &[f32], x: &[f32], y: &mut [f32]) {
    for ((&a, x), y) in a.iter().zip(x.chunks_exact(DK)).zip(y.chunks_exact_mut(DK)) {
        let (x, y): (&[f32; DK], &mut [f32; DK]) = (x.try_into().expect("DK"), y.try_into().expect("DK"));
        for c in 0..DK {
            y[c] = a.mul_add(x[c], y[c]);
        }
    }
}

/// Softmax over t of `scores` [T, heads] for every head at once, over the
/// keys `allowed` (1 / 0) lets through; 0 elsewhere, and all 0 for a head
/// with no allowed key. `max` and `total` are [heads] scratch.
#[inline(always)]
fn softmax_over_keys<const H: usize>(scores: &mut [f32], allowed: &[f32]) {
    let mut max = [f32::NEG_INFINITY; H];
    for (row, &a) in scores.chunks_exact(H).zip(allowed) {
        let row: &[f32; H] = row.try_into().expect("H");
        let a = if a > 0.0 { 0.0 } else { f32::NEG_INFINITY };
        for h in 0..H {
            let x = row[h] + a;
            max[h] = if x > max[h] { x } else { max[h] };
        }
    }
    for m in max.iter_mut() {
        *m = if m.is_finite() { *m } else { 0.0 };
    }
    for (row, &a) in scores.chunks_exact_mut(H).zip(allowed) {
        // Masked keys enter exp as -100 (no overflow from a huge masked score), then weigh 0.
        for (x, &m) in row.iter_mut().zip(&max) {
            *x = if a > 0.0 { *x - m } else { -100.0 };
        }
    }
    // One exp over all T x H scores: over a single key's H, the compiler kept it scalar.
    exp_in_place(scores);
    let mut total = [0f32; H];
    for (row, &a) in scores.chunks_exact_mut(H).zip(allowed) {
        for (x, t) in row.iter_mut().zip(total.iter_mut()) {
            *x *= a;
            *t += *x;
        }
    }
    let inv: [f32; H] = std::array::from_fn(|h| if total[h] > 0.0 { 1.0 / total[h] } else { 0.0 });
    for row in scores.chunks_exact_mut(H) {
        for (x, &inv) in row.iter_mut().zip(&inv) {
            *x *= inv;
        }
    }
}

/// The output added to `out` [B, S, d] and, with `keep`, the weights
/// returned [B, S, T, heads] (for the backward pass; without it, empty:
/// rollouts and evaluation need only one query's weights at a time).
pub fn forward(q: Rows, k: Rows, v: Rows, allowed: &[f32], dims: Dims, keep: bool, out: &mut [f32]) -> Vec<f32> {
    let (avx2, dk) = (has_avx2_fma(), dims.d / dims.heads);
    by_shape!(
        dims.heads,
        dk,
        forward_dk(q, k, v, allowed, dims, keep, out, avx2),
        panic!(
            "attention kernels for {} heads of {dk} columns: see `supported`",
            dims.heads
        )
    )
}

#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
#[allow(clippy::too_many_arguments)]
fn forward_dk<const H: usize, const DK: usize>(
    q: Rows,
    k: Rows,
    v: Rows,
    allowed: &[f32],
    dims: Dims,
    keep: bool,
    out: &mut [f32],
    avx2: bool,
) -> Vec<f32> {
    let Dims {
        batch,
        queries,
        keys,
        d,
        ..
    } = dims;
    let heads = H;
    let scale = 1.0 / (DK as f32).sqrt();
    assert_eq!(out.len(), batch * queries * d, "attention: out is [B, S, d]");
    let mut w = vec![0f32; if keep { batch * queries } else { 1 } * keys * heads];
    for b in 0..batch {
        for s in 0..queries {
            let qs = q.row(b * queries + s, d);
            let at = if keep { (b * queries + s) * keys * heads } else { 0 };
            let ws = &mut w[at..][..keys * heads];
            for (t, wt) in ws.chunks_exact_mut(heads).enumerate() {
                head_dots(qs, k.row(b * keys + t, d), heads, DK, avx2, wt);
            }
            ws.iter_mut().for_each(|x| *x *= scale);
            softmax_over_keys::<H>(ws, dims.mask_row(allowed, s));
            let os = &mut out[(b * queries + s) * d..][..d];
            // Masked keys weigh exactly 0: summed anyway, with no branch.
            for (t, wt) in ws.chunks_exact(heads).enumerate() {
                heads_axpy::<DK>(wt, v.row(b * keys + t, d), os);
            }
        }
    }
    if !keep {
        w.clear();
    }
    w
}

/// The gradients [dq, dk, dv] from the output's gradient `g` [B, S, d].
pub fn backward(q: &[f32], k: &[f32], v: &[f32], w: &[f32], g: &[f32], dims: Dims) -> [Vec<f32>; 3] {
    let (avx2, dk) = (has_avx2_fma(), dims.d / dims.heads);
    by_shape!(
        dims.heads,
        dk,
        backward_dk(q, k, v, w, g, dims, avx2),
        panic!(
            "attention kernels for {} heads of {dk} columns: see `supported`",
            dims.heads
        )
    )
}

#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn backward_dk<const H: usize, const DK: usize>(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    w: &[f32],
    g: &[f32],
    dims: Dims,
    avx2: bool,
) -> [Vec<f32>; 3] {
    let Dims {
        batch,
        queries,
        keys,
        d,
        ..
    } = dims;
    let heads = H;
    let scale = 1.0 / (DK as f32).sqrt();
    let mut dq = vec![0f32; batch * queries * d];
    let (mut dkeys, mut dv) = (vec![0f32; batch * keys * d], vec![0f32; batch * keys * d]);
    let mut ds = vec![0f32; keys * heads];
    for b in 0..batch {
        let kv = b * keys * d..(b + 1) * keys * d;
        let (kb, vb) = (&k[kv.clone()], &v[kv.clone()]);
        let (dkb, dvb) = (&mut dkeys[kv.clone()], &mut dv[kv]);
        for s in 0..queries {
            let at = (b * queries + s) * d;
            let (gs, qs) = (&g[at..][..d], &q[at..][..d]);
            let ws = &w[(b * queries + s) * keys * heads..][..keys * heads];
            // dw_st = do_s . v_t per head, then the softmax's backward, scaled: ds_st.
            for (vt, dst) in vb.chunks_exact(d).zip(ds.chunks_exact_mut(heads)) {
                head_dots(gs, vt, heads, DK, avx2, dst);
            }
            let mut mean = [0f32; H];
            for (wt, dst) in ws.chunks_exact(H).zip(ds.chunks_exact(H)) {
                for h in 0..H {
                    mean[h] = wt[h].mul_add(dst[h], mean[h]);
                }
            }
            for (wt, dst) in ws.chunks_exact(heads).zip(ds.chunks_exact_mut(heads)) {
                for ((x, &w), &m) in dst.iter_mut().zip(wt).zip(mean.iter()) {
                    *x = scale * w * (*x - m);
                }
            }
            let dqs = &mut dq[at..][..d];
            // Masked keys have w = ds = 0: added anyway, with no branch.
            for ((((kt, dkt), dvt), wt), dst) in kb
                .chunks_exact(d)
                .zip(dkb.chunks_exact_mut(d))
                .zip(dvb.chunks_exact_mut(d))
                .zip(ws.chunks_exact(heads))
                .zip(ds.chunks_exact(heads))
            {
                heads_axpy::<DK>(dst, kt, dqs);
                heads_axpy::<DK>(dst, qs, dkt);
                heads_axpy::<DK>(wt, gs, dvt);
            }
        }
    }
    [dq, dkeys, dv]
}
