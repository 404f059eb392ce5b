//! The Dynamic Dual-Decoder (paper Section 4.3): the intra-cluster and
//! inter-cluster pointer decoders and the [`Gate`] whose `p_stay` mixes them,
//! for any batch of decoding contexts ([`Queries`]).

use crate::attention::masked_log_softmax;
use crate::config::{Mixture, PolicyConfig};
use crate::decoder::{Gate, GateCache, PointerCache, PointerDecoder, to_vec};
use crate::inference::BatchArrays;
use burn::module::Module;
use burn::tensor::activation::softplus;
use burn::tensor::{Device, Int, Tensor, TensorData};
use problem::instance::role_of;

/// The two pointer decoders and the gate; the single-decoder variants
/// (`no_decoder`, `pomo`, `heter`) have the intra-cluster one alone.
#[derive(Module, Debug)]
pub struct DualDecoder {
    /// The intra-cluster decoder (the only one in single-decoder variants).
    intra: PointerDecoder,
    inter: Option<PointerDecoder>,
    gate: Option<Gate>,
}

/// What the dual decoder precomputes per batch of encoded instances.
#[derive(Clone, Debug)]
pub struct DualCache {
    batch: usize,
    n_pairs: usize,
    intra: PointerCache,
    inter: Option<PointerCache>,
    gate: Option<GateCache>,
}

/// Decoding contexts: Q per instance, row-major [B, Q]. For each, the current
/// node (`last`), the node by which the route entered the current cluster
/// (`first`; the depot before the first customer) and the infeasible nodes
/// ([B, Q, N], true = not allowed).
#[derive(Clone, Debug, Default)]
pub struct Queries {
    pub per_instance: usize,
    pub first: Vec<usize>,
    pub last: Vec<usize>,
    pub infeasible: Vec<bool>,
}

/// The policy's output for a batch of queries.
pub struct PolicyOutput {
    /// [B, Q, N] log pi(node | context); about MASKED for infeasible nodes.
    pub log_probs: Tensor<3>,
    /// [B, Q, 1] p_stay, for the dual-decoder variants.
    pub p_stay: Option<Tensor<3>>,
}

impl DualDecoder {
    pub fn new(cfg: &PolicyConfig, device: &Device) -> Self {
        let dual = cfg.variant.dual_decoder();
        let pointer = || PointerDecoder::new(cfg.d_model, cfg.n_heads, cfg.logit_clip, device);
        DualDecoder {
            intra: pointer(),
            inter: dual.then(pointer),
            gate: dual.then(|| Gate::new(cfg.d_model, device)),
        }
    }

    /// The per-instance tables of node embeddings `h` [B, N, d] with their
    /// cluster means `clusters` [B, 3, d].
    pub fn precompute(&self, h: &Tensor<3>, clusters: &Tensor<3>, n_pairs: usize) -> DualCache {
        DualCache {
            batch: h.dims()[0],
            n_pairs,
            intra: self.intra.precompute(h, h),
            inter: self.inter.as_ref().map(|d| d.precompute(h, clusters)),
            gate: self.gate.as_ref().map(|g| g.precompute(h, clusters)),
        }
    }

    /// The decoder's inputs as plain arrays for [`crate::inference`]'s decoder.
    pub fn arrays(&self, cache: &DualCache, mixture: Mixture) -> BatchArrays {
        let (b, n, m) = (cache.batch, cache.n_pairs, 2 * cache.n_pairs + 1);
        let stay_logit = (self.gate.as_ref().zip(cache.gate.as_ref())).map(|(gate, cache)| {
            // Every node as the current one (query k of an instance is node k % m):
            // the gate's inputs follow from it.
            let device = self.intra.devices()[0].clone();
            let rows = |row_of: &dyn Fn(usize) -> usize, stride: usize| row_indices(b, m, stride, row_of, &device);
            let last = |k: usize| k % m;
            let cluster = |k: usize| cluster_of(last(k), n);
            let other = |k: usize| other_cluster(cluster(k));
            to_vec(gate.logit(cache, b, m, rows(&last, m), rows(&cluster, 3), rows(&other, 3)))
        });
        BatchArrays {
            n_pairs: n,
            intra: self.intra.arrays(&cache.intra),
            inter: (self.inter.as_ref().zip(cache.inter.as_ref())).map(|(d, c)| d.arrays(c)),
            stay_logit,
            mixture,
        }
    }

