//! The `.tsp` form of the TSPPD library: TSPLIB keywords, `+i`/`-i` node
//! labels in `NODE_COORD_SECTION`, and a `PRECEDENCE_SECTION`:
//!
//! ```text
//! NAME: example-2
//! TYPE: TSP
//! DIMENSION: 6
//! EDGE_WEIGHT_TYPE: EXPLICIT
//! EDGE_WEIGHT_FORMAT: LOWER_DIAG_ROW
//! EDGE_WEIGHT_SECTION
//! 0
//! 0 0
//! ...
//! NODE_COORD_SECTION
//! +0 900 420
//! -0 900 420
//! ...
//! PRECEDENCE_SECTION
//! +0 -0
//! +1 -1
//! EOF
//! ```
//!
//! The weights follow the order the nodes are listed in (NODE_COORD_SECTION,
//! or PRECEDENCE_SECTION's order when a file has no coordinates).

use super::weights::WeightFormat;
use super::{Label, Labelled, Weights};
use crate::data::error::DataError;
use crate::instance::Instance;
use std::collections::HashMap;
use std::path::Path;

#[derive(Clone, Copy, PartialEq)]
enum Section {
    Header,
    Weights,
    Coords,
    Precedence,
    Done,
}

const SECTIONS: &str = "EDGE_WEIGHT_SECTION, NODE_COORD_SECTION, PRECEDENCE_SECTION, EOF";
const KEYWORDS: &str =
    "NAME, TYPE, COMMENT, DIMENSION, EDGE_WEIGHT_TYPE, EDGE_WEIGHT_FORMAT, NODE_COORD_TYPE, DISPLAY_DATA_TYPE";

#[derive(Default)]
struct Header {
    name: Option<String>,
    dimension: Option<(usize, usize)>,
    weight_type: Option<(String, usize)>,
    weight_format: Option<(WeightFormat, String, usize)>,
}

