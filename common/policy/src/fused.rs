//! Masked softmax and masked (clipped) log-softmax as single operations with
//! hand-written backward passes, and a leaner matrix product, on burn's CPU
//! backend `flex`.
//!
//! Why: written with burn's primitives, a masked softmax over the allowed
//! entries is about eight element-wise passes forward and as many again
//! backward, each a new tensor; in the learner's teacher-forced pass these
//! run over [B, heads, queries, nodes] (every decoding step of every rollout
//! at once), and with libm's scalar `expf`/`tanhf` they took about half of a
//! pdp80 training step. Here each is one sweep over the rows forward and one
//! backward, with the vectorised `exp`/`tanh` of [`super::fastmath`].
//!
//! The maths (rows of the last dimension, `a` the row's allowed mask):
//! * softmax: `y_j = a_j e^{x_j} / sum_k a_k e^{x_k}`; backward
//!   `dx_j = y_j (dy_j - sum_k dy_k y_k)` (zero where masked, as y is).
//! * log-softmax, optionally of `z = C tanh(x)`: `l_j = z_j - log sum_k a_k e^{z_k}`
//!   where allowed, [`MASKED`](crate::numerics::MASKED) elsewhere (a constant: no gradient); backward
//!   `dz_j = a_j (dl_j - p_j sum_k a_k dl_k)` with `p_j = e^{l_j}`, then
//!   `dx_j = dz_j C (1 - tanh^2 x_j)` when clipped.
//!
//! * the pointer decoders' policy over each query's feasible nodes (see
//!   [`pointer`]), the encoder's multi-head attention (see [`attention`]),
//!   its add & instance norm (see [`norm`]) and its feed-forward's bias and
//!   ReLU (see [`bias_relu`]), each its own extension trait.
//!
//! * the (batched) matrix product (see [`FusedOps::matmul`]), for the linear
//!   layers and the attentions ([`super::dense`]): burn-flex's own zeroes and
//!   copies every output before gemm writes it; here gemm writes the output
//!   tensor's vector.
//!
//! Other backends (ndarray, wgpu) take the composed versions in
//! [`super::attention`]; `tests/model.rs` checks both give the same values
//! and gradients.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::{FloatTensor, IntTensor};
use burn::backend::{Autodiff, Backend, Dispatch, DispatchDevice, Flex, backend_extension};
use burn::tensor::{DType, Device, Tensor};

/// The fused row operations. `allowed` is 1.0 / 0.0 with the rank of `x`,
/// each dimension equal to x's or 1 (broadcast), the last equal.
#[backend_extension(Flex, Autodiff)]
pub trait FusedOps: Backend {
    /// Softmax over the allowed entries of each row; 0 elsewhere.
    fn masked_softmax(x: FloatTensor<Self>, allowed: FloatTensor<Self>) -> FloatTensor<Self>;
    /// The gradient of [`FusedOps::masked_softmax`] with respect to x, from its output y.
    fn masked_softmax_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self>;
    /// Log-softmax over the allowed entries of each row of `C tanh(x)`
    /// (`clip` = C), or of x itself when `clip` is 0; [`MASKED`](crate::numerics::MASKED) elsewhere.
    fn masked_log_softmax(x: FloatTensor<Self>, allowed: FloatTensor<Self>, clip: f32) -> FloatTensor<Self>;
    /// The gradient of [`FusedOps::masked_log_softmax`] with respect to x, from its input and output.
    fn masked_log_softmax_backward(
        log_probs: FloatTensor<Self>,
        x: FloatTensor<Self>,
        allowed: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        clip: f32,
    ) -> FloatTensor<Self>;
    /// The batch of matrix products `op(a) op(b)` over the last two
    /// dimensions of two tensors with the same leading (batch) dimensions,
    /// each factor used as given or transposed (`ta`, `tb`). burn-flex builds
    /// each matmul's output with `FlexTensor::empty`, which zeroes a byte
    /// vector and copies it into an aligned buffer: two passes over the output
    /// before gemm writes it (`perf`: 9 % of a pdp20 training step). This one
    /// lets gemm write the tensor's vector directly, reads burn's views
    /// (split heads, `swap_dims` transposes) in place through their strides,
    /// and its backward is two more such products, the transposes being strides.
    fn matmul(a: FloatTensor<Self>, b: FloatTensor<Self>, ta: bool, tb: bool) -> FloatTensor<Self>;
}

