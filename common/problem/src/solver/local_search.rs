//! Precedence-preserving local search for the PDTSP.
//!
//! The route is kept as a closed cycle `route[0] = depot, route[1..]` with the
//! position of every node. Three move families, each checked for precedence in
//! O(1) per node from the positions, applied first-improvement, repeated until
//! a full pass improves nothing:
//! * 2-opt: reverse `route[i..=j]`; feasible iff no complete pair lies inside
//!   (reversal would put its delivery first), so the scan over `j` stops at
//!   the first delivery whose pickup is in the segment.
//! * or-opt: move a segment of 1 to 3 consecutive nodes elsewhere, orientation
//!   kept; moving later stops at the delivery of a pickup in the segment,
//!   moving earlier stops at the pickup of a delivery in the segment.
//! * pair relocation: take a pickup and its delivery out and reinsert both at
//!   their best feasible places.
//! * double reversal: reverse two adjacent segments `A B -> rev(A) rev(B)` at
//!   once (a 3-opt move), feasible iff neither holds a complete pair. It turns
//!   a tour that sweeps the pickup and the delivery clusters in the wrong
//!   rotation into the right one, which no single 2-opt can do without first
//!   breaking precedence or getting longer.
//!
//! On asymmetric costs (travel-time matrices, open routes) a reversal also
//! changes the cost of the legs inside the segment; prefix sums of the
//! route's legs, forwards and backwards, price that in O(1) per move and are
//! refreshed after every applied move. Symmetric instances skip them.

use super::Dist;
use crate::instance::Instance;

const EPS: f64 = 1e-10;

/// Improves a feasible tour (depot excluded) to a local optimum of the three
/// move families. The result is feasible and never longer.
pub fn local_search(inst: &Instance, tour: &[usize]) -> Vec<usize> {
    local_search_with(&Dist::new(inst), inst.n_pairs(), tour)
}

pub(crate) fn local_search_with(dist: &Dist, n: usize, tour: &[usize]) -> Vec<usize> {
    let mut route = Vec::with_capacity(tour.len() + 1);
    route.push(0);
    route.extend_from_slice(tour);
    let mut ls = Search {
        dist,
        n,
        pos: vec![0; route.len()],
        forward: Vec::new(),
        backward: Vec::new(),
        route,
    };
    ls.reindex();
    loop {
        let mut improved = ls.two_opt();
        improved |= ls.or_opt();
        improved |= ls.relocate_pairs();
        if !improved {
            improved = ls.double_reversal();
        }
        if !improved {
            break;
        }
    }
    ls.route.remove(0);
    ls.route
}

/// The best place to insert pickup `p` and delivery `d` into a closed route:
/// `p` after `route[after_p]`, `d` after `route[after_d]` (`after_d >= after_p`;
/// equal means `d` right after `p`).
#[derive(Clone, Copy, Debug)]
pub(crate) struct PairInsertion {
    pub delta: f64,
    after_p: usize,
    after_d: usize,
}

impl PairInsertion {
    pub(crate) fn apply(&self, route: &mut Vec<usize>, p: usize, d: usize) {
        if self.after_d == self.after_p {
            route.splice(self.after_p + 1..self.after_p + 1, [p, d]);
        } else {
            route.insert(self.after_d + 1, d);
            route.insert(self.after_p + 1, p);
        }
    }
}

