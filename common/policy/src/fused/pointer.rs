//! A pointer decoder's policy for a batch of queries as one operation on
//! flex, forward and backward, over each query's feasible nodes only: the
//! learner's teacher-forced pass (every step of every rollout at once).
//!
//! Why: composed of the glimpse weights, two batched products and the
//! clipped log-softmax, each query costs the same over all N nodes, though
//! only its feasible ones carry weight: at a step of a PDP tour the unvisited
//! pickups and the deliveries of picked-up pairs, averaged over a tour a
//! third of N for random tours and 3/8 for tours that take every pickup
//! first. Here each query gathers its feasible nodes once and every
//! product, exponential and gradient runs over them alone; nothing of size
//! [B, heads, Q, N] is built. Measured (docs/speed.md): about 12 % off
//! the pdp80 learner step and 3 % off pdp20's, 30 % less memory: far fewer
//! multiply-adds than the dense products, though not at gemm's efficiency.
//!
//! The maths, per query (instance b, table rows a and b', feasible set F);
//! it is [`crate::decoder::PointerDecoder::log_probs`] term by term:
//! * `p_hj = softmax_{j in F} (ta[a, h, j] + tb[b', h, j])`, the glimpse's
//!   weights in head h (as the inference decoder takes them: exponentials
//!   per table row, shifted by its maximum, a query multiplies two rows, the
//!   exact scores where that product underflows);
//! * `g_h = sum_{j in F} p_hj v[b, h, j]`, the glimpse `g` [d];
//! * `u_j = g . keys[b, j] + bias[b, j]`, `z_j = C tanh(u_j)` (u when C = 0),
//!   `l_j = z_j - log sum_{k in F} e^{z_k}`, [`MASKED`] off F.
//!
//! Backward, from `dl`:
//! * `dz_j = dl_j - e^{l_j} sum_{k in F} dl_k`, `du_j = dz_j C (1 - (z_j / C)^2)`;
//! * `dbias[b, j] += du_j`, `dkeys[b, j] += du_j g`, `dg = sum_j du_j keys[b, j]`;
//! * `dv[b, h, j] += p_hj dg_h`, `dp_hj = dg_h . v[b, h, j]`,
//!   `ds_hj = p_hj (dp_hj - sum_k p_hk dp_hk)`, added to `dta[a, h, j]` and `dtb[b', h, j]`.
//!
//! `tests/fused.rs` holds values and all five gradients to the composed path.