/// Whether `device` runs the fused operations (flex, with or without autodiff).
pub fn available(device: &Device) -> bool {
    matches!(device.clone().inner().as_dispatch(), DispatchDevice::Flex(_))
}

/// [`FusedOps::masked_softmax`] on tensors (flex devices only: see [`available`]).
pub fn masked_softmax<const D: usize>(x: Tensor<D>, allowed: Tensor<D>) -> Tensor<D> {
    Tensor::from_dispatch(<Dispatch as FusedOps>::masked_softmax(
        x.into_dispatch(),
        allowed.into_dispatch(),
    ))
}

/// [`FusedOps::masked_log_softmax`] on tensors (flex devices only: see [`available`]).
pub fn masked_log_softmax<const D: usize>(x: Tensor<D>, allowed: Tensor<D>, clip: f32) -> Tensor<D> {
    Tensor::from_dispatch(<Dispatch as FusedOps>::masked_log_softmax(
        x.into_dispatch(),
        allowed.into_dispatch(),
        clip,
    ))
}

/// [`FusedOps::matmul`] on tensors (flex devices only: see [`available`]):
/// a [.., M, K] times b [.., K, N], the same leading dimensions -> [.., M, N].
pub fn matmul<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> Tensor<D> {
    Tensor::from_dispatch(<Dispatch as FusedOps>::matmul(
        a.into_dispatch(),
        b.into_dispatch(),
        false,
        false,
    ))
}

/// A new flex tensor holding `values`. Not `FlexTensor::empty`: that zeroes
/// a byte vector and then copies it to an aligned buffer (measured: a tenth
/// of a pdp80 training step in the matmuls' outputs), where `Vec<f32>` is
/// already aligned for f32.
fn tensor(values: Vec<f32>, dims: &[usize]) -> FloatTensor<Flex> {
    FloatTensor::<Flex>::from_data(burn::tensor::TensorData::new(values, dims.to_vec()))
}

/// Row indices as usize (flex stores them as i64 or i32).
fn indices(t: &IntTensor<Flex>) -> Vec<usize> {
    let t = t.to_contiguous();
    match t.dtype() {
        DType::I64 => t.as_slice::<i64>().expect("i64").iter().map(|&i| i as usize).collect(),
        DType::I32 => t.as_slice::<i32>().expect("i32").iter().map(|&i| i as usize).collect(),
        other => panic!("row indices of dtype {other:?}"),
    }
}

/// A float tensor's values, contiguous (copied only when they are not), and its dimensions.
fn values(t: &FloatTensor<Flex>) -> (Vec<usize>, std::borrow::Cow<'_, [f32]>) {
    let dims = t.layout().shape().to_vec();
    match t.as_slice::<f32>() {
        Some(s) => (dims, std::borrow::Cow::Borrowed(s)),
        None => (
            dims,
            std::borrow::Cow::Owned(t.to_contiguous().as_slice::<f32>().expect("f32").to_vec()),
        ),
    }
}

/// The tensor with contiguous storage of exactly its elements, to be
/// overwritten in place: copied when it is a view, shared or strided (burn's
/// `storage_mut` copies on write), reused when it is already its own buffer.
fn owned(t: FloatTensor<Flex>) -> (Vec<usize>, FloatTensor<Flex>) {
    let dims = t.layout().shape().to_vec();
    let contiguous = t.to_contiguous();
    drop(t);
    (dims, contiguous)
}

/// For each row (all but the last dimension) of a tensor of `dims`, the row
/// of the broadcast `allowed` of `allowed_dims` that applies to it.
fn allowed_rows(dims: &[usize], allowed_dims: &[usize]) -> Vec<usize> {
    assert_eq!(dims.len(), allowed_dims.len(), "allowed has the rank of x");
    let lead = dims.len() - 1;
    assert_eq!(dims[lead], allowed_dims[lead], "allowed has x's last dimension");
    for k in 0..lead {
        assert!(
            allowed_dims[k] == dims[k] || allowed_dims[k] == 1,
            "allowed {allowed_dims:?} does not broadcast to {dims:?}"
        );
    }
    let rows: usize = dims[..lead].iter().product();
    (0..rows)
        .map(|r| {
            let (mut rest, mut row, mut stride) = (r, 0, 1);
            for k in (0..lead).rev() {
                let i = rest % dims[k];
                rest /= dims[k];
                if allowed_dims[k] != 1 {
                    row += i * stride;
                }
                stride *= allowed_dims[k];
            }
            row
        })
        .collect()
}