/// O(len) search: for each edge `i` for the pickup, the best delivery edge
/// `j > i` comes from a suffix minimum.
pub(crate) fn best_pair_insertion(dist: &Dist, route: &[usize], p: usize, d: usize) -> PairInsertion {
    let l = route.len();
    let edge = |e: usize| (route[e], route[(e + 1) % l]);
    let ins = |x: usize, e: usize| {
        let (a, b) = edge(e);
        dist.get(a, x) + dist.get(x, b) - dist.get(a, b)
    };
    let mut best = PairInsertion {
        delta: f64::INFINITY,
        after_p: 0,
        after_d: 0,
    };
    // suffix = (min over j > i of ins(d, j), its j)
    let mut suffix: Option<(f64, usize)> = None;
    for i in (0..l).rev() {
        let (a, b) = edge(i);
        let together = dist.get(a, p) + dist.get(p, d) + dist.get(d, b) - dist.get(a, b);
        if together < best.delta {
            best = PairInsertion {
                delta: together,
                after_p: i,
                after_d: i,
            };
        }
        if let Some((sd, j)) = suffix {
            let apart = ins(p, i) + sd;
            if apart < best.delta {
                best = PairInsertion {
                    delta: apart,
                    after_p: i,
                    after_d: j,
                };
            }
        }
        let here = ins(d, i);
        if suffix.is_none_or(|(sd, _)| here < sd) {
            suffix = Some((here, i));
        }
    }
    best
}

struct Search<'a> {
    dist: &'a Dist,
    n: usize,
    /// Closed route: route[0] is the depot.
    route: Vec<usize>,
    /// pos[node] = index in route.
    pos: Vec<usize>,
    /// Asymmetric costs only: forward[t] = cost of the legs route[0] -> ... ->
    /// route[t]; backward[t] the same legs travelled the other way.
    forward: Vec<f64>,
    backward: Vec<f64>,
}

