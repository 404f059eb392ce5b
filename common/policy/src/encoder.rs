//! The encoder: initial embedding, depot cross-attention, then L
//! cluster-aware layers (paper Section 4.2).

use super::attention::QkvProjection;
use super::config::{Norm, PolicyConfig, Variant};
use super::dense::linear;
use crate::numerics::NORM_EPS;
use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Int, Tensor, TensorData};

/// Position-wise feed-forward: Linear(d, d_ff), ReLU, Linear(d_ff, d).
#[derive(Module, Debug)]
pub struct FeedForward {
    w1: Linear,
    w2: Linear,
}

impl FeedForward {
    pub fn new(d_model: usize, d_ff: usize, device: &Device) -> Self {
        FeedForward {
            w1: LinearConfig::new(d_model, d_ff).init(device),
            w2: LinearConfig::new(d_ff, d_model).init(device),
        }
    }

    /// [B, S, d] -> [B, S, d]
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        if let (Some(fused), Some(bias)) = (crate::kernels::fused(&x.device()), &self.w1.bias) {
            // The hidden layer's bias and ReLU as one operation (crate::fused::bias_relu).
            let [b, s, d] = x.dims();
            let w = self.w1.weight.val();
            let d_ff = w.dims()[1];
            let z = fused.matmul(x.reshape([b * s, d]), w);
            let hidden = fused.bias_relu(z, bias.val());
            return linear(&self.w2, hidden.reshape([b, s, d_ff]));
        }
        linear(&self.w2, relu(linear(&self.w1, x)))
    }
}

/// Instance normalisation (statistics over the nodes of an instance, per
/// channel) or layer normalisation (over the channels of a node), each with a
/// learned scale and shift.
#[derive(Module, Debug)]
pub struct Normalization {
    gamma: Param<Tensor<1>>,
    beta: Param<Tensor<1>>,
    /// Dimension of [B, N, d] the statistics run over: 1 instance, 2 layer.
    dim: usize,
}

impl Normalization {
    pub fn new(norm: Norm, d_model: usize, device: &Device) -> Self {
        Normalization {
            gamma: Param::from_tensor(Tensor::ones([d_model], device)),
            beta: Param::from_tensor(Tensor::zeros([d_model], device)),
            dim: match norm {
                Norm::Instance => 1,
                Norm::Layer => 2,
            },
        }
    }

    /// "Add & norm": the normalisation of `x + sublayer` ([B, N, d] both) -> [B, N, d].
    /// On flex, instance normalisation is one fused operation
    /// ([`super::fused::norm`]; same values and gradients: tested).
    pub fn add_forward(&self, x: Tensor<3>, sublayer: Tensor<3>) -> Tensor<3> {
        if let Some(fused) = crate::kernels::fused(&x.device())
            && self.dim == 1
        {
            return fused.add_instance_norm(x, sublayer, self.gamma.val(), self.beta.val());
        }
        self.forward(x + sublayer)
    }

    /// [B, N, d] -> [B, N, d]
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let d = x.dims()[2];
        let mean = x.clone().mean_dim(self.dim);
        let centred = x - mean;
        let var = centred.clone().square().mean_dim(self.dim);
        let normed = centred / (var + NORM_EPS as f64).sqrt();
        normed * self.gamma.val().reshape([1, 1, d]) + self.beta.val().reshape([1, 1, d])
    }
}

/// Linear maps of the depot's and the customers' features to d_model.
#[derive(Module, Debug)]
pub struct InitialEmbedding {
    depot: Linear,
    node: Linear,
}

impl InitialEmbedding {
    pub fn new(cfg: &PolicyConfig, device: &Device) -> Self {
        InitialEmbedding {
            depot: LinearConfig::new(cfg.input_features.depot_dim(), cfg.d_model).init(device),
            node: LinearConfig::new(cfg.input_features.node_dim(), cfg.d_model).init(device),
        }
    }

    /// depot [B, 1, f_depot], customers [B, 2n, f_node] -> ([B, 1, d], [B, 2n, d])
    pub fn forward(&self, depot: Tensor<3>, customers: Tensor<3>) -> (Tensor<3>, Tensor<3>) {
        (linear(&self.depot, depot), linear(&self.node, customers))
    }
}

/// The depot embedding queries all customers (paper Section 4.2, "depot
/// cross-attention"), then add and feed-forward. Like the code, no
/// normalisation here.
#[derive(Module, Debug)]
pub struct DepotCrossAttention {
    qkv: QkvProjection,
    combine: Linear,
    ff: FeedForward,
    n_heads: usize,
}

impl DepotCrossAttention {
    pub fn new(cfg: &PolicyConfig, device: &Device) -> Self {
        DepotCrossAttention {
            qkv: QkvProjection::new(cfg.d_model, device),
            combine: LinearConfig::new(cfg.d_model, cfg.d_model).init(device),
            ff: FeedForward::new(cfg.d_model, cfg.d_ff, device),
            n_heads: cfg.n_heads,
        }
    }

