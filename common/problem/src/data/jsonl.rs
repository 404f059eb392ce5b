//! The JSON Lines interchange format: one instance per line,
//! `{"name", "depot": [x, y], "pickups": [[x, y], ...], "deliveries": [...]}`
//! (and `"route": "open"` for a route that ends at its last delivery; closed
//! when absent), and references/solutions `{"name", "cost", "tour": [...], ...}`.

use super::error::{DataError, Dataset};
use crate::instance::{Instance, InstanceError, Route};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::io::Write;
use std::path::Path;

/// A reference solution line of a `.ref.jsonl` file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    pub name: String,
    pub cost: f64,
    /// [2n] node indices, depot excluded.
    pub tour: Vec<usize>,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub optimal: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub method: Option<String>,
}

/// One output line of `learner eval`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SolutionRecord {
    pub name: String,
    pub cost: f64,
    /// [2n] node indices, depot excluded.
    pub tour: Vec<usize>,
    pub time_s: f64,
    /// The tour in the data file's own node labels (`["+2", "-2", ...]`), for
    /// files that label their nodes (the TSPPD library's).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub labels: Option<Vec<String>>,
}

/// A field-level failure inside one line: (field, message).
type FieldError = (Option<String>, String);

fn at(field: impl Into<String>, message: impl Into<String>) -> FieldError {
    (Some(field.into()), message.into())
}

/// Reads an instance file. Never panics; see the module docs for the policy.
pub fn read_instances(path: &Path) -> Result<Dataset<Instance>, DataError> {
    let text = read(path)?;
    Ok(parse_instances(path, &text))
}

/// Reads a `.ref.jsonl` file.
pub fn read_references(path: &Path) -> Result<Dataset<Reference>, DataError> {
    let text = read(path)?;
    Ok(parse_lines(path, &text, parse_reference))
}

/// Reads an `eval --out` file.
pub fn read_solutions(path: &Path) -> Result<Dataset<SolutionRecord>, DataError> {
    let text = read(path)?;
    Ok(parse_lines(path, &text, |v| {
        let r = parse_reference(v)?;
        let time_s = number(v, "time_s")?;
        Ok(SolutionRecord {
            name: r.name,
            cost: r.cost,
            tour: r.tour,
            time_s,
            labels: None,
        })
    }))
}

pub(crate) fn parse_instances(path: &Path, text: &str) -> Dataset<Instance> {
    parse_lines(path, text, parse_instance)
}

fn read(path: &Path) -> Result<String, DataError> {
    std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn parse_lines<T>(path: &Path, text: &str, parse: impl Fn(&Value) -> Result<T, FieldError>) -> Dataset<T> {
    let mut items = Vec::new();
    let mut skipped = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let result = parse_json(line).and_then(|v| parse(&v));
        match result {
            Ok(item) => items.push(item),
            Err((field, message)) => skipped.push(DataError::invalid(path, i + 1, field, message)),
        }
    }
    Dataset { items, skipped }
}

/// Parses one line. Python's `json` writes non-finite floats as the bare
/// tokens `NaN`/`Infinity`, which are not JSON; they are turned into `null`
/// first so that the field checks can name the field that holds them.
fn parse_json(line: &str) -> Result<Value, FieldError> {
    let cleaned = replace_non_finite_tokens(line);
    serde_json::from_str(&cleaned).map_err(|e| (None, format!("invalid JSON at column {}: {e}", e.column())))
}

fn replace_non_finite_tokens(line: &str) -> std::borrow::Cow<'_, str> {
    if !line.contains("NaN") && !line.contains("Infinity") {
        return line.into();
    }
    let mut out = String::with_capacity(line.len());
    let mut in_string = false;
    let mut escaped = false;
    let mut rest = line;
    while let Some(c) = rest.chars().next() {
        if in_string {
            out.push(c);
            match c {
                _ if escaped => escaped = false,
                '\\' => escaped = true,
                '"' => in_string = false,
                _ => {}
            }
            rest = &rest[c.len_utf8()..];
            continue;
        }
        if let Some(tok) = ["-Infinity", "Infinity", "NaN"]
            .into_iter()
            .find(|t| rest.starts_with(t))
        {
            out.push_str("null");
            rest = &rest[tok.len()..];
            continue;
        }
        if c == '"' {
            in_string = true;
        }
        out.push(c);
        rest = &rest[c.len_utf8()..];
    }
    out.into()
}

