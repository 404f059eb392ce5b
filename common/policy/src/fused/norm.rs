//! The encoder's "add & instance norm" as one operation on flex, forward and
//! backward: `IN(x + r) gamma + beta`, the statistics over an instance's
//! nodes, per channel.
//!
//! Why: written with burn's operations it is the residual add, two means,
//! a subtraction, a square, a root, a division, the scale and the shift:
//! ten passes over [B, N, d] forward, each a new tensor and an autodiff
//! node, and about as many again backward. Twelve of them per encoder
//! pass (two per layer) made them most of the learner's element-wise time
//! at pdp10, where the nodes are few and the products small. Here it is
//! one sweep over each instance forward and two backward.
//!
//! The maths, per instance and channel (`s = x + r` over the nodes n, N of
//! them; `eps` = [`NORM_EPS`](crate::numerics::NORM_EPS)):
//! * `mu = mean_n s`, `var = mean_n (s - mu)^2`, `inv = 1 / sqrt(var + eps)`,
//!   `xhat = (s - mu) inv`, `y = xhat gamma + beta`;
//!
//! backward, from `dy` (`g = dy gamma`):
//! * `dgamma = sum_{b, n} dy xhat`, `dbeta = sum_{b, n} dy`,
//! * `ds = inv (g - mean_n g - xhat mean_n (g xhat))`, and `dx = dr = ds`.
//!
//! `tests/fused.rs` holds values and the four gradients to the composed
//! [`Normalization`](crate::encoder::Normalization).

use super::{tensor, values};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::tensor::Tensor;

#[backend_extension(Flex, Autodiff)]
pub trait NormOps: Backend {
    /// Instance normalisation of `x + residual` ([B, N, d] both), scaled by
    /// `gamma` and shifted by `beta` ([d] both): [B, N, d].
    fn add_instance_norm(
        x: FloatTensor<Self>,
        residual: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
    ) -> FloatTensor<Self>;
}

/// [`NormOps::add_instance_norm`] on tensors (flex devices only: see [`super::available`]).
pub fn add_instance_norm(x: Tensor<3>, residual: Tensor<3>, gamma: Tensor<1>, beta: Tensor<1>) -> Tensor<3> {
    Tensor::from_dispatch(<Dispatch as NormOps>::add_instance_norm(
        x.into_dispatch(),
        residual.into_dispatch(),
        gamma.into_dispatch(),
        beta.into_dispatch(),
    ))
}

/// The operation's inputs as flex tensors.
#[derive(Clone, Debug)]
struct Inputs {
    x: FloatTensor<Flex>,
    residual: FloatTensor<Flex>,
    gamma: FloatTensor<Flex>,
    beta: FloatTensor<Flex>,
}

/// What backward needs: the normalised values [B, N, d], each (instance,
/// channel)'s `inv` [B, d] and gamma [d].
#[derive(Clone, Debug)]
struct Saved {
    xhat: Vec<f32>,
    inv: Vec<f32>,
    gamma: Vec<f32>,
    dims: [usize; 3],
}

impl Inputs {
    fn dims(&self) -> [usize; 3] {
        let (x, r) = (self.x.shape(), self.residual.shape());
        let [b, n, d] = x[..] else {
            panic!("add_instance_norm: x is [B, N, d], not {x:?}")
        };
        assert_eq!(r[..], x[..], "add_instance_norm: the residual has x's shape");
        assert_eq!(self.gamma.shape()[..], [d], "add_instance_norm: gamma is [d]");
        assert_eq!(self.beta.shape()[..], [d], "add_instance_norm: beta is [d]");
        [b, n, d]
    }

    /// The output and, with `keep`, what backward needs.
    fn forward(&self, keep: bool) -> (FloatTensor<Flex>, Option<Saved>) {
        let dims = self.dims();
        let (x, r, gamma, beta) = (
            values(&self.x).1,
            values(&self.residual).1,
            values(&self.gamma).1,
            values(&self.beta).1,
        );
        let (y, xhat, inv) = kernels::forward(&x, &r, &gamma, &beta, dims, keep);
        let saved = keep.then(|| Saved {
            xhat,
            inv,
            gamma: gamma.into_owned(),
            dims,
        });
        (tensor(y, &dims), saved)
    }
}