    /// The policy pi(. | context) for every query (paper Section 4.3), mixed
    /// by `mixture`.
    pub fn log_probs(&self, cache: &DualCache, q: &Queries, mixture: Mixture) -> PolicyOutput {
        let device = self.intra.devices()[0].clone();
        let (b, qn, n, m) = (cache.batch, q.per_instance, cache.n_pairs, 2 * cache.n_pairs + 1);
        assert_eq!(q.last.len(), b * qn, "queries are [B, Q]");
        let rows = |row_of: &dyn Fn(usize) -> usize, stride: usize| row_indices(b, qn, stride, row_of, &device);
        let feasible: Vec<f32> = q.infeasible.iter().map(|&x| (!x) as u8 as f32).collect();
        let feasible = Tensor::<3>::from_data(TensorData::new(feasible, [b, qn, m]), &device);
        let first_rows = rows(&|k| q.first[k], m);
        let last_rows = rows(&|k| q.last[k], m);
        let lp_intra = self
            .intra
            .log_probs(&cache.intra, first_rows, last_rows.clone(), feasible.clone());
        let (Some(inter), Some(gate), Some(inter_cache), Some(gate_cache)) =
            (&self.inter, &self.gate, &cache.inter, &cache.gate)
        else {
            return PolicyOutput {
                log_probs: lp_intra,
                p_stay: None,
            };
        };
        let cluster = |k: usize| cluster_of(q.last[k], n);
        let other = |k: usize| other_cluster(cluster(k));
        let lp_inter = inter.log_probs(inter_cache, last_rows.clone(), rows(&cluster, 3), feasible.clone());
        let z = gate.logit(gate_cache, b, qn, last_rows, rows(&cluster, 3), rows(&other, 3));
        let log_probs = match mixture {
            Mixture::Restricted => {
                // The code's disjoint selectors over the nodes: the depot keeps
                // P_intra, the current cluster's customers take p_stay P_intra,
                // the other cluster's (1 - p_stay) P_inter; then the log-softmax
                // over the feasible nodes. No decided step has the depot feasible
                // (it only closes the tour), so every feasible node is a customer
                // and log p_stay is added to all of them but the other cluster's.
                // A row's constant drops out of the log-softmax and
                // log(1 - p_stay) - log p_stay = -z, so this is
                //   log_softmax(stay (lp_intra + log p_stay) + switch (lp_inter + log(1 - p_stay)))
                //     = log_softmax(lp_intra + switch (lp_inter - lp_intra - z)),
                // three element-wise passes instead of nine, forward and backward.
                debug_assert!(
                    q.infeasible.iter().step_by(m).all(|&x| x),
                    "the depot is never feasible"
                );
                let switch = switch_nodes(b, qn, &q.last, n, &device);
                let combined = lp_intra.clone() + (lp_inter - lp_intra - z.clone()) * switch;
                masked_log_softmax(combined, feasible, 2)
            }
            Mixture::Plain => {
                // log p_stay and log (1 - p_stay) straight from the logit: finite
                // even where the sigmoid rounds to 0 or 1.
                let log_stay = softplus(z.clone().neg(), 1.0).neg();
                let log_switch = softplus(z.clone(), 1.0).neg();
                log_add_exp(lp_intra + log_stay, lp_inter + log_switch)
            }
        };
        PolicyOutput {
            log_probs,
            p_stay: Some(burn::tensor::activation::sigmoid(z)),
        }
    }
}

/// [B * Q] row indices into a cache of `stride` rows per instance: query k
/// (instance k / q) takes its instance's row `row_of(k)`.
fn row_indices(b: usize, q: usize, stride: usize, row_of: &dyn Fn(usize) -> usize, device: &Device) -> Tensor<1, Int> {
    let v: Vec<i64> = (0..b * q).map(|k| ((k / q) * stride + row_of(k)) as i64).collect();
    Tensor::<1, Int>::from_data(TensorData::new(v, [b * q]), device)
}

/// The cluster (0 depot, 1 pickups, 2 deliveries) of a node.
fn cluster_of(node: usize, n_pairs: usize) -> usize {
    role_of(node, n_pairs) as usize
}

/// The other customer cluster: pickups when at the depot, else the opposite one.
fn other_cluster(cluster: usize) -> usize {
    if cluster == 0 { 1 } else { 3 - cluster }
}

/// [B, Q, N]: the restricted mixture's switch selector, 1 at the customers
/// outside the cluster of each query's current node (`last` [B * Q]): the
/// other customer cluster, or every customer while at the depot.
fn switch_nodes(b: usize, q: usize, last: &[usize], n_pairs: usize, device: &Device) -> Tensor<3> {
    let m = 2 * n_pairs + 1;
    // One row per cluster of the current node (depot, pickups, deliveries).
    let rows: Vec<Vec<f32>> = (0..3)
        .map(|c| {
            (0..m)
                .map(|j| (j != 0 && cluster_of(j, n_pairs) != c) as u8 as f32)
                .collect()
        })
        .collect();
    let mut v = Vec::with_capacity(b * q * m);
    for &l in last {
        v.extend_from_slice(&rows[cluster_of(l, n_pairs)]);
    }
    Tensor::<3>::from_data(TensorData::new(v, [b, q, m]), device)
}

/// log(exp(a) + exp(b)), stably: max(a, b) + log(1 + exp(-|a - b|)).
fn log_add_exp(a: Tensor<3>, b: Tensor<3>) -> Tensor<3> {
    let diff = (a.clone() - b.clone()).abs();
    let max = (a + b + diff.clone()).div_scalar(2.0);
    max + softplus(diff.neg(), 1.0)
}
