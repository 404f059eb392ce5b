//! Random edits of valid inputs for the fuzz tests (this crate's readers,
//! the transport crate's wire decoder): bit flips, cuts and splices.
#![allow(dead_code)]

use proptest::prelude::*;

/// Cases per property: `CAADRL_FUZZ_CASES`, default 256 (which `cargo test`
/// runs in seconds).
pub fn cases() -> u32 {
    std::env::var("CAADRL_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(256)
}

/// One edit of a byte string: flip a bit, cut it short, or splice in bytes.
#[derive(Debug, Clone)]
pub enum Edit {
    Flip(usize, u8),
    Cut(usize),
    Splice(usize, Vec<u8>),
}

pub fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let edit = prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(i, b)| Edit::Flip(i, b)),
        any::<usize>().prop_map(Edit::Cut),
        (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..16)).prop_map(|(i, v)| Edit::Splice(i, v)),
    ];
    proptest::collection::vec(edit, 1..6)
}

pub fn apply(mut bytes: Vec<u8>, edits: &[Edit]) -> Vec<u8> {
    for e in edits {
        if bytes.is_empty() {
            break;
        }
        match e {
            Edit::Flip(i, bit) => {
                let i = i % bytes.len();
                bytes[i] ^= 1 << bit;
            }
            Edit::Cut(i) => bytes.truncate(i % bytes.len()),
            Edit::Splice(i, v) => {
                let i = i % bytes.len();
                bytes.splice(i..i, v.iter().copied());
            }
        }
    }
    bytes
}
