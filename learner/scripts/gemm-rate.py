"""The shapes of common/policy/benches/gemm.rs with PyTorch on one thread.

    OMP_NUM_THREADS=1 $(bash ../shared/reference/setup.sh) learner/scripts/gemm-rate.py

Prints GFLOP/s per [M, K] x [K, N] product, as the Rust bench does, so the
two say whether the matrix kernels (PyTorch's MKL against the gemm crate) or
the amount of arithmetic decide a side-by-side speed ratio.
"""
import time

import torch

SHAPES = [(352, 128, 128), (352, 128, 768), (352, 768, 128), (550, 128, 128), (550, 128, 512), (550, 512, 128), (2100, 128, 128), (2100, 128, 512), (5184, 128, 512)]

torch.set_num_threads(1)
print("| M x K x N | GFLOP/s (PyTorch, 1 thread) |")
print("|---|---|")
for m, k, n in SHAPES:
    a = torch.rand(m, k) * 2 - 1
    b = torch.rand(k, n) * 2 - 1
    a @ b
    reps = -(-1_000_000_000 // (m * k * n))
    t = time.perf_counter()
    for _ in range(reps):
        c = a @ b
    s = (time.perf_counter() - t) / reps
    print(f"| {m} x {k} x {n} | {2 * m * k * n / s / 1e9:.1f} |")
