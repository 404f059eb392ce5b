//! A policy's weights as bytes (what the learner broadcasts to its actors and
//! `learner export` ships, f16 or f32), and a policy read from a checkpoint
//! directory: the pieces the actor, the evaluator and the trainer all need,
//! so none of them reaches into another for it.
//!
//! A checkpoint directory holds `model.bpk` (the weights, burnpack) and
//! `state.json` (at least `step`, `seed` and the `policy` configuration; the
//! trainer adds its optimiser's).

use crate::{Policy, PolicyConfig};
use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device, Tensor};
use serde::Deserialize;
use std::path::Path;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum CheckpointError {
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error("{path}: not a checkpoint of this project ({message})")]
    Format { path: String, message: String },
}

impl CheckpointError {
    /// Reading or writing `path` failed.
    pub fn io(path: &Path, e: impl std::fmt::Display) -> Self {
        CheckpointError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        }
    }

    /// `path` was read but does not hold what it should.
    pub fn format(path: &Path, e: impl std::fmt::Display) -> Self {
        CheckpointError::Format {
            path: path.display().to_string(),
            message: e.to_string(),
        }
    }
}

/// A policy's weights as bytes (burnpack format).
pub fn policy_to_bytes(policy: &Policy) -> Result<Vec<u8>, CheckpointError> {
    let bytes = policy
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| CheckpointError::format(Path::new("<weights>"), e))?;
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
        .map_err(|e| CheckpointError::format(Path::new("<weights>"), e))?;
    Ok(bytes.to_vec())
}

/// A policy of configuration `cfg` on `device`, with weights from
/// [`policy_to_bytes`] or [`policy_to_bytes_f16`] (cast to the model's f32).
pub fn policy_from_bytes(cfg: &PolicyConfig, bytes: Vec<u8>, device: &Device) -> Result<Policy, CheckpointError> {
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| CheckpointError::format(Path::new("<weights>"), e))?;
    Ok(Policy::new(cfg, device).load_record(record.cast_to_module_dtype()))
}

/// Loads only the policy of a checkpoint directory, for inference on `device`.
pub fn load_policy(dir: &Path, device: &Device) -> Result<Policy, CheckpointError> {
    let cfg = read_policy_config(dir)?;
    load_weights(dir, &cfg, device)
}

/// The policy configuration in a checkpoint directory's `state.json`.
pub fn read_policy_config(dir: &Path) -> Result<PolicyConfig, CheckpointError> {
    #[derive(Deserialize)]
    struct State {
        policy: PolicyConfig,
    }
    let path = dir.join("state.json");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| CheckpointError::io(&path, format!("{e} (is {} a checkpoint directory?)", dir.display())))?;
    let state: State = serde_json::from_str(&text).map_err(|e| CheckpointError::format(&path, e))?;
    Ok(state.policy)
}

/// The weights in a checkpoint directory's `model.bpk`, as a policy of
/// configuration `cfg` on `device`.
pub fn load_weights(dir: &Path, cfg: &PolicyConfig, device: &Device) -> Result<Policy, CheckpointError> {
    let path = dir.join("model.bpk");
    let bytes = std::fs::read(&path)
        .map_err(|e| CheckpointError::io(&path, format!("{e} (is {} a checkpoint directory?)", dir.display())))?;
    policy_from_bytes(cfg, bytes, device).map_err(|e| CheckpointError::format(&path, e))
}
