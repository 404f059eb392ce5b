//! The CAADRL policy network (paper Section 4), in burn: one code path for
//! every backend, chosen at run time by the [`Device`], and what runs it.
//!
//! * [`encoder`]: initial embedding, depot cross-attention, cluster-aware layers;
//! * [`decoder`]: the two pointer decoders and the gate;
//! * [`Policy::log_probs`]: the dual decoder's policy for any batch of decoding
//!   contexts ([`Queries`]): one rollout step (Q = rollouts) or all steps of
//!   all rollouts at once for the learner (Q = rollouts x steps);
//! * [`rollout`]: greedy and sampled decoding from POMO's starts;
//! * [`sampling`]: an actor worker's unit of work, the [`sampling::ActorBatch`];
//! * [`weights`]: the weights as bytes and read from a checkpoint directory.

pub mod allocator;
pub mod attention;
pub mod config;
pub mod decoder;
pub mod dense;
pub mod encoder;
pub mod fastmath;
pub mod features;
#[cfg(feature = "flex")]
pub mod fused;
pub mod inference;
pub mod numerics;
pub mod rollout;
pub mod sampling;
pub mod weights;

pub use config::{InputFeatures, Mixture, Norm, PolicyConfig, PomoStart, Variant};

use attention::masked_log_softmax;
use burn::module::Module;
use burn::tensor::activation::softplus;
use burn::tensor::{Device, Int, Tensor, TensorData};
use decoder::{Gate, GateCache, PointerCache, PointerDecoder};
use encoder::{ClusterAwareEncoderLayer, DepotCrossAttention, EncoderMasks, InitialEmbedding};
use problem::instance::{Instance, role_of};
use serde::{Deserialize, Serialize};

/// Which burn backend runs the model, chosen at run time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// burn's pure-Rust CPU backend (the default; cargo feature `flex`).
    #[default]
    Flex,
    /// burn-ndarray, deprecated by burn 0.22 (cargo feature `ndarray`).
    Ndarray,
    /// GPUs through wgpu (cargo feature `wgpu`).
    Wgpu,
}

impl Backend {
    /// The device, or an error naming the cargo feature this build lacks.
    pub fn device(self) -> Result<Device, String> {
        let missing = |f: &str| {
            Err(format!(
                "this build has no `{f}` backend: rebuild with `--features {f}`"
            ))
        };
        match self {
            #[cfg(feature = "flex")]
            Backend::Flex => Ok(Device::flex()),
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)]
            Backend::Ndarray => Ok(Device::ndarray()),
            #[cfg(feature = "wgpu")]
            Backend::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::default())),
            #[allow(unreachable_patterns)]
            other => missing(&format!("{other:?}").to_lowercase()),
        }
    }
}

impl std::str::FromStr for Backend {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "flex" => Ok(Backend::Flex),
            "ndarray" => Ok(Backend::Ndarray),
            "wgpu" => Ok(Backend::Wgpu),
            _ => Err(format!("unknown backend `{s}`: expected flex, ndarray or wgpu")),
        }
    }
}

/// The policy network. Field names follow the paper's concepts.
#[derive(Module, Debug)]
pub struct Policy {
    embedding: InitialEmbedding,
    depot_cross: DepotCrossAttention,
    layers: Vec<ClusterAwareEncoderLayer>,
    /// The intra-cluster decoder (the only one in single-decoder variants).
    intra: PointerDecoder,
    inter: Option<PointerDecoder>,
    gate: Option<Gate>,
    #[module(skip)]
    config: PolicyConfig,
}

/// The encoder's output for a batch of instances of one size, with every
/// per-instance precomputation the decoder reuses at each step.
#[derive(Clone, Debug)]
pub struct Encoded {
    pub batch: usize,
    pub n_pairs: usize,
    /// [B, N, d] node embeddings.
    pub nodes: Tensor<3>,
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

/// Serialises weight initialisation: burn's CPU backends draw initial weights
/// from one process-wide RNG, lazily, so two policies built at the same time
/// (parallel tests, actor workers) would interleave their draws.
static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Touches every parameter, which makes burn initialise it now.
struct Materialize;

impl burn::module::ModuleVisitor for Materialize {
    fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
        let _ = param.val();
    }
}

impl Policy {
    /// A policy with fresh weights drawn from `seed`: the same seed gives the
    /// same weights, whatever else the process is doing.
    pub fn init(config: &PolicyConfig, device: &Device, seed: u64) -> Self {
        let _guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
        device.seed(seed);
        let policy = Policy::new(config, device);
        policy.visit(&mut Materialize);
        policy
    }

    /// The module structure, parameters not yet drawn: for loading weights
    /// into ([`crate::weights::policy_from_bytes`]); use [`Policy::init`] for fresh ones.
    pub fn new(config: &PolicyConfig, device: &Device) -> Self {
        let cfg = config;
        let dual = cfg.variant.dual_decoder();
        Policy {
            embedding: InitialEmbedding::new(cfg, device),
            depot_cross: DepotCrossAttention::new(cfg, device),
            layers: (0..cfg.n_layers)
                .map(|_| ClusterAwareEncoderLayer::new(cfg, device))
                .collect(),
            intra: PointerDecoder::new(cfg.d_model, cfg.n_heads, cfg.logit_clip, device),
            inter: dual.then(|| PointerDecoder::new(cfg.d_model, cfg.n_heads, cfg.logit_clip, device)),
            gate: dual.then(|| Gate::new(cfg.d_model, device)),
            config: cfg.clone(),
        }
    }

