//! TSPLIB PDTSP files as LKH-3 writes and reads them:
//!
//! ```text
//! NAME : example
//! TYPE : PDTSP
//! DIMENSION : 5
//! EDGE_WEIGHT_TYPE : EUC_2D
//! NODE_COORD_SECTION
//! 1 50 50
//! 2 10 20
//! ...
//! PICKUP_AND_DELIVERY_SECTION
//! 1 0 0 0 0 0 0
//! 2 0 0 0 0 0 4      <- a pickup: last column names its delivery
//! 4 0 0 0 0 2 0      <- a delivery: sixth column names its pickup
//! ...
//! DEPOT_SECTION
//! 1
//! -1
//! EOF
//! ```
//!
//! Renumbering: TSPLIB ids are arbitrary, so the depot becomes node 0, the
//! pickups become 1..=n in the order the PICKUP_AND_DELIVERY_SECTION lists them,
//! and each pickup's delivery becomes `n + i`. [`TsplibInstance::node_ids`] maps
//! back. Costs are the float Euclidean lengths of this project, not TSPLIB's
//! rounded EUC_2D integers (so a literature figure computed with rounding can
//! differ slightly). Coordinates are kept as given (not rescaled).

use super::error::DataError;
use crate::instance::Instance;
use std::collections::HashMap;
use std::path::Path;

/// A parsed TSPLIB instance and the original TSPLIB id of each node.
#[derive(Clone, Debug)]
pub struct TsplibInstance {
    pub instance: Instance,
    /// [2n + 1] TSPLIB node id of each project node.
    pub node_ids: Vec<usize>,
}

/// Reads one TSPLIB PDTSP file.
pub fn read_tsplib(path: &Path) -> Result<TsplibInstance, DataError> {
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_tsplib(path, &text)
}

#[derive(Clone, Copy, PartialEq)]
enum Section {
    Header,
    Coords,
    PickupDelivery,
    Depot,
    Done,
}

struct PdLine {
    line: usize,
    pickup: usize,
    delivery: usize,
}

