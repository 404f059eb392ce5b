//! `exp` and `tanh` over slices, written so the compiler vectorises them.
//!
//! Why: the inference decoder's steps are short (tens of nodes), and libm's
//! scalar `expf`/`tanhf` took a quarter of multi-start greedy at pdp80. These
//! are the classic Cephes reduction (x = k ln 2 + r, |r| <= ln 2 / 2, a degree-6
//! polynomial for e^r, 2^k from the exponent bits) with only adds, multiplies,
//! conversions and selects, so every lane runs the same instructions. Relative
//! error about 2e-7 (tested against libm below), far inside the 1e-4 the
//! decoder is held to.

const LOG2E: f32 = std::f32::consts::LOG2_E;
/// ln 2 split in two so k ln 2 is exact for the k that occur.
const LN2_HI: f32 = 0.693_145_75;
const LN2_LO: f32 = 1.428_606_8e-6;
/// Adding then subtracting 1.5 * 2^23 rounds to the nearest integer (no SSE4.1 `round` needed).
const ROUNDER: f32 = 12_582_912.0;

/// e^x for one lane; below -87.3 it is 0 (as libm's underflow), above 88.3 it saturates.
#[inline(always)]
fn exp_lane(x: f32) -> f32 {
    let xc = x.clamp(-87.3, 88.3);
    let rounded = xc * LOG2E + ROUNDER;
    let k = rounded - ROUNDER;
    let r = (xc - k * LN2_HI) - k * LN2_LO;
    let p = 1.0 + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // 2^k from the integer k held in `rounded`'s low mantissa bits (its ulp
    // is 1): integer lane operations. `k as i32` is a saturating conversion,
    // which the compiler did not vectorise: it took every exp scalar.
    let k_int = rounded.to_bits().wrapping_sub(ROUNDER.to_bits());
    let scale = f32::from_bits(k_int.wrapping_add(127) << 23);
    if x < -87.3 { 0.0 } else { p * scale }
}

/// x <- e^x for every element.
#[inline(always)]
pub fn exp_in_place(x: &mut [f32]) {
    for v in x.iter_mut() {
        *v = exp_lane(*v);
    }
}

/// x <- a e^(x - shift) where the mask a > 0, 0 elsewhere, in one pass (the
/// mask's values, 1 or 0 in practice, are the factors). Masked entries enter
/// `exp` as -100, so a masked huge value cannot overflow.
#[inline(always)]
pub fn masked_shifted_exp_in_place(x: &mut [f32], mask: &[f32], shift: f32) {
    for (v, &a) in x.iter_mut().zip(mask) {
        *v = exp_lane(if a > 0.0 { *v - shift } else { -100.0 }) * a;
    }
}

/// x <- c tanh(x) for every element, as c (1 - 2 / (e^{2x} + 1)).
#[inline(always)]
pub fn scaled_tanh_in_place(x: &mut [f32], c: f32) {
    for v in x.iter_mut() {
        *v = c * (1.0 - 2.0 / (exp_lane(2.0 * *v) + 1.0));
    }
}

/// log(sum e^x), with the maximum shifted out; `buf` is scratch.
#[inline(always)]
pub fn log_sum_exp(x: &[f32], buf: &mut Vec<f32>) -> f32 {
    let mut max = f32::NEG_INFINITY;
    for &v in x {
        max = max.max(v);
    }
    buf.clear();
    buf.resize(x.len(), 0.0);
    for (b, &v) in buf.iter_mut().zip(x) {
        *b = v - max;
    }
    exp_in_place(buf);
    let mut sum = 0.0;
    for &b in buf.iter() {
        sum += b;
    }
    max + sum.ln()
}

