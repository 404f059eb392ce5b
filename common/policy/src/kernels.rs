//! The one place that chooses between the fused kernels and burn's composed
//! operations.
//!
//! The fused kernels ([`crate::fused`]) are written for burn's CPU backend
//! `flex` and exist only in builds with the `flex` feature. Every other
//! backend (ndarray, wgpu) runs the same maths as burn's composed
//! operations. A layer asks [`fused`] for the device its tensors live on: a
//! [`Fused`] comes back only when the kernels run there, and its methods are
//! the kernels. So the layers carry no `cfg` of their own, and a build
//! without flex compiles the same layer code, with [`Fused`] a type that has
//! no values.
//!
//! Shapes are the kernels' own; see each one's module.

use burn::tensor::{Device, Int, Tensor};

/// Proof that the fused kernels run on a device: only [`fused`] makes one.
#[derive(Clone, Copy, Debug)]
pub struct Fused(Token);

/// With flex the proof is a unit; without it, a type with no values, so the
/// methods below can never be called and need no kernels to call.
#[cfg(feature = "flex")]
type Token = ();
#[cfg(not(feature = "flex"))]
type Token = std::convert::Infallible;

/// The fused kernels, if `device` runs them (flex, with or without autodiff).
pub fn fused(device: &Device) -> Option<Fused> {
    #[cfg(feature = "flex")]
    {
        crate::fused::available(device).then_some(Fused(()))
    }
    #[cfg(not(feature = "flex"))]
    {
        let _ = device;
        None
    }
}

/// Each method's body: the kernel with flex, and without it the proof's
/// absence (`match` on a value of a type with none).
macro_rules! kernel {
    ($self:ident, $call:expr, $($arg:expr),*) => {{
        #[cfg(feature = "flex")]
        {
            let _ = $self;
            $call
        }
        #[cfg(not(feature = "flex"))]
        {
            let _ = ($($arg),*);
            match $self.0 {}
        }
    }};
}

impl Fused {
    /// [`crate::fused::FusedOps::matmul`]: a [.., M, K] times b [.., K, N] -> [.., M, N].
    pub fn matmul<const D: usize>(self, a: Tensor<D>, b: Tensor<D>) -> Tensor<D> {
        kernel!(self, crate::fused::matmul(a, b), a, b)
    }

    /// [`crate::fused::FusedOps::masked_softmax`] over the last dimension.
    pub fn masked_softmax<const D: usize>(self, x: Tensor<D>, allowed: Tensor<D>) -> Tensor<D> {
        kernel!(self, crate::fused::masked_softmax(x, allowed), x, allowed)
    }

    /// [`crate::fused::FusedOps::masked_log_softmax`] of `clip tanh(x)`, or
    /// of x when `clip` is 0, over the last dimension.
    pub fn masked_log_softmax<const D: usize>(self, x: Tensor<D>, allowed: Tensor<D>, clip: f32) -> Tensor<D> {
        kernel!(
            self,
            crate::fused::masked_log_softmax(x, allowed, clip),
            x,
            allowed,
            clip
        )
    }

    /// Whether the attention kernels run `heads` heads of `dk` columns.
    pub fn attention_supported(self, heads: usize, dk: usize) -> bool {
        kernel!(self, crate::fused::attention::supported(heads, dk), heads, dk)
    }

    /// [`crate::fused::attention::attention`]: multi-head attention with
    /// one mask shared by every instance and head.
    pub fn attention(self, q: Tensor<3>, k: Tensor<3>, v: Tensor<3>, allowed: Tensor<2>, heads: usize) -> Tensor<3> {
        kernel!(
            self,
            crate::fused::attention::attention(q, k, v, allowed, heads),
            q,
            k,
            v,
            allowed,
            heads
        )
    }

    /// [`crate::fused::attention::joint_self_attention`]: the encoder
    /// layer's branches from one Q/K/V product.
    pub fn joint_self_attention(self, qkv: Tensor<3>, allowed: Tensor<3>, heads: usize) -> Tensor<3> {
        kernel!(
            self,
            crate::fused::attention::joint_self_attention(qkv, allowed, heads),
            qkv,
            allowed,
            heads
        )
    }

    /// [`crate::fused::bias_relu::bias_relu`]: relu(z + bias), z [rows, d].
    pub fn bias_relu(self, z: Tensor<2>, bias: Tensor<1>) -> Tensor<2> {
        kernel!(self, crate::fused::bias_relu::bias_relu(z, bias), z, bias)
    }

    /// [`crate::fused::norm::add_instance_norm`]: instance norm of x + residual.
    pub fn add_instance_norm(self, x: Tensor<3>, residual: Tensor<3>, gamma: Tensor<1>, beta: Tensor<1>) -> Tensor<3> {
        kernel!(
            self,
            crate::fused::norm::add_instance_norm(x, residual, gamma, beta),
            x,
            residual,
            gamma,
            beta
        )
    }

    /// [`crate::fused::pointer::pointer_log_probs`]: a pointer decoder's
    /// clipped log-probabilities [B, Q, N] in one operation.
    #[allow(clippy::too_many_arguments)]
    pub fn pointer_log_probs(
        self,
        ta: Tensor<2>,
        tb: Tensor<2>,
        v: Tensor<4>,
        keys: Tensor<3>,
        key_bias: Tensor<3>,
        a_rows: Tensor<1, Int>,
        b_rows: Tensor<1, Int>,
        feasible: Tensor<3>,
        clip: f32,
    ) -> Tensor<3> {
        kernel!(
            self,
            crate::fused::pointer::pointer_log_probs(ta, tb, v, keys, key_bias, a_rows, b_rows, feasible, clip),
            ta,
            tb,
            v,
            keys,
            key_bias,
            a_rows,
            b_rows,
            feasible,
            clip
        )
    }

    /// [`crate::fused::adam::adam_update`]: one Adam update of an untracked
    /// parameter and its moments (all of one shape), in place where they are
    /// not shared; returns the parameter and the two moments.
    #[allow(clippy::too_many_arguments)]
    pub fn adam_update<const D: usize>(
        self,
        param: Tensor<D>,
        grad: Tensor<D>,
        m: Tensor<D>,
        v: Tensor<D>,
        betas: [f32; 2],
        lr: f32,
        c: f32,
        eps_c2: f32,
    ) -> (Tensor<D>, Tensor<D>, Tensor<D>) {
        kernel!(
            self,
            crate::fused::adam::adam_update(param, grad, m, v, betas, lr, c, eps_c2),
            param,
            grad,
            m,
            v,
            betas,
            lr,
            c,
            eps_c2
        )
    }
}