    pub fn config(&self) -> &PolicyConfig {
        &self.config
    }

    pub fn device(&self) -> Device {
        self.intra.devices()[0].clone()
    }

    /// Encodes instances of one size, each under symmetry `syms[i]` (0 = none).
    pub fn encode(&self, instances: &[&Instance], syms: &[usize]) -> Encoded {
        let device = self.device();
        let f = features::features(instances, syms, self.config.input_features);
        let (b, n) = (f.batch, f.n_pairs);
        let fd = self.config.input_features.depot_dim();
        let fnode = self.config.input_features.node_dim();
        let depot = Tensor::<3>::from_data(TensorData::new(f.depot, [b, 1, fd]), &device);
        let customers = Tensor::<3>::from_data(TensorData::new(f.nodes, [b, 2 * n, fnode]), &device);
        let (depot, customers) = self.embedding.forward(depot, customers);
        let depot = self.depot_cross.forward(depot, customers.clone());
        let masks = EncoderMasks::new(n, &device);
        let mut h = Tensor::cat(vec![depot, customers], 1);
        for layer in &self.layers {
            h = layer.forward(h, &masks);
        }
        let clusters = cluster_means(&h, n, &device);
        Encoded {
            batch: b,
            n_pairs: n,
            intra: self.intra.precompute(&h, &h),
            inter: self.inter.as_ref().map(|d| d.precompute(&h, &clusters)),
            gate: self.gate.as_ref().map(|g| g.precompute(&h, &clusters)),
            nodes: h,
        }
    }

    /// The decoder's inputs as plain arrays for [`inference`]'s decoder.
    pub fn inference_arrays(&self, enc: &Encoded) -> inference::BatchArrays {
        let (b, n, m) = (enc.batch, enc.n_pairs, 2 * enc.n_pairs + 1);
        let stay_logit = (self.gate.as_ref().zip(enc.gate.as_ref())).map(|(gate, cache)| {
            // Every node as the current one (query k of an instance is node k % m):
            // the gate's inputs follow from it.
            let device = self.device();
            let rows = |row_of: &dyn Fn(usize) -> usize, stride: usize| row_indices(b, m, stride, row_of, &device);
            let last = |k: usize| k % m;
            let cluster = |k: usize| cluster_of(last(k), n);
            let other = |k: usize| other_cluster(cluster(k));
            decoder::to_vec(gate.logit(cache, b, m, rows(&last, m), rows(&cluster, 3), rows(&other, 3)))
        });
        inference::BatchArrays {
            n_pairs: n,
            intra: self.intra.arrays(&enc.intra),
            inter: (self.inter.as_ref().zip(enc.inter.as_ref())).map(|(d, c)| d.arrays(c)),
            stay_logit,
            mixture: self.config.mixture,
        }
    }

    /// The policy pi(. | context) for every query (paper Section 4.3).
    pub fn log_probs(&self, enc: &Encoded, q: &Queries) -> PolicyOutput {
        let device = self.device();
        let (b, qn, n, m) = (enc.batch, q.per_instance, enc.n_pairs, 2 * enc.n_pairs + 1);
        assert_eq!(q.last.len(), b * qn, "queries are [B, Q]");
        let rows = |row_of: &dyn Fn(usize) -> usize, stride: usize| row_indices(b, qn, stride, row_of, &device);
        let feasible: Vec<f32> = q.infeasible.iter().map(|&x| (!x) as u8 as f32).collect();
        let feasible = Tensor::<3>::from_data(TensorData::new(feasible, [b, qn, m]), &device);
        let first_rows = rows(&|k| q.first[k], m);
        let last_rows = rows(&|k| q.last[k], m);
        let lp_intra = self
            .intra
            .log_probs(&enc.intra, first_rows, last_rows.clone(), feasible.clone());
        let (Some(inter), Some(gate), Some(inter_cache), Some(gate_cache)) =
            (&self.inter, &self.gate, &enc.inter, &enc.gate)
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
        let log_probs = match self.config.mixture {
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

/// [B, 3, d]: the mean embedding of each cluster (depot, pickups, deliveries).
fn cluster_means(h: &Tensor<3>, n: usize, device: &Device) -> Tensor<3> {
    let [b, m, _] = h.dims();
    let mut w = vec![0f32; 3 * m];
    w[0] = 1.0;
    for j in 1..=n {
        w[m + j] = 1.0 / n as f32;
        w[2 * m + n + j] = 1.0 / n as f32;
    }
    let w = Tensor::<3>::from_data(TensorData::new(w, [1, 3, m]), device);
    w.repeat_dim(0, b).matmul(h.clone())
}
