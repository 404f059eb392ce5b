//! The feed-forward's hidden activation `relu(z + b)` as one operation on
//! flex, forward and backward.
//!
//! Why: in burn operations it is a broadcast add and a ReLU, two passes
//! forward over the [rows, d_ff] hidden layer (the widest tensor of an
//! encoder layer) and two autodiff nodes, whose backward passes are a mask
//! pass and a column sum for the bias. Here one pass forward, and one
//! backward that masks the gradient and sums its columns together.
//!
//! The maths: `y = max(z + b, 0)`; backward from `dy`:
//! `dz = dy [y > 0]`, `db = sum_rows dz`.
//!
//! `tests/fused.rs` holds values and both gradients to the composed path.

use super::{owned, tensor, values};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, backend_extension};
use burn::tensor::Tensor;

#[backend_extension(Flex, Autodiff)]
pub trait BiasReluOps: Backend {
    /// `relu(z + bias)` for `z` [rows, n] and `bias` [n]: [rows, n].
    fn bias_relu(z: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// [`BiasReluOps::bias_relu`] on tensors (flex devices only: see [`super::available`]).
pub fn bias_relu(z: Tensor<2>, bias: Tensor<1>) -> Tensor<2> {
    Tensor::from_dispatch(<Dispatch as BiasReluOps>::bias_relu(
        z.into_dispatch(),
        bias.into_dispatch(),
    ))
}

/// `relu(z + bias)` on flex tensors, in z's own storage (the product just
/// made it; copied only if something else holds it).
fn forward(z: FloatTensor<Flex>, bias: &FloatTensor<Flex>) -> FloatTensor<Flex> {
    let ((dims, mut y), (bdims, b)) = (owned(z), values(bias));
    let [_, n] = dims[..] else {
        panic!("bias_relu: z is [rows, n], not {dims:?}")
    };
    assert_eq!(bdims[..], [n], "bias_relu: the bias is [n] for z [rows, n]");
    for row in y.storage_mut::<f32>().chunks_exact_mut(n) {
        for (x, b) in row.iter_mut().zip(b.iter()) {
            *x = (*x + b).max(0.0);
        }
    }
    y
}

impl BiasReluOps for Flex {
    fn bias_relu(z: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
        forward(z, &bias)
    }
}

/// Autodiff: z and the bias have gradients.
impl<C: CheckpointStrategy> BiasReluOps for Autodiff<Flex, C> {
    fn bias_relu(z: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct BiasReluBackward;

        impl Backward<Flex, 2> for BiasReluBackward {
            /// The output (its positive entries are the mask).
            type State = FloatTensor<Flex>;

            fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
                let grad = grads.consume::<Flex>(&ops.node);
                let ((dims, y), (gdims, mut dz)) = (values(&ops.state), owned(grad));
                assert_eq!(dims, gdims, "bias_relu: gradient of the output's shape");
                let n = dims[1];
                let mut db = vec![0f32; n];
                for (y, g) in y.chunks_exact(n).zip(dz.storage_mut::<f32>().chunks_exact_mut(n)) {
                    for ((&y, g), db) in y.iter().zip(g.iter_mut()).zip(db.iter_mut()) {
                        *g = if y > 0.0 { *g } else { 0.0 };
                        *db += *g;
                    }
                }
                let [z, bias] = ops.parents;
                if let Some(z) = z {
                    grads.register::<Flex>(z.id, dz);
                }
                if let Some(bias) = bias {
                    grads.register::<Flex>(bias.id, tensor(db, &[n]));
                }
            }
        }

        let nodes = [z.node(), bias.node()];
        let (z, bias) = (z.into_primitive(), bias.into_primitive());
        match BiasReluBackward.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                // The state shares the output's storage (backward reads its signs).
                let y = forward(z, &bias);
                prep.finish(y.clone(), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(forward(z, &bias)),
        }
    }
}
