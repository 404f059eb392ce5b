//! The JSON twin of a TSPPD library file:
//! `{"name", "comment", "nodes": ["+0", "-0", "+1", ...], "precedence":
//! {"+1": "-1", ...}, "edges": [[...], ...]}`, the full weight matrix in the
//! `nodes` order. It has no coordinates: the solvers read it, the policy
//! needs the `.tsp` form.

use super::{Label, Labelled, Weights};
use crate::data::error::DataError;
use crate::instance::Instance;
use serde_json::Value;
use std::collections::HashMap;
use std::path::Path;

/// True when `text` is a JSON object naming `"nodes"` and no `"pickups"`
/// (a JSON Lines file of the interchange format has `"pickups"`, one object
/// per line). Judged on the text, not a parse, so that a twin with a syntax
/// error is still read as one and its error says where.
pub fn looks_like(text: &str) -> bool {
    text.trim_start().starts_with('{') && text.contains("\"nodes\"") && !text.contains("\"pickups\"")
}

/// The 1-based line where `key` first appears as a JSON key, to point at.
fn line_of(text: &str, key: &str) -> usize {
    let quoted = format!("\"{key}\"");
    text.lines().position(|l| l.contains(&quoted)).map_or(1, |i| i + 1)
}

pub fn parse(path: &Path, text: &str) -> Result<Instance, DataError> {
    let err = |field: String, msg: String| {
        let key = field.split(['[', '.']).next().unwrap_or("").to_string();
        DataError::invalid(path, line_of(text, &key), Some(field), msg)
    };
    let v: Value = serde_json::from_str(text)
        .map_err(|e| DataError::invalid(path, e.line(), None, format!("not valid JSON: {e}")))?;
    let name = match v.get("name") {
        Some(Value::String(s)) => s.clone(),
        None => path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default(),
        Some(other) => return Err(err("name".into(), format!("expected a string, got {other}"))),
    };
    let list = v
        .get("nodes")
        .and_then(Value::as_array)
        .ok_or_else(|| err("nodes".into(), "expected an array of labels like \"+1\", \"-1\"".into()))?;
    let mut seen: HashMap<Label, usize> = HashMap::new();
    let mut nodes = Vec::with_capacity(list.len());
    let line = line_of(text, "nodes");
    for (k, l) in list.iter().enumerate() {
        let label = l
            .as_str()
            .and_then(Label::parse)
            .ok_or_else(|| err(format!("nodes[{k}]"), format!("{l} is not a node label (+i or -i)")))?;
        if let Some(first) = seen.insert(label, k) {
            return Err(err(
                format!("nodes[{k}]"),
                format!("{l} is listed twice (first as nodes[{first}])"),
            ));
        }
        nodes.push((label, line));
    }
    if let Some(p) = v.get("precedence") {
        let map = p
            .as_object()
            .ok_or_else(|| err("precedence".into(), "expected an object {\"+i\": \"-i\", ...}".into()))?;
        for (a, b) in map {
            let field = format!("precedence.{a}");
            let label = |t: &str| {
                let l = Label::parse(t).ok_or_else(|| err(field.clone(), format!("`{t}` is not a node label")))?;
                if !seen.contains_key(&l) {
                    return Err(err(field.clone(), format!("`{t}` is not in `nodes`")));
                }
                Ok(l)
            };
            let b_text = b
                .as_str()
                .ok_or_else(|| err(field.clone(), format!("expected a label, got {b}")))?;
            let (pa, pb) = (label(a)?, label(b_text)?);
            if pa.delivery || !pb.delivery || pa.pair != pb.pair {
                return Err(err(
                    field.clone(),
                    format!("`{a}` -> `{b_text}`: this reader takes pairs \"+i\": \"-i\""),
                ));
            }
        }
    }
    let dim = nodes.len();
    let rows = v.get("edges").and_then(Value::as_array).ok_or_else(|| {
        err(
            "edges".into(),
            "expected the full weight matrix, an array of rows".into(),
        )
    })?;
    if rows.len() != dim {
        return Err(err(
            "edges".into(),
            format!("{} rows for {dim} nodes: the matrix is one row per node", rows.len()),
        ));
    }
    let mut full = Vec::with_capacity(dim * dim);
    for (i, row) in rows.iter().enumerate() {
        let row = row
            .as_array()
            .filter(|r| r.len() == dim)
            .ok_or_else(|| err(format!("edges[{i}]"), format!("expected a row of {dim} weights")))?;
        for (j, w) in row.iter().enumerate() {
            let x = w.as_f64().filter(|x| x.is_finite() && *x >= 0.0).ok_or_else(|| {
                err(
                    format!("edges[{i}][{j}]"),
                    format!("{w} is not a finite, non-negative cost"),
                )
            })?;
            full.push(x);
        }
    }
    Labelled {
        name,
        nodes,
        nodes_field: "nodes",
        coords: None,
        weights: Weights::Explicit(full),
    }
    .build(path, line)
}
