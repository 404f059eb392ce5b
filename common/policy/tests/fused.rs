//! The fused masked softmax / log-softmax kernels (flex) against the same
//! operations written with burn's primitives: values and gradients.
#![cfg(feature = "flex")]

use burn::tensor::{Device, Tensor, TensorData};
use policy::attention::{clipped_log_softmax, composed, masked_log_softmax, masked_softmax};
use policy::fused;
use problem::rng::Pcg64;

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
    // Tiny rows, and a pdp20 encoder's [B, heads, N, N].
    for dims in [[2, 3, 4, 9], [3, 8, 21, 21]] {
        let [b, _, q, n] = dims;
        // The decoder's mask ([B, 1, Q, N]) and the encoder's ([1, 1, N, N]-like) broadcasts.
        for mask_dims in [[b, 1, q, n], [1, 1, q, n], dims] {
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
}

#[test]
fn fused_log_softmax_matches_the_composed_one_clipped_or_not() {
    let mut rng = Pcg64::seed(8);
    // Short rows, the decoder's pdp80 rows, and rows of thousands of nodes.
    for dims in [[3, 1, 5, 11], [2, 4, 40, 81], [1, 1, 3, 2100]] {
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
}

#[test]
fn the_fused_linear_matches_burns_linear_in_values_and_all_three_gradients() {
    use burn::module::Param;
    use burn::nn::LinearConfig;
    use policy::dense::linear;
    let mut rng = Pcg64::seed(11);
    let d = device();
    // Rows that gemm tiles unevenly (7 x 5 = 35, not a multiple of its 16 x 6 tiles), and an encoder layer's shape.
    for (dims, d_out, bias) in [([7, 5, 9], 13, true), ([4, 21, 128], 128, false)] {
        let [b, s, d_in] = dims;
        let x: Vec<f32> = random([1, b, s, d_in], 1.0, &mut rng);
        let w: Vec<f32> = random([1, 1, d_in, d_out], 0.5, &mut rng);
        let bv: Vec<f32> = random([1, 1, 1, d_out], 0.5, &mut rng);
        let upstream: Vec<f32> = random([1, b, s, d_out], 1.0, &mut rng);
        let run = |fused: bool| {
            let mut layer = LinearConfig::new(d_in, d_out).with_bias(bias).init(&d);
            layer.weight = Param::from_tensor(Tensor::<2>::from_data(TensorData::new(w.clone(), [d_in, d_out]), &d));
            if bias {
                layer.bias = Some(Param::from_tensor(Tensor::<1>::from_data(
                    TensorData::new(bv.clone(), [d_out]),
                    &d,
                )));
            }
            let x = Tensor::<3>::from_data(TensorData::new(x.clone(), dims), &d).require_grad();
            let y = if fused {
                linear(&layer, x.clone())
            } else {
                layer.forward(x.clone())
            };
            assert_eq!(y.dims(), [b, s, d_out]);
            let up = Tensor::<3>::from_data(TensorData::new(upstream.clone(), [b, s, d_out]), &d);
            let grads = (y.clone() * up).sum().backward();
            let gw = values(layer.weight.grad(&grads).expect("weight gradient"));
            let gb = layer
                .bias
                .as_ref()
                .map(|p| values(p.grad(&grads).expect("bias gradient")));
            (values(y), values(x.grad(&grads).expect("x gradient")), gw, gb)
        };
        let (fused, plain) = (run(true), run(false));
        assert_close(&fused.0, &plain.0, 1e-5, "output");
        assert_close(&fused.1, &plain.1, 1e-5, "d input");
        assert_close(&fused.2, &plain.2, 1e-5, "d weight");
        assert_eq!(fused.3.is_some(), bias);
        if let (Some(f), Some(p)) = (fused.3, plain.3) {
            assert_close(&f, &p, 1e-5, "d bias");
        }
    }
}

#[test]
fn the_fused_product_without_autodiff_gives_burns_matmul() {
    let mut rng = Pcg64::seed(12);
    let d = Device::flex();
    let (m, k, n) = (33, 17, 10);
    let a = random([1, 1, m, k], 1.0, &mut rng);
    let b = random([1, 1, k, n], 1.0, &mut rng);
    let ta = || Tensor::<2>::from_data(TensorData::new(a.clone(), [m, k]), &d);
    let tb = || Tensor::<2>::from_data(TensorData::new(b.clone(), [k, n]), &d);
    assert_close(
        &values(fused::matmul(ta(), tb())),
        &values(ta().matmul(tb())),
        1e-5,
        "product",
    );
    // A transposed view as input: values() copies it contiguous first.
    let at = Tensor::<2>::from_data(TensorData::new(a.clone(), [m, k]), &d).transpose();
    let want = values(at.clone().matmul(ta()));
    assert_close(&values(fused::matmul(at, ta())), &want, 1e-5, "product of a view");
}

#[test]
fn the_fused_batched_product_reads_views_and_matches_burns_matmul_and_its_gradients() {
    let mut rng = Pcg64::seed(13);
    let d = device();
    // q [B, heads, S, dk] from a [B, S, heads * dk] tensor by reshape and swap (the
    // attention's split heads), times k^T as a swap_dims view: the encoder's scores.
    let (b, heads, s, dk) = (3, 4, 7, 5);
    let xq = random([1, b, s, heads * dk], 1.0, &mut rng);
    let xk = random([1, b, s, heads * dk], 1.0, &mut rng);
    let up = random([b, heads, s, s], 1.0, &mut rng);
    let run = |fused: bool| {
        let leaf =
            |x: &[f32]| Tensor::<3>::from_data(TensorData::new(x.to_vec(), [b, s, heads * dk]), &d).require_grad();
        let (q, k) = (leaf(&xq), leaf(&xk));
        let split = |t: Tensor<3>| t.reshape([b, s, heads, dk]).swap_dims(1, 2);
        let (qh, kt) = (split(q.clone()), split(k.clone()).swap_dims(2, 3));
        let scores = if fused { fused::matmul(qh, kt) } else { qh.matmul(kt) };
        let up = Tensor::<4>::from_data(TensorData::new(up.clone(), [b, heads, s, s]), &d);
        let grads = (scores.clone() * up).sum().backward();
        (
            values(scores),
            values(q.grad(&grads).unwrap()),
            values(k.grad(&grads).unwrap()),
        )
    };
    let (fused, plain) = (run(true), run(false));
    assert_close(&fused.0, &plain.0, 1e-5, "scores");
    assert_close(&fused.1, &plain.1, 1e-5, "d q");
    assert_close(&fused.2, &plain.2, 1e-5, "d k");
}

#[test]
fn the_fused_pointer_decoder_matches_the_composed_one_in_values_and_all_five_gradients() {
    use burn::tensor::Int;
    use policy::attention::merge_heads;
    let mut rng = Pcg64::seed(14);
    // (batch, heads, queries, nodes, d, rows of table b per instance, table scale, clip):
    // a tiny inter-cluster decoder; a pdp20-sized intra one with the default head
    // width; tables scaled so that some queries' two row shifts underflow.
    for (batch, heads, q, n, d, s, scale, clip) in [
        (2, 4, 6, 9, 16, 3, 3.0, 10.0),
        (3, 8, 12, 21, 128, 21, 3.0, 0.0),
        (2, 2, 5, 7, 12, 7, 60.0, 10.0),
    ] {
        let dk = d / heads;
        let (ra, rb) = (batch * n, batch * s);
        let ta = random([1, 1, ra, heads * n], scale, &mut rng);
        let tb = random([1, 1, rb, heads * n], scale, &mut rng);
        let v = random([batch, heads, n, dk], 1.0, &mut rng);
        let keys = random([1, batch, n, d], 0.3, &mut rng);
        let bias = random([1, batch, 1, n], 0.5, &mut rng);
        let a: Vec<i64> = (0..batch * q)
            .map(|r| ((r / q) * n + rng.next_u64() as usize % n) as i64)
            .collect();
        let b: Vec<i64> = (0..batch * q)
            .map(|r| ((r / q) * s + rng.next_u64() as usize % s) as i64)
            .collect();
        let f = mask([1, batch, q, n], &mut rng);
        let w = random([1, batch, q, n], 1.0, &mut rng);
        let run = |fused_op: bool| {
            let dev = device();
            let ta = Tensor::<2>::from_data(TensorData::new(ta.clone(), [ra, heads * n]), &dev).require_grad();
            let tb = Tensor::<2>::from_data(TensorData::new(tb.clone(), [rb, heads * n]), &dev).require_grad();
            let v = Tensor::<4>::from_data(TensorData::new(v.clone(), [batch, heads, n, dk]), &dev).require_grad();
            let keys = Tensor::<3>::from_data(TensorData::new(keys.clone(), [batch, n, d]), &dev).require_grad();
            let bias = Tensor::<3>::from_data(TensorData::new(bias.clone(), [batch, 1, n]), &dev).require_grad();
            let feasible = Tensor::<3>::from_data(TensorData::new(f.clone(), [batch, q, n]), &dev);
            let rows = |r: &[i64]| Tensor::<1, Int>::from_data(TensorData::new(r.to_vec(), [r.len()]), &dev);
            let l = if fused_op {
                fused::pointer::pointer_log_probs(
                    ta.clone(),
                    tb.clone(),
                    v.clone(),
                    keys.clone(),
                    bias.clone(),
                    rows(&a),
                    rows(&b),
                    feasible,
                    clip,
                )
            } else {
                let p = composed::glimpse_weights(ta.clone(), tb.clone(), rows(&a), rows(&b), feasible.clone());
                let glimpse = merge_heads(p.matmul(v.clone()));
                let u = glimpse.matmul(keys.clone().swap_dims(1, 2)) + bias.clone();
                let z = if clip > 0.0 { u.tanh().mul_scalar(clip) } else { u };
                composed::masked_log_softmax(z, feasible, 2)
            };
            let wt = Tensor::<3>::from_data(TensorData::new(w.clone(), [batch, q, n]), &dev);
            let grads = (l.clone() * wt).sum().backward();
            (
                values(l),
                [
                    values(ta.grad(&grads).expect("ta")),
                    values(tb.grad(&grads).expect("tb")),
                    values(v.grad(&grads).expect("v")),
                    values(keys.grad(&grads).expect("keys")),
                    values(bias.grad(&grads).expect("key bias")),
                ],
            )
        };
        let ((l, grads), (l0, grads0)) = (run(true), run(false));
        let case = format!("n {n}, d {d}, scale {scale}, clip {clip}");
        assert_close(&l, &l0, 1e-5, &format!("log-probabilities ({case})"));
        for ((g, g0), what) in grads.iter().zip(&grads0).zip(["ta", "tb", "v", "keys", "key bias"]) {
            assert_close(g, g0, 2e-4, &format!("gradient of {what} ({case})"));
            assert!(g.iter().any(|&x| x != 0.0), "{what}: a live gradient ({case})");
        }
        assert!(l.contains(&policy::numerics::MASKED), "masked nodes ({case})");
    }
}

#[test]
fn the_fused_attention_matches_the_composed_one_in_values_and_all_three_gradients() {
    use policy::attention::{merge_heads, split_heads};
    let mut rng = Pcg64::seed(15);
    // (batch, heads, queries, keys, d, mask): an encoder branch at pdp10 with the
    // default head width, with and without a mask of one row per query; the depot
    // cross-attention (one query); keys not a multiple of the kernel's 8 lanes,
    // and other shapes the kernels take (8 heads of 8 columns, 4 of 32). (Every mask row allows a key: the
    // composed softmax of a row that allows none is 0 / 0.)
    for (batch, heads, s, t, d, masked) in [
        (3, 8, 11, 11, 128, false),
        (3, 8, 11, 11, 128, true),
        (2, 8, 1, 20, 128, false),
        (2, 8, 5, 13, 64, true),
        (2, 4, 4, 9, 128, true),
    ] {
        let dk = d / heads;
        let (xq, xk, xv) = (
            random([1, batch, s, d], 1.0, &mut rng),
            random([1, batch, t, d], 1.0, &mut rng),
            random([1, batch, t, d], 1.0, &mut rng),
        );
        let allowed = if masked {
            mask([1, 1, s, t], &mut rng)
        } else {
            vec![1.0; s * t]
        };
        let up = random([1, batch, s, d], 1.0, &mut rng);
        let run = |fused_op: bool| {
            let dev = device();
            let leaf = |x: &[f32], n: usize| {
                Tensor::<3>::from_data(TensorData::new(x.to_vec(), [batch, n, d]), &dev).require_grad()
            };
            let (q, k, v) = (leaf(&xq, s), leaf(&xk, t), leaf(&xv, t));
            let a = Tensor::<4>::from_data(TensorData::new(allowed.clone(), [1, 1, s, t]), &dev);
            let out = if fused_op {
                // The kernel itself, not `multi_head`: that dispatcher takes the
                // composed path under autodiff past FUSED_BACKWARD_MAX_KEYS (the
                // one-query case's 20 keys), which would compare composed with composed.
                let m = Tensor::<2>::from_data(TensorData::new(allowed.clone(), [s, t]), &dev);
                fused::attention::attention(q.clone(), k.clone(), v.clone(), m, heads)
            } else {
                let (qh, kh, vh) = (
                    split_heads(q.clone(), heads),
                    split_heads(k.clone(), heads),
                    split_heads(v.clone(), heads),
                );
                let scores = qh.matmul(kh.swap_dims(2, 3)).div_scalar((dk as f64).sqrt());
                merge_heads(composed::masked_softmax(scores, a, 3).matmul(vh))
            };
            let w = Tensor::<3>::from_data(TensorData::new(up.clone(), [batch, s, d]), &dev);
            let grads = (out.clone() * w).sum().backward();
            (
                values(out),
                [q, k, v].map(|x| values(x.grad(&grads).expect("a gradient"))),
            )
        };
        let ((out, grads), (out0, grads0)) = (run(true), run(false));
        let case = format!("B {batch}, heads {heads}, S {s}, T {t}, d {d}, masked {masked}");
        assert_close(&out, &out0, 1e-5, &format!("output ({case})"));
        for ((g, g0), what) in grads.iter().zip(&grads0).zip(["q", "k", "v"]) {
            assert_close(g, g0, 1e-4, &format!("gradient of {what} ({case})"));
            assert!(g.iter().any(|&x| x != 0.0), "{what}: a live gradient ({case})");
        }
    }
    // Without autodiff too: the inference encoder's path.
    let dev = Device::flex();
    let x = Tensor::<3>::from_data(TensorData::new(random([1, 2, 4, 64], 1.0, &mut rng), [2, 4, 64]), &dev);
    let ones = Tensor::<2>::ones([1, 4], &dev);
    let out = fused::attention::attention(x.clone(), x.clone(), x.clone(), ones, 4);
    let composed_out = {
        let h = split_heads(x, 4);
        let scores = h.clone().matmul(h.clone().swap_dims(2, 3)).div_scalar(4.0); // sqrt(dk = 16)
        merge_heads(burn::tensor::activation::softmax(scores, 3).matmul(h))
    };
    assert_close(&values(out), &values(composed_out), 1e-5, "output without autodiff");
}

#[test]
fn the_fused_add_and_instance_norm_matches_the_composed_one_in_values_and_all_four_gradients() {
    let mut rng = Pcg64::seed(21);
    // (batch, nodes, d): an encoder layer at pdp10, one with few nodes and
    // channels not a multiple of the 8 lanes.
    for (batch, n, d) in [(3, 11, 128), (2, 3, 20)] {
        let (xs, rs, ws) = (
            random([1, batch, n, d], 2.0, &mut rng),
            random([1, batch, n, d], 2.0, &mut rng),
            random([1, batch, n, d], 1.0, &mut rng),
        );
        let (gs, bs) = (random([1, 1, 1, d], 1.0, &mut rng), random([1, 1, 1, d], 1.0, &mut rng));
        let run = |fused_op: bool| {
            let dev = device();
            let leaf3 =
                |v: &[f32]| Tensor::<3>::from_data(TensorData::new(v.to_vec(), [batch, n, d]), &dev).require_grad();
            let leaf1 = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [d]), &dev).require_grad();
            let (x, r, gamma, beta) = (leaf3(&xs), leaf3(&rs), leaf1(&gs), leaf1(&bs));
            let out = if fused_op {
                fused::norm::add_instance_norm(x.clone(), r.clone(), gamma.clone(), beta.clone())
            } else {
                let s = x.clone() + r.clone();
                let centred = s.clone() - s.mean_dim(1);
                let var = centred.clone().square().mean_dim(1);
                let eps = policy::numerics::NORM_EPS as f64;
                centred / (var + eps).sqrt() * gamma.clone().reshape([1, 1, d]) + beta.clone().reshape([1, 1, d])
            };
            let w = Tensor::<3>::from_data(TensorData::new(ws.clone(), [batch, n, d]), &dev);
            let grads = (out.clone() * w).sum().backward();
            let g3 = |t: &Tensor<3>| values(t.grad(&grads).expect("a gradient"));
            let g1 = |t: &Tensor<1>| values(t.grad(&grads).expect("a gradient"));
            (values(out), [g3(&x), g3(&r), g1(&gamma), g1(&beta)])
        };
        let ((out, grads), (out0, grads0)) = (run(true), run(false));
        let case = format!("B {batch}, N {n}, d {d}");
        assert_close(&out, &out0, 1e-5, &format!("output ({case})"));
        for ((g, g0), what) in grads.iter().zip(&grads0).zip(["x", "residual", "gamma", "beta"]) {
            assert_close(g, g0, 1e-4, &format!("gradient of {what} ({case})"));
            assert!(g.iter().any(|&v| v.abs() > 1e-3), "{what}: a live gradient ({case})");
        }
        // Without autodiff (the inference encoder) the same values.
        let dev = Device::flex();
        let t3 = |v: &[f32]| Tensor::<3>::from_data(TensorData::new(v.to_vec(), [batch, n, d]), &dev);
        let t1 = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [d]), &dev);
        let plain = fused::norm::add_instance_norm(t3(&xs), t3(&rs), t1(&gs), t1(&bs));
        assert_close(
            &values(plain),
            &out0,
            1e-5,
            &format!("output without autodiff ({case})"),
        );
    }
}