/// Parses a TSPPD `.tsp` file; `path` names it in errors.
pub fn parse(path: &Path, text: &str) -> Result<Instance, DataError> {
    let err = |line: usize, field: &str, msg: String| DataError::invalid(path, line, Some(field.to_string()), msg);
    let mut h = Header::default();
    let mut section = Section::Header;
    // Numbers of EDGE_WEIGHT_SECTION, and the count on each of its lines.
    let mut weights: Vec<f64> = Vec::new();
    let mut weight_lines: Vec<(usize, usize)> = Vec::new();
    let mut coords: Vec<(Label, [f32; 2], usize)> = Vec::new();
    let mut precedence: Vec<(Label, Label, usize)> = Vec::new();
    let mut seen: HashMap<Label, usize> = HashMap::new();
    let mut saw_precedence = false;
    let mut last_line = 1;

    for (i, raw) in text.lines().enumerate() {
        let ln = i + 1;
        last_line = ln;
        let line = raw.trim();
        if line.is_empty() || section == Section::Done {
            continue;
        }
        if line.as_bytes()[0].is_ascii_alphabetic() {
            let (key, value) = match line.split_once(':') {
                Some((k, v)) => (k.trim(), Some(v.trim())),
                None => (line.split_whitespace().next().unwrap_or(line), None),
            };
            // `NODE_COORD_SECTION :` occurs in the wild: a section with a colon.
            let value = value.filter(|v| !v.is_empty() || !key.ends_with("_SECTION"));
            section = match (key, value) {
                ("EDGE_WEIGHT_SECTION", None) => Section::Weights,
                ("NODE_COORD_SECTION", None) => Section::Coords,
                ("PRECEDENCE_SECTION", None) => {
                    saw_precedence = true;
                    Section::Precedence
                }
                ("EOF", None) => Section::Done,
                (_, Some(value)) => {
                    header_line(&mut h, key, value, ln).map_err(|(f, m)| err(ln, &f, m))?;
                    Section::Header
                }
                (other, None) => {
                    return Err(err(
                        ln,
                        other,
                        format!("unknown section `{other}`: this reader takes {SECTIONS}"),
                    ));
                }
            };
            continue;
        }
        let tokens: Vec<&str> = line.split_whitespace().collect();
        match section {
            Section::Header | Section::Done => {
                return Err(DataError::invalid(
                    path,
                    ln,
                    None,
                    format!("unexpected line `{line}` outside any section"),
                ));
            }
            Section::Weights => {
                let field = "EDGE_WEIGHT_SECTION";
                for t in &tokens {
                    let v: f64 = t
                        .parse()
                        .map_err(|_| err(ln, field, format!("`{t}` is not a number")))?;
                    if !v.is_finite() || v < 0.0 {
                        return Err(err(
                            ln,
                            field,
                            format!("weight `{t}` is not a finite, non-negative cost"),
                        ));
                    }
                    weights.push(v);
                }
                weight_lines.push((ln, tokens.len()));
            }
            Section::Coords => {
                let field = "NODE_COORD_SECTION";
                let [label, x, y] = tokens[..] else {
                    return Err(err(ln, field, format!("expected `label x y`, got `{line}`")));
                };
                let l = node(label, ln, &mut seen).map_err(|m| err(ln, field, m))?;
                let mut xy = [0f32; 2];
                for (k, t) in [x, y].into_iter().enumerate() {
                    let v: f64 = t
                        .parse()
                        .map_err(|_| err(ln, field, format!("`{t}` is not a number")))?;
                    if !(v as f32).is_finite() {
                        return Err(err(
                            ln,
                            field,
                            format!("node {label} has a non-finite coordinate `{t}`"),
                        ));
                    }
                    xy[k] = v as f32;
                }
                coords.push((l, xy, ln));
            }
            Section::Precedence => {
                let field = "PRECEDENCE_SECTION";
                let [a, b] = tokens[..] else {
                    return Err(err(ln, field, format!("expected `+i -i`, got `{line}`")));
                };
                let parse = |t: &str| {
                    Label::parse(t).ok_or_else(|| err(ln, field, format!("`{t}` is not a node label (+i or -i)")))
                };
                let (a, b) = (parse(a)?, parse(b)?);
                if a.delivery || !b.delivery || a.pair != b.pair {
                    return Err(err(
                        ln,
                        field,
                        format!("`{line}`: this reader takes pairs `+i -i` (pickup i before its delivery)"),
                    ));
                }
                precedence.push((a, b, ln));
            }
        }
    }

    let end = last_line;
    if !saw_precedence {
        return Err(err(
            end,
            "PRECEDENCE_SECTION",
            "missing: this is a TSP file without pickups and deliveries; this reader takes the TSPPD \
             library's files (+i/-i nodes, PRECEDENCE_SECTION) and LKH-3's PDTSP files \
             (TYPE : PDTSP, PICKUP_AND_DELIVERY_SECTION)"
                .into(),
        ));
    }
    // The node list: the coordinates' order, else the precedence lines'.
    let nodes: Vec<(Label, usize)> = if coords.is_empty() {
        let mut seen = HashMap::new();
        let mut nodes = Vec::new();
        for &(a, b, ln) in &precedence {
            for l in [a, b] {
                node(&l.text(), ln, &mut seen).map_err(|m| err(ln, "PRECEDENCE_SECTION", m))?;
                nodes.push((l, ln));
            }
        }
        nodes
    } else {
        for &(a, b, ln) in &precedence {
            if let Some(l) = [a, b].into_iter().find(|l| !seen.contains_key(l)) {
                return Err(err(
                    ln,
                    "PRECEDENCE_SECTION",
                    format!("node `{}` is not in NODE_COORD_SECTION", l.text()),
                ));
            }
        }
        coords.iter().map(|c| (c.0, c.2)).collect()
    };
    if nodes.is_empty() {
        return Err(err(end, "NODE_COORD_SECTION", "no nodes: the file lists none".into()));
    }
    if let Some((d, ln)) = h.dimension.filter(|d| d.0 != nodes.len()) {
        return Err(err(
            ln,
            "DIMENSION",
            format!("says {d} nodes but the file lists {}", nodes.len()),
        ));
    }
    let dim = nodes.len();
    let weights = match h.weight_type.as_ref().map(|(t, ln)| (t.as_str(), *ln)) {
        Some(("EUC_2D", ln)) => {
            if coords.is_empty() {
                return Err(err(ln, "EDGE_WEIGHT_TYPE", "EUC_2D needs a NODE_COORD_SECTION".into()));
            }
            Weights::RoundedEuclidean
        }
        Some(("EXPLICIT", ln)) => {
            let (format, name, _) = h.weight_format.as_ref().ok_or_else(|| {
                err(
                    ln,
                    "EDGE_WEIGHT_FORMAT",
                    format!("missing: EXPLICIT weights need one of {}", WeightFormat::NAMES),
                )
            })?;
            if weight_lines.is_empty() {
                return Err(err(
                    end,
                    "EDGE_WEIGHT_SECTION",
                    "missing: EXPLICIT weights need it".into(),
                ));
            }
            if weights.len() != format.count(dim) {
                let (line, msg) = format.shape_error(name, dim, &weight_lines);
                return Err(err(line, "EDGE_WEIGHT_SECTION", msg));
            }
            Weights::Explicit(format.unpack(dim, &weights))
        }
        Some((other, ln)) => {
            return Err(err(
                ln,
                "EDGE_WEIGHT_TYPE",
                format!("`{other}` is not supported: this reader takes EXPLICIT or EUC_2D"),
            ));
        }
        None => return Err(err(end, "EDGE_WEIGHT_TYPE", "missing: give EXPLICIT or EUC_2D".into())),
    };
    let name = h.name.unwrap_or_else(|| {
        path.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    });
    Labelled {
        name,
        nodes,
        nodes_field: if coords.is_empty() {
            "PRECEDENCE_SECTION"
        } else {
            "NODE_COORD_SECTION"
        },
        coords: (!coords.is_empty()).then(|| coords.iter().map(|c| c.1).collect()),
        weights,
    }
    .build(path, end)
}

