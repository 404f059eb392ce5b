//! Adam, with each parameter's update one pass over its elements on flex.
//!
//! Why: burn's `Adam` is about ten element-wise tensor operations per
//! parameter (each a new tensor): about 7 ms of a pdp10 learner step of
//! 80 ms, on one thread while the other waits. [`FusedAdam`] does the same
//! arithmetic, in the same order and in f32, in one pass that overwrites
//! the parameter and both moments, split across rayon's threads; on other
//! backends it is burn's `Adam`. Its state is burn's `AdamState`, so
//! optimizer records (checkpoints) are the same either way.
//!
//! Per element, at step t (beta_1, beta_2, epsilon as configured):
//! * `m <- beta_1 m + (1 - beta_1) g`, `v <- beta_2 v + (1 - beta_2) g^2`;
//! * `c2 = sqrt(1 - beta_2^t)`, `c = c2 / (1 - beta_1^t)`;
//! * `p <- p - lr (c m) / (sqrt(v) + epsilon c2)`.

use burn::optim::{Adam, AdamConfig, AdamState, AdaptiveMomentumState, LearningRate, Optimizer};
use burn::tensor::{Device, Tensor};
use policy::kernels::{self, Fused};

/// Adam without weight decay or AMSGrad, as `AdamConfig::new()
/// .with_epsilon(epsilon)` builds it, fused on flex.
#[derive(Clone)]
pub struct FusedAdam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    /// burn's own, for backends other than flex.
    reference: Adam,
}

impl FusedAdam {
    /// burn's default betas (0.9, 0.999) and the given epsilon.
    pub fn new(epsilon: f32) -> Self {
        FusedAdam {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon,
            reference: AdamConfig::new().with_epsilon(epsilon).build(),
        }
    }
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        if let Some(kernels) = kernels::fused(&tensor.device())
            && !tensor.is_tracked()
        {
            return fused_step(self, kernels, lr, tensor, grad, state);
        }
        self.reference.step(lr, tensor, grad, state)
    }

    fn to_device<const D: usize>(mut state: Self::State<D>, device: &Device) -> Self::State<D> {
        state.momentum = state.momentum.to_device(device);
        state
    }
}

/// [`FusedAdam`]'s step on an untracked parameter, through the fused kernel.
fn fused_step<const D: usize>(
    adam: &FusedAdam,
    kernels: Fused,
    lr: LearningRate,
    tensor: Tensor<D>,
    grad: Tensor<D>,
    state: Option<AdamState<D>>,
) -> (Tensor<D>, Option<AdamState<D>>) {
    let (time, m, v) = match state {
        Some(s) => (s.momentum.time + 1, s.momentum.moment_1, s.momentum.moment_2),
        // burn's first step sets m = (1 - beta_1) g: the update of m = 0, exactly.
        None => (1, tensor.zeros_like(), tensor.zeros_like()),
    };
    let t = time as i32;
    let c2 = (1.0 - adam.beta_2.powi(t)).sqrt();
    let c = c2 / (1.0 - adam.beta_1.powi(t));
    let (p, m, v) = kernels.adam_update(
        tensor,
        grad,
        m,
        v,
        [adam.beta_1, adam.beta_2],
        lr as f32,
        c,
        adam.epsilon * c2,
    );
    (p, Some(AdamState::new(AdaptiveMomentumState::new(time, m, v))))
}

#[cfg(all(test, feature = "flex"))]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::{GradientsParams, ModuleOptimizer};

    /// Three steps of `optim` on a linear layer's loss sum((x W + b)^2) (with a
    /// record round trip after the second); the weights after each step.
    fn steps(mut optim: ModuleOptimizer, fresh: impl Fn() -> ModuleOptimizer) -> Vec<Vec<f32>> {
        let device = Device::flex().autodiff();
        let mut layer: Linear = LinearConfig::new(5, 3).init(&device);
        let x = Tensor::<2>::random([4, 5], burn::tensor::Distribution::Uniform(-1.0, 1.0), &device);
        let mut out = Vec::new();
        for step in 0..3 {
            let loss = layer.forward(x.clone()).square().sum();
            let grads = GradientsParams::from_grads(loss.backward(), &layer);
            layer = optim.step(1e-2, layer, grads);
            out.push(layer.weight.val().into_data().try_to_vec::<f32>().unwrap());
            if step == 1 {
                optim = fresh().from_bytes(optim.into_bytes().unwrap()).unwrap();
            }
        }
        out
    }

    #[test]
    fn fused_adam_takes_burns_adam_steps_and_records() {
        let burn_adam = || ModuleOptimizer::from(AdamConfig::new().with_epsilon(1e-8).build());
        let fused = || ModuleOptimizer::from(FusedAdam::new(1e-8));
        // The same random inputs for both runs: burn's generator is seeded per device.
        burn::tensor::Device::flex().seed(7);
        let want = steps(burn_adam(), burn_adam);
        burn::tensor::Device::flex().seed(7);
        let got = steps(fused(), fused);
        assert_eq!(got.len(), 3);
        for (step, (g, w)) in got.iter().zip(&want).enumerate() {
            for (a, b) in g.iter().zip(w) {
                assert!(
                    (a - b).abs() <= 1e-7 * (1.0 + b.abs()),
                    "step {step}: fused {a} vs burn {b}"
                );
            }
        }
        assert_ne!(got[0], got[2], "the weights move");
    }
}