#[test]
fn the_joint_self_attention_matches_the_composed_branches_summed_in_values_and_gradient() {
    use policy::attention::{merge_heads, split_heads};
    let mut rng = Pcg64::seed(33);
    // (batch, nodes, heads, d, branches): the encoder's global and intra-cluster
    // branches at pdp10, the global one alone, and another head shape.
    for (batch, n, heads, d, nb) in [(3, 11, 8, 128, 2), (2, 7, 8, 128, 1), (2, 5, 4, 32, 2)] {
        let dk = d / heads;
        let width = 3 * d * nb;
        let xs = random([1, batch, n, width], 1.0, &mut rng);
        let ws = random([1, batch, n, d], 1.0, &mut rng);
        // Branch 0 all keys, branch 1 a mask with a key allowed in every row.
        let mut masks = vec![1.0; n * n];
        masks.extend(mask([1, 1, n, n], &mut rng));
        masks.truncate(nb * n * n);
        let run = |fused_op: bool| {
            let dev = device();
            let qkv = Tensor::<3>::from_data(TensorData::new(xs.clone(), [batch, n, width]), &dev).require_grad();
            let allowed = Tensor::<3>::from_data(TensorData::new(masks.clone(), [nb, n, n]), &dev);
            let out = if fused_op {
                fused::attention::joint_self_attention(qkv.clone(), allowed, heads)
            } else {
                let block = |j: usize| split_heads(qkv.clone().slice([0..batch, 0..n, j * d..(j + 1) * d]), heads);
                (0..nb)
                    .map(|b| {
                        let (q, k, v) = (block(3 * b), block(3 * b + 1), block(3 * b + 2));
                        let scores = q.matmul(k.swap_dims(2, 3)).div_scalar((dk as f64).sqrt());
                        let a = allowed.clone().narrow(0, b, 1).reshape([1, 1, n, n]);
                        merge_heads(composed::masked_softmax(scores, a, 3).matmul(v))
                    })
                    .reduce(|x, y| x + y)
                    .expect("a branch")
            };
            let w = Tensor::<3>::from_data(TensorData::new(ws.clone(), [batch, n, d]), &dev);
            let grads = (out.clone() * w).sum().backward();
            (values(out), values(qkv.grad(&grads).expect("a gradient")))
        };
        let ((out, grad), (out0, grad0)) = (run(true), run(false));
        let case = format!("B {batch}, N {n}, heads {heads}, d {d}, branches {nb}");
        assert_close(&out, &out0, 1e-5, &format!("output ({case})"));
        assert_close(&grad, &grad0, 1e-4, &format!("gradient of qkv ({case})"));
        for (j, block) in ["q", "k", "v"].iter().cycle().take(3 * nb).enumerate() {
            let live = grad
                .chunks_exact(d)
                .skip(j)
                .step_by(3 * nb)
                .flatten()
                .any(|&x| x != 0.0);
            assert!(live, "{block} of branch {}: a live gradient ({case})", j / 3);
        }
    }
}

