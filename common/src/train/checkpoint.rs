//! Checkpoints: a learner's model, optimiser, step and seed on disk, and
//! the policy alone as bytes (what the learner broadcasts to actors and
//! `learner export` ships, f16 or f32).

use super::{Learner, OptimConfig, optimizer};
use crate::model::{Policy, PolicyConfig};
use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device, Tensor};
use serde::{Deserialize, Serialize};
use std::path::Path;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum CheckpointError {
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error("{path}: not a checkpoint of this project ({message})")]
    Format { path: String, message: String },
}

impl Learner {
    /// The policy's weights as bytes (burnpack), as broadcast to actors.
    pub fn weights(&self) -> Result<Vec<u8>, CheckpointError> {
        policy_to_bytes(&self.model.valid())
    }

    /// Writes model, optimiser, step and seed into `dir` (created if
    /// needed). Each file goes to a temporary name first, then is renamed,
    /// so a crash never leaves a half-written checkpoint file.
    pub fn save(&self, dir: &Path) -> Result<(), CheckpointError> {
        std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
        let model = self.weights()?;
        let optim = self.optim.into_bytes().map_err(|e| io_err(dir, e))?;
        let state = CheckpointState {
            step: self.step,
            seed: self.seed,
            policy: self.model.config().clone(),
            optim: self.config.clone(),
        };
        let state = serde_json::to_vec_pretty(&state).expect("state serialises");
        write_files(
            dir,
            &[
                ("model.bpk", &model[..]),
                ("optim.bpk", &optim[..]),
                ("state.json", &state[..]),
            ],
        )
    }

    /// A learner that starts from the policy in `dir` (a run's checkpoint
    /// or a `learner export` of one, f16 or f32): its weights and step, with
    /// a fresh optimiser under `config`, and `seed` for the streams that follow.
    /// What continues training where the optimiser's state is gone (a run
    /// on a new machine, a shipped policy): Adam's moments restart from zero.
    pub fn warm_start(dir: &Path, config: OptimConfig, seed: u64, device: &Device) -> Result<Self, CheckpointError> {
        let state = read_state(dir)?;
        let mut learner = Learner::new(&state.policy, config, seed, device);
        learner.model = load_policy_record(dir, &state.policy, &learner.device)?;
        learner.step = state.step;
        Ok(learner)
    }

    /// Trains the steps to come under `config`, Adam's moments kept: how a
    /// resumed run takes its configuration's settings (schedule, loss
    /// terms, chunking, clipping) instead of the checkpoint's.
    pub fn reconfigure(&mut self, config: OptimConfig) -> Result<(), CheckpointError> {
        if config.grad_clip_norm != self.config.grad_clip_norm {
            // burn builds the clipping into the optimiser: rebuild it around the same state.
            let what = Path::new("<optimiser state>");
            let bytes = self.optim.into_bytes().map_err(|e| format_err(what, e))?;
            self.optim = optimizer(&config).from_bytes(bytes).map_err(|e| format_err(what, e))?;
        }
        self.config = config;
        Ok(())
    }

    /// Restores a learner written by [`Learner::save`], on `device`.
    pub fn load(dir: &Path, device: &Device) -> Result<Self, CheckpointError> {
        let state = read_state(dir)?;
        let mut learner = Learner::new(&state.policy, state.optim.clone(), 0, device);
        let model = load_policy_record(dir, &state.policy, &learner.device)?;
        learner.model = model;
        let optim_path = dir.join("optim.bpk");
        let bytes = std::fs::read(&optim_path).map_err(|e| io_err(&optim_path, e))?;
        learner.optim = optimizer(&state.optim)
            .from_bytes(Bytes::from_bytes_vec(bytes))
            .map_err(|e| format_err(&optim_path, e))?;
        learner.step = state.step;
        learner.seed = state.seed;
        Ok(learner)
    }
}

/// A policy's weights as bytes (burnpack format).
pub fn policy_to_bytes(policy: &Policy) -> Result<Vec<u8>, CheckpointError> {
    let bytes = policy
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| format_err(Path::new("<weights>"), e))?;
    Ok(bytes.to_vec())
}

/// Casts every float parameter of a module to one dtype.
struct CastFloats(burn::tensor::DType);

