//! The dual decoder for inference (actors' rollouts, `learner eval`): the
//! policy of [`super::Policy::log_probs`], recomputed on plain arrays one
//! instance at a time, touching only the feasible nodes.
//!
//! Why a second implementation: decoding spends almost all of its time in the
//! decoder (97 % of multi-start greedy at pdp80), and a step on burn tensors
//! builds a dozen small tensors and does the whole glimpse for every node.
//! Three identities of the same maths remove most of that work:
//!
//! 1. **Compatibility tables.** A pointer decoder's query is a sum of two
//!    projections, `q = W_a a + W_b b`, so its compatibility with node j is
//!    `(W_a a).k_j + (W_b b).k_j`, and its softmax weight is proportional to
//!    `exp((W_a a).k_j) * exp((W_b b).k_j)`. Both factors are tabulated per
//!    instance for every possible a and b ([`PointerTables`]; the
//!    compatibilities come from one batched matrix product in the tensor
//!    path, here they are only exponentiated); a step multiplies two table
//!    rows. Each row is shifted by its maximum before the
//!    `exp` (the softmax's normaliser absorbs the shift); where the product of
//!    two shifted rows would underflow, the step recomputes the exact scores.
//! 2. **Folded output projection.** The logit `u_j = (W_c g + b_c).h_j / sqrt(d)`
//!    equals `g.(W_c^T h_j) / sqrt(d) + b_c.h_j / sqrt(d)`: one dot product per
//!    node with precomputed keys instead of a d x d map per step.
//! 3. **The gate per node.** The gate reads h_last and the means of the current
//!    and the other cluster, all three fixed by the current node, so p_stay is
//!    one number per node and instance ([`BatchArrays::stay_logit`]).
//!
//! Everything here is `#[inline(always)]` so that it compiles into the
//! rollout's decode loop, which is built for several CPUs (see
//! `rollout::decode_instance`), except the AVX2/FMA glimpse head: Rust does
//! not force-inline a `#[target_feature]` function, so it is a call per head
//! and step, picked at run time.
//!
//! `tests/model.rs` checks these log-probabilities against the tensor path for
//! every variant, mixture and start.

use super::config::Mixture;
use super::fastmath::{dot, exp_rows, has_avx2_fma, log_sum_exp, scaled_tanh_in_place, shift_exp, sum, weighted_rows};
use problem::instance::role_of;

/// One pointer decoder's per-instance inputs for a batch, flattened row-major.
#[derive(Clone, Debug)]
pub struct PointerArrays {
    pub(super) n_heads: usize,
    pub(super) d: usize,
    /// Nodes per instance.
    pub(super) nodes: usize,
    /// Rows of `tb` per instance (nodes for the intra decoder, 3 clusters for the inter one).
    pub(super) b_rows: usize,
    /// [B, N, heads, N]: the glimpse's scaled compatibility (W_a h_a) . k_j / sqrt(dk)
    /// of every a with every node j, per head.
    pub(super) ta: Vec<f32>,
    /// [B, S, heads, N]: the same for every row of W_b's source.
    pub(super) tb: Vec<f32>,
    /// [B, heads, N, dk]
    pub(super) v: Vec<f32>,
    /// [B, N, d]: W_c^T h_j / sqrt(d), the logit keys with the output projection folded in.
    pub(super) keys: Vec<f32>,
    /// [B, N]: b_c . h_j / sqrt(d).
    pub(super) key_bias: Vec<f32>,
    pub(super) logit_clip: f32,
}

/// Everything the decoder needs for a batch of encoded instances.
#[derive(Clone, Debug)]
pub struct BatchArrays {
    pub(super) n_pairs: usize,
    pub(super) intra: PointerArrays,
    /// With the gate, for the dual-decoder variants.
    pub(super) inter: Option<PointerArrays>,
    /// [B, N]: the gate's logit z (p_stay = sigmoid(z)) with the route at each node.
    pub(super) stay_logit: Option<Vec<f32>>,
    pub(super) mixture: Mixture,
}

impl BatchArrays {
    /// The number of instances.
    pub fn batch(&self) -> usize {
        self.intra.key_bias.len() / self.intra.nodes
    }