impl Search<'_> {
    fn reindex(&mut self) {
        for (i, &v) in self.route.iter().enumerate() {
            self.pos[v] = i;
        }
        self.refresh_legs();
    }

    fn refresh_legs(&mut self) {
        if self.dist.symmetric {
            return;
        }
        let l = self.route.len();
        self.forward.resize(l, 0.0);
        self.backward.resize(l, 0.0);
        for t in 1..l {
            let (a, b) = (self.route[t - 1], self.route[t]);
            self.forward[t] = self.forward[t - 1] + self.dist.get(a, b);
            self.backward[t] = self.backward[t - 1] + self.dist.get(b, a);
        }
    }

    /// How much the legs inside `route[i..=j]` change when it is reversed:
    /// zero on symmetric costs.
    fn reversal(&self, i: usize, j: usize) -> f64 {
        if self.dist.symmetric {
            return 0.0;
        }
        (self.backward[j] - self.backward[i]) - (self.forward[j] - self.forward[i])
    }

    fn d(&self, a: usize, b: usize) -> f64 {
        self.dist.get(a, b)
    }

    fn at(&self, i: usize) -> usize {
        self.route[i % self.route.len()]
    }

    fn is_pickup(&self, v: usize) -> bool {
        v >= 1 && v <= self.n
    }

    fn is_delivery(&self, v: usize) -> bool {
        v > self.n
    }

    fn two_opt(&mut self) -> bool {
        let l = self.route.len();
        let mut improved = false;
        for i in 1..l {
            for j in (i + 1)..l {
                let vj = self.route[j];
                if self.is_delivery(vj) && self.pos[vj - self.n] >= i {
                    break; // its pickup is inside: reversing would break the pair
                }
                let (a, vi, b) = (self.route[i - 1], self.route[i], self.at(j + 1));
                let mut delta = self.d(a, vj) + self.d(vi, b) - self.d(a, vi) - self.d(vj, b);
                if !self.dist.symmetric {
                    delta += self.reversal(i, j);
                }
                if delta < -EPS {
                    self.route[i..=j].reverse();
                    for k in i..=j {
                        self.pos[self.route[k]] = k;
                    }
                    self.refresh_legs();
                    improved = true;
                }
            }
        }
        improved
    }

    fn double_reversal(&mut self) -> bool {
        let l = self.route.len();
        for i in 1..l {
            for j in i..l - 1 {
                let vj = self.route[j];
                if self.is_delivery(vj) && self.pos[vj - self.n] >= i {
                    break; // A = route[i..=j] holds a complete pair
                }
                let (a, b, c, d) = (self.route[i - 1], self.route[i], vj, self.route[j + 1]);
                let base = self.d(a, b) + self.d(c, d);
                for k in (j + 1)..l {
                    let e = self.route[k];
                    if self.is_delivery(e) && self.pos[e - self.n] > j {
                        break; // B = route[j+1..=k] holds a complete pair
                    }
                    let f = self.at(k + 1);
                    let mut delta = self.d(a, c) + self.d(b, e) + self.d(d, f) - base - self.d(e, f);
                    if !self.dist.symmetric {
                        delta += self.reversal(i, j) + self.reversal(j + 1, k);
                    }
                    if delta < -EPS {
                        self.route[i..=j].reverse();
                        self.route[j + 1..=k].reverse();
                        for p in i..=k {
                            self.pos[self.route[p]] = p;
                        }
                        self.refresh_legs();
                        return true; // indices above are stale now
                    }
                }
            }
        }
        false
    }

    fn or_opt(&mut self) -> bool {
        let mut improved = false;
        for k in 1..=3 {
            let mut i = 1;
            while i + k <= self.route.len() {
                if self.try_move_segment(i, k) {
                    improved = true;
                }
                i += 1;
            }
        }
        improved
    }

    /// Tries every feasible new place for `route[i..i+k]`; applies the best improving one.
    fn try_move_segment(&mut self, i: usize, k: usize) -> bool {
        let l = self.route.len();
        if k + 1 >= l {
            return false;
        }
        let (s0, sk) = (self.route[i], self.route[i + k - 1]);
        let (prev, next) = (self.route[i - 1], self.at(i + k));
        let gain = self.d(prev, s0) + self.d(sk, next) - self.d(prev, next);
        let in_seg = |p: usize| p >= i && p < i + k;
        let mut best: Option<(f64, usize)> = None;
        let mut consider = |delta: f64, j: usize| {
            if delta < -EPS && best.is_none_or(|(b, _)| delta < b) {
                best = Some((delta, j));
            }
        };
        // Later: insert after route[j], j in i+k..l.
        for j in (i + k)..l {
            let a = self.route[j];
            if self.is_delivery(a) && in_seg(self.pos[a - self.n]) {
                break;
            }
            let b = self.at(j + 1);
            consider(self.d(a, s0) + self.d(sk, b) - self.d(a, b) - gain, j);
        }
        // Earlier: insert after route[j], j from i-2 down to 0.
        for j in (0..i.saturating_sub(1)).rev() {
            let b = self.route[j + 1];
            if self.is_pickup(b) && in_seg(self.pos[b + self.n]) {
                break;
            }
            let a = self.route[j];
            consider(self.d(a, s0) + self.d(sk, b) - self.d(a, b) - gain, j);
        }
        let Some((_, j)) = best else { return false };
        let seg: Vec<usize> = self.route.drain(i..i + k).collect();
        let at = if j >= i + k { j + 1 - k } else { j + 1 };
        self.route.splice(at..at, seg);
        self.reindex();
        true
    }

    fn relocate_pairs(&mut self) -> bool {
        let mut improved = false;
        let mut reduced = Vec::with_capacity(self.route.len());
        for p in 1..=self.n {
            let d = p + self.n;
            let (ip, id) = (self.pos[p], self.pos[d]);
            let gain = if id == ip + 1 {
                let (a, b) = (self.route[ip - 1], self.at(id + 1));
                self.d(a, p) + self.d(p, d) + self.d(d, b) - self.d(a, b)
            } else {
                let removal = |i: usize, v: usize| {
                    let (a, b) = (self.route[i - 1], self.at(i + 1));
                    self.d(a, v) + self.d(v, b) - self.d(a, b)
                };
                removal(ip, p) + removal(id, d)
            };
            reduced.clear();
            reduced.extend(self.route.iter().copied().filter(|&v| v != p && v != d));
            let ins = best_pair_insertion(self.dist, &reduced, p, d);
            if ins.delta < gain - EPS {
                ins.apply(&mut reduced, p, d);
                std::mem::swap(&mut self.route, &mut reduced);
                self.reindex();
                improved = true;
            }
        }
        improved
    }
}
