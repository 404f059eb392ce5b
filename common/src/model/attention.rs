//! Multi-head attention written out, because the encoder sums two attention
//! branches *before* one shared output projection (the authors' code), and the
//! decoder's glimpse takes an additive feasibility mask.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Tensor};

/// Additive score for forbidden pairs. With logits clipped to [-C, C] and
/// attention scores of order 10, `exp(-1e9)` is exactly 0 in f32, so this is
/// -inf for every purpose while keeping gradients finite.
pub const MASKED: f32 = -1e9;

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
        let q = split_heads(self.wq.forward(queries), n_heads);
        let k = split_heads(self.wk.forward(keys_values.clone()), n_heads);
        let v = split_heads(self.wv.forward(keys_values), n_heads);
        merge_heads(scaled_dot_product(q, k, v, bias))
    }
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

/// softmax(q k^T / sqrt(dk) + bias) v on [B, heads, S, dk] tensors.
pub fn scaled_dot_product(q: Tensor<4>, k: Tensor<4>, v: Tensor<4>, bias: Option<Tensor<4>>) -> Tensor<4> {
    let dk = q.dims()[3] as f64;
    let mut scores = q.matmul(k.swap_dims(2, 3)).div_scalar(dk.sqrt());
    if let Some(bias) = bias {
        scores = scores + bias;
    }
    softmax(scores, 3).matmul(v)
}
