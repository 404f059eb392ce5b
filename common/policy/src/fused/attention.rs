//! Multi-head scaled dot-product attention as one operation on flex, forward
//! and backward: the encoder's attention branches (global, intra-cluster,
//! Heter-AM's relations) and the depot cross-attention.
//!
//! Why: composed of burn operations, one branch of one layer is split heads
//! (two strided views), a batched product per (instance, head) for the
//! scores, a scaling pass, the softmax, another batched product, and the
//! merge of the heads (a copy, because the product's [B, heads, S, dk] is
//! not the layout [B, S, heads dk] that the next linear layer reads). Each
//! product per (instance, head) is a gemm call on matrices of 16 columns
//! and tens of rows, so the calls' set-up outweighed their arithmetic: at
//! pdp10 the attentions were about 2 % of the encoder's multiply-adds and
//! 16 % of its time (`perf` of multi-start greedy). Here each (instance,
//! head) is one pass over its queries, on the projections' own layout, and
//! the output is written in the layout the combining projection reads.
//!
//! The maths, per instance and head h (q, k, v the head's dk columns of the
//! projections, `a` the allowed mask, 1 or 0, `c = 1 / sqrt(dk)`):
//! * `w_st = a_st e^{c q_s . k_t} / sum_u a_su e^{c q_s . k_u}`, `o_s = sum_t w_st v_t`;
//!
//! backward, from `do`:
//! * `dv_t = sum_s w_st do_s`, `dw_st = do_s . v_t`,
//!   `ds_st = c w_st (dw_st - sum_u w_su dw_su)`,
//! * `dq_s = sum_t ds_st k_t`, `dk_t = sum_s ds_st q_s`.
//!
//! `tests/fused.rs` holds values and the three gradients to the composed
//! path ([`crate::attention::scaled_dot_product`] between split and merged heads).

use super::{tensor, values};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::tensor::Tensor;
use kernels::Rows;

#[backend_extension(Flex, Autodiff)]
pub trait AttentionOps: Backend {
    /// The heads' attention outputs, concatenated, [B, S, d], of queries `q`
    /// [B, S, d] over keys `k` and values `v` [B, T, d] with `heads` heads of
    /// d / heads columns each; `allowed` [S, T] or [1, T] (1 / 0, the same
    /// for every instance and head) says which keys each query may attend to.
    fn attention(
        q: FloatTensor<Self>,
        k: FloatTensor<Self>,
        v: FloatTensor<Self>,
        allowed: FloatTensor<Self>,
        heads: usize,
    ) -> FloatTensor<Self>;

    /// Self-attention branches on one joint projection, their outputs
    /// summed: `qkv` [B, N, 3 d nb] holds branch b's queries, keys and
    /// values in its columns 3 d b .. 3 d (b + 1), in that order, and
    /// `allowed` [nb, N, N] its mask (1 / 0, every instance and head).
    /// Returns [B, N, d]: the encoder's H_G + H_C before the combining
    /// projection. Why one operation: the branches' six projections of the
    /// same H become one product 768 wide instead of six 128 wide, and
    /// backward takes one gradient for it (one product for dH, 768 deep)
    /// instead of six for autodiff to sum. The wide product alone is not
    /// always faster (`cargo bench -p policy --bench gemm`); the learner
    /// step is (interleaved `learner bench --what train --problem pdp10`,
    /// docs/speed.md).
    fn joint_self_attention(qkv: FloatTensor<Self>, allowed: FloatTensor<Self>, heads: usize) -> FloatTensor<Self>;
}

/// Whether the kernels run `heads` heads of `dk` columns (4 or 8 of 8, 16 or 32).
pub fn supported(heads: usize, dk: usize) -> bool {
    kernels::supported(heads, dk)
}

/// [`AttentionOps::attention`] on tensors (flex devices only: see
/// [`super::available`]; head widths only that [`supported`] accepts).
pub fn attention(q: Tensor<3>, k: Tensor<3>, v: Tensor<3>, allowed: Tensor<2>, heads: usize) -> Tensor<3> {
    Tensor::from_dispatch(<Dispatch as AttentionOps>::attention(
        q.into_dispatch(),
        k.into_dispatch(),
        v.into_dispatch(),
        allowed.into_dispatch(),
        heads,
    ))
}

/// [`AttentionOps::joint_self_attention`] on tensors (flex only; shapes [`supported`] accepts).
pub fn joint_self_attention(qkv: Tensor<3>, allowed: Tensor<3>, heads: usize) -> Tensor<3> {
    Tensor::from_dispatch(<Dispatch as AttentionOps>::joint_self_attention(
        qkv.into_dispatch(),
        allowed.into_dispatch(),
        heads,
    ))
}