/// Parses the text of a TSPLIB PDTSP file; `path` is used in errors only.
pub fn parse_tsplib(path: &Path, text: &str) -> Result<TsplibInstance, DataError> {
    let err = |line: usize, field: &str, msg: String| DataError::invalid(path, line, Some(field.to_string()), msg);
    let mut name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut dimension: Option<usize> = None;
    let mut coords: HashMap<usize, ([f32; 2], usize)> = HashMap::new();
    let mut coord_order: Vec<usize> = Vec::new();
    let mut pd: HashMap<usize, PdLine> = HashMap::new();
    let mut pd_order: Vec<usize> = Vec::new();
    let mut depots: Vec<(usize, usize)> = Vec::new();
    let mut section = Section::Header;
    let mut last_line = 0;

    for (i, raw) in text.lines().enumerate() {
        let ln = i + 1;
        last_line = ln;
        let line = raw.trim();
        if line.is_empty() || section == Section::Done {
            continue;
        }
        let keyword = line.split([' ', ':', '\t']).next().unwrap_or("");
        match keyword {
            "NODE_COORD_SECTION" => {
                section = Section::Coords;
                continue;
            }
            "PICKUP_AND_DELIVERY_SECTION" => {
                section = Section::PickupDelivery;
                continue;
            }
            "DEPOT_SECTION" => {
                section = Section::Depot;
                continue;
            }
            "EOF" => {
                section = Section::Done;
                continue;
            }
            _ => {}
        }
        if let Some((key, value)) = line
            .split_once(':')
            .filter(|(k, _)| k.trim().chars().all(|c| c.is_ascii_uppercase() || c == '_'))
        {
            let (key, value) = (key.trim(), value.trim());
            match key {
                "NAME" => name = value.to_string(),
                "TYPE" if value != "PDTSP" => {
                    return Err(err(
                        ln,
                        "TYPE",
                        format!(
                            "`{value}` is not supported with PICKUP_AND_DELIVERY_SECTION: LKH-3's layout has TYPE : PDTSP \
                             (the TSPPD library's files label nodes +i/-i and have a PRECEDENCE_SECTION instead)"
                        ),
                    ));
                }
                "EDGE_WEIGHT_TYPE" if value != "EUC_2D" => {
                    return Err(err(
                        ln,
                        "EDGE_WEIGHT_TYPE",
                        format!("`{value}` is not supported: this reader takes EUC_2D coordinates"),
                    ));
                }
                "DIMENSION" => {
                    let d = value
                        .parse()
                        .map_err(|_| err(ln, "DIMENSION", format!("`{value}` is not a node count")))?;
                    dimension = Some(d);
                }
                // Ignored keywords that LKH-3 files carry (COMMENT, CAPACITY, ...).
                _ => {}
            }
            section = Section::Header;
            continue;
        }
        let nums: Vec<&str> = line.split_whitespace().collect();
        match section {
            Section::Header => {
                return Err(DataError::invalid(
                    path,
                    ln,
                    None,
                    format!("unexpected line `{line}` outside any section"),
                ));
            }
            Section::Coords => {
                let field = "NODE_COORD_SECTION";
                if nums.len() != 3 {
                    return Err(err(ln, field, format!("expected `id x y`, got `{line}`")));
                }
                let id = parse_id(nums[0]).ok_or_else(|| err(ln, field, format!("`{}` is not a node id", nums[0])))?;
                let mut xy = [0f32; 2];
                for k in 0..2 {
                    let v: f64 = nums[k + 1]
                        .parse()
                        .map_err(|_| err(ln, field, format!("`{}` is not a number", nums[k + 1])))?;
                    if !(v as f32).is_finite() {
                        return Err(err(
                            ln,
                            field,
                            format!("node {id} has a non-finite coordinate `{}`", nums[k + 1]),
                        ));
                    }
                    xy[k] = v as f32;
                }
                if coords.insert(id, (xy, ln)).is_some() {
                    return Err(err(ln, field, format!("node {id} is listed twice")));
                }
                coord_order.push(id);
            }
            Section::PickupDelivery => {
                let field = "PICKUP_AND_DELIVERY_SECTION";
                if nums.len() != 7 {
                    return Err(err(
                        ln,
                        field,
                        format!("expected 7 columns `id demand earliest latest service pickup delivery`, got `{line}`"),
                    ));
                }
                let id = parse_id(nums[0]).ok_or_else(|| err(ln, field, format!("`{}` is not a node id", nums[0])))?;
                let sibling = |s: &str| {
                    s.parse::<usize>()
                        .map_err(|_| err(ln, field, format!("`{s}` is not a node id (0 for none)")))
                };
                let (pickup, delivery) = (sibling(nums[5])?, sibling(nums[6])?);
                if pd
                    .insert(
                        id,
                        PdLine {
                            line: ln,
                            pickup,
                            delivery,
                        },
                    )
                    .is_some()
                {
                    return Err(err(ln, field, format!("node {id} is listed twice")));
                }
                pd_order.push(id);
            }
            Section::Depot => {
                let v: i64 = line
                    .parse()
                    .map_err(|_| err(ln, "DEPOT_SECTION", format!("`{line}` is not a node id")))?;
                if v == -1 {
                    section = Section::Header;
                } else if v > 0 {
                    depots.push((v as usize, ln));
                } else {
                    return Err(err(ln, "DEPOT_SECTION", format!("`{v}` is not a node id")));
                }
            }
            Section::Done => unreachable!(),
        }
    }

    let end = last_line.max(1);
    if coords.is_empty() {
        return Err(err(end, "NODE_COORD_SECTION", "missing or empty".into()));
    }
    if let Some(d) = dimension.filter(|&d| d != coords.len()) {
        return Err(err(
            end,
            "DIMENSION",
            format!("says {d} nodes but NODE_COORD_SECTION lists {}", coords.len()),
        ));
    }
    if pd.is_empty() {
        return Err(err(
            end,
            "PICKUP_AND_DELIVERY_SECTION",
            "missing or empty: a PDTSP file must pair pickups with deliveries".into(),
        ));
    }
    let depot = match depots.as_slice() {
        [] => coord_order[0], // TSPLIB's default: the first node
        [(d, _)] => *d,
        [_, (_, ln), ..] => {
            return Err(err(
                *ln,
                "DEPOT_SECTION",
                "more than one depot: this is a single-vehicle, single-depot problem".into(),
            ));
        }
    };
    if !coords.contains_key(&depot) {
        return Err(err(
            depots.first().map_or(end, |d| d.1),
            "DEPOT_SECTION",
            format!("depot {depot} has no coordinates"),
        ));
    }

    // Pair up: each pickup names its delivery; the delivery must name it back.
    let mut pairs: Vec<(usize, usize)> = Vec::new();
    let field = "PICKUP_AND_DELIVERY_SECTION";
    for &id in &pd_order {
        let l = &pd[&id];
        if !coords.contains_key(&id) {
            return Err(err(
                l.line,
                field,
                format!("node {id} has no coordinates in NODE_COORD_SECTION"),
            ));
        }
        match (id == depot, l.pickup, l.delivery) {
            (true, 0, 0) => {}
            (true, _, _) => {
                return Err(err(
                    l.line,
                    field,
                    format!("depot {id} must have pickup and delivery 0"),
                ));
            }
            (false, 0, 0) => {
                return Err(err(
                    l.line,
                    field,
                    format!("node {id} is neither a pickup nor a delivery (both sibling columns are 0)"),
                ));
            }
            (false, p, d) if p != 0 && d != 0 => {
                return Err(err(
                    l.line,
                    field,
                    format!("node {id} names both a pickup ({p}) and a delivery ({d}) sibling"),
                ));
            }
            (false, 0, d) => {
                let back = pd.get(&d).ok_or_else(|| {
                    err(
                        l.line,
                        field,
                        format!("pickup {id} names delivery {d}, which the section does not list"),
                    )
                })?;
                if back.pickup != id || back.delivery != 0 {
                    return Err(err(
                        back.line,
                        field,
                        format!(
                            "pickup {id} names delivery {d}, but node {d} names pickup {} and delivery {}",
                            back.pickup, back.delivery
                        ),
                    ));
                }
                pairs.push((id, d));
            }
            (false, p, 0) => {
                let back = pd.get(&p).ok_or_else(|| {
                    err(
                        l.line,
                        field,
                        format!("delivery {id} names pickup {p}, which the section does not list"),
                    )
                })?;
                if back.delivery != id || back.pickup != 0 {
                    return Err(err(
                        back.line,
                        field,
                        format!(
                            "delivery {id} names pickup {p}, but node {p} names pickup {} and delivery {}",
                            back.pickup, back.delivery
                        ),
                    ));
                }
            }
            _ => unreachable!(),
        }
    }
    let listed = pd_order.len() + usize::from(!pd.contains_key(&depot));
    if listed != coords.len() {
        let missing = coord_order
            .iter()
            .find(|id| **id != depot && !pd.contains_key(id))
            .copied()
            .unwrap_or(0);
        return Err(err(
            coords[&missing].1,
            field,
            format!("node {missing} has coordinates but is not in PICKUP_AND_DELIVERY_SECTION"),
        ));
    }

    let mut node_ids = vec![depot];
    node_ids.extend(pairs.iter().map(|p| p.0));
    node_ids.extend(pairs.iter().map(|p| p.1));
    let xy = |id: usize| coords[&id].0;
    let pickups: Vec<[f32; 2]> = pairs.iter().map(|p| xy(p.0)).collect();
    let deliveries: Vec<[f32; 2]> = pairs.iter().map(|p| xy(p.1)).collect();
    let instance = Instance::new(name, xy(depot), &pickups, &deliveries).map_err(|e| err(end, field, e.to_string()))?;
    Ok(TsplibInstance { instance, node_ids })
}

