//! Exact dynamic programming for the single-vehicle PDTSP.
//!
//! A state is (set of picked pairs, set of delivered pairs, last node). Since a
//! pair is delivered only after it is picked, each pair is in one of three
//! statuses (0 untouched, 1 picked, 2 delivered) and the two sets together are
//! one base-3 number `s = sum status_i * 3^i`. Every move (pick up i, or deliver
//! a picked i) adds `3^i` to `s`, so visiting the states in increasing `s` is a
//! topological order and one forward sweep computes every optimum.
//! States: `3^n * 2n`; memory 9 bytes each (f64 cost + u8 predecessor).

use super::{Dist, Solution};
use crate::instance::Instance;
use thiserror::Error;

#[derive(Debug, Error, PartialEq)]
pub enum ExactError {
    #[error(
        "the exact DP for n = {n} pairs needs {need_mib} MiB (3^{n} x {m} states x 9 bytes), over the limit of {limit_mib} MiB; \
         use the heuristic solver, or raise the limit (--dp-memory-mib) if this machine has the memory"
    )]
    TooLarge {
        n: usize,
        m: usize,
        need_mib: u64,
        limit_mib: u64,
    },
}

/// Bytes the DP needs for `n` pairs (`None` when it overflows `u64`).
pub fn dp_memory_bytes(n: usize) -> Option<u64> {
    let states = 3u64.checked_pow(n as u32)?.checked_mul(2 * n as u64)?;
    states.checked_mul(9)
}

/// The exact solver with a memory ceiling checked before any allocation.
#[derive(Clone, Debug)]
pub struct ExactSolver {
    pub memory_limit_bytes: u64,
}

impl Default for ExactSolver {
    /// 2 GiB: enough for n = 14 pairs (1150 MiB), not for n = 15 (3695 MiB).
    fn default() -> Self {
        ExactSolver {
            memory_limit_bytes: 2 << 30,
        }
    }
}

impl ExactSolver {
    pub fn with_limit_mib(mib: u64) -> Self {
        ExactSolver {
            memory_limit_bytes: mib.saturating_mul(1 << 20),
        }
    }

    /// Refuses, without allocating, an instance whose DP would exceed the limit.
    pub fn check(&self, n: usize) -> Result<(), ExactError> {
        let need = dp_memory_bytes(n).unwrap_or(u64::MAX);
        if need > self.memory_limit_bytes {
            return Err(ExactError::TooLarge {
                n,
                m: 2 * n,
                need_mib: need.div_ceil(1 << 20),
                limit_mib: self.memory_limit_bytes >> 20,
            });
        }
        Ok(())
    }

    pub fn solve(&self, inst: &Instance) -> Result<Solution, ExactError> {
        let n = inst.n_pairs();
        self.check(n)?;
        let dist = Dist::new(inst);
        let m = 2 * n; // customer nodes; slot v-1 holds last node v
        let pow3: Vec<usize> = (0..=n).map(|i| 3usize.pow(i as u32)).collect();
        let n_states = pow3[n];
        let mut cost = vec![f64::INFINITY; n_states * m];
        let mut parent = vec![u8::MAX; n_states * m];
        for i in 0..n {
            cost[pow3[i] * m + i] = dist.get(0, i + 1);
        }
        let mut status = vec![0u8; n];
        for s in 0..n_states {
            // Decode the base-3 digits of s.
            let mut r = s;
            for st in status.iter_mut() {
                *st = (r % 3) as u8;
                r /= 3;
            }
            let row = s * m;
            for slot in 0..m {
                let c = cost[row + slot];
                if !c.is_finite() {
                    continue;
                }
                let v = slot + 1;
                for (i, &st) in status.iter().enumerate() {
                    let u = match st {
                        0 => i + 1,     // pick up i
                        1 => n + i + 1, // deliver i
                        _ => continue,
                    };
                    let t = (s + pow3[i]) * m + (u - 1);
                    let nc = c + dist.get(v, u);
                    if nc < cost[t] {
                        cost[t] = nc;
                        parent[t] = slot as u8;
                    }
                }
            }
        }
        let full = n_states - 1;
        let (mut slot, best) = (0..m)
            .map(|slot| (slot, cost[full * m + slot] + dist.get(slot + 1, 0)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .expect("n >= 1");
        // Walk the predecessors back from the full state.
        let mut tour = Vec::with_capacity(m);
        let mut s = full;
        loop {
            let v = slot + 1;
            tour.push(v);
            let i = if v <= n { v - 1 } else { v - n - 1 };
            let p = parent[s * m + slot];
            s -= pow3[i];
            if s == 0 {
                break;
            }
            slot = p as usize;
        }
        tour.reverse();
        // Report the cost summed in route order, like every other solver.
        let cost = crate::tour::tour_cost(inst, &tour);
        debug_assert!((cost - best).abs() < 1e-9);
        Ok(Solution { tour, cost })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_before_allocating() {
        let solver = ExactSolver::with_limit_mib(100);
        assert!(solver.check(11).is_ok()); // 3^11 * 22 * 9 B = 33.4 MiB
        let e = solver.check(13).unwrap_err();
        assert!(e.to_string().contains("n = 13 pairs needs 356 MiB"), "{e}");
        assert!(ExactSolver::default().check(40).is_err());
    }
}