#[test]
fn the_fused_bias_relu_matches_burns_add_and_relu_in_values_and_both_gradients() {
    let mut rng = Pcg64::seed(41);
    let (rows, n) = (13, 20);
    let zs = random([1, 1, rows, n], 1.0, &mut rng);
    let bs = random([1, 1, 1, n], 0.5, &mut rng);
    let ws = random([1, 1, rows, n], 1.0, &mut rng);
    let run = |fused_op: bool| {
        let dev = device();
        let z = Tensor::<2>::from_data(TensorData::new(zs.clone(), [rows, n]), &dev).require_grad();
        let b = Tensor::<1>::from_data(TensorData::new(bs.clone(), [n]), &dev).require_grad();
        let out = if fused_op {
            fused::bias_relu::bias_relu(z.clone(), b.clone())
        } else {
            burn::tensor::activation::relu(z.clone() + b.clone().reshape([1, n]))
        };
        let w = Tensor::<2>::from_data(TensorData::new(ws.clone(), [rows, n]), &dev);
        let grads = (out.clone() * w).sum().backward();
        let gz = values(z.grad(&grads).expect("z's gradient"));
        let gb = values(b.grad(&grads).expect("the bias's gradient"));
        (values(out), gz, gb)
    };
    let ((out, gz, gb), (out0, gz0, gb0)) = (run(true), run(false));
    assert_close(&out, &out0, 1e-6, "output");
    assert_close(&gz, &gz0, 1e-6, "gradient of z");
    assert_close(&gb, &gb0, 1e-5, "gradient of the bias");
    assert!(
        out.contains(&0.0) && out.iter().any(|&x| x > 0.0),
        "both sides of the ReLU"
    );
    assert!(gb.iter().any(|&x| x != 0.0), "a live bias gradient");
}
