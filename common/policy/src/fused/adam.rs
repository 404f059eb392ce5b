//! Adam's per-element update as one pass over a parameter and its moments,
//! split across rayon's threads (the optimiser's maths and state handling
//! are `training::adam`'s; this is only the sweep).

use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, Flex, backend_extension};
use burn::tensor::Tensor;

#[backend_extension(Flex)]
pub trait AdamOps: Backend {
    /// One Adam update of `param` with gradient `grad` and moments `m`, `v`
    /// (all of one shape): the new parameter and moments. `lr`, and the
    /// step's factors `c` and `epsilon c2` (see `training::adam`).
    #[allow(clippy::too_many_arguments)]
    fn adam_update(
        param: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        m: FloatTensor<Self>,
        v: FloatTensor<Self>,
        betas: [f32; 2],
        lr: f32,
        c: f32,
        eps_c2: f32,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);
}

/// [`AdamOps::adam_update`] on tensors (flex devices only: see [`super::available`]).
#[allow(clippy::too_many_arguments)]
pub fn adam_update<const D: usize>(
    param: Tensor<D>,
    grad: Tensor<D>,
    m: Tensor<D>,
    v: Tensor<D>,
    betas: [f32; 2],
    lr: f32,
    c: f32,
    eps_c2: f32,
) -> (Tensor<D>, Tensor<D>, Tensor<D>) {
    let (p, m, v) = <Dispatch as AdamOps>::adam_update(
        param.into_dispatch(),
        grad.into_dispatch(),
        m.into_dispatch(),
        v.into_dispatch(),
        betas,
        lr,
        c,
        eps_c2,
    );
    (
        Tensor::from_dispatch(p),
        Tensor::from_dispatch(m),
        Tensor::from_dispatch(v),
    )
}

impl AdamOps for Flex {
    fn adam_update(
        param: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        m: FloatTensor<Self>,
        v: FloatTensor<Self>,
        [b1, b2]: [f32; 2],
        lr: f32,
        c: f32,
        eps_c2: f32,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        use rayon::prelude::*;
        let (mut p, mut m, mut v) = (param.to_contiguous(), m.to_contiguous(), v.to_contiguous());
        let g = grad.to_contiguous();
        let g = g.storage::<f32>();
        let (ps, ms, vs) = (p.storage_mut::<f32>(), m.storage_mut::<f32>(), v.storage_mut::<f32>());
        assert!(
            ps.len() == g.len() && ms.len() == g.len() && vs.len() == g.len(),
            "adam_update: parameter, gradient and moments of one size"
        );
        // Blocks of 16 384: a 128 x 512 weight is four, enough to share between two threads.
        const BLOCK: usize = 16 * 1024;
        ps.par_chunks_mut(BLOCK)
            .zip(ms.par_chunks_mut(BLOCK))
            .zip(vs.par_chunks_mut(BLOCK))
            .zip(g.par_chunks(BLOCK))
            .for_each(|(((p, m), v), g)| {
                // The order of burn's Adam: each product rounded, no fused multiply-adds.
                for (((p, m), v), &g) in p.iter_mut().zip(m).zip(v).zip(g) {
                    *m = *m * b1 + g * (1.0 - b1);
                    *v = *v * b2 + g * g * (1.0 - b2);
                    *p -= (*m * c) / (v.sqrt() + eps_c2) * lr;
                }
            });
        (p, m, v)
    }
}