use super::{indices, tensor, values};
use crate::numerics::MASKED;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::{FloatTensor, IntTensor};
use burn::backend::{Autodiff, Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::tensor::{Int, Tensor};

#[backend_extension(Flex, Autodiff)]
pub trait PointerOps: Backend {
    /// log pi [B, Q, N] of a pointer decoder for Q queries per instance
    /// ([`MASKED`] off the feasible nodes): tables `ta` [RA, heads N] and
    /// `tb` [RB, heads N] read at `a_rows` / `b_rows` [B Q], values `v`
    /// [B, heads, N, dk], logit keys `keys` [B, N, d] and `key_bias` [B, 1, N],
    /// `feasible` [B, Q, N] (1 / 0), logits clipped as `clip` tanh (none at 0).
    #[allow(clippy::too_many_arguments)]
    fn pointer_log_probs(
        ta: FloatTensor<Self>,
        tb: FloatTensor<Self>,
        v: FloatTensor<Self>,
        keys: FloatTensor<Self>,
        key_bias: FloatTensor<Self>,
        a_rows: IntTensor<Self>,
        b_rows: IntTensor<Self>,
        feasible: FloatTensor<Self>,
        clip: f32,
    ) -> FloatTensor<Self>;
}

/// [`PointerOps::pointer_log_probs`] on tensors (flex devices only: see [`super::available`]).
#[allow(clippy::too_many_arguments)]
pub fn pointer_log_probs(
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
    Tensor::from_dispatch(<Dispatch as PointerOps>::pointer_log_probs(
        ta.into_dispatch(),
        tb.into_dispatch(),
        v.into_dispatch(),
        keys.into_dispatch(),
        key_bias.into_dispatch(),
        a_rows.into_dispatch(),
        b_rows.into_dispatch(),
        feasible.into_dispatch(),
        clip,
    ))
}

/// The operation's inputs as flex tensors, kept for the backward pass.
#[derive(Clone, Debug)]
struct Inputs {
    ta: FloatTensor<Flex>,
    tb: FloatTensor<Flex>,
    v: FloatTensor<Flex>,
    keys: FloatTensor<Flex>,
    key_bias: FloatTensor<Flex>,
    a_rows: Vec<usize>,
    b_rows: Vec<usize>,
    feasible: FloatTensor<Flex>,
    clip: f32,
}

/// What the forward pass keeps for the backward one.
#[derive(Clone, Debug)]
struct Saved {
    /// [B Q, d] each query's glimpse.
    glimpse: Vec<f32>,
    /// [B Q] each query's log-sum-exp of its logits.
    lse: Vec<f32>,
    /// Each query's glimpse weights, [|F|, heads] (node-major), queries one after another.
    p: Vec<f32>,
}

/// The sizes, read from the inputs' shapes.
#[derive(Clone, Copy, Debug)]
struct Dims {
    batch: usize,
    queries: usize,
    n: usize,
    heads: usize,
    d: usize,
}

impl Inputs {
    fn dims(&self) -> Dims {
        let f = self.feasible.shape();
        let [batch, queries, n] = f[..] else {
            panic!("feasible is [B, Q, N], not {f:?}")
        };
        let d = self.keys.shape()[2];
        let heads = self.ta.shape()[1] / n;
        assert_eq!(
            self.v.shape()[..],
            [batch, heads, n, d / heads],
            "v is [B, heads, N, dk]"
        );
        assert_eq!(self.keys.shape()[..], [batch, n, d], "keys are [B, N, d]");
        assert_eq!(self.key_bias.shape()[..], [batch, 1, n], "key_bias is [B, 1, N]");
        assert_eq!(self.a_rows.len(), batch * queries, "one a row per query");
        assert_eq!(self.b_rows.len(), batch * queries, "one b row per query");
        Dims {
            batch,
            queries,
            n,
            heads,
            d,
        }
    }

    /// Runs `kernel` on the inputs as slices (copied only where a tensor is a view).
    fn with_slices<R>(&self, kernel: impl FnOnce(&Slices) -> R) -> R {
        let (ta, tb, v, keys, bias, f) = (
            values(&self.ta).1,
            values(&self.tb).1,
            values(&self.v).1,
            values(&self.keys).1,
            values(&self.key_bias).1,
            values(&self.feasible).1,
        );
        kernel(&Slices {
            ta: &ta,
            tb: &tb,
            v: &v,
            keys: &keys,
            bias: &bias,
            a_rows: &self.a_rows,
            b_rows: &self.b_rows,
            feasible: &f,
            dims: self.dims(),
            clip: self.clip,
        })
    }

    /// log pi [B, Q, N] and what backward needs.
    fn forward(&self) -> (FloatTensor<Flex>, Saved) {
        let Dims {
            batch, queries, n, d, ..
        } = self.dims();
        let mut l = vec![MASKED; batch * queries * n];
        let mut saved = Saved {
            glimpse: vec![0.0; batch * queries * d],
            lse: vec![0.0; batch * queries],
            p: Vec::new(),
        };
        self.with_slices(|x| forward(x, &mut l, &mut saved));
        (tensor(l, &[batch, queries, n]), saved)
    }

    /// The gradients of ta, tb, v, keys and key_bias from log pi's `grad`.
    fn backward(&self, l: &FloatTensor<Flex>, saved: &Saved, grad: &FloatTensor<Flex>) -> [FloatTensor<Flex>; 5] {
        let Dims { batch, n, heads, d, .. } = self.dims();
        let (l, dl) = (values(l).1, values(grad).1);
        let g = self.with_slices(|x| backward(x, &l, saved, &dl));
        let (ra, rb) = (self.ta.shape()[0], self.tb.shape()[0]);
        [
            tensor(g.ta, &[ra, heads * n]),
            tensor(g.tb, &[rb, heads * n]),
            tensor(g.v, &[batch, heads, n, d / heads]),
            tensor(g.keys, &[batch, n, d]),
            tensor(g.bias, &[batch, 1, n]),
        ]
    }
}

impl PointerOps for Flex {
    fn pointer_log_probs(
        ta: FloatTensor<Self>,
        tb: FloatTensor<Self>,
        v: FloatTensor<Self>,
        keys: FloatTensor<Self>,
        key_bias: FloatTensor<Self>,
        a_rows: IntTensor<Self>,
        b_rows: IntTensor<Self>,
        feasible: FloatTensor<Self>,
        clip: f32,
    ) -> FloatTensor<Self> {
        let (a_rows, b_rows) = (indices(&a_rows), indices(&b_rows));
        Inputs {
            ta,
            tb,
            v,
            keys,
            key_bias,
            a_rows,
            b_rows,
            feasible,
            clip,
        }
        .forward()
        .0
    }
}

/// Autodiff: the tables, values, keys and key bias have gradients; the row
/// indices and the mask are constants.
impl<C: CheckpointStrategy> PointerOps for Autodiff<Flex, C> {
    fn pointer_log_probs(
        ta: FloatTensor<Self>,
        tb: FloatTensor<Self>,
        v: FloatTensor<Self>,
        keys: FloatTensor<Self>,
        key_bias: FloatTensor<Self>,
        a_rows: IntTensor<Self>,
        b_rows: IntTensor<Self>,
        feasible: FloatTensor<Self>,
        clip: f32,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct PointerBackward;

        impl Backward<Flex, 5> for PointerBackward {
            /// The inputs, the output and what the forward pass saved.
            type State = (Inputs, FloatTensor<Flex>, Saved);

            fn backward(self, ops: Ops<Self::State, 5>, grads: &mut Gradients, _: &mut Checkpointer) {
                let grad = grads.consume::<Flex>(&ops.node);
                let (inputs, l, saved) = ops.state;
                let all = inputs.backward(&l, &saved, &grad);
                for (parent, g) in ops.parents.into_iter().zip(all) {
                    if let Some(parent) = parent {
                        grads.register::<Flex>(parent.id, g);
                    }
                }
            }
        }

        let nodes = [ta.node(), tb.node(), v.node(), keys.node(), key_bias.node()];
        let inputs = Inputs {
            ta: ta.into_primitive(),
            tb: tb.into_primitive(),
            v: v.into_primitive(),
            keys: keys.into_primitive(),
            key_bias: key_bias.into_primitive(),
            a_rows: indices(&a_rows),
            b_rows: indices(&b_rows),
            feasible: feasible.into_primitive(),
            clip,
        };
        match PointerBackward.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (l, saved) = inputs.forward();
                prep.finish((inputs, l.clone(), saved), l)
            }
            OpsKind::UnTracked(prep) => prep.finish(inputs.forward().0),
        }
    }
}

/// The forward and backward passes on plain slices.
mod kernels;
use kernels::{Slices, backward, forward};