    /// depot [B, 1, d], customers [B, 2n, d] -> depot [B, 1, d]
    pub fn forward(&self, depot: Tensor<3>, customers: Tensor<3>) -> Tensor<3> {
        let attended = linear(
            &self.combine,
            self.qkv.attend(depot.clone(), customers, self.n_heads, None),
        );
        let x = depot + attended;
        x.clone() + self.ff.forward(x)
    }
}

/// Attention masks of one problem size: they depend only on node roles, which
/// the index convention fixes, so they are built once per size.
#[derive(Clone, Debug)]
pub struct EncoderMasks {
    /// [1, 1, N, N]: 1 within the same cluster (role), 0 across.
    pub cluster: Tensor<4>,
    /// Heter-AM's four many-key relations (pickup -> pickups, pickup ->
    /// deliveries, delivery -> deliveries, delivery -> pickups): the allowed
    /// keys [1, 1, N, N] and the rows they apply to [1, N, 1] (1.0 for its query nodes).
    pub heter: Vec<(Tensor<4>, Tensor<3>)>,
    /// [N] each node's partner (the depot its own), for Heter-AM's pair relation.
    pub partner: Tensor<1, Int>,
    /// [1, N, 1] pickup rows and delivery rows.
    pub pickup_rows: Tensor<3>,
    pub delivery_rows: Tensor<3>,
    /// [2, N, N]: the global branch's mask (all 1) and `cluster`'s, for the
    /// joint self-attention of the layer's branches.
    pub joint: Tensor<3>,
}

impl EncoderMasks {
    pub fn new(n_pairs: usize, device: &Device) -> Self {
        let n = n_pairs;
        let m = 2 * n + 1;
        let role = |i: usize| problem::instance::role_of(i, n) as u8;
        let bias = |allowed: &dyn Fn(usize, usize) -> bool| {
            let v: Vec<f32> = (0..m * m).map(|k| allowed(k / m, k % m) as u8 as f32).collect();
            Tensor::<4>::from_data(TensorData::new(v, [1, 1, m, m]), device)
        };
        let rows = |sel: &dyn Fn(usize) -> bool| {
            let v: Vec<f32> = (0..m).map(|i| if sel(i) { 1.0 } else { 0.0 }).collect();
            Tensor::<3>::from_data(TensorData::new(v, [1, m, 1]), device)
        };
        let is_p = |i: usize| role(i) == 1;
        let is_d = |i: usize| role(i) == 2;
        // For rows outside a relation every key is allowed: their output is zeroed by `rows`.
        let heter = vec![
            (bias(&|i, j| !is_p(i) || is_p(j)), rows(&is_p)),
            (bias(&|i, j| !is_p(i) || is_d(j)), rows(&is_p)),
            (bias(&|i, j| !is_d(i) || is_d(j)), rows(&is_d)),
            (bias(&|i, j| !is_d(i) || is_p(j)), rows(&is_d)),
        ];
        let partner: Vec<i64> = (0..m).map(|i| if is_p(i) { i + n } else if is_d(i) { i - n } else { i } as i64).collect();
        let cluster = bias(&|i, j| role(i) == role(j));
        EncoderMasks {
            joint: Tensor::cat(
                vec![Tensor::ones([1, m, m], device), cluster.clone().reshape([1, m, m])],
                0,
            ),
            cluster,
            heter,
            partner: Tensor::<1, Int>::from_data(TensorData::new(partner, [m]), device),
            pickup_rows: rows(&is_p),
            delivery_rows: rows(&is_d),
        }
    }
}

/// One encoder layer (paper Section 4.2): attention branches in parallel on
/// the layer input H, each with its own Q/K/V weights, summed before one
/// combining projection (H_fused = H_G + H_C), then add & norm, feed-forward,
/// add & norm. Branches: global always; intra-cluster for the cluster-aware
/// variants; Heter-AM's relations for `heter`: each pickup attends to all
/// pickups and to all deliveries, each delivery to all deliveries and to all
/// pickups, and each node to its partner. An attention with a single key is
/// a value projection of that key (its softmax is 1 whatever Q and K), so the
/// pair relation is written as one: `W_v h_partner`. (Heter-AM's code takes one
/// softmax over all relations' scores together; here each relation has its own.)
#[derive(Module, Debug)]
pub struct ClusterAwareEncoderLayer {
    global: QkvProjection,
    cluster: Option<QkvProjection>,
    heter: Vec<QkvProjection>,
    /// Heter-AM's pair relation: pickup <- its delivery, delivery <- its pickup.
    pair: Vec<Linear>,
    combine: Linear,
    norm1: Normalization,
    ff: FeedForward,
    norm2: Normalization,
    n_heads: usize,
}

impl ClusterAwareEncoderLayer {
    pub fn new(cfg: &PolicyConfig, device: &Device) -> Self {
        let d = cfg.d_model;
        ClusterAwareEncoderLayer {
            global: QkvProjection::new(d, device),
            cluster: cfg.variant.cluster_attention().then(|| QkvProjection::new(d, device)),
            heter: if cfg.variant == Variant::Heter {
                (0..4).map(|_| QkvProjection::new(d, device)).collect()
            } else {
                Vec::new()
            },
            pair: if cfg.variant == Variant::Heter {
                (0..2)
                    .map(|_| LinearConfig::new(d, d).with_bias(false).init(device))
                    .collect()
            } else {
                Vec::new()
            },
            combine: LinearConfig::new(d, d).init(device),
            norm1: Normalization::new(cfg.norm, d, device),
            ff: FeedForward::new(d, cfg.d_ff, device),
            norm2: Normalization::new(cfg.norm, d, device),
            n_heads: cfg.n_heads,
        }
    }