fn parse_instance(v: &Value) -> Result<Instance, FieldError> {
    let name = string(v, "name")?;
    let depot = point(field(v, "depot")?, "depot")?;
    let pickups = points(field(v, "pickups")?, "pickups")?;
    let deliveries = points(field(v, "deliveries")?, "deliveries")?;
    let route = match v.get("route") {
        None | Some(Value::Null) => Route::Closed,
        Some(Value::String(r)) if r == "closed" => Route::Closed,
        Some(Value::String(r)) if r == "open" => Route::Open,
        Some(other) => return Err(at("route", format!("expected \"closed\" or \"open\", got {other}"))),
    };
    let inst = Instance::new(name, depot, &pickups, &deliveries).map_err(|e| match e {
        InstanceError::CountMismatch { .. } => at("deliveries", e.to_string()),
        InstanceError::Empty => at("pickups", e.to_string()),
        InstanceError::NonFinite { ref field, .. } => at(field.clone(), e.to_string()),
        InstanceError::MatrixSize { .. } | InstanceError::BadCost { .. } => (None, e.to_string()),
    })?;
    Ok(inst.with_route(route))
}

fn parse_reference(v: &Value) -> Result<Reference, FieldError> {
    let name = string(v, "name")?;
    let cost = number(v, "cost")?;
    let tour = field(v, "tour")?
        .as_array()
        .ok_or_else(|| at("tour", "expected an array of node indices"))?
        .iter()
        .enumerate()
        .map(|(i, x)| {
            x.as_u64().map(|x| x as usize).ok_or_else(|| {
                at(
                    format!("tour[{i}]"),
                    format!("expected a node index (non-negative integer), got {x}"),
                )
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let optimal = match v.get("optimal") {
        None | Some(Value::Null) => None,
        Some(Value::Bool(b)) => Some(*b),
        Some(other) => return Err(at("optimal", format!("expected true or false, got {other}"))),
    };
    let method = v.get("method").and_then(Value::as_str).map(str::to_string);
    Ok(Reference {
        name,
        cost,
        tour,
        optimal,
        method,
    })
}

fn field<'a>(v: &'a Value, name: &str) -> Result<&'a Value, FieldError> {
    let obj = v
        .as_object()
        .ok_or_else(|| (None, "expected a JSON object per line".to_string()))?;
    obj.get(name).ok_or_else(|| at(name, "missing"))
}

fn string(v: &Value, name: &str) -> Result<String, FieldError> {
    field(v, name)?
        .as_str()
        .map(str::to_string)
        .ok_or_else(|| at(name, "expected a string"))
}

fn number(v: &Value, name: &str) -> Result<f64, FieldError> {
    finite(field(v, name)?, name)
}

fn finite(v: &Value, name: &str) -> Result<f64, FieldError> {
    match v {
        Value::Number(x) => x
            .as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| at(name, format!("{x} is out of range"))),
        Value::Null => Err(at(name, "not a finite number (NaN, Infinity or null)")),
        other => Err(at(name, format!("expected a number, got {other}"))),
    }
}

fn point(v: &Value, name: &str) -> Result<[f32; 2], FieldError> {
    let a = v
        .as_array()
        .filter(|a| a.len() == 2)
        .ok_or_else(|| at(name, format!("expected [x, y], got {v}")))?;
    let mut xy = [0f32; 2];
    for (k, c) in a.iter().enumerate() {
        let label = format!("{name}[{k}]");
        let x = finite(c, &label)? as f32;
        if !x.is_finite() {
            return Err(at(label, "does not fit in a 32-bit float"));
        }
        xy[k] = x;
    }
    Ok(xy)
}

fn points(v: &Value, name: &str) -> Result<Vec<[f32; 2]>, FieldError> {
    let a = v
        .as_array()
        .ok_or_else(|| at(name, "expected an array of [x, y] points"))?;
    a.iter()
        .enumerate()
        .map(|(i, p)| point(p, &format!("{name}[{i}]")))
        .collect()
}

/// The interchange-format JSON object of an instance.
pub fn instance_to_json(inst: &Instance) -> Value {
    let mut v = serde_json::json!({
        "name": inst.name,
        "depot": inst.depot(),
        "pickups": inst.pickups(),
        "deliveries": inst.deliveries(),
    });
    if inst.route() == Route::Open {
        v["route"] = Value::from("open");
    }
    v
}

/// Writes instances as JSON Lines (coordinates in shortest round-trip `f32` form).
pub fn write_instances(path: &Path, instances: &[Instance]) -> std::io::Result<()> {
    write_jsonl(path, instances.iter().map(instance_to_json))
}

/// Writes any serialisable items as JSON Lines.
pub fn write_jsonl<T: Serialize>(path: &Path, items: impl IntoIterator<Item = T>) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    for item in items {
        serde_json::to_writer(&mut w, &item)?;
        w.write_all(b"\n")?;
    }
    w.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Dataset<Instance> {
        parse_instances(Path::new("x.jsonl"), text)
    }

    fn only_error(text: &str) -> String {
        let d = parse(text);
        assert_eq!(d.items.len(), 0, "{text}");
        assert_eq!(d.skipped.len(), 1, "{text}");
        d.skipped[0].to_string()
    }

    const GOOD: &str = r#"{"name": "a", "depot": [0.5, 0.5], "pickups": [[0.1, 0.2]], "deliveries": [[0.3, 0.4]]}"#;

    #[test]
    fn good_line_parses() {
        let d = parse(GOOD);
        assert!(d.skipped.is_empty());
        assert_eq!(d.items[0].coords(), &[[0.5, 0.5], [0.1, 0.2], [0.3, 0.4]]);
    }

    #[test]
    fn bad_lines_are_named_and_the_rest_kept() {
        let text = format!("{GOOD}\n{{\"name\": \"b\", \"depot\": [0.5\n\n{GOOD}\n");
        let d = parse(&text);
        assert_eq!(d.items.len(), 2);
        assert_eq!(d.skipped.len(), 1);
        let msg = d.skipped[0].to_string();
        assert!(msg.starts_with("x.jsonl:2: invalid JSON"), "{msg}");
        assert!(
            Dataset {
                items: d.items,
                skipped: d.skipped
            }
            .strict()
            .is_err()
        );
    }

    #[test]
    fn field_errors() {
        let e = only_error(r#"{"name": "a", "pickups": [[0.1, 0.2]], "deliveries": [[0.3, 0.4]]}"#);
        assert!(e.contains("field `depot`: missing"), "{e}");
        let e = only_error(
            r#"{"name": "a", "depot": [0.5, 0.5], "pickups": [[0.1, 0.2], [0.1, 0.1]], "deliveries": [[0.3, 0.4]]}"#,
        );
        assert!(
            e.contains("field `deliveries`") && e.contains("2 pickups but 1 deliveries"),
            "{e}"
        );
        let e =
            only_error(r#"{"name": "a", "depot": [0.5, 0.5], "pickups": [[0.1, NaN]], "deliveries": [[0.3, 0.4]]}"#);
        assert!(e.contains("field `pickups[0][1]`: not a finite number"), "{e}");
        let e = only_error(
            r#"{"name": "a", "depot": [0.5, 0.5], "pickups": [[0.1, 0.2]], "deliveries": [[-Infinity, 0.4]]}"#,
        );
        assert!(e.contains("field `deliveries[0][0]`"), "{e}");
        let e =
            only_error(r#"{"name": "a", "depot": [0.5, 1e300], "pickups": [[0.1, 0.2]], "deliveries": [[0.3, 0.4]]}"#);
        assert!(e.contains("field `depot[1]`: does not fit"), "{e}");
        let e =
            only_error(r#"{"name": "NaN city", "depot": [0.5], "pickups": [[0.1, 0.2]], "deliveries": [[0.3, 0.4]]}"#);
        assert!(e.contains("field `depot`: expected [x, y]"), "{e}");
        let e = only_error(r#"[1, 2]"#);
        assert!(e.contains("expected a JSON object"), "{e}");
    }

    #[test]
    fn tokens_inside_strings_are_left_alone() {
        assert_eq!(
            replace_non_finite_tokens(r#"{"n": "NaN \" Infinity", "x": NaN}"#),
            r#"{"n": "NaN \" Infinity", "x": null}"#
        );
    }

    #[test]
    fn references_round_trip_and_bad_tours_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.ref.jsonl");
        let refs = vec![Reference {
            name: "a".into(),
            cost: 1.5,
            tour: vec![1, 2],
            optimal: Some(true),
            method: Some("dp".into()),
        }];
        write_jsonl(&p, &refs).unwrap();
        assert_eq!(read_references(&p).unwrap().strict().unwrap(), refs);
        std::fs::write(&p, r#"{"name": "a", "cost": 1.5, "tour": [1, -2]}"#).unwrap();
        let e = read_references(&p).unwrap().skipped[0].to_string();
        assert!(e.contains("field `tour[1]`: expected a node index"), "{e}");
    }

    #[test]
    fn round_trip_through_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("i.jsonl");
        let insts = parse(&format!("{GOOD}\n{GOOD}")).items;
        write_instances(&p, &insts).unwrap();
        let back = read_instances(&p).unwrap().strict().unwrap();
        assert_eq!(back, insts);
    }
}
