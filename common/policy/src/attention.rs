//! Multi-head attention written out, because the encoder sums two attention
//! branches *before* one shared output projection (the authors' code), and the
//! decoder's glimpse takes an additive feasibility mask.

use super::dense::{linear, matmul};
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Tensor};

/// The query, key and value projections of one attention branch (no biases,
/// as in the code). The output projection lives with whoever sums branches.
#[derive(Module, Debug)]
pub struct QkvProjection {
    wq: Linear,
    wk: Linear,
    wv: Linear,
}

impl QkvProjection {
    pub fn new(d_model: usize, device: &Device) -> Self {
        let lin = || LinearConfig::new(d_model, d_model).with_bias(false).init(device);
        QkvProjection {
            wq: lin(),
            wk: lin(),
            wv: lin(),
        }
    }

    /// The three weights [d, d], in the order q, k, v.
    pub fn weights(&self) -> [Tensor<2>; 3] {
        [&self.wq, &self.wk, &self.wv].map(|l| l.weight.val())
    }

    /// Attention of `queries` [B, Q, d] over `keys_values` [B, K, d] with an
    /// optional additive `bias` broadcastable to [B, heads, Q, K].
    /// Returns the heads concatenated, [B, Q, d] (before any output projection).
    pub fn attend(
        &self,
        queries: Tensor<3>,
        keys_values: Tensor<3>,
        n_heads: usize,
        bias: Option<Tensor<4>>,
    ) -> Tensor<3> {
        let q = linear(&self.wq, queries);
        let k = linear(&self.wk, keys_values.clone());
        let v = linear(&self.wv, keys_values);
        multi_head(q, k, v, n_heads, bias)
    }
}

/// The most keys for which the learner (autodiff) takes the fused attention.
/// Its backward is a few vector operations per (query, key) pair for all
/// heads, where the composed path's four batched products per head run at
/// gemm's rate once there are enough keys: in interleaved `learner bench
/// --what train` runs the fused pass won at pdp10 (11 keys) and lost at
/// pdp20 (21) and pdp80 (81) (docs/speed.md). Without autodiff (rollouts,
/// evaluation) it was faster at every size.
pub const FUSED_BACKWARD_MAX_KEYS: usize = 16;

/// The heads' [`scaled_dot_product`] of projected queries `q` [B, S, d] over
/// projected keys and values `k`, `v` [B, T, d], concatenated: [B, S, d].
/// `allowed` (1 / 0) broadcasts to [B, heads, S, T].
///
/// On flex, with a mask shared by every instance and head (the encoder's),
/// one fused operation ([`super::fused::attention`]) instead of split heads,
/// two batched products and the merge (same values and gradients: tested):
/// always without autodiff, and with it up to [`FUSED_BACKWARD_MAX_KEYS`].
pub fn multi_head(q: Tensor<3>, k: Tensor<3>, v: Tensor<3>, n_heads: usize, allowed: Option<Tensor<4>>) -> Tensor<3> {
    if let Some(fused) = crate::kernels::fused(&q.device())
        && fused.attention_supported(n_heads, q.dims()[2] / n_heads)
        && (k.dims()[1] <= FUSED_BACKWARD_MAX_KEYS || !(q.is_tracked() || k.is_tracked() || v.is_tracked()))
    {
        let [s, t] = [q.dims()[1], k.dims()[1]];
        let shared = match &allowed {
            None => Some(Tensor::ones([1, t], &q.device())),
            Some(a) => match a.dims() {
                [1, 1, rows, cols] if (rows == s || rows == 1) && cols == t => Some(a.clone().reshape([rows, cols])),
                _ => None,
            },
        };
        if let Some(mask) = shared {
            return fused.attention(q, k, v, mask, n_heads);
        }
    }
    let (q, k, v) = (
        split_heads(q, n_heads),
        split_heads(k, n_heads),
        split_heads(v, n_heads),
    );
    merge_heads(scaled_dot_product(q, k, v, allowed))
}

/// [B, S, d] -> [B, heads, S, d / heads]
pub fn split_heads(x: Tensor<3>, n_heads: usize) -> Tensor<4> {
    let [b, s, d] = x.dims();
    x.reshape([b, s, n_heads, d / n_heads]).swap_dims(1, 2)
}

/// [B, heads, S, dk] -> [B, S, heads * dk]
pub fn merge_heads(x: Tensor<4>) -> Tensor<3> {
    let [b, h, s, dk] = x.dims();
    x.swap_dims(1, 2).reshape([b, s, h * dk])
}

/// softmax(q k^T / sqrt(dk)) v over the allowed keys, on [B, heads, S, dk].
pub fn scaled_dot_product(q: Tensor<4>, k: Tensor<4>, v: Tensor<4>, allowed: Option<Tensor<4>>) -> Tensor<4> {
    let dk = q.dims()[3] as f64;
    let scores = matmul(q, k.swap_dims(2, 3)).div_scalar(dk.sqrt());
    let weights = match (allowed, crate::kernels::fused(&scores.device())) {
        (None, Some(fused)) => {
            // All keys allowed: the fused kernel's backward beats burn's composed softmax.
            let all = Tensor::ones([1, 1, 1, scores.dims()[3]], &scores.device());
            fused.masked_softmax(scores, all)
        }
        (None, None) => softmax(scores, 3),
        (Some(allowed), _) => masked_softmax(scores, allowed, 3),
    };
    matmul(weights, v)
}