    /// The decoder of instance `b`: builds its compatibility tables.
    #[inline(always)]
    pub fn instance(&self, b: usize) -> InstanceDecoder<'_> {
        let m = 2 * self.n_pairs + 1;
        InstanceDecoder {
            n_pairs: self.n_pairs,
            intra: PointerTables::new(&self.intra, b),
            inter: self.inter.as_ref().map(|a| PointerTables::new(a, b)),
            stay_logit: self.stay_logit.as_ref().map(|z| &z[b * m..(b + 1) * m]),
            mixture: self.mixture,
            scratch: Scratch::default(),
        }
    }
}

/// One pointer decoder on one instance, with its compatibility tables.
struct PointerTables<'a> {
    arrays: &'a PointerArrays,
    b: usize,
    /// [N, heads, N]: this instance's rows of `arrays.ta`.
    ta: &'a [f32],
    /// [S, heads, N]: this instance's rows of `arrays.tb`.
    tb: &'a [f32],
    /// [N, heads, N]: exp(ta - row max).
    ea: Vec<f32>,
    /// [S, heads, N]: exp(tb - row max).
    eb: Vec<f32>,
}

/// Buffers reused across steps.
#[derive(Default)]
struct Scratch {
    /// [F] one head's softmax weights, where the tables' product underflows.
    weights: Vec<f32>,
    /// [d]
    glimpse: Vec<f32>,
    /// [F]
    intra: Vec<f32>,
    /// [F]
    inter: Vec<f32>,
    /// [F] for log-sum-exp.
    exps: Vec<f32>,
}

impl<'a> PointerTables<'a> {
    #[inline(always)]
    fn new(arrays: &'a PointerArrays, b: usize) -> Self {
        let (n, row) = (arrays.nodes, arrays.n_heads * arrays.nodes);
        let ta = &arrays.ta[b * n * row..(b + 1) * n * row];
        let tb = &arrays.tb[b * arrays.b_rows * row..(b + 1) * arrays.b_rows * row];
        PointerTables {
            arrays,
            b,
            ta,
            tb,
            ea: exp_rows(ta, n),
            eb: exp_rows(tb, n),
        }
    }

    /// Log-probabilities of the `feasible` nodes (in that order, into `out`)
    /// for the query W_a h_{a} + W_b src_{b}.
    #[inline(always)]
    fn log_probs(&self, a: usize, b_row: usize, feasible: &[usize], s: &mut Scratch, out: &mut Vec<f32>) {
        let p = self.arrays;
        let (n, d, heads) = (p.nodes, p.d, p.n_heads);
        let dk = d / heads;
        s.glimpse.clear();
        s.glimpse.resize(d, 0.0);
        for h in 0..heads {
            let ra = &self.ea[(a * heads + h) * n..][..n];
            let rb = &self.eb[(b_row * heads + h) * n..][..n];
            let v = &p.v[(self.b * heads + h) * n * dk..(self.b * heads + h + 1) * n * dk];
            let out = &mut s.glimpse[h * dk..(h + 1) * dk];
            let total = table_glimpse(ra, rb, feasible, v, out);
            // Both factors are <= 1; their product underflows only when the
            // feasible nodes are far below both rows' maxima: then the exact
            // scores of this head, shifted by their own maximum.
            if total <= 1e-30 {
                let (sa, sb) = (
                    &self.ta[(a * heads + h) * n..][..n],
                    &self.tb[(b_row * heads + h) * n..][..n],
                );
                s.weights.clear();
                s.weights.resize(feasible.len(), 0.0);
                for (w, &j) in s.weights.iter_mut().zip(feasible) {
                    *w = sa[j] + sb[j];
                }
                shift_exp(&mut s.weights);
                weighted_rows(&s.weights, 1, feasible, v, out.len(), out);
                scale(out, 1.0 / sum(&s.weights));
            }
        }
        // Plain loops rather than iterator adaptors here and below: `extend`
        // with `map` compiles to a fold that is not inlined into the
        // multiversioned decode loop, so it would run without AVX2.
        out.clear();
        out.resize(feasible.len(), 0.0);
        let keys = &p.keys[self.b * n * d..];
        let bias = &p.key_bias[self.b * n..];
        for (o, &j) in out.iter_mut().zip(feasible) {
            *o = dot(&s.glimpse, &keys[j * d..(j + 1) * d]) + bias[j];
        }
        scaled_tanh_in_place(out, p.logit_clip);
        log_softmax(out, &mut s.exps);
    }
}