/// Panics, naming `op`, unless the kernels run `heads` heads of d = `d` columns.
fn check_heads(op: &str, heads: usize, d: usize) {
    assert!(
        heads > 0 && d.is_multiple_of(heads) && supported(heads, d / heads),
        "{op}: {heads} heads of d = {d} (4 or 8 heads of 8, 16 or 32 columns only)"
    );
}

/// The operation's inputs as flex tensors, kept for the backward pass.
#[derive(Clone, Debug)]
struct Inputs {
    q: FloatTensor<Flex>,
    k: FloatTensor<Flex>,
    v: FloatTensor<Flex>,
    allowed: FloatTensor<Flex>,
    heads: usize,
}

impl Inputs {
    fn dims(&self) -> kernels::Dims {
        let (q, k, v, a) = (self.q.shape(), self.k.shape(), self.v.shape(), self.allowed.shape());
        let [batch, queries, d] = q[..] else {
            panic!("attention: q is [B, S, d], not {q:?}")
        };
        let keys = k[1];
        assert_eq!(k[..], [batch, keys, d], "attention: k is [B, T, d] with q's B and d");
        assert_eq!(v[..], k[..], "attention: v has k's shape");
        assert!(
            a[..] == [queries, keys] || a[..] == [1, keys],
            "attention: allowed is [S, T] or [1, T], not {a:?} (S {queries}, T {keys})"
        );
        check_heads("attention", self.heads, d);
        kernels::Dims {
            batch,
            queries,
            keys,
            d,
            heads: self.heads,
            mask_rows: a[0],
        }
    }

    /// The output [B, S, d] and, with `keep`, the attention weights [B, S, T, heads] (for backward).
    fn forward(&self, keep: bool) -> (FloatTensor<Flex>, Vec<f32>) {
        let dims = self.dims();
        let (q, k, v, a) = (
            values(&self.q).1,
            values(&self.k).1,
            values(&self.v).1,
            values(&self.allowed).1,
        );
        let mut out = vec![0f32; dims.batch * dims.queries * dims.d];
        let rows = |x| Rows {
            data: x,
            stride: dims.d,
        };
        let w = kernels::forward(rows(&q), rows(&k), rows(&v), &a, dims, keep, &mut out);
        (tensor(out, &[dims.batch, dims.queries, dims.d]), w)
    }

    /// The gradients of q, k and v from the output's `grad` and the saved weights.
    fn backward(&self, w: &[f32], grad: &FloatTensor<Flex>) -> [FloatTensor<Flex>; 3] {
        let dims = self.dims();
        let (q, k, v, g) = (values(&self.q).1, values(&self.k).1, values(&self.v).1, values(grad).1);
        let [dq, dk, dv] = kernels::backward(&q, &k, &v, w, &g, dims);
        let kv = [dims.batch, dims.keys, dims.d];
        [
            tensor(dq, &[dims.batch, dims.queries, dims.d]),
            tensor(dk, &kv),
            tensor(dv, &kv),
        ]
    }
}

/// The joint operation's inputs as flex tensors, kept for the backward pass.
#[derive(Clone, Debug)]
struct JointInputs {
    qkv: FloatTensor<Flex>,
    allowed: FloatTensor<Flex>,
    heads: usize,
}

impl JointInputs {
    /// The kernels' sizes (the same for every branch) and the number of branches.
    fn dims(&self) -> (kernels::Dims, usize) {
        let (x, a) = (self.qkv.shape(), self.allowed.shape());
        let (&[batch, nodes, width], &[branches, rows, keys]) = (&x[..], &a[..]) else {
            panic!("joint_self_attention: qkv is [B, N, 3 d nb] and allowed [nb, N, N], not {x:?} and {a:?}")
        };
        assert!(
            branches > 0 && rows == nodes && keys == nodes && width.is_multiple_of(3 * branches),
            "joint_self_attention: qkv {x:?} is not [B, N, 3 d nb] for allowed {a:?} [nb, N, N]"
        );
        let d = width / (3 * branches);
        check_heads("joint_self_attention", self.heads, d);
        let dims = kernels::Dims {
            batch,
            queries: nodes,
            keys: nodes,
            d,
            heads: self.heads,
            mask_rows: nodes,
        };
        (dims, branches)
    }

    /// Branch b's queries, keys and values: column blocks of the joint
    /// projection, which the forward kernel reads in place.
    fn branch(qkv: &[f32], dims: kernels::Dims, branches: usize, b: usize) -> [Rows<'_>; 3] {
        let stride = 3 * dims.d * branches;
        [0, 1, 2].map(|j| Rows {
            data: &qkv[(3 * b + j) * dims.d..],
            stride,
        })
    }

