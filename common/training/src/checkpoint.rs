//! Checkpoints: a learner's model, optimiser, step and seed on disk; the
//! policy alone (as bytes, or read back for inference) is `policy::weights`.

use super::{Learner, OptimConfig, optimizer};
use burn::module::Module;
use burn::tensor::{Bytes, Device};
use policy::PolicyConfig;
use policy::weights::{CheckpointError, load_policy, load_weights, policy_to_bytes, policy_to_bytes_f16};
use serde::{Deserialize, Serialize};
use std::path::Path;

impl Learner {
    /// The policy's weights as bytes (burnpack), as broadcast to actors.
    pub fn weights(&self) -> Result<Vec<u8>, CheckpointError> {
        policy_to_bytes(&self.model.valid())
    }

    /// Writes model, optimiser, step and seed into `dir` (created if
    /// needed). Each file goes to a temporary name first, then is renamed,
    /// so a crash never leaves a half-written checkpoint file.
    pub fn save(&self, dir: &Path) -> Result<(), CheckpointError> {
        std::fs::create_dir_all(dir).map_err(|e| CheckpointError::io(dir, e))?;
        let model = self.weights()?;
        let optim = self.optim.into_bytes().map_err(|e| CheckpointError::io(dir, e))?;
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
        learner.model = load_weights(dir, &state.policy, &learner.device)?;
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
            let bytes = self.optim.into_bytes().map_err(|e| CheckpointError::format(what, e))?;
            self.optim = optimizer(&config)
                .from_bytes(bytes)
                .map_err(|e| CheckpointError::format(what, e))?;
        }
        self.config = config;
        Ok(())
    }

    /// Restores a learner written by [`Learner::save`], on `device`.
    pub fn load(dir: &Path, device: &Device) -> Result<Self, CheckpointError> {
        let state = read_state(dir)?;
        let mut learner = Learner::new(&state.policy, state.optim.clone(), 0, device);
        let model = load_weights(dir, &state.policy, &learner.device)?;
        learner.model = model;
        let optim_path = dir.join("optim.bpk");
        let bytes = std::fs::read(&optim_path).map_err(|e| CheckpointError::io(&optim_path, e))?;
        learner.optim = optimizer(&state.optim)
            .from_bytes(Bytes::from_bytes_vec(bytes))
            .map_err(|e| CheckpointError::format(&optim_path, e))?;
        learner.step = state.step;
        learner.seed = state.seed;
        Ok(learner)
    }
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
    std::fs::create_dir_all(to).map_err(|e| CheckpointError::io(to, e))?;
    let state_path = from.join("state.json");
    let state = std::fs::read(&state_path).map_err(|e| CheckpointError::io(&state_path, e))?;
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
            return Err(CheckpointError::io(&tmp(name), e));
        }
    }
    for (name, _) in files {
        std::fs::rename(tmp(name), dir.join(name)).map_err(|e| CheckpointError::io(&dir.join(name), e))?;
    }
    Ok(())
}

#[derive(Serialize, Deserialize)]
struct CheckpointState {
    step: u64,
    seed: u64,
    policy: PolicyConfig,
    #[serde(deserialize_with = "optim_as_trained")]
    optim: OptimConfig,
}

/// A checkpoint's `[optim]` as its run trained: a field that did not exist
/// when the checkpoint was written means what the learner then did, not
/// today's default (self-imitation was off, and the learner made its
/// targets), so `learner train --resume` of an old run goes on as it was.
fn optim_as_trained<'de, D: serde::Deserializer<'de>>(d: D) -> Result<OptimConfig, D::Error> {
    let mut v = serde_json::Value::deserialize(d)?;
    if let Some(fields) = v.as_object_mut() {
        fields.entry("self_imitation").or_insert(serde_json::json!(0.0));
        fields
            .entry("imitation_targets")
            .or_insert(serde_json::json!("learner"));
    }
    serde_json::from_value(v).map_err(serde::de::Error::custom)
}

fn read_state(dir: &Path) -> Result<CheckpointState, CheckpointError> {
    let path = dir.join("state.json");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| CheckpointError::io(&path, format!("{e} (is {} a checkpoint directory?)", dir.display())))?;
    serde_json::from_str(&text).map_err(|e| CheckpointError::format(&path, e))
}
