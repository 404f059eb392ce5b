//! Exact dynamic programming for the single-vehicle PDTSP.
//!
//! A state is (set of picked pairs, set of delivered pairs, last node). Since a
//! pair is delivered only after it is picked, each pair is in one of three
//! statuses (0 untouched, 1 picked, 2 delivered) and the two sets together are
//! one base-3 number `s = sum status_i * 3^i`. Every move (pick up i, or deliver
//! a picked i) adds `3^i` to `s`, so visiting the states in decreasing `s`
//! prices each by its successors: one backward sweep gives, for every state,
//! the cheapest way to finish the tour, and so every start's optimum at once.
//!
//! The last node is stored as its *pair*: the pair's status says whether the
//! vehicle stands at its pickup (1) or its delivery (2), so `n` slots per
//! state suffice where `2n` nodes would waste half. States: `3^n * n`; memory
//! 9 bytes each (f64 cost + u8 successor pair). Costs are looked up by
//! direction, so asymmetric matrices and open routes are solved exactly too.

use super::{Dist, Solution};
use crate::instance::Instance;
use thiserror::Error;

#[derive(Debug, Error, PartialEq)]
pub enum ExactError {
    #[error(
        "the exact DP for n = {n} pairs needs {need_mib} MiB (3^{n} x {n} states x 9 bytes), over the limit of {limit_mib} MiB; \
         use the heuristic solver, or raise the limit (--dp-memory-mib) if this machine has the memory"
    )]
    TooLarge { n: usize, need_mib: u64, limit_mib: u64 },
}

/// Bytes the DP needs for `n` pairs (`None` when it overflows `u64`).
pub fn dp_memory_bytes(n: usize) -> Option<u64> {
    let states = 3u64.checked_pow(n as u32)?.checked_mul(n as u64)?;
    states.checked_mul(9)
}

/// The exact solver with a memory ceiling checked before any allocation.
#[derive(Clone, Debug)]
pub struct ExactSolver {
    pub memory_limit_bytes: u64,
}

impl Default for ExactSolver {
    /// 2 GiB: enough for n = 15 pairs (1848 MiB), not for n = 16 (5912 MiB).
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
                need_mib: need.div_ceil(1 << 20),
                limit_mib: self.memory_limit_bytes >> 20,
            });
        }
        Ok(())
    }

    /// The optimal tour: the shortest of [`ExactSolver::solve_each_start`]'s
    /// rows (the first of equals), since every tour begins at some pickup.
    pub fn solve(&self, inst: &Instance) -> Result<Solution, ExactError> {
        let rows = self.solve_each_start(inst)?;
        Ok(rows
            .into_iter()
            .reduce(|best, r| if r.cost < best.cost { r } else { best })
            .expect("an instance has at least one pair"))
    }

    /// For every pickup start, the shortest tour that begins there: row
    /// `i` is the optimum among the tours whose first node is pickup `i + 1`,
    /// and the shortest row is [`ExactSolver::solve`]'s optimum. Multi-start
    /// decoding rolls out one tour from each pickup, so these are the exact
    /// targets of every start's rollout.
    ///
    /// The same states as [`ExactSolver::solve`], swept backwards: the cost
    /// of a state is what finishing the tour from it costs, so one sweep
    /// prices every start at once (a forward sweep would need one per start).
    pub fn solve_each_start(&self, inst: &Instance) -> Result<Vec<Solution>, ExactError> {
        let n = inst.n_pairs();
        self.check(n)?;
        let dist = Dist::new(inst);
        let pow3: Vec<usize> = (0..=n).map(|i| 3usize.pow(i as u32)).collect();
        let n_states = pow3[n];
        let full = n_states - 1;
        let node = |i: usize, status: u8| if status == 1 { i + 1 } else { n + i + 1 };
        // Slot i of state s: the vehicle stands at pair i's pickup or
        // delivery; `to_go` is the cheapest way from there back to the depot.
        let mut to_go = vec![f64::INFINITY; n_states * n];
        let mut next = vec![u8::MAX; n_states * n];
        for i in 0..n {
            to_go[full * n + i] = dist.get(n + i + 1, 0);
        }
        // The digits of `full`; each state's follow by subtracting one.
        let mut status = vec![2u8; n];
        // The moves out of a state (pair, node it goes to, cost to go from
        // there) are the same from every slot: gathered once per state, the
        // inner loop reads one row of the matrix and no other memory.
        let mut moves: Vec<(u8, usize, f64)> = Vec::with_capacity(n);
        for s in (1..full).rev() {
            let mut k = 0;
            while status[k] == 0 {
                status[k] = 2;
                k += 1;
            }
            status[k] -= 1;
            moves.clear();
            for (i, &st) in status.iter().enumerate() {
                if st < 2 {
                    moves.push((i as u8, node(i, st + 1), to_go[(s + pow3[i]) * n + i]));
                }
            }
            for last in 0..n {
                if status[last] == 0 {
                    continue; // the vehicle cannot stand at an unvisited pair
                }
                let v = node(last, status[last]);
                let row = &dist.d[v * dist.m..(v + 1) * dist.m];
                let (mut best, mut arg) = (f64::INFINITY, u8::MAX);
                for &(i, u, rest) in &moves {
                    let c = row[u] + rest;
                    if c < best {
                        (best, arg) = (c, i);
                    }
                }
                to_go[s * n + last] = best;
                next[s * n + last] = arg;
            }
        }
        Ok((0..n)
            .map(|first| {
                // Walk the successors forward from the start's state.
                let (mut s, mut last) = (pow3[first], first);
                let mut tour = Vec::with_capacity(2 * n);
                tour.push(first + 1);
                while s != full {
                    let i = next[s * n + last] as usize;
                    s += pow3[i];
                    last = i;
                    tour.push(node(i, (s / pow3[i] % 3) as u8));
                }
                let cost = crate::tour::tour_cost(inst, &tour);
                debug_assert!({
                    let dp = dist.get(0, first + 1) + to_go[pow3[first] * n + first];
                    (cost - dp).abs() < 1e-9 * dp.max(1.0)
                });
                Solution { tour, cost }
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_before_allocating() {
        let solver = ExactSolver::with_limit_mib(100);
        assert!(solver.check(12).is_ok()); // 3^12 * 12 * 9 B = 54.7 MiB
        let e = solver.check(13).unwrap_err();
        assert!(e.to_string().contains("n = 13 pairs needs 178 MiB"), "{e}");
        assert!(
            ExactSolver::default().check(15).is_ok(),
            "the TSPPD library's largest real instances"
        );
        assert!(ExactSolver::default().check(16).is_err());
        assert!(ExactSolver::default().check(40).is_err());
    }
}
