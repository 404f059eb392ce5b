//! Linear layers and matrix products, through the fused product on flex.
//!
//! burn's `Linear::forward` is a matmul and a bias add; on flex its matmul
//! output (and those of its backward) are each zeroed and copied once before
//! gemm writes them (see [`super::fused::FusedOps::matmul`]). [`linear`]
//! is the same map with the product written straight into its tensor, and
//! the layer's parameters stay burn's `Linear`, so records are unchanged.

use burn::nn::Linear;
use burn::tensor::Tensor;

/// `x W + b` for `x` [.., d_in] and a `Linear` layer (W [d_in, d_out]) -> [.., d_out].
pub fn linear<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    if let Some(fused) = crate::kernels::fused(&x.device()) {
        let mut dims = x.dims();
        let d_in = dims[D - 1];
        let rows = dims[..D - 1].iter().product();
        let weight = layer.weight.val();
        let d_out = weight.dims()[1];
        let mut y = fused.matmul(x.reshape([rows, d_in]), weight);
        if let Some(bias) = &layer.bias {
            y = y + bias.val().reshape([1, d_out]);
        }
        dims[D - 1] = d_out;
        return y.reshape(dims);
    }
    layer.forward(x)
}

/// `a.matmul(b)` for a [.., M, K] and b [.., K, N] with the same leading
/// dimensions, through the fused product on flex (which reads views, such
/// as split heads and `swap_dims` transposes, without copying them).
pub fn matmul<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> Tensor<D> {
    if let Some(fused) = crate::kernels::fused(&a.device()) {
        return fused.matmul(a, b);
    }
    a.matmul(b)
}