/// Softmax over the allowed entries (`allowed`: 1 or 0, broadcastable) of
/// `dim`; masked entries get exactly 0.
///
/// Why not an additive -inf/-1e9 mask and a plain softmax: on the CPU
/// backend, every masked entry then reaches `exp` as a huge negative number,
/// and libm's underflow path (setting errno) made that exp several times
/// slower; here masked entries enter `exp` as 0 and are zeroed afterwards.
pub fn masked_softmax<const D: usize>(x: Tensor<D>, allowed: Tensor<D>, dim: usize) -> Tensor<D> {
    if let Some(fused) = crate::kernels::fused(&x.device())
        && dim == D - 1
    {
        return fused.masked_softmax(x, allowed);
    }
    composed::masked_softmax(x, allowed, dim)
}

/// Log-softmax over the allowed entries; masked entries get [`MASKED`](crate::numerics::MASKED).
pub fn masked_log_softmax<const D: usize>(x: Tensor<D>, allowed: Tensor<D>, dim: usize) -> Tensor<D> {
    if let Some(fused) = crate::kernels::fused(&x.device())
        && dim == D - 1
    {
        return fused.masked_log_softmax(x, allowed, 0.0);
    }
    composed::masked_log_softmax(x, allowed, dim)
}

/// [`masked_log_softmax`] of `clip * tanh(x)` over the last dimension: the
/// pointer decoders' clipped logits.
pub fn clipped_log_softmax<const D: usize>(x: Tensor<D>, allowed: Tensor<D>, clip: f64) -> Tensor<D> {
    if let Some(fused) = crate::kernels::fused(&x.device()) {
        return fused.masked_log_softmax(x, allowed, clip as f32);
    }
    composed::masked_log_softmax(x.tanh().mul_scalar(clip), allowed, D - 1)
}

/// The same operations written with burn's primitives: what backends without
/// the fused kernels (ndarray, wgpu) run, and what tests hold the kernels to.
pub mod composed {
    use crate::numerics::MASKED;
    use burn::tensor::{Int, Tensor};

    /// Softmax over the allowed entries of `dim`; 0 elsewhere.
    pub fn masked_softmax<const D: usize>(x: Tensor<D>, allowed: Tensor<D>, dim: usize) -> Tensor<D> {
        let (e, sum) = masked_exp(x, allowed, dim);
        e / sum
    }

    /// The pointer decoders' glimpse weights [B, heads, Q, N]: both tables'
    /// rows gathered (`ta`, `tb` [rows, heads * N] at `a_rows`, `b_rows` [B * Q]),
    /// added, and the softmax over the feasible nodes (`feasible` [B, Q, N]).
    pub fn glimpse_weights(
        ta: Tensor<2>,
        tb: Tensor<2>,
        a_rows: Tensor<1, Int>,
        b_rows: Tensor<1, Int>,
        feasible: Tensor<3>,
    ) -> Tensor<4> {
        let [b, q, n] = feasible.dims();
        let heads = ta.dims()[1] / n;
        let scores = (ta.select(0, a_rows) + tb.select(0, b_rows))
            .reshape([b, q, heads, n])
            .swap_dims(1, 2);
        masked_softmax(scores, feasible.reshape([b, 1, q, n]), 3)
    }

    /// Log-softmax over the allowed entries of `dim`; [`MASKED`] elsewhere.
    pub fn masked_log_softmax<const D: usize>(x: Tensor<D>, allowed: Tensor<D>, dim: usize) -> Tensor<D> {
        let max = masked_max(x.clone(), allowed.clone(), dim);
        let shifted = (x - max) * allowed.clone();
        let sum = (shifted.clone().exp() * allowed.clone()).sum_dim(dim);
        let forbidden = allowed.clone().neg().add_scalar(1.0);
        (shifted - sum.log()) * allowed + forbidden.mul_scalar(MASKED)
    }

    /// exp(x - max) over the allowed entries (0 elsewhere) and its sum over `dim`.
    fn masked_exp<const D: usize>(x: Tensor<D>, allowed: Tensor<D>, dim: usize) -> (Tensor<D>, Tensor<D>) {
        let max = masked_max(x.clone(), allowed.clone(), dim);
        let e = ((x - max) * allowed.clone()).exp() * allowed;
        let sum = e.clone().sum_dim(dim);
        (e, sum)
    }

    /// The maximum over the allowed entries (detached: it only stabilises).
    fn masked_max<const D: usize>(x: Tensor<D>, allowed: Tensor<D>, dim: usize) -> Tensor<D> {
        let penalty = allowed.neg().add_scalar(1.0).mul_scalar(MASKED);
        (x.detach() + penalty).max_dim(dim)
    }
}