/// The policy on one instance: tables built, ready for any number of steps.
pub struct InstanceDecoder<'a> {
    n_pairs: usize,
    intra: PointerTables<'a>,
    inter: Option<PointerTables<'a>>,
    stay_logit: Option<&'a [f32]>,
    mixture: Mixture,
    scratch: Scratch,
}

impl InstanceDecoder<'_> {
    /// log pi(j | first, last) for each `feasible` node j (into `out`, in that
    /// order; `feasible` non-empty), and p_stay for the dual-decoder variants.
    #[inline(always)]
    pub fn log_probs(&mut self, first: usize, last: usize, feasible: &[usize], out: &mut Vec<f32>) -> Option<f32> {
        let s = &mut self.scratch;
        let mut intra = std::mem::take(&mut s.intra);
        self.intra.log_probs(first, last, feasible, s, &mut intra);
        let (Some(inter), Some(z)) = (&self.inter, self.stay_logit) else {
            out.clear();
            out.extend_from_slice(&intra);
            s.intra = intra;
            return None;
        };
        let cluster = role_of(last, self.n_pairs) as usize;
        let mut lp_inter = std::mem::take(&mut s.inter);
        inter.log_probs(last, cluster, feasible, s, &mut lp_inter);
        let z = z[last];
        // log p_stay and log (1 - p_stay) from the logit, finite at the extremes.
        let (log_stay, log_switch) = (-softplus(-z), -softplus(z));
        out.clear();
        out.resize(feasible.len(), 0.0);
        match self.mixture {
            Mixture::Restricted => {
                // The tensor path's disjoint selectors: the depot keeps P_intra,
                // the current cluster p_stay P_intra, the other (1 - p_stay) P_inter.
                for (o, (&j, (&a, &b))) in out.iter_mut().zip(feasible.iter().zip(intra.iter().zip(&lp_inter))) {
                    *o = if j == 0 {
                        a
                    } else if role_of(j, self.n_pairs) as usize == cluster {
                        a + log_stay
                    } else {
                        b + log_switch
                    };
                }
                log_softmax(out, &mut s.exps);
            }
            Mixture::Plain => {
                for (o, (&a, &b)) in out.iter_mut().zip(intra.iter().zip(&lp_inter)) {
                    *o = log_add_exp(a + log_stay, b + log_switch);
                }
            }
        }
        s.intra = intra;
        s.inter = lp_inter;
        Some(1.0 / (1.0 + (-z).exp()))
    }
}

/// In place: x - log sum exp(x).
#[inline(always)]
fn log_softmax(x: &mut [f32], buf: &mut Vec<f32>) {
    let lse = log_sum_exp(x, buf);
    x.iter_mut().for_each(|v| *v -= lse);
}

/// x <- a x.
#[inline(always)]
fn scale(x: &mut [f32], a: f32) {
    for v in x.iter_mut() {
        *v *= a;
    }
}

/// log(1 + e^x), stably.
fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

fn log_add_exp(a: f32, b: f32) -> f32 {
    a.max(b) + softplus(-(a - b).abs())
}

