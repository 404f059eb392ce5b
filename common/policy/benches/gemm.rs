//! The rate of the model's matrix products: `cargo bench -p policy --bench gemm`.
//!
//! Times `model::dense::matmul` (on flex: the fused product that calls the
//! gemm crate with no threads of its own) on the encoder's shapes, one
//! thread, and prints GFLOP/s per shape. `learner/scripts/gemm-rate.py` times
//! the same shapes with PyTorch (MKL) on one thread, so the two say whether
//! the kernels or the arithmetic decide a side-by-side speed ratio.
//!
//! Shapes [M, K] x [K, N]: M = 352 rows is a learner's chunk of 32 pdp10
//! instances, where one Q/K/V projection (128 x 128) and the joint one of
//! both attention branches (128 x 768, and 768 x 128 in its backward) run;
//! M = 550 rows is a slice of 50 pdp10 instances
//! (what one thread encodes of greedy's batch of 100), 2100 one of pdp20's,
//! 5184 the learner's pdp80 chunk; K x N are the Q/K/V and output
//! projections (128 x 128), the feed-forward's (128 x 512, 512 x 128).
//!
//! First it prints the core's own rate: twelve independent chains of AVX2
//! fused multiply-adds on registers, no memory (the most these products can
//! reach). On this project's shared machine that rate itself moves (about
//! 100 GFLOP/s when the core's other tenants leave its vector units alone),
//! so the products are read against it.

use burn::tensor::{Device, Distribution, Tensor};
use policy::dense::matmul;
use std::time::Instant;

const SHAPES: [(usize, usize, usize); 9] = [
    (352, 128, 128),
    (352, 128, 768),
    (352, 768, 128),
    (550, 128, 128),
    (550, 128, 512),
    (550, 512, 128),
    (2100, 128, 128),
    (2100, 128, 512),
    (5184, 128, 512),
];

/// GFLOP/s of twelve independent chains of eight-lane fused multiply-adds (AVX2).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fma_peak() -> f64 {
    use std::arch::x86_64::*;
    let iters = 50_000_000u64;
    let (b, c) = (_mm256_set1_ps(1.000_000_1), _mm256_set1_ps(1e-8));
    let mut acc: [__m256; 12] = std::array::from_fn(|i| _mm256_set1_ps(i as f32));
    let t = Instant::now();
    for _ in 0..iters {
        for a in acc.iter_mut() {
            *a = _mm256_fmadd_ps(*a, b, c);
        }
    }
    let s = t.elapsed().as_secs_f64();
    let mut lanes = [0f32; 8];
    // SAFETY: an unaligned store of 8 floats into an array of 8.
    unsafe {
        _mm256_storeu_ps(
            lanes.as_mut_ptr(),
            acc.iter().fold(_mm256_setzero_ps(), |x, &y| _mm256_add_ps(x, y)),
        )
    };
    assert!(lanes[0].is_finite());
    (iters * 12 * 16) as f64 / s / 1e9
}

fn main() {
    #[cfg(target_arch = "x86_64")]
    if policy::fastmath::has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        println!("core peak (AVX2 FMA, registers only): {:.1} GFLOP/s\n", unsafe {
            fma_peak()
        });
    }
    let device = Device::flex();
    println!("| M x K x N | GFLOP/s (gemm crate through model::dense::matmul, 1 thread) |");
    println!("|---|---|");
    for (m, k, n) in SHAPES {
        let a = Tensor::<2>::random([m, k], Distribution::Uniform(-1.0, 1.0), &device);
        let b = Tensor::<2>::random([k, n], Distribution::Uniform(-1.0, 1.0), &device);
        let _warm = matmul(a.clone(), b.clone());
        // About 2 GFLOP per shape: enough repetitions to average out one call's start-up.
        let reps = (1e9 / (m * k * n) as f64).ceil() as usize;
        let t = Instant::now();
        let mut check = 0.0f32;
        for _ in 0..reps {
            let c = matmul(a.clone(), b.clone());
            // One element read back keeps the product from being optimised away.
            check += c.slice([0..1, 0..1]).into_scalar::<f32>();
        }
        let s = t.elapsed().as_secs_f64() / reps as f64;
        println!("| {m} x {k} x {n} | {:.1} |", 2.0 * (m * k * n) as f64 / s / 1e9);
        assert!(check.is_finite());
    }
}
