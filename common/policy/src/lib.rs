//! The CAADRL policy network (paper Section 4), in burn: one code path for
//! every backend, chosen at run time by the [`Device`], and what runs it.
//!
//! * [`encoder`]: the [`ClusterAwareEncoder`] (initial embedding, depot
//!   cross-attention, cluster-aware layers);
//! * [`decoder`] and [`dual`]: the pointer decoders and the gate, mixed by the
//!   [`DualDecoder`] into the policy for any batch of decoding contexts
//!   ([`Queries`]): one rollout step (Q = rollouts) or all steps of all
//!   rollouts at once for the learner (Q = rollouts x steps);
//! * [`rollout`]: greedy and sampled decoding from POMO's starts;
//! * [`sampling`]: an actor worker's unit of work, the [`sampling::ActorBatch`];
//! * [`weights`]: the weights as bytes and read from a checkpoint directory.

pub mod allocator;
pub mod attention;
pub mod config;
pub mod cost_bias;
pub mod decoder;
pub mod dense;
pub mod dual;
pub mod encoder;
pub mod fastmath;
pub mod features;
#[cfg(feature = "flex")]
pub mod fused;
pub mod inference;
pub mod kernels;
pub mod numerics;
pub mod rollout;
pub mod sampling;
pub mod weights;

pub use config::{InputFeatures, Mixture, Norm, PolicyConfig, PomoStart, Variant};
pub use dual::{DualDecoder, PolicyOutput, Queries};
pub use encoder::ClusterAwareEncoder;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use dual::DualCache;
use problem::instance::Instance;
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
            Backend::Wgpu => wgpu_device(),
            #[allow(unreachable_patterns)]
            other => missing(&other.to_string()),
        }
    }
}

/// The wgpu device, once it is known to work: burn's wgpu device panics on
/// first use where no adapter is found, deep in a worker thread; this turns
/// that into an error at start-up that says what to install.
#[cfg(feature = "wgpu")]
fn wgpu_device() -> Result<Device, String> {
    static WORKS: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let device = Device::wgpu(burn::tensor::DeviceKind::default());
    let works = *WORKS.get_or_init(|| {
        let probe = device.clone();
        // Quietly: the panic is the answer, not news.
        let hook = std::panic::take_hook();
        std::panic::set_hook(Box::new(|_| {}));
        let ok = std::panic::catch_unwind(move || Tensor::<1>::zeros([1], &probe).into_data()).is_ok();
        std::panic::set_hook(hook);
        ok
    });
    if works {
        Ok(device)
    } else {
        Err(
            "wgpu finds no adapter (Vulkan, Metal or DX12): install the GPU's driver, or Mesa's lavapipe \
             (Debian: mesa-vulkan-drivers libvulkan1) to run wgpu on the CPU"
                .into(),
        )
    }
}

/// Makes burn's default device the CPU (flex) unless `BURN_DEVICE` names
/// another. Why: burn puts some tensors on its default device whatever the
/// run's backend (a loaded optimiser state, `ModuleOptimizer::load_record`,
/// moved to the parameters' device at the next step), and in a build with
/// wgpu that default is the GPU: a flex learner resuming on a host without
/// one panicked. The binaries call it first thing in `main`.
pub fn default_device_on_cpu() {
    if std::env::var_os("BURN_DEVICE").is_none() {
        // SAFETY: called at the start of `main`, before any other thread exists.
        unsafe { std::env::set_var("BURN_DEVICE", "flex") };
    }
}

/// The name `--backend` takes.
impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Backend::Flex => "flex",
            Backend::Ndarray => "ndarray",
            Backend::Wgpu => "wgpu",
        })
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

/// The policy network: the paper's encoder and dual decoder.
#[derive(Module, Debug)]
pub struct Policy {
    encoder: ClusterAwareEncoder,
    decoder: DualDecoder,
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
    decoder: DualCache,
}

/// Serialises weight initialisation: burn's CPU backends draw initial weights
/// from one process-wide RNG, lazily, so two policies built at the same time
/// (parallel tests, actor workers) would interleave their draws.
/// Loading weights takes it too ([`weights::policy_from_bytes`]): a module
/// built to load into may draw its lazy initial values while the record is
/// applied, which would land in the middle of another policy's draws.
pub(crate) static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());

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
        Policy {
            encoder: ClusterAwareEncoder::new(config, device),
            decoder: DualDecoder::new(config, device),
            config: config.clone(),
        }
    }

    pub fn config(&self) -> &PolicyConfig {
        &self.config
    }

    pub fn device(&self) -> Device {
        self.decoder.devices()[0].clone()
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
        let h = self.encoder.forward(depot, customers, n);
        let clusters = cluster_means(&h, n, &device);
        Encoded {
            batch: b,
            n_pairs: n,
            decoder: self.decoder.precompute(&h, &clusters, n),
            nodes: h,
        }
    }

    /// The decoder's inputs as plain arrays for [`inference`]'s decoder.
    pub fn inference_arrays(&self, enc: &Encoded) -> inference::BatchArrays {
        self.decoder.arrays(&enc.decoder, self.config.mixture)
    }

    /// The policy pi(. | context) for every query (paper Section 4.3).
    pub fn log_probs(&self, enc: &Encoded, q: &Queries) -> PolicyOutput {
        self.decoder.log_probs(&enc.decoder, q, self.config.mixture)
    }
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