/// One head's glimpse from the tables: out = sum_j w_j v_j / sum_j w_j over
/// the `feasible` nodes j, with w_j = ra[j] rb[j]; returns sum_j w_j (out
/// is not finite when that underflows to 0: the caller redoes it exactly).
///
/// One pass that forms each weight as it reads the node's row of `v`
/// ([N, out.len()]). For the default head width (d 128 / 8 heads = 16) the
/// row is a fixed-size array, so the accumulators live in registers; two
/// sets of them, for even and odd nodes, so that consecutive adds into one
/// register do not wait for each other.
#[inline(always)]
fn table_glimpse(ra: &[f32], rb: &[f32], feasible: &[usize], v: &[f32], out: &mut [f32]) -> f32 {
    match out.len() {
        #[cfg(target_arch = "x86_64")]
        16 if has_avx2_fma() => {
            // SAFETY: the CPU has both features, checked just above.
            unsafe { table_glimpse_16_avx2_fma(ra, rb, feasible, v, out) }
        }
        16 => table_glimpse_fixed::<16>(ra, rb, feasible, v, out),
        32 => table_glimpse_fixed::<32>(ra, rb, feasible, v, out),
        _ => {
            let mut w = vec![0f32; feasible.len()];
            for (w, &j) in w.iter_mut().zip(feasible) {
                *w = ra[j] * rb[j];
            }
            let total = sum(&w);
            weighted_rows(&w, 1, feasible, v, out.len(), out);
            scale(out, 1.0 / total);
            total
        }
    }
}

#[inline(always)]
fn table_glimpse_fixed<const DK: usize>(ra: &[f32], rb: &[f32], feasible: &[usize], v: &[f32], out: &mut [f32]) -> f32 {
    let row = |j: usize| -> &[f32; DK] { v[j * DK..(j + 1) * DK].try_into().expect("a row of v") };
    let (mut acc0, mut acc1) = ([0f32; DK], [0f32; DK]);
    let (mut t0, mut t1) = (0f32, 0f32);
    let pairs = feasible.chunks_exact(2);
    if let [j] = *pairs.remainder() {
        let w = ra[j] * rb[j];
        let x = row(j);
        for l in 0..DK {
            acc1[l] = w * x[l];
        }
        t1 = w;
    }
    for pair in pairs {
        let (j0, j1) = (pair[0], pair[1]);
        let (w0, w1) = (ra[j0] * rb[j0], ra[j1] * rb[j1]);
        let (x0, x1) = (row(j0), row(j1));
        for l in 0..DK {
            acc0[l] += w0 * x0[l];
            acc1[l] += w1 * x1[l];
        }
        t0 += w0;
        t1 += w1;
    }
    let total = t0 + t1;
    let scale = 1.0 / total;
    for l in 0..DK {
        out[l] = scale * (acc0[l] + acc1[l]);
    }
    total
}