impl NormOps for Flex {
    fn add_instance_norm(
        x: FloatTensor<Self>,
        residual: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        Inputs {
            x,
            residual,
            gamma,
            beta,
        }
        .forward(false)
        .0
    }
}

/// Autodiff: all four inputs have gradients (x and the residual the same one).
impl<C: CheckpointStrategy> NormOps for Autodiff<Flex, C> {
    fn add_instance_norm(
        x: FloatTensor<Self>,
        residual: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct NormBackward;

        impl Backward<Flex, 4> for NormBackward {
            type State = Saved;

            fn backward(self, ops: Ops<Self::State, 4>, grads: &mut Gradients, _: &mut Checkpointer) {
                let grad = grads.consume::<Flex>(&ops.node);
                let s = ops.state;
                let [b, n, d] = s.dims;
                let (dims, g) = values(&grad);
                assert_eq!(
                    dims[..],
                    s.dims[..],
                    "add_instance_norm: gradient of the output's shape"
                );
                let (ds, dgamma, dbeta) = kernels::backward(&s.xhat, &s.inv, &s.gamma, &g, s.dims);
                let ds = tensor(ds, &[b, n, d]);
                let [x, r, gamma, beta] = ops.parents;
                for (parent, g) in [
                    (x, ds.clone()),
                    (r, ds),
                    (gamma, tensor(dgamma, &[d])),
                    (beta, tensor(dbeta, &[d])),
                ] {
                    if let Some(parent) = parent {
                        grads.register::<Flex>(parent.id, g);
                    }
                }
            }
        }

        let nodes = [x.node(), residual.node(), gamma.node(), beta.node()];
        let inputs = Inputs {
            x: x.into_primitive(),
            residual: residual.into_primitive(),
            gamma: gamma.into_primitive(),
            beta: beta.into_primitive(),
        };
        match NormBackward.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (y, saved) = inputs.forward(true);
                prep.finish(saved.expect("kept for backward"), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(inputs.forward(false).0),
        }
    }
}

/// The passes on plain slices, one instance at a time, compiled for the
/// baseline CPU and for AVX2 with FMA (picked at run time). The channels of
/// a node are contiguous, so each pass runs down the nodes adding d-rows:
/// vectors along the channels, no horizontal sums.
mod kernels {
    /// The output y [B, N, d] and, with `keep`, xhat [B, N, d] and inv [B, d]
    /// (empty without).
    pub fn forward(
        x: &[f32],
        r: &[f32],
        gamma: &[f32],
        beta: &[f32],
        [b, n, d]: [usize; 3],
        keep: bool,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let mut y = vec![0f32; b * n * d];
        let mut xhat = if keep { vec![0f32; b * n * d] } else { Vec::new() };
        let mut inv = vec![0f32; b * d];
        for i in 0..b {
            let at = i * n * d..(i + 1) * n * d;
            let s = if keep {
                &mut xhat[at.clone()]
            } else {
                &mut y[at.clone()]
            };
            normalise(&x[at.clone()], &r[at.clone()], s, &mut inv[i * d..][..d], d);
            if keep {
                scale_shift(&xhat[at.clone()], gamma, beta, &mut y[at]);
            } else {
                scale_shift_in_place(&mut y[at], gamma, beta);
            }
        }
        if !keep {
            inv.clear();
        }
        (y, xhat, inv)
    }

