//! How trajectories reach the learner and weights reach the actors.
//!
//! Two transports carry the same `caadrl.v1` messages: iceoryx2 shared memory
//! between processes of one host ([`ipc`]) and gRPC across hosts ([`grpc`]).
//! Neither decides anything: on the learner's side both feed one [`Hub`]
//! (an inbox of trajectory batches, the newest weights, the run config, the
//! actors' [`credit`]); on the actor's side both fill one [`Link`] (the run
//! config, decoded weights and credit the workers read, a queue of batches
//! they send). [`wire`] converts between the messages and the project's
//! types; [`intake`] checks what actors send and assembles training batches.
//! [`live`] serves a run live to Foxglove, behind the same token as gRPC.

pub mod credit;
pub mod grpc;
pub mod hub;
pub mod intake;
pub mod ipc;
pub mod link;
pub mod live;
pub mod wire;

pub use hub::{Hub, Inbound, PushTally, Refusal};
pub use link::{Link, Snapshot};

use proto::v1;
use sha2::{Digest, Sha256};

/// A weights message for `bytes` (burnpack), with their SHA-256.
pub fn weights_message(version: u64, bytes: Vec<u8>, session: u64, finished: bool) -> v1::Weights {
    let sha256 = Sha256::digest(&bytes).to_vec();
    v1::Weights {
        version,
        weights: bytes,
        sha256,
        session,
        finished,
        credit: None,
    }
}

/// Checks a weights message's hash against its bytes.
pub fn verify_weights(w: &v1::Weights) -> Result<(), String> {
    if Sha256::digest(&w.weights).as_slice() != w.sha256.as_slice() {
        return Err(format!(
            "weights version {}: the SHA-256 of {} bytes does not match the message's (corrupted in transit?)",
            w.version,
            w.weights.len()
        ));
    }
    Ok(())
}

/// A number unlikely to repeat across processes and starts (clock and pid),
/// never 0, which the protocol reserves for "none": learner sessions and
/// iceoryx2 hello nonces.
pub fn unique_id() -> u64 {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    (t ^ ((std::process::id() as u64) << 40)) | 1
}

/// Run names become iceoryx2 service names and directory names: letters,
/// digits, `-` and `_`, 1 to 64 of them.
pub fn check_run_name(run: &str) -> Result<(), String> {
    let ok =
        !run.is_empty() && run.len() <= 64 && run.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(())
    } else {
        Err(format!(
            "run name `{run}`: use 1 to 64 letters, digits, `-` or `_` (it names shared-memory services)"
        ))
    }
}

/// The environment variable that holds the gRPC token when no file is named.
pub const TOKEN_ENV: &str = "CAADRL_AUTH_TOKEN";

/// The shared token gRPC actors present: the contents of `file` (one line;
/// a Kubernetes Secret mounted as a file), else `$CAADRL_AUTH_TOKEN`, else
/// none (no authentication). Tokens are 16 to 512 visible ASCII characters.
pub fn read_token(file: Option<&std::path::Path>) -> Result<Option<String>, String> {
    let (token, source) = match file {
        Some(f) => (
            std::fs::read_to_string(f).map_err(|e| format!("auth token file {}: {e}", f.display()))?,
            f.display().to_string(),
        ),
        None => match std::env::var(TOKEN_ENV) {
            Ok(t) => (t, format!("${TOKEN_ENV}")),
            Err(_) => return Ok(None),
        },
    };
    let token = token.trim_end_matches(['\n', '\r']).to_string();
    if !(16..=512).contains(&token.len()) || !token.bytes().all(|b| b.is_ascii_graphic()) {
        return Err(format!(
            "auth token from {source}: use 16 to 512 visible ASCII characters (e.g. `openssl rand -hex 32`), \
             {} characters found",
            token.len()
        ));
    }
    Ok(Some(token))
}

/// Reads a PEM file named by option `what`, saying which one when it cannot.
pub fn read_pem(what: &str, path: &std::path::Path) -> Result<Vec<u8>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{what} {}: {e}", path.display()))?;
    if !bytes.windows(11).any(|w| w == b"-----BEGIN ") {
        return Err(format!(
            "{what} {}: not a PEM file (no -----BEGIN line)",
            path.display()
        ));
    }
    Ok(bytes)
}

/// The default run name: a bare `actor` joins a bare `learner`.
pub const DEFAULT_RUN: &str = "default";

/// gRPC messages may be this large (tonic's default of 4 MiB is smaller than
/// the default model's 7.8 MB of weights).
pub const MAX_MESSAGE_BYTES: usize = 256 << 20;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_hash_catches_a_flipped_byte_and_run_names_are_checked() {
        let mut w = weights_message(3, vec![1, 2, 3, 4], 9, false);
        assert!(verify_weights(&w).is_ok());
        w.weights[2] ^= 1;
        assert!(verify_weights(&w).unwrap_err().contains("version 3"));
        assert!(check_run_name("pdp20-cluster_1").is_ok());
        for bad in ["", "a/b", "a b", &"x".repeat(65)] {
            assert!(check_run_name(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn tokens_are_read_from_a_file_and_checked() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("token");
        std::fs::write(&f, "0123456789abcdef0123\n").unwrap();
        assert_eq!(read_token(Some(&f)).unwrap().as_deref(), Some("0123456789abcdef0123"));
        for bad in ["short", "has a space in it, so no", "tab\tinside0123456789"] {
            std::fs::write(&f, bad).unwrap();
            let e = read_token(Some(&f)).unwrap_err();
            assert!(e.contains("16 to 512 visible ASCII"), "{e}");
        }
        let e = read_token(Some(&dir.path().join("missing"))).unwrap_err();
        assert!(e.contains("auth token file"), "{e}");
    }
}