fn parse_id(s: &str) -> Option<usize> {
    s.parse::<usize>().ok().filter(|&v| v > 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = "NAME : tiny\nCOMMENT : two pairs\nTYPE : PDTSP\nDIMENSION : 5\nEDGE_WEIGHT_TYPE : EUC_2D\n\
NODE_COORD_SECTION\n1 50 50\n2 10 20\n3 30 40\n4 70 80\n5 90 10\n\
PICKUP_AND_DELIVERY_SECTION\n1 0 0 1000 0 0 0\n2 0 0 1000 0 0 5\n3 0 0 1000 0 0 4\n4 0 0 1000 0 3 0\n5 0 0 1000 0 2 0\n\
DEPOT_SECTION\n1\n-1\nEOF\n";

    fn parse(text: &str) -> Result<TsplibInstance, DataError> {
        parse_tsplib(Path::new("t.pdtsp"), text)
    }

    #[test]
    fn parses_and_renumbers() {
        let t = parse(FILE).unwrap();
        assert_eq!(t.instance.name, "tiny");
        assert_eq!(t.instance.n_pairs(), 2);
        assert_eq!(t.node_ids, vec![1, 2, 3, 5, 4]);
        assert_eq!(
            t.instance.coords(),
            &[[50.0, 50.0], [10.0, 20.0], [30.0, 40.0], [90.0, 10.0], [70.0, 80.0]]
        );
        assert_eq!(t.instance.partner(1), Some(3));
    }

    #[test]
    fn disagreeing_sections_are_refused_with_line_and_field() {
        let bad = FILE.replace("5 0 0 1000 0 2 0", "5 0 0 1000 0 3 0");
        let e = parse(&bad).unwrap_err().to_string();
        assert!(e.starts_with("t.pdtsp:"), "{e}");
        assert!(
            e.contains("PICKUP_AND_DELIVERY_SECTION") && e.contains("names delivery 5"),
            "{e}"
        );
        let bad = FILE.replace("TYPE : PDTSP", "TYPE : TSP");
        assert!(parse(&bad).unwrap_err().to_string().contains("t.pdtsp:3: field `TYPE`"));
        let bad = FILE.replace("3 30 40", "3 30 nan");
        assert!(parse(&bad).unwrap_err().to_string().contains("non-finite"));
        let bad = FILE.replace("DIMENSION : 5", "DIMENSION : 6");
        assert!(parse(&bad).unwrap_err().to_string().contains("DIMENSION"));
        let bad = FILE.replace("4 0 0 1000 0 3 0\n", "");
        assert!(parse(&bad).unwrap_err().to_string().contains("does not list"));
    }
}