    /// `s = (x + r - mu) inv` for one instance's rows, and its `inv` [d].
    #[multiversion::multiversion(targets("x86_64+avx2+fma"))]
    fn normalise(x: &[f32], r: &[f32], s: &mut [f32], inv: &mut [f32], d: usize) {
        let n = (x.len() / d) as f32;
        let mut mean = vec![0f32; d];
        for ((x, r), s) in x.chunks_exact(d).zip(r.chunks_exact(d)).zip(s.chunks_exact_mut(d)) {
            for c in 0..d {
                s[c] = x[c] + r[c];
                mean[c] += s[c];
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        // Two passes, centred then squared, as the composed path: no cancellation.
        let mut var = vec![0f32; d];
        for s in s.chunks_exact_mut(d) {
            for c in 0..d {
                s[c] -= mean[c];
                var[c] = s[c].mul_add(s[c], var[c]);
            }
        }
        for (inv, v) in inv.iter_mut().zip(&var) {
            *inv = 1.0 / (v / n + crate::numerics::NORM_EPS).sqrt();
        }
        for s in s.chunks_exact_mut(d) {
            for c in 0..d {
                s[c] *= inv[c];
            }
        }
    }

    #[multiversion::multiversion(targets("x86_64+avx2+fma"))]
    fn scale_shift(xhat: &[f32], gamma: &[f32], beta: &[f32], y: &mut [f32]) {
        let d = gamma.len();
        for (x, y) in xhat.chunks_exact(d).zip(y.chunks_exact_mut(d)) {
            for c in 0..d {
                y[c] = x[c].mul_add(gamma[c], beta[c]);
            }
        }
    }

    #[multiversion::multiversion(targets("x86_64+avx2+fma"))]
    fn scale_shift_in_place(y: &mut [f32], gamma: &[f32], beta: &[f32]) {
        let d = gamma.len();
        for y in y.chunks_exact_mut(d) {
            for c in 0..d {
                y[c] = y[c].mul_add(gamma[c], beta[c]);
            }
        }
    }

    /// The gradients [ds (of x and of the residual), dgamma, dbeta] from the output's `g`.
    pub fn backward(
        xhat: &[f32],
        inv: &[f32],
        gamma: &[f32],
        g: &[f32],
        [b, n, d]: [usize; 3],
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let mut ds = vec![0f32; b * n * d];
        let (mut dgamma, mut dbeta) = (vec![0f32; d], vec![0f32; d]);
        for i in 0..b {
            let at = i * n * d..(i + 1) * n * d;
            instance_backward(
                &xhat[at.clone()],
                &g[at.clone()],
                gamma,
                &inv[i * d..][..d],
                &mut ds[at],
                &mut dgamma,
                &mut dbeta,
            );
        }
        (ds, dgamma, dbeta)
    }

    /// One instance: its ds rows, and its terms added to dgamma and dbeta.
    #[multiversion::multiversion(targets("x86_64+avx2+fma"))]
    fn instance_backward(
        xhat: &[f32],
        g: &[f32],
        gamma: &[f32],
        inv: &[f32],
        ds: &mut [f32],
        dgamma: &mut [f32],
        dbeta: &mut [f32],
    ) {
        let d = gamma.len();
        let n = (xhat.len() / d) as f32;
        // Sums over the nodes of dy and dy xhat: dbeta's and dgamma's terms,
        // and (times gamma / N) the means of g and g xhat.
        let (mut sum_g, mut sum_gx) = (vec![0f32; d], vec![0f32; d]);
        for (x, g) in xhat.chunks_exact(d).zip(g.chunks_exact(d)) {
            for c in 0..d {
                sum_g[c] += g[c];
                sum_gx[c] = g[c].mul_add(x[c], sum_gx[c]);
            }
        }
        for c in 0..d {
            dbeta[c] += sum_g[c];
            dgamma[c] += sum_gx[c];
            // Now per channel: the factors of ds = a g - b - e xhat.
            sum_g[c] *= gamma[c] * inv[c] / n;
            sum_gx[c] *= gamma[c] * inv[c] / n;
        }
        let a: Vec<f32> = gamma.iter().zip(inv).map(|(g, i)| g * i).collect();
        for ((x, g), ds) in xhat.chunks_exact(d).zip(g.chunks_exact(d)).zip(ds.chunks_exact_mut(d)) {
            for c in 0..d {
                ds[c] = a[c].mul_add(g[c], -sum_g[c]) - sum_gx[c] * x[c];
            }
        }
    }
}