/// The row kernels on plain slices, one row of `n` at a time, each compiled
/// for the baseline CPU and for AVX2 with FMA (picked at run time).
pub mod kernels;

/// The pointer decoders' policy over the feasible nodes only, forward and backward.
pub mod pointer;

/// Multi-head attention on the projections' own layout, forward and backward.
pub mod attention;

/// The encoder's add & instance norm, forward and backward.
pub mod norm;

/// The feed-forward's `relu(z + b)`, forward and backward.
pub mod bias_relu;

/// Adam's update of a parameter and its moments in one sweep.
pub mod adam;

impl FusedOps for Flex {
    fn masked_softmax(x: FloatTensor<Self>, allowed: FloatTensor<Self>) -> FloatTensor<Self> {
        let ((dims, mut y), (adims, a)) = (owned(x), values(&allowed));
        let rows = allowed_rows(&dims, &adims);
        kernels::softmax(y.storage_mut::<f32>(), &a, &rows, dims[dims.len() - 1]);
        y
    }

    fn masked_softmax_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        let ((dims, y), (gdims, mut g)) = (values(&y), owned(grad));
        assert_eq!(dims, gdims, "gradient of the softmax's shape");
        kernels::softmax_backward(&y, g.storage_mut::<f32>(), dims[dims.len() - 1]);
        g
    }

    fn masked_log_softmax(x: FloatTensor<Self>, allowed: FloatTensor<Self>, clip: f32) -> FloatTensor<Self> {
        let ((dims, mut l), (adims, a)) = (owned(x), values(&allowed));
        let rows = allowed_rows(&dims, &adims);
        kernels::log_softmax(l.storage_mut::<f32>(), &a, &rows, dims[dims.len() - 1], clip);
        l
    }

    fn masked_log_softmax_backward(
        log_probs: FloatTensor<Self>,
        x: FloatTensor<Self>,
        allowed: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        clip: f32,
    ) -> FloatTensor<Self> {
        let ((dims, l), (_, x), (adims, a), (_, mut g)) =
            (values(&log_probs), values(&x), values(&allowed), owned(grad));
        let rows = allowed_rows(&dims, &adims);
        kernels::log_softmax_backward(&l, &x, &a, &rows, dims[dims.len() - 1], clip, g.storage_mut::<f32>());
        g
    }

    fn matmul(a: FloatTensor<Self>, b: FloatTensor<Self>, ta: bool, tb: bool) -> FloatTensor<Self> {
        let (ad, bd) = (a.layout().shape().to_vec(), b.layout().shape().to_vec());
        let rank = ad.len();
        assert!(
            rank >= 2 && bd.len() == rank,
            "matmul of {ad:?} and {bd:?}: both of one rank >= 2"
        );
        assert_eq!(ad[..rank - 2], bd[..rank - 2], "matmul: the same leading dimensions");
        let (oa, ob) = (operand(&a, ta), operand(&b, tb));
        let out = kernels::matmul(&oa, &ob);
        let mut dims = ad;
        dims[rank - 2] = oa.dims[0];
        dims[rank - 1] = ob.dims[1];
        tensor(out, &dims)
    }
}

/// op(t) (t, or its transpose when `transpose`) of each matrix in the last
/// two dimensions of `t`, as gemm reads it from t's storage: any strides,
/// so views are read in place.
fn operand(t: &FloatTensor<Flex>, transpose: bool) -> kernels::Operand<'_> {
    assert_eq!(t.dtype(), DType::F32, "matmul of f32 tensors");
    let layout = t.layout();
    let (dims, strides) = (layout.shape().to_vec(), layout.strides());
    assert!(
        strides.iter().all(|&s| s >= 0),
        "matmul of a flipped view (strides {strides:?})"
    );
    let rank = dims.len();
    // Each matrix's start: the leading indices, odometer order, times their strides.
    let mut offsets = vec![layout.start_offset()];
    for (&n, &stride) in dims[..rank - 2].iter().zip(strides) {
        offsets = offsets
            .iter()
            .flat_map(|&o| (0..n).map(move |i| o + i * stride as usize))
            .collect();
    }
    let (r, c) = (dims[rank - 2], dims[rank - 1]);
    let (rs, cs) = (strides[rank - 2] as usize, strides[rank - 1] as usize);
    let (dims, rs, cs) = if transpose { ([c, r], cs, rs) } else { ([r, c], rs, cs) };
    kernels::Operand {
        data: t.storage::<f32>(),
        offsets,
        dims,
        rs,
        cs,
    }
}

