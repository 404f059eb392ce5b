//! The fused masked softmax / log-softmax kernels (flex) against the same
//! operations written with burn's primitives: values and gradients.
#![cfg(feature = "flex")]

use burn::tensor::{Device, Tensor, TensorData};
use common::model::attention::{clipped_log_softmax, composed, masked_log_softmax, masked_softmax};
use common::model::fused;
use common::rng::Pcg64;

fn device() -> Device {
    Device::flex().autodiff()
}

/// Random values in [-scale, scale] of shape `dims`.
fn random(dims: [usize; 4], scale: f32, rng: &mut Pcg64) -> Vec<f32> {
    (0..dims.iter().product::<usize>())
        .map(|_| (rng.next_f64() as f32 * 2.0 - 1.0) * scale)
        .collect()
}

/// A 0/1 mask of shape `dims` with at least one allowed entry per row.
fn mask(dims: [usize; 4], rng: &mut Pcg64) -> Vec<f32> {
    let n = dims[3];
    let mut m: Vec<f32> = (0..dims.iter().product::<usize>())
        .map(|_| !rng.next_u64().is_multiple_of(3) as u8 as f32)
        .collect();
    for row in m.chunks_exact_mut(n) {
        row[(rng.next_u64() as usize) % n] = 1.0;
    }
    m
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().unwrap()
}

fn assert_close(got: &[f32], want: &[f32], tol: f32, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= tol * (1.0 + w.abs()),
            "{what}[{i}]: fused {g} vs composed {w}"
        );
    }
}

/// Runs `op` on a fresh leaf x, returns its output and d(sum(w * out))/dx.
fn output_and_grad(
    x: &[f32],
    dims: [usize; 4],
    w: &[f32],
    op: &dyn Fn(Tensor<4>) -> Tensor<4>,
) -> (Vec<f32>, Vec<f32>) {
    let d = device();
    let x = Tensor::<4>::from_data(TensorData::new(x.to_vec(), dims), &d).require_grad();
    let w = Tensor::<4>::from_data(TensorData::new(w.to_vec(), dims), &d);
    let out = op(x.clone());
    let grads = (out.clone() * w).sum().backward();
    let gx = x.grad(&grads).expect("x has a gradient");
    (values(out), values(gx))
}

#[test]
fn the_fused_kernels_run_on_flex_with_and_without_autodiff() {
    assert!(fused::available(&Device::flex()));
    assert!(fused::available(&device()));
}

#[test]
fn fused_masked_softmax_matches_the_composed_one_with_broadcast_masks() {
    let mut rng = Pcg64::seed(7);
    let dims = [2, 3, 4, 9];
    // The decoder's mask ([B, 1, Q, N]) and the encoder's ([1, 1, N, N]-like) broadcasts.
    for mask_dims in [[2, 1, 4, 9], [1, 1, 4, 9], [2, 3, 4, 9]] {
        let x = random(dims, 6.0, &mut rng);
        let w = random(dims, 1.0, &mut rng);
        let a = mask(mask_dims, &mut rng);
        let allowed = || Tensor::<4>::from_data(TensorData::new(a.clone(), mask_dims), &device());
        let (y, gx) = output_and_grad(&x, dims, &w, &|x| masked_softmax(x, allowed(), 3));
        let (y0, gx0) = output_and_grad(&x, dims, &w, &|x| composed::masked_softmax(x, allowed(), 3));
        assert_close(&y, &y0, 1e-5, "softmax");
        assert_close(&gx, &gx0, 1e-5, "softmax gradient");
        assert!(
            y.contains(&0.0) && gx.iter().any(|&v| v != 0.0),
            "masked zeros and live gradients"
        );
    }
}

#[test]
fn fused_log_softmax_matches_the_composed_one_clipped_or_not() {
    let mut rng = Pcg64::seed(8);
    let dims = [3, 1, 5, 11];
    for clip in [0.0, 10.0] {
        let x = random(dims, 3.0, &mut rng);
        let w = random(dims, 1.0, &mut rng);
        let a = mask(dims, &mut rng);
        let allowed = || Tensor::<4>::from_data(TensorData::new(a.clone(), dims), &device());
        let fused_op = |x: Tensor<4>| {
            if clip > 0.0 {
                clipped_log_softmax(x, allowed(), clip)
            } else {
                masked_log_softmax(x, allowed(), 3)
            }
        };
        let composed_op = |x: Tensor<4>| {
            let z = if clip > 0.0 { x.tanh().mul_scalar(clip) } else { x };
            composed::masked_log_softmax(z, allowed(), 3)
        };
        let (l, gx) = output_and_grad(&x, dims, &w, &fused_op);
        let (l0, gx0) = output_and_grad(&x, dims, &w, &composed_op);
        assert_close(&l, &l0, 1e-5, &format!("log-softmax (clip {clip})"));
        assert_close(&gx, &gx0, 1e-4, &format!("log-softmax gradient (clip {clip})"));
        let masked = a.iter().filter(|&&v| v == 0.0).count();
        assert!(
            masked > 0 && gx.iter().filter(|&&g| g == 0.0).count() >= masked,
            "no gradient where masked"
        );
    }
}
