//! The policy's configuration: the paper's defaults, and the options where the
//! paper (Section numbers refer to the CAADRL paper) and the authors' public
//! code differ. Defaults follow the code.

use serde::{Deserialize, Serialize};

/// Which network the paper's ablation (and its Heter-AM baseline) trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// Cluster-aware encoder and dynamic dual decoder with the gate (the full model).
    #[default]
    Caadrl,
    /// Ablation: a standard Transformer encoder (global attention only), dual decoder kept.
    NoEncoder,
    /// Ablation: cluster-aware encoder, one standard POMO decoder (query from
    /// h_first and h_last), no gate.
    NoDecoder,
    /// Both standard: global-attention encoder, one decoder.
    Pomo,
    /// Heter-AM (Li et al. 2021): besides global attention, each pickup attends to
    /// its own delivery, to all pickups and to all deliveries, and each delivery
    /// symmetrically; one standard decoder.
    Heter,
}

impl Variant {
    pub fn cluster_attention(self) -> bool {
        matches!(self, Variant::Caadrl | Variant::NoDecoder)
    }
    pub fn dual_decoder(self) -> bool {
        matches!(self, Variant::Caadrl | Variant::NoEncoder)
    }
}

/// Node features fed to the initial embedding.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum InputFeatures {
    /// The authors' code: the eight symmetric transforms of the coordinates (16
    /// values) for every node; customers add a +1/-1 pickup/delivery demand and
    /// the coordinates of their cluster's mean (19 values).
    #[default]
    Rich,
    /// `rich` plus the eight transforms of the node's partner (its delivery for
    /// a pickup, its pickup for a delivery: 35 values). Not in the paper or
    /// the code: there, nothing in the encoder says which delivery pairs with
    /// which pickup (only the decoder's mask does, once a pickup is visited),
    /// which costs little on `cluster` instances and a lot on `uniform` ones.
    Paired,
    /// The paper's text (Section 4.1): coordinates and cluster id (3 values).
    Simple,
}

impl InputFeatures {
    pub fn depot_dim(self) -> usize {
        match self {
            InputFeatures::Rich | InputFeatures::Paired => 16,
            InputFeatures::Simple => 3,
        }
    }
    pub fn node_dim(self) -> usize {
        match self {
            InputFeatures::Rich => 19,
            InputFeatures::Paired => 35,
            InputFeatures::Simple => 3,
        }
    }
}

/// The normalisation after each residual connection of the encoder.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Norm {
    /// Instance normalisation over the nodes of each instance, per channel, with
    /// learned scale and shift (the authors' code, as in POMO).
    #[default]
    Instance,
    /// Layer normalisation over the channels of each node.
    Layer,
}

/// How the gate combines the two decoders' distributions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Mixture {
    /// The authors' code: p_stay weights P_intra restricted to the current
    /// cluster, 1 - p_stay weights P_inter restricted to the other customer
    /// cluster, the depot keeps P_intra's probability, renormalised over the
    /// feasible nodes.
    #[default]
    Restricted,
    /// The paper's equation (Section 4.3): p_stay P_intra + (1 - p_stay) P_inter.
    Plain,
}

/// Where POMO's rollouts start.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PomoStart {
    /// Rollout j begins with pickup j (n rollouts per instance), as the paper's text says.
    #[default]
    Pickups,
    /// Every rollout starts at the depot and samples its first pickup (the
    /// authors' code). Greedy decoding still forces one start per pickup, so
    /// multi-start greedy stays multi-start.
    Depot,
}

/// The CAADRL policy configuration. Defaults are the paper's: d_model 128,
/// 6 encoder layers, 8 heads, feed-forward 512, logit clip C = 10.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolicyConfig {
    pub d_model: usize,
    pub n_layers: usize,
    pub n_heads: usize,
    pub d_ff: usize,
    pub logit_clip: f64,
    pub variant: Variant,
    pub input_features: InputFeatures,
    pub norm: Norm,
    pub mixture: Mixture,
    pub pomo_start: PomoStart,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        PolicyConfig {
            d_model: 128,
            n_layers: 6,
            n_heads: 8,
            d_ff: 512,
            logit_clip: 10.0,
            variant: Variant::default(),
            input_features: InputFeatures::default(),
            norm: Norm::default(),
            mixture: Mixture::default(),
            pomo_start: PomoStart::default(),
        }
    }
}

impl PolicyConfig {
    /// Checks the sizes fit together, naming the field that does not.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("d_model", self.d_model),
            ("n_heads", self.n_heads),
            ("d_ff", self.d_ff),
        ];
        if let Some((name, _)) = positive.iter().find(|(_, v)| *v == 0) {
            return Err(format!("model.{name} must be at least 1"));
        }
        if !self.d_model.is_multiple_of(self.n_heads) {
            return Err(format!(
                "model.d_model ({}) must be a multiple of model.n_heads ({})",
                self.d_model, self.n_heads
            ));
        }
        if !(self.logit_clip.is_finite() && self.logit_clip > 0.0) {
            return Err(format!(
                "model.logit_clip must be a positive number, got {}",
                self.logit_clip
            ));
        }
        Ok(())
    }

    pub fn head_dim(&self) -> usize {
        self.d_model / self.n_heads
    }
}
