//! The encoder's attention, fused against composed: `cargo bench -p policy --bench attention`.
//!
//! Times one attention branch on a learner chunk's shapes (32 instances, N
//! nodes attending to all N, d 128, 8 heads; one thread), through
//! the fused operation (`model::fused::attention`, which
//! `model::attention::multi_head` takes on flex) and through
//! split heads, `scaled_dot_product` and merged heads (the composed path:
//! on flex its products and softmax are the fused ones of `model::fused`),
//! without autodiff (rollouts, evaluation) and as forward plus backward
//! (the learner). The two run in alternation, several rounds, and the table
//! gives each one's median time and the median of the per-round ratios,
//! which is what decides `FUSED_BACKWARD_MAX_KEYS` (the last column: the
//! path `multi_head` takes for that pass).

use burn::tensor::{Device, Distribution, Tensor};
use policy::attention::{FUSED_BACKWARD_MAX_KEYS, merge_heads, scaled_dot_product, split_heads};
use policy::fused::attention::attention;
use std::time::Instant;

const BATCH: usize = 32;
const D: usize = 128;
const HEADS: usize = 8;

/// Seconds per call of `f`, over enough calls for about 50 ms.
fn time(mut f: impl FnMut() -> f32) -> f64 {
    let mut check = f();
    let t = Instant::now();
    let mut calls = 0;
    while t.elapsed().as_secs_f64() < 0.05 {
        check += f();
        calls += 1;
    }
    assert!(check.is_finite());
    t.elapsed().as_secs_f64() / calls as f64
}

/// One branch's output, fused or composed; with autodiff, also the gradients of q, k and v.
fn branch(x: &[Tensor<3>; 3], fused: bool) -> f32 {
    let [q, k, v] = x.clone();
    let out = if fused {
        let all = Tensor::ones([1, k.dims()[1]], &k.device());
        attention(q.clone(), k, v, all, HEADS)
    } else {
        let split = |x: Tensor<3>| split_heads(x, HEADS);
        merge_heads(scaled_dot_product(split(q.clone()), split(k), split(v), None))
    };
    if q.is_require_grad() {
        let grads = out.sum().backward();
        q.grad(&grads)
            .expect("q's gradient")
            .slice([0..1, 0..1, 0..1])
            .into_scalar::<f32>()
    } else {
        out.slice([0..1, 0..1, 0..1]).into_scalar::<f32>()
    }
}

fn median(mut x: Vec<f64>) -> f64 {
    x.sort_by(f64::total_cmp);
    x[x.len() / 2]
}

fn main() {
    let rounds = 5;
    println!("| nodes | pass | fused ms | composed ms | fused / composed | model takes |");
    println!("|---|---|---|---|---|---|");
    for n in [11, 21, 41, 81] {
        for (backward, device, pass) in [
            (false, Device::flex(), "forward, no autodiff"),
            (true, Device::flex().autodiff(), "forward + backward"),
        ] {
            let x = std::array::from_fn(|_| {
                let t = Tensor::<3>::random([BATCH, n, D], Distribution::Uniform(-1.0, 1.0), &device);
                if backward { t.require_grad() } else { t }
            });
            let (mut fused, mut composed, mut ratio) = (vec![], vec![], vec![]);
            for _ in 0..rounds {
                let f = time(|| branch(&x, true));
                let c = time(|| branch(&x, false));
                fused.push(f);
                composed.push(c);
                ratio.push(f / c);
            }
            let learner = if !backward || n <= FUSED_BACKWARD_MAX_KEYS {
                "fused"
            } else {
                "composed"
            };
            println!(
                "| {n} | {pass} | {:.3} | {:.3} | {:.2} | {learner} |",
                median(fused) * 1e3,
                median(composed) * 1e3,
                median(ratio)
            );
        }
    }
}