/// A node label seen for the first time at line `ln`.
fn node(label: &str, ln: usize, seen: &mut HashMap<Label, usize>) -> Result<Label, String> {
    let l = Label::parse(label)
        .ok_or_else(|| format!("`{label}` is not a node label (+i for a pickup, -i for its delivery)"))?;
    if let Some(first) = seen.insert(l, ln) {
        return Err(format!("node `{label}` is listed twice (first on line {first})"));
    }
    Ok(l)
}

/// One `KEY : value` line of the header.
fn header_line(h: &mut Header, key: &str, value: &str, ln: usize) -> Result<(), (String, String)> {
    let bad = |msg: String| (key.to_string(), msg);
    match key {
        "NAME" => h.name = Some(value.to_string()),
        "COMMENT" | "NODE_COORD_TYPE" | "DISPLAY_DATA_TYPE" => {}
        "TYPE" => {
            if !matches!(value, "TSP" | "ATSP" | "TSPPD") {
                return Err(bad(format!(
                    "`{value}` is not supported: the TSPPD format has TYPE: TSP (or ATSP)"
                )));
            }
        }
        "DIMENSION" => {
            let d = value
                .parse()
                .map_err(|_| bad(format!("`{value}` is not a node count")))?;
            h.dimension = Some((d, ln));
        }
        "EDGE_WEIGHT_TYPE" => h.weight_type = Some((value.to_string(), ln)),
        "EDGE_WEIGHT_FORMAT" => {
            let f = WeightFormat::parse(value).ok_or_else(|| {
                bad(format!(
                    "`{value}` is not supported: this reader takes {}",
                    WeightFormat::NAMES
                ))
            })?;
            h.weight_format = Some((f, value.to_string(), ln));
        }
        other => return Err(bad(format!("unknown keyword `{other}`: this reader takes {KEYWORDS}"))),
    }
    Ok(())
}
