//! The Dynamic Dual-Decoder (paper Section 4.3): two pointer decoders and the
//! gate that mixes them.

use super::attention::{clipped_log_softmax, merge_heads, split_heads};
use super::dense::{linear, matmul};
use super::inference::PointerArrays;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Int, Tensor};

/// A pointer decoder: an 8-head glimpse of the node embeddings under the
/// feasibility mask, an output projection, and single-head logits
/// `u_i = g . h_i / sqrt(d)`, clipped as `C tanh(u)`, masked, log-softmax.
///
/// Its query is the sum of two linear maps, `W_a a + W_b b`:
/// * intra-cluster decoder: a = h_first (the node by which the route entered
///   its current cluster), b = h_last (the current node);
/// * inter-cluster decoder: a = h_last, b = mean of h over the current node's cluster.
///
/// Both maps are linear, so they are applied once per instance to every
/// node (and cluster mean) in [`PointerDecoder::precompute`], and two more
/// identities save work per query, which matters most in the learner's
/// teacher-forced pass (every step of every rollout at once):
/// * the glimpse's compatibilities are linear in the query, so each head's
///   `(W_a a + W_b b) . k_j = (W_a a) . k_j + (W_b b) . k_j`: two tables of
///   compatibilities, one row per possible a and b; a query adds two rows;
/// * the output projection folds into the logit keys:
///   `(g W_c + b_c) . h_j = g . (W_c h_j) + b_c . h_j`.
#[derive(Module, Debug)]
pub struct PointerDecoder {
    wq_a: Linear,
    wq_b: Linear,
    wk: Linear,
    wv: Linear,
    combine: Linear,
    n_heads: usize,
    logit_clip: f64,
}

/// What a pointer decoder precomputes per batch of instances.
#[derive(Clone, Debug)]
pub struct PointerCache {
    /// [B * N, heads * N]: the glimpse's compatibility table of W_a applied to
    /// every node (see [`compatibilities`]).
    ta: Tensor<2>,
    /// [B * S, heads * N]: the same of W_b applied to every node (S = N) or
    /// cluster mean (S = 3).
    tb: Tensor<2>,
    /// [B, heads, N, dk]
    v: Tensor<4>,
    /// [B, d, N]: the logit keys with the output projection folded in,
    /// W_c h_j / sqrt(d) (W_c as burn stores it, [d_in, d_out]), transposed.
    keys_t: Tensor<3>,
    /// [B, 1, N]: b_c . h_j / sqrt(d).
    key_bias: Tensor<3>,
}

impl PointerDecoder {
    pub fn new(d_model: usize, n_heads: usize, logit_clip: f64, device: &Device) -> Self {
        let lin = || LinearConfig::new(d_model, d_model).with_bias(false).init(device);
        PointerDecoder {
            wq_a: lin(),
            wq_b: lin(),
            wk: lin(),
            wv: lin(),
            combine: LinearConfig::new(d_model, d_model).init(device),
            n_heads,
            logit_clip,
        }
    }

    /// h [B, N, d] (sources of a and the keys), b_source [B, S, d] (sources of b).
    pub fn precompute(&self, h: &Tensor<3>, b_source: &Tensor<3>) -> PointerCache {
        let [b, n, d] = h.dims();
        let heads = self.n_heads;
        let flat = h.clone().reshape([b * n, d]);
        let key_scale = 1.0 / (d as f64).sqrt();
        // u_j = (g W + b_c) . h_j = g . (W h_j) + b_c . h_j, with W [d_in, d_out].
        let keys = matmul(flat.clone(), self.combine.weight.val().transpose()).mul_scalar(key_scale);
        let key_bias = match &self.combine.bias {
            Some(bias) => matmul(flat, bias.val().reshape([d, 1])).mul_scalar(key_scale),
            None => Tensor::zeros([b * n, 1], &h.device()),
        };
        let k_t = split_heads(linear(&self.wk, h.clone()), heads).swap_dims(2, 3);
        PointerCache {
            ta: compatibilities(linear(&self.wq_a, h.clone()), k_t.clone(), heads),
            tb: compatibilities(linear(&self.wq_b, b_source.clone()), k_t, heads),
            v: split_heads(linear(&self.wv, h.clone()), heads),
            keys_t: keys.reshape([b, n, d]).swap_dims(1, 2),
            key_bias: key_bias.reshape([b, 1, n]),
        }
    }

