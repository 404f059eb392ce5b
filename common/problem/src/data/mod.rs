//! Reading and writing instance files: the project's JSON Lines interchange
//! format (`shared/data/README.md`), TSPLIB PDTSP files as LKH-3 writes them,
//! and the TSPPD library's `.tsp` files and their JSON twins ([`tsppd`]:
//! explicit travel costs, rounded `EUC_2D`, open routes).
//!
//! # Bad input
//! A reader never panics. An unreadable file is an [`DataError::Io`]. In a JSON
//! Lines file every line stands alone, so a bad line does not hide the good
//! ones: the readers return a [`Dataset`] with the instances that parsed and one
//! [`DataError`] per skipped line (file, line number, field, what is wrong).
//! Callers decide; the `learner` commands refuse a file with any bad line
//! unless `--skip-bad` is given, and then say how many lines were skipped.
//! A TSPLIB file describes one instance, so any error refuses it.

mod error;
mod jsonl;
mod tsplib;
pub mod tsppd;

pub use error::{DataError, Dataset};
pub use jsonl::{
    Reference, SolutionRecord, instance_to_json, read_instances, read_references, read_solutions, write_instances,
    write_jsonl,
};
pub use tsplib::{TsplibInstance, parse_tsplib, read_tsplib};
pub use tsppd::parse_tsppd;

use crate::instance::Instance;
use std::path::Path;

/// Reads a data file of any format, picked by content:
/// * one JSON object with `"nodes"`: the TSPPD library's JSON twin;
/// * other JSON: the JSON Lines interchange format (many instances);
/// * TSPLIB with `PICKUP_AND_DELIVERY_SECTION` or `TYPE : PDTSP`: LKH-3's layout;
/// * other TSPLIB: the TSPPD library's `.tsp` (`+i`/`-i`, `PRECEDENCE_SECTION`).
///
/// A file of either TSPLIB form or a JSON twin yields one instance.
pub fn read_any(path: &Path) -> Result<Dataset<Instance>, DataError> {
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let one = |instance| Dataset {
        items: vec![instance],
        skipped: Vec::new(),
    };
    if text.trim_start().starts_with('{') || text.trim().is_empty() {
        if tsppd::json::looks_like(&text) {
            return Ok(one(tsppd::json::parse(path, &text)?));
        }
        Ok(jsonl::parse_instances(path, &text))
    } else if is_lkh_pdtsp(&text) {
        Ok(one(parse_tsplib(path, &text)?.instance))
    } else {
        Ok(one(tsppd::text::parse(path, &text)?))
    }
}

/// LKH-3's PDTSP layout, as opposed to the TSPPD library's.
fn is_lkh_pdtsp(text: &str) -> bool {
    text.lines().map(str::trim).any(|l| {
        l.starts_with("PICKUP_AND_DELIVERY_SECTION")
            || l.split_once(':')
                .is_some_and(|(k, v)| k.trim() == "TYPE" && v.trim() == "PDTSP")
    })
}
