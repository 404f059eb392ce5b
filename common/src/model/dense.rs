//! Linear layers, through the fused 2-D product on flex.
//!
//! burn's `Linear::forward` is a matmul and a bias add; on flex its matmul
//! output (and those of its backward) are each zeroed and copied once before
//! gemm writes them (see [`super::fused::FusedOps::matmul_2d`]). [`linear`]
//! is the same map with the product written straight into its tensor, and
//! the layer's parameters stay burn's `Linear`, so records are unchanged.

use burn::nn::Linear;
use burn::tensor::Tensor;

/// `x W + b` for `x` [.., d_in] and a `Linear` layer (W [d_in, d_out]) -> [.., d_out].
pub fn linear<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    #[cfg(feature = "flex")]
    if super::fused::available(&x.device()) {
        let mut dims = x.dims();
        let d_in = dims[D - 1];
        let rows = dims[..D - 1].iter().product();
        let weight = layer.weight.val();
        let d_out = weight.dims()[1];
        let mut y = super::fused::matmul_2d(x.reshape([rows, d_in]), weight);
        if let Some(bias) = &layer.bias {
            y = y + bias.val().reshape([1, d_out]);
        }
        dims[D - 1] = d_out;
        return y.reshape(dims);
    }
    layer.forward(x)
}