    /// The branches' summed output [B, N, d] and, with `keep`, each branch's weights.
    fn forward(&self, keep: bool) -> (FloatTensor<Flex>, Vec<Vec<f32>>) {
        let (dims, branches) = self.dims();
        let (qkv, allowed) = (values(&self.qkv).1, values(&self.allowed).1);
        let mut out = vec![0f32; dims.batch * dims.queries * dims.d];
        let w = allowed
            .chunks_exact(dims.queries * dims.keys)
            .enumerate()
            .map(|(b, mask)| {
                let [q, k, v] = Self::branch(&qkv, dims, branches, b);
                kernels::forward(q, k, v, mask, dims, keep, &mut out)
            })
            .collect();
        (tensor(out, &[dims.batch, dims.queries, dims.d]), w)
    }

    /// The joint projection's gradient [B, N, 3 d nb] from the output's `grad`.
    fn backward(&self, w: &[Vec<f32>], grad: &FloatTensor<Flex>) -> FloatTensor<Flex> {
        let (dims, branches) = self.dims();
        let (qkv, g) = (values(&self.qkv).1, values(grad).1);
        // The backward kernel reads contiguous [B N, d] blocks: given the
        // column blocks in place (through the stride), it ran 1.2-1.4 times
        // slower (`cargo bench -p policy --bench attention`, 11 nodes). It
        // writes every branch's [dq, dk, dv], each [B N, d], then laid side
        // by side row by row.
        let rows = dims.batch * dims.queries;
        let parts: Vec<[Vec<f32>; 3]> = (0..branches)
            .map(|b| {
                let [q, k, v] = Self::branch(&qkv, dims, branches, b).map(|x| x.contiguous(rows, dims.d));
                kernels::backward(&q, &k, &v, &w[b], &g, dims)
            })
            .collect();
        let mut dqkv = Vec::with_capacity(rows * 3 * dims.d * branches);
        for r in 0..rows {
            for part in parts.iter().flatten() {
                dqkv.extend_from_slice(&part[r * dims.d..][..dims.d]);
            }
        }
        tensor(dqkv, &[dims.batch, dims.queries, 3 * dims.d * branches])
    }
}

impl AttentionOps for Flex {
    fn attention(
        q: FloatTensor<Self>,
        k: FloatTensor<Self>,
        v: FloatTensor<Self>,
        allowed: FloatTensor<Self>,
        heads: usize,
    ) -> FloatTensor<Self> {
        Inputs {
            q,
            k,
            v,
            allowed,
            heads,
        }
        .forward(false)
        .0
    }

    fn joint_self_attention(qkv: FloatTensor<Self>, allowed: FloatTensor<Self>, heads: usize) -> FloatTensor<Self> {
        JointInputs { qkv, allowed, heads }.forward(false).0
    }
}

/// Autodiff: q, k and v (or the joint projection) have gradients; the masks are constants.
impl<C: CheckpointStrategy> AttentionOps for Autodiff<Flex, C> {
    fn attention(
        q: FloatTensor<Self>,
        k: FloatTensor<Self>,
        v: FloatTensor<Self>,
        allowed: FloatTensor<Self>,
        heads: usize,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct AttentionBackward;

        impl Backward<Flex, 3> for AttentionBackward {
            /// The inputs and the attention weights.
            type State = (Inputs, Vec<f32>);

            fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
                let grad = grads.consume::<Flex>(&ops.node);
                let (inputs, w) = ops.state;
                let all = inputs.backward(&w, &grad);
                for (parent, g) in ops.parents.into_iter().zip(all) {
                    if let Some(parent) = parent {
                        grads.register::<Flex>(parent.id, g);
                    }
                }
            }
        }

        let nodes = [q.node(), k.node(), v.node()];
        let inputs = Inputs {
            q: q.into_primitive(),
            k: k.into_primitive(),
            v: v.into_primitive(),
            allowed: allowed.into_primitive(),
            heads,
        };
        match AttentionBackward.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (out, w) = inputs.forward(true);
                prep.finish((inputs, w), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(inputs.forward(false).0),
        }
    }

    fn joint_self_attention(qkv: FloatTensor<Self>, allowed: FloatTensor<Self>, heads: usize) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct JointBackward;

        impl Backward<Flex, 1> for JointBackward {
            /// The inputs and each branch's attention weights.
            type State = (JointInputs, Vec<Vec<f32>>);

            fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
                let grad = grads.consume::<Flex>(&ops.node);
                let (inputs, w) = ops.state;
                if let [Some(parent)] = ops.parents {
                    grads.register::<Flex>(parent.id, inputs.backward(&w, &grad));
                }
            }
        }

        let node = qkv.node();
        let inputs = JointInputs {
            qkv: qkv.into_primitive(),
            allowed: allowed.into_primitive(),
            heads,
        };
        match JointBackward.prepare::<C>([node]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (out, w) = inputs.forward(true);
                prep.finish((inputs, w), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(inputs.forward(false).0),
        }
    }
}

/// The forward and backward passes on plain slices.
mod kernels;