    /// Log-probabilities over the nodes for Q queries per instance.
    /// `a_rows`, `b_rows`: [B * Q] row indices into the flattened caches;
    /// `feasible`: [B, Q, N], 1 feasible, 0 not.
    /// Returns [B, Q, N] (MASKED at infeasible nodes).
    pub fn log_probs(
        &self,
        cache: &PointerCache,
        a_rows: Tensor<1, Int>,
        b_rows: Tensor<1, Int>,
        feasible: Tensor<3>,
    ) -> Tensor<3> {
        if let Some(fused) = crate::kernels::fused(&feasible.device()) {
            return fused.pointer_log_probs(
                cache.ta.clone(),
                cache.tb.clone(),
                cache.v.clone(),
                cache.keys_t.clone().swap_dims(1, 2),
                cache.key_bias.clone(),
                a_rows,
                b_rows,
                feasible,
                self.logit_clip as f32,
            );
        }
        let weights = super::attention::composed::glimpse_weights(
            cache.ta.clone(),
            cache.tb.clone(),
            a_rows,
            b_rows,
            feasible.clone(),
        );
        let glimpse = merge_heads(matmul(weights, cache.v.clone()));
        let u = matmul(glimpse, cache.keys_t.clone()) + cache.key_bias.clone();
        clipped_log_softmax(u, feasible, self.logit_clip)
    }

    /// The cache as plain per-instance arrays for the inference decoder (see [`super::inference`]).
    pub fn arrays(&self, cache: &PointerCache) -> PointerArrays {
        let [_, d, n] = cache.keys_t.dims();
        PointerArrays {
            n_heads: self.n_heads,
            d,
            nodes: n,
            b_rows: cache.tb.dims()[0] / cache.key_bias.dims()[0],
            ta: to_vec(cache.ta.clone()),
            tb: to_vec(cache.tb.clone()),
            v: to_vec(cache.v.clone()),
            keys: to_vec(cache.keys_t.clone().swap_dims(1, 2)),
            key_bias: to_vec(cache.key_bias.clone()),
            logit_clip: self.logit_clip as f32,
        }
    }
}

/// [B * rows, heads * N]: the glimpse's scaled compatibility of each row of
/// `queries` ([B, rows, d], W_a or W_b applied to their sources) with node j
/// in head h (keys `k_t` [B, heads, dk, N]), at [r, h * N + j]: the tables a
/// query's two rows are read from, by the teacher-forced pass and by the
/// inference decoder alike.
fn compatibilities(queries: Tensor<3>, k_t: Tensor<4>, heads: usize) -> Tensor<2> {
    let [b, rows, d] = queries.dims();
    let n = k_t.dims()[3];
    let scale = 1.0 / ((d / heads) as f64).sqrt();
    matmul(split_heads(queries, heads), k_t)
        .mul_scalar(scale)
        .swap_dims(1, 2)
        .reshape([b * rows, heads * n])
}

/// The gate (paper Section 4.3): an MLP over [h_last, mean of the current
/// cluster, mean of the other customer cluster] -> p_stay. Its first layer,
/// Linear(3d, d) on the concatenation, is kept as three d x d blocks (one bias),
/// which is the same map and lets each block be applied once per instance.
#[derive(Module, Debug)]
pub struct Gate {
    w_last: Linear,
    w_current: Linear,
    w_other: Linear,
    out: Linear,
}

#[derive(Clone, Debug)]
pub struct GateCache {
    /// [B * N, d]
    last: Tensor<2>,
    /// [B * 3, d]
    current: Tensor<2>,
    /// [B * 3, d]
    other: Tensor<2>,
}

impl Gate {
    pub fn new(d_model: usize, device: &Device) -> Self {
        Gate {
            w_last: LinearConfig::new(d_model, d_model).init(device),
            w_current: LinearConfig::new(d_model, d_model).with_bias(false).init(device),
            w_other: LinearConfig::new(d_model, d_model).with_bias(false).init(device),
            out: LinearConfig::new(d_model, 1).init(device),
        }
    }

    /// h [B, N, d], clusters [B, 3, d]
    pub fn precompute(&self, h: &Tensor<3>, clusters: &Tensor<3>) -> GateCache {
        let [b, n, d] = h.dims();
        GateCache {
            last: linear(&self.w_last, h.clone()).reshape([b * n, d]),
            current: linear(&self.w_current, clusters.clone()).reshape([b * 3, d]),
            other: linear(&self.w_other, clusters.clone()).reshape([b * 3, d]),
        }
    }

    /// The gate's logit z (p_stay = sigmoid(z)), [B, Q, 1], from [B * Q] row indices.
    pub fn logit(
        &self,
        cache: &GateCache,
        b: usize,
        q: usize,
        last_rows: Tensor<1, Int>,
        current_rows: Tensor<1, Int>,
        other_rows: Tensor<1, Int>,
    ) -> Tensor<3> {
        let hidden = cache.last.clone().select(0, last_rows)
            + cache.current.clone().select(0, current_rows)
            + cache.other.clone().select(0, other_rows);
        linear(&self.out, relu(hidden)).reshape([b, q, 1])
    }
}

/// A tensor's values in row-major order.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec_as::<f32>().expect("float values")
}
