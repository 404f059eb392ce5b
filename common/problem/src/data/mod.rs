//! Reading and writing instance files: the project's JSON Lines interchange
//! format (`shared/data/README.md`) and TSPLIB PDTSP files as LKH-3 writes them.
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

pub use error::{DataError, Dataset};
pub use jsonl::{
    Reference, SolutionRecord, instance_to_json, read_instances, read_references, read_solutions, write_instances,
    write_jsonl,
};
pub use tsplib::{TsplibInstance, parse_tsplib, read_tsplib};

use crate::instance::Instance;
use std::path::Path;

/// Reads a data file of either format: TSPLIB when the first non-blank
/// character is not `{` (TSPLIB files open with `NAME :` or similar), JSON
/// Lines otherwise. A TSPLIB file yields one instance.
pub fn read_any(path: &Path) -> Result<Dataset<Instance>, DataError> {
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    if text.trim_start().starts_with('{') || text.trim().is_empty() {
        Ok(jsonl::parse_instances(path, &text))
    } else {
        let t = parse_tsplib(path, &text)?;
        Ok(Dataset {
            items: vec![t.instance],
            skipped: Vec::new(),
        })
    }
}