impl burn::module::ModuleMapper for CastFloats {
    fn map_float<const D: usize>(&mut self, param: burn::module::Param<Tensor<D>>) -> burn::module::Param<Tensor<D>> {
        let dtype = self.0;
        param.map(|t| t.cast(dtype))
    }
}

/// A policy's weights stored as f16 (half the bytes of [`policy_to_bytes`]),
/// for shipped checkpoints; [`policy_from_bytes`] reads both and computes in f32.
pub fn policy_to_bytes_f16(policy: &Policy) -> Result<Vec<u8>, CheckpointError> {
    let half = policy.clone().map(&mut CastFloats(burn::tensor::DType::F16));
    let bytes = half
        .into_record()
        .into_bytes()
        .map_err(|e| format_err(Path::new("<weights>"), e))?;
    Ok(bytes.to_vec())
}

/// A policy of configuration `cfg` on `device`, with weights from
/// [`policy_to_bytes`] or [`policy_to_bytes_f16`] (cast to the model's f32).
pub fn policy_from_bytes(cfg: &PolicyConfig, bytes: Vec<u8>, device: &Device) -> Result<Policy, CheckpointError> {
    let record =
        ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes)).map_err(|e| format_err(Path::new("<weights>"), e))?;
    Ok(Policy::new(cfg, device).load_record(record.cast_to_module_dtype()))
}

/// Writes an inference-only copy of checkpoint `from` into `to`: the policy
/// (f16 when `half`) and `state.json`, without the optimiser, so
/// `learner eval --checkpoint TO` works and the files stay small.
pub fn export_policy(from: &Path, to: &Path, half: bool, device: &Device) -> Result<(), CheckpointError> {
    let policy = load_policy(from, device)?;
    let model = if half {
        policy_to_bytes_f16(&policy)?
    } else {
        policy_to_bytes(&policy)?
    };
    std::fs::create_dir_all(to).map_err(|e| io_err(to, e))?;
    let state_path = from.join("state.json");
    let state = std::fs::read(&state_path).map_err(|e| io_err(&state_path, e))?;
    write_files(to, &[("model.bpk", &model[..]), ("state.json", &state[..])])
}

/// Every file goes to a temporary name first; only when all are written are
/// they renamed into place. A full disk or a crash mid-way therefore leaves
/// the previous checkpoint whole (never a new model beside an old optimiser).
fn write_files(dir: &Path, files: &[(&str, &[u8])]) -> Result<(), CheckpointError> {
    let tmp = |name: &str| dir.join(format!(".{name}.tmp"));
    for (k, (name, bytes)) in files.iter().enumerate() {
        if let Err(e) = std::fs::write(tmp(name), bytes) {
            for (done, _) in &files[..=k] {
                let _ = std::fs::remove_file(tmp(done));
            }
            return Err(io_err(&tmp(name), e));
        }
    }
    for (name, _) in files {
        std::fs::rename(tmp(name), dir.join(name)).map_err(|e| io_err(&dir.join(name), e))?;
    }
    Ok(())
}

/// Loads only the policy of a checkpoint directory, for inference on `device`.
pub fn load_policy(dir: &Path, device: &Device) -> Result<Policy, CheckpointError> {
    let state = read_state(dir)?;
    load_policy_record(dir, &state.policy, device)
}

fn load_policy_record(dir: &Path, cfg: &PolicyConfig, device: &Device) -> Result<Policy, CheckpointError> {
    let path = dir.join("model.bpk");
    let bytes = std::fs::read(&path)
        .map_err(|e| io_err(&path, format!("{e} (is {} a checkpoint directory?)", dir.display())))?;
    policy_from_bytes(cfg, bytes, device).map_err(|e| format_err(&path, e))
}

#[derive(Serialize, Deserialize)]
struct CheckpointState {
    step: u64,
    seed: u64,
    policy: PolicyConfig,
    optim: OptimConfig,
}

fn read_state(dir: &Path) -> Result<CheckpointState, CheckpointError> {
    let path = dir.join("state.json");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| io_err(&path, format!("{e} (is {} a checkpoint directory?)", dir.display())))?;
    serde_json::from_str(&text).map_err(|e| format_err(&path, e))
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> CheckpointError {
    CheckpointError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

fn format_err(path: &Path, e: impl std::fmt::Display) -> CheckpointError {
    CheckpointError::Format {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}