    /// [B, N, d] -> [B, N, d]
    pub fn forward(&self, h: Tensor<3>, masks: &EncoderMasks) -> Tensor<3> {
        let mut fused = match self.joint_self_attention(&h, masks) {
            Some(joint) => joint,
            None => {
                let mut fused = self.global.attend(h.clone(), h.clone(), self.n_heads, None);
                if let Some(cluster) = &self.cluster {
                    fused = fused + cluster.attend(h.clone(), h.clone(), self.n_heads, Some(masks.cluster.clone()));
                }
                fused
            }
        };
        for (branch, (bias, rows)) in self.heter.iter().zip(&masks.heter) {
            fused = fused + branch.attend(h.clone(), h.clone(), self.n_heads, Some(bias.clone())) * rows.clone();
        }
        if let [to_pickup, to_delivery] = &self.pair[..] {
            let partner = h.clone().select(1, masks.partner.clone());
            fused = fused
                + linear(to_pickup, partner.clone()) * masks.pickup_rows.clone()
                + linear(to_delivery, partner) * masks.delivery_rows.clone();
        }
        let x = self.norm1.add_forward(h, linear(&self.combine, fused));
        self.norm2.add_forward(x.clone(), self.ff.forward(x))
    }

    /// H_G (+ H_C) as one product of H by all the branches' Q/K/V weights
    /// side by side, [d, 3 d nb], and one fused attention over its column
    /// blocks ([`super::fused::attention::joint_self_attention`]): on flex,
    /// for the global and intra-cluster branches (not Heter-AM's), in the
    /// learner up to `FUSED_BACKWARD_MAX_KEYS` nodes. `None` where the
    /// branches run one by one: beyond those nodes (the fused attention's
    /// backward loses there), and without autodiff, where interleaved
    /// `learner bench --what greedy` runs had it slower at pdp10 and pdp80,
    /// while the learner's train pdp10 gained (see
    /// `AttentionOps::joint_self_attention`).
    fn joint_self_attention(&self, h: &Tensor<3>, masks: &EncoderMasks) -> Option<Tensor<3>> {
        use super::attention::FUSED_BACKWARD_MAX_KEYS;
        let fused = crate::kernels::fused(&h.device())?;
        let [b, n, d] = h.dims();
        let branches: Vec<&QkvProjection> = std::iter::once(&self.global).chain(&self.cluster).collect();
        let weights: Vec<Tensor<2>> = branches.iter().flat_map(|p| p.weights()).collect();
        let tracked = h.is_tracked() || weights.iter().any(|w| w.is_tracked());
        let fits = self.heter.is_empty()
            && d.is_multiple_of(self.n_heads)
            && fused.attention_supported(self.n_heads, d / self.n_heads)
            && tracked
            && n <= FUSED_BACKWARD_MAX_KEYS;
        if !fits {
            return None;
        }
        let nb = branches.len();
        let qkv = fused.matmul(h.clone().reshape([b * n, d]), Tensor::cat(weights, 1));
        let allowed = masks.joint.clone().narrow(0, 0, nb);
        Some(fused.joint_self_attention(qkv.reshape([b, n, 3 * d * nb]), allowed, self.n_heads))
    }
}

/// The encoder (paper Section 4.2): the initial embedding, the depot's
/// cross-attention over the customers, then `n_layers`
/// [`ClusterAwareEncoderLayer`]s over all nodes.
#[derive(Module, Debug)]
pub struct ClusterAwareEncoder {
    embedding: InitialEmbedding,
    depot_cross: DepotCrossAttention,
    layers: Vec<ClusterAwareEncoderLayer>,
}

impl ClusterAwareEncoder {
    pub fn new(cfg: &PolicyConfig, device: &Device) -> Self {
        ClusterAwareEncoder {
            embedding: InitialEmbedding::new(cfg, device),
            depot_cross: DepotCrossAttention::new(cfg, device),
            layers: (0..cfg.n_layers)
                .map(|_| ClusterAwareEncoderLayer::new(cfg, device))
                .collect(),
        }
    }

    /// Depot features [B, 1, fd] and customer features [B, 2n, f] -> node
    /// embeddings [B, 2n + 1, d], the depot first.
    pub fn forward(&self, depot: Tensor<3>, customers: Tensor<3>, n_pairs: usize) -> Tensor<3> {
        let (depot, customers) = self.embedding.forward(depot, customers);
        let depot = self.depot_cross.forward(depot, customers.clone());
        let masks = EncoderMasks::new(n_pairs, &customers.device());
        let mut h = Tensor::cat(vec![depot, customers], 1);
        for layer in &self.layers {
            h = layer.forward(h, &masks);
        }
        h
    }
}