/// [`table_glimpse_fixed`] for 16 channels in fused multiply-adds: a row is
/// two vector registers, and the even and odd nodes' accumulators make four
/// independent chains.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn table_glimpse_16_avx2_fma(ra: &[f32], rb: &[f32], feasible: &[usize], v: &[f32], out: &mut [f32]) -> f32 {
    use std::arch::x86_64::*;
    // The slice index checks the row's bounds; the loads then read its 16 floats.
    let row = |j: usize| v[j * 16..(j + 1) * 16].as_ptr();
    let mut acc = [_mm256_setzero_ps(); 4];
    let (mut t0, mut t1) = (0f32, 0f32);
    let pairs = feasible.chunks_exact(2);
    if let [j] = *pairs.remainder() {
        let w = ra[j] * rb[j];
        let x = row(j);
        // SAFETY: x points at 16 floats.
        let (lo, hi) = unsafe { (_mm256_loadu_ps(x), _mm256_loadu_ps(x.add(8))) };
        acc[2] = _mm256_mul_ps(_mm256_set1_ps(w), lo);
        acc[3] = _mm256_mul_ps(_mm256_set1_ps(w), hi);
        t1 = w;
    }
    for pair in pairs {
        let (j0, j1) = (pair[0], pair[1]);
        let (w0, w1) = (ra[j0] * rb[j0], ra[j1] * rb[j1]);
        let (x0, x1) = (row(j0), row(j1));
        // SAFETY: x0 and x1 point at 16 floats each.
        let (a, b, c, d) = unsafe {
            (
                _mm256_loadu_ps(x0),
                _mm256_loadu_ps(x0.add(8)),
                _mm256_loadu_ps(x1),
                _mm256_loadu_ps(x1.add(8)),
            )
        };
        let (w0v, w1v) = (_mm256_set1_ps(w0), _mm256_set1_ps(w1));
        acc[0] = _mm256_fmadd_ps(w0v, a, acc[0]);
        acc[1] = _mm256_fmadd_ps(w0v, b, acc[1]);
        acc[2] = _mm256_fmadd_ps(w1v, c, acc[2]);
        acc[3] = _mm256_fmadd_ps(w1v, d, acc[3]);
        t0 += w0;
        t1 += w1;
    }
    let total = t0 + t1;
    let scale = _mm256_set1_ps(1.0 / total);
    let out: &mut [f32; 16] = (&mut out[..16]).try_into().expect("16 channels");
    // SAFETY: out holds 16 floats.
    unsafe {
        _mm256_storeu_ps(out.as_mut_ptr(), _mm256_mul_ps(scale, _mm256_add_ps(acc[0], acc[2])));
        _mm256_storeu_ps(
            out.as_mut_ptr().add(8),
            _mm256_mul_ps(scale, _mm256_add_ps(acc[1], acc[3])),
        );
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The projected queries and keys the tables of [`arrays`] come from.
    struct Raw {
        qa: Vec<f32>,
        qb: Vec<f32>,
        /// [heads, N, dk]
        k: Vec<f32>,
    }

    /// One instance of 3 pairs, 2 heads of 2 channels, hand-made arrays.
    fn arrays(compat_boost: f32) -> (PointerArrays, Raw) {
        let (n, d) = (7, 4);
        let mut qa: Vec<f32> = (0..n * d).map(|i| ((i * 7) % 5) as f32 * 0.3 - 0.6).collect();
        // A huge compatibility of every query with node 6 (through qa's and k's
        // first channel): the shifted table rows underflow at every other node.
        qa.iter_mut().step_by(d).for_each(|x| *x = compat_boost);
        let mut k: Vec<f32> = (0..2 * n * 2).map(|i| ((i * 3) % 7) as f32 * 0.2 - 0.5).collect();
        for h in 0..2 {
            for j in 0..n {
                k[(h * n + j) * 2] = if j == 6 { 1.0 } else { 0.0 };
            }
        }
        let qb: Vec<f32> = (0..n * d).map(|i| ((i * 5) % 3) as f32 * 0.4 - 0.4).collect();
        // [rows, heads, N] as the tensor path lays the tables out.
        let table = |q: &[f32]| -> Vec<f32> {
            let mut t = Vec::new();
            for row in q.chunks_exact(d) {
                for h in 0..2 {
                    for j in 0..n {
                        let dot: f32 = (0..2).map(|c| row[h * 2 + c] * k[(h * n + j) * 2 + c]).sum();
                        t.push(dot / 2f32.sqrt());
                    }
                }
            }
            t
        };
        let arrays = PointerArrays {
            n_heads: 2,
            d,
            nodes: n,
            b_rows: n,
            ta: table(&qa),
            tb: table(&qb),
            v: (0..2 * n * 2).map(|i| ((i * 11) % 13) as f32 * 0.1 - 0.6).collect(),
            keys: (0..n * d).map(|i| ((i * 13) % 9) as f32 * 0.25 - 1.0).collect(),
            key_bias: (0..n).map(|j| j as f32 * 0.1).collect(),
            logit_clip: 10.0,
        };
        (arrays, Raw { qa, qb, k })
    }

    /// The same log-probabilities straight from the definition, in f64.
    fn direct(p: &PointerArrays, raw: &Raw, a: usize, b: usize, feasible: &[usize]) -> Vec<f64> {
        let (d, dk) = (p.d, p.d / p.n_heads);
        let q: Vec<f64> = (0..d).map(|c| (raw.qa[a * d + c] + raw.qb[b * d + c]) as f64).collect();
        let mut glimpse = vec![0f64; d];
        for h in 0..p.n_heads {
            let k = |j: usize, t: usize| raw.k[(h * p.nodes + j) * dk + t] as f64;
            let s: Vec<f64> = feasible
                .iter()
                .map(|&j| (0..dk).map(|t| q[h * dk + t] * k(j, t)).sum::<f64>() / (dk as f64).sqrt())
                .collect();
            let max = s.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let total: f64 = s.iter().map(|x| (x - max).exp()).sum();
            for (x, &j) in s.iter().zip(feasible) {
                for t in 0..dk {
                    glimpse[h * dk + t] += (x - max).exp() / total * p.v[(h * p.nodes + j) * dk + t] as f64;
                }
            }
        }
        let x: Vec<f64> = feasible
            .iter()
            .map(|&j| {
                let u = (0..d).map(|c| glimpse[c] * p.keys[j * d + c] as f64).sum::<f64>() + p.key_bias[j] as f64;
                p.logit_clip as f64 * u.tanh()
            })
            .collect();
        let max = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let lse = max + x.iter().map(|v| (v - max).exp()).sum::<f64>().ln();
        x.iter().map(|v| v - lse).collect()
    }

    #[test]
    fn every_glimpse_path_gives_the_weighted_mean_of_the_rows() {
        let n = 9;
        let ra: Vec<f32> = (0..n).map(|j| 0.1 + ((j * 5) % 7) as f32 * 0.13).collect();
        let rb: Vec<f32> = (0..n).map(|j| 0.2 + ((j * 3) % 5) as f32 * 0.17).collect();
        let v: Vec<f32> = (0..n * 16).map(|i| ((i * 11) % 17) as f32 * 0.1 - 0.8).collect();
        // Odd and even counts: the last node of an odd count is done apart.
        for feasible in [vec![4], vec![0, 8], vec![1, 2, 6], vec![0, 1, 2, 3, 5, 6, 7, 8]] {
            let w: Vec<f64> = feasible.iter().map(|&j| ra[j] as f64 * rb[j] as f64).collect();
            let total: f64 = w.iter().sum();
            let want: Vec<f64> = (0..16)
                .map(|c| {
                    w.iter()
                        .zip(&feasible)
                        .map(|(w, &j)| w * v[j * 16 + c] as f64)
                        .sum::<f64>()
                        / total
                })
                .collect();
            let mut paths: Vec<(&str, Vec<f32>, f32)> = Vec::new();
            let mut run = |name, f: &dyn Fn(&mut [f32]) -> f32| {
                let mut out = vec![0f32; 16];
                let t = f(&mut out);
                paths.push((name, out, t));
            };
            run("dispatch", &|o| table_glimpse(&ra, &rb, &feasible, &v, o));
            run("fixed", &|o| table_glimpse_fixed::<16>(&ra, &rb, &feasible, &v, o));
            #[cfg(target_arch = "x86_64")]
            if has_avx2_fma() {
                run("avx2", &|o| unsafe {
                    table_glimpse_16_avx2_fma(&ra, &rb, &feasible, &v, o)
                });
            }
            for (name, out, t) in paths {
                assert!(
                    (t as f64 - total).abs() < 1e-5,
                    "{name} {feasible:?}: total {t} vs {total}"
                );
                for (c, (g, w)) in out.iter().zip(&want).enumerate() {
                    assert!(
                        (*g as f64 - w).abs() < 1e-5,
                        "{name} {feasible:?} channel {c}: {g} vs {w}"
                    );
                }
            }
        }
    }

    #[test]
    fn tables_give_the_definitions_log_probs_even_where_they_underflow() {
        let feasible = [1, 2, 4];
        for boost in [0.5, 400.0] {
            let (p, raw) = arrays(boost);
            let tables = PointerTables::new(&p, 0);
            if boost > 100.0 {
                let row = &tables.ea[(3 * 2) * 7..][..7];
                assert!(row[..6].iter().all(|&e| e == 0.0), "the table row underflows: {row:?}");
            }
            let mut out = Vec::new();
            for (a, b) in [(0, 0), (3, 5), (6, 2)] {
                tables.log_probs(a, b, &feasible, &mut Scratch::default(), &mut out);
                for (got, want) in out.iter().zip(direct(&p, &raw, a, b, &feasible)) {
                    assert!(
                        (*got as f64 - want).abs() < 1e-4,
                        "boost {boost} ({a}, {b}): {got} vs {want}"
                    );
                }
            }
        }
    }
}