/// The sum, with eight accumulators: the compiler keeps them in one vector
/// register (a single running sum would not vectorise, as float addition is
/// not associative).
#[inline(always)]
pub fn sum(x: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let chunks = x.chunks_exact(8);
    let mut tail = 0.0;
    for &v in chunks.remainder() {
        tail += v;
    }
    for c in chunks {
        for l in 0..8 {
            acc[l] += c[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// Dot product. On x86-64 with AVX2 and FMA (checked at run time, once per
/// process by the standard library's cached detection) four vector
/// accumulators of fused multiply-adds: the decoder's logits are one d = 128
/// dot per feasible node and step, and the compiler's own vectorisation of
/// the portable loop below left them a chain of dependent adds that took
/// half of multi-start greedy's decode loop at pdp80.
#[inline(always)]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU has both features, checked just above.
        return unsafe { dot_avx2_fma(a, b) };
    }
    dot_portable(a, b)
}

/// [`dot`] with eight independent accumulators (see [`sum`]).
#[inline(always)]
fn dot_portable(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let mut tail = 0.0;
    for (x, y) in ca.remainder().iter().zip(cb.remainder()) {
        tail += x * y;
    }
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn dot_avx2_fma(a: &[f32], b: &[f32]) -> f32 {
    use std::arch::x86_64::*;
    let n = a.len().min(b.len());
    let (pa, pb) = (a.as_ptr(), b.as_ptr());
    let mut acc = [_mm256_setzero_ps(); 4];
    let mut i = 0;
    // SAFETY (every load below): i + 8 <= n elements of both slices.
    while i + 32 <= n {
        for (k, acc) in acc.iter_mut().enumerate() {
            let (x, y) = unsafe { (_mm256_loadu_ps(pa.add(i + 8 * k)), _mm256_loadu_ps(pb.add(i + 8 * k))) };
            *acc = _mm256_fmadd_ps(x, y, *acc);
        }
        i += 32;
    }
    while i + 8 <= n {
        let (x, y) = unsafe { (_mm256_loadu_ps(pa.add(i)), _mm256_loadu_ps(pb.add(i))) };
        acc[0] = _mm256_fmadd_ps(x, y, acc[0]);
        i += 8;
    }
    let v = _mm256_add_ps(_mm256_add_ps(acc[0], acc[1]), _mm256_add_ps(acc[2], acc[3]));
    let v = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
    let v = _mm_add_ps(v, _mm_movehl_ps(v, v));
    let v = _mm_add_ss(v, _mm_shuffle_ps::<1>(v, v));
    let mut total = _mm_cvtss_f32(v);
    for k in i..n {
        total += a[k] * b[k];
    }
    total
}

/// The maximum of x over the entries where `mask` > 0 (-inf if there is
/// none), eight lanes at a time with selects rather than branches.
#[inline(always)]
pub fn masked_max(x: &[f32], mask: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; 8];
    let (cx, cm) = (x.chunks_exact(8), mask.chunks_exact(8));
    let mut tail = f32::NEG_INFINITY;
    for (&v, &m) in cx.remainder().iter().zip(cm.remainder()) {
        let v = if m > 0.0 { v } else { f32::NEG_INFINITY };
        tail = if v > tail { v } else { tail };
    }
    for (v, m) in cx.zip(cm) {
        for l in 0..8 {
            let v = if m[l] > 0.0 { v[l] } else { f32::NEG_INFINITY };
            acc[l] = if v > acc[l] { v } else { acc[l] };
        }
    }
    acc.iter().fold(tail, |a, &b| if b > a { b } else { a })
}

/// exp(x - row max) of every row of n in `table` (the pointer decoders'
/// compatibility tables, for the inference decoder and the learner's kernels).
#[inline(always)]
pub fn exp_rows(table: &[f32], n: usize) -> Vec<f32> {
    let mut e = table.to_vec();
    for row in e.chunks_exact_mut(n) {
        shift_exp(row);
    }
    e
}

/// x <- exp(x - max x).
#[inline(always)]
pub fn shift_exp(x: &mut [f32]) {
    let max = max_of(x);
    for v in x.iter_mut() {
        *v -= max;
    }
    exp_in_place(x);
}

#[inline(always)]
fn max_of(x: &[f32]) -> f32 {
    let mut max = f32::NEG_INFINITY;
    for &v in x {
        max = max.max(v);
    }
    max
}

/// Whether this CPU has AVX2 and FMA, the features of this crate's
/// hand-written kernels (the standard library caches the answer).
#[inline(always)]
pub fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// out = sum_i w[i ws] rows[list_i] over the nodes of `list`, where node
/// j's row is `rows[j * stride..][..out.len()]` and `ws` the weights' stride.
/// Column blocks of fixed width, each summed in registers over all nodes
/// (two sets of accumulators, even and odd nodes, so consecutive adds do not
/// wait on each other): accumulating into `out` in memory node by node
/// chains every add through a store (measured in the learner's pointer kernels).
#[inline(always)]
pub fn weighted_rows(w: &[f32], ws: usize, list: &[usize], rows: &[f32], stride: usize, out: &mut [f32]) {
    let width = out.len();
    let mut c = 0;
    while c + 32 <= width {
        weighted_block::<32>(w, ws, list, rows, stride, c, &mut out[c..c + 32]);
        c += 32;
    }
    if c + 16 <= width {
        weighted_block::<16>(w, ws, list, rows, stride, c, &mut out[c..c + 16]);
        c += 16;
    }
    if c + 8 <= width {
        weighted_block::<8>(w, ws, list, rows, stride, c, &mut out[c..c + 8]);
        c += 8;
    }
    // Plain loops, not `map` and `sum`: the inference decoder inlines this
    // into its multiversioned decode loop (see `inference`).
    for (k, o) in out.iter_mut().enumerate().skip(c) {
        let mut acc = 0.0;
        for (i, &j) in list.iter().enumerate() {
            acc += w[i * ws] * rows[j * stride + k];
        }
        *o = acc;
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn weighted_block<const W: usize>(
    w: &[f32],
    ws: usize,
    list: &[usize],
    rows: &[f32],
    stride: usize,
    c: usize,
    out: &mut [f32],
) {
    let row = |j: usize| -> &[f32; W] { rows[j * stride + c..][..W].try_into().expect("a block of W") };
    let (mut a0, mut a1) = ([0f32; W], [0f32; W]);
    let pairs = list.len() / 2;
    for i in 0..pairs {
        let (w0, w1) = (w[2 * i * ws], w[(2 * i + 1) * ws]);
        let (r0, r1) = (row(list[2 * i]), row(list[2 * i + 1]));
        for k in 0..W {
            a0[k] += w0 * r0[k];
            a1[k] += w1 * r1[k];
        }
    }
    if list.len() % 2 == 1 {
        let i = list.len() - 1;
        let (wi, r) = (w[i * ws], row(list[i]));
        for k in 0..W {
            a0[k] += wi * r[k];
        }
    }
    for (o, (x, y)) in out.iter_mut().zip(a0.iter().zip(&a1)) {
        *o = x + y;
    }
}

/// `out[h] = a_h . b_h` for each head's slice of dk in rows a and b of d.
#[inline(always)]
pub fn head_dots(a: &[f32], b: &[f32], heads: usize, dk: usize, avx2: bool, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if avx2 && heads == 8 && dk == 16 {
        // SAFETY: the caller's `avx2` says the CPU has AVX2 and FMA ([`has_avx2_fma`]).
        unsafe { head_dots_8x16_avx2_fma(a, b, out) };
        return;
    }
    let _ = avx2;
    for (h, o) in out.iter_mut().enumerate().take(heads) {
        let (a, b) = (&a[h * dk..][..dk], &b[h * dk..][..dk]);
        *o = a.iter().zip(b).map(|(x, y)| x * y).sum();
    }
}

/// [`head_dots`] for 8 heads of 16 on AVX2 with FMA: each head's 16
/// products folded to 8 lanes, then one transposing tree of horizontal adds
/// gives all eight sums in one vector (the compiler kept such dots scalar).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn head_dots_8x16_avx2_fma(a: &[f32], b: &[f32], out: &mut [f32]) {
    use std::arch::x86_64::*;
    assert!(a.len() >= 128 && b.len() >= 128 && out.len() >= 8);
    // SAFETY: loads of 8 within the first 128 floats of a and b, one store of 8 into out: in bounds by the assert.
    unsafe {
        let s: [__m256; 8] = std::array::from_fn(|h| {
            let (pa, pb) = (a.as_ptr().add(h * 16), b.as_ptr().add(h * 16));
            _mm256_fmadd_ps(
                _mm256_loadu_ps(pa.add(8)),
                _mm256_loadu_ps(pb.add(8)),
                _mm256_mul_ps(_mm256_loadu_ps(pa), _mm256_loadu_ps(pb)),
            )
        });
        let (t0, t1) = (_mm256_hadd_ps(s[0], s[1]), _mm256_hadd_ps(s[2], s[3]));
        let (t2, t3) = (_mm256_hadd_ps(s[4], s[5]), _mm256_hadd_ps(s[6], s[7]));
        let (u0, u1) = (_mm256_hadd_ps(t0, t1), _mm256_hadd_ps(t2, t3));
        // u0 = [s0..s3 over lanes 0-3 | s0..s3 over lanes 4-7], u1 the same for s4..s7.
        let sums = _mm256_add_ps(
            _mm256_permute2f128_ps(u0, u1, 0x20),
            _mm256_permute2f128_ps(u0, u1, 0x31),
        );
        _mm256_storeu_ps(out.as_mut_ptr(), sums);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_matches_libm_to_a_few_ulp_and_underflows_to_zero() {
        let xs: Vec<f32> = (-1997..=2000)
            .map(|i| i as f32 * 0.0437)
            .chain([0.0, -87.29, 88.0])
            .collect();
        let mut got = xs.clone();
        exp_in_place(&mut got);
        for (x, g) in xs.iter().zip(&got) {
            let want = (*x as f64).exp();
            assert!(((*g as f64) - want).abs() <= 4e-7 * want, "exp({x}) = {g}, libm {want}");
        }
        let mut tiny = [-87.4f32, -90.0, -1e9, f32::NEG_INFINITY];
        exp_in_place(&mut tiny);
        assert_eq!(tiny, [0.0; 4]);
    }

    #[test]
    fn masked_shifted_exp_zeroes_the_masked_entries() {
        let mut x = [1.0f32, 2.0, 1e30, -3.0, 0.5];
        let mask = [1.0f32, 0.0, 0.0, 1.0, 1.0];
        masked_shifted_exp_in_place(&mut x, &mask, 1.0);
        let want = [1.0, 0.0, 0.0, (-4.0f64).exp(), (-0.5f64).exp()];
        for (g, w) in x.iter().zip(want) {
            assert!(((*g as f64) - w).abs() <= 1e-6 * w.max(1.0), "{x:?}");
        }
    }

    #[test]
    fn tanh_matches_libm_and_saturates() {
        let xs: Vec<f32> = (-3000..=3000)
            .map(|i| i as f32 * 0.01)
            .chain([-1e6, 1e6, 1e-8])
            .collect();
        let mut got = xs.clone();
        scaled_tanh_in_place(&mut got, 10.0);
        for (x, g) in xs.iter().zip(&got) {
            let want = 10.0 * (*x as f64).tanh();
            assert!(((*g as f64) - want).abs() < 1e-5, "10 tanh({x}) = {g}, libm {want}");
        }
    }

    #[test]
    fn log_sum_exp_shifts_out_the_maximum() {
        let x = [1000.0f32, 999.0, 0.0];
        let want = 1000.0 + (1.0 + (-1.0f64).exp() + (-1000.0f64).exp()).ln();
        assert!((log_sum_exp(&x, &mut Vec::new()) as f64 - want).abs() < 1e-4);
    }

    #[test]
    fn dot_handles_blocks_and_tails() {
        // Small integers: every order of summation gives the same exact sum.
        for len in [0, 5, 21, 32, 45, 128, 131] {
            let a: Vec<f32> = (0..len).map(|i| (i % 13) as f32).collect();
            let b: Vec<f32> = (0..len).map(|i| (i % 4) as f32 - 1.0).collect();
            let want: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            assert_eq!(dot(&a, &b), want, "length {len}");
            assert_eq!(dot_portable(&a, &b), want, "length {len}");
        }
    }

    #[test]
    fn sum_and_masked_max_handle_tails_and_masks() {
        let x: Vec<f32> = (0..21).map(|i| ((i * 7) % 11) as f32 - 5.0).collect();
        let mask: Vec<f32> = (0..21).map(|i| (i % 3 != 0) as u8 as f32).collect();
        assert_eq!(sum(&x), x.iter().sum::<f32>());
        let want = x
            .iter()
            .zip(&mask)
            .filter(|(_, m)| **m > 0.0)
            .map(|(v, _)| *v)
            .fold(f32::NEG_INFINITY, f32::max);
        assert_eq!(masked_max(&x, &mask), want);
        assert_eq!(masked_max(&x, &[0.0; 21]), f32::NEG_INFINITY);
    }
}