/// Autodiff: x (and for the glimpse the two tables) are the inputs with a
/// gradient; masks and row indices are constants.
impl<B: Backend + FusedOps, C: CheckpointStrategy> FusedOps for Autodiff<B, C> {
    fn masked_softmax(x: FloatTensor<Self>, allowed: FloatTensor<Self>) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct SoftmaxBackward;

        impl<B: Backend + FusedOps> Backward<B, 1> for SoftmaxBackward {
            /// The output y.
            type State = FloatTensor<B>;

            fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
                let [parent] = ops.parents;
                let grad = grads.consume::<B>(&ops.node);
                if let Some(parent) = parent {
                    grads.register::<B>(parent.id, B::masked_softmax_backward(ops.state, grad));
                }
            }
        }

        let allowed = allowed.into_primitive();
        match SoftmaxBackward.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let y = B::masked_softmax(x.into_primitive(), allowed);
                prep.finish(y.clone(), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::masked_softmax(x.into_primitive(), allowed)),
        }
    }

    fn masked_softmax_backward(_: FloatTensor<Self>, _: FloatTensor<Self>) -> FloatTensor<Self> {
        unimplemented!("second derivatives of the fused softmax are not needed")
    }

    fn masked_log_softmax(x: FloatTensor<Self>, allowed: FloatTensor<Self>, clip: f32) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct LogSoftmaxBackward;

        impl<B: Backend + FusedOps> Backward<B, 1> for LogSoftmaxBackward {
            /// The output, the input x, allowed and the clip.
            type State = (FloatTensor<B>, FloatTensor<B>, FloatTensor<B>, f32);

            fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
                let [parent] = ops.parents;
                let grad = grads.consume::<B>(&ops.node);
                let (out, x, allowed, clip) = ops.state;
                if let Some(parent) = parent {
                    grads.register::<B>(parent.id, B::masked_log_softmax_backward(out, x, allowed, grad, clip));
                }
            }
        }

        let allowed = allowed.into_primitive();
        match LogSoftmaxBackward.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let x = x.into_primitive();
                let out = B::masked_log_softmax(x.clone(), allowed.clone(), clip);
                prep.finish((out.clone(), x, allowed, clip), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::masked_log_softmax(x.into_primitive(), allowed, clip)),
        }
    }

    fn masked_log_softmax_backward(
        _: FloatTensor<Self>,
        _: FloatTensor<Self>,
        _: FloatTensor<Self>,
        _: FloatTensor<Self>,
        _: f32,
    ) -> FloatTensor<Self> {
        unimplemented!("second derivatives of the fused log-softmax are not needed")
    }
    fn matmul(a: FloatTensor<Self>, b: FloatTensor<Self>, ta: bool, tb: bool) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct MatmulBackward;

        impl<B: Backend + FusedOps> Backward<B, 2> for MatmulBackward {
            /// Both factors and how each was used: each one's gradient needs the other.
            type State = (FloatTensor<B>, FloatTensor<B>, bool, bool);

            fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
                let [pa, pb] = ops.parents;
                let grad = grads.consume::<B>(&ops.node);
                let (a, b, ta, tb) = ops.state;
                // C = op(A) op(B): d op(A) = dC op(B)^T, d op(B) = op(A)^T dC,
                // and a transposed factor's gradient is the transpose of those.
                if let Some(pa) = pa {
                    let da = if ta {
                        B::matmul(b.clone(), grad.clone(), tb, true)
                    } else {
                        B::matmul(grad.clone(), b.clone(), false, !tb)
                    };
                    grads.register::<B>(pa.id, da);
                }
                if let Some(pb) = pb {
                    let db = if tb {
                        B::matmul(grad, a, true, ta)
                    } else {
                        B::matmul(a, grad, !ta, false)
                    };
                    grads.register::<B>(pb.id, db);
                }
            }
        }

        match MatmulBackward
            .prepare::<C>([a.node(), b.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let (a, b) = (a.into_primitive(), b.into_primitive());
                let c = B::matmul(a.clone(), b.clone(), ta, tb);
                prep.finish((a, b, ta, tb), c)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::matmul(a.into_primitive(), b.into_primitive(), ta, tb)),
        }
    }
}
