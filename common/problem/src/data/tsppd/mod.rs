//! The TSPPD test library's formats: TSPLIB with `+i`/`-i` node labels and a
//! `PRECEDENCE_SECTION` ([`text`]), and its JSON twin ([`json`]).
//!
//! Nodes are labelled `+i` (pickup i) and `-i` (its delivery); `+0` is where
//! the route starts and `-0` where it ends. Both readers gather the labels,
//! the weights in the file's node order and the coordinates, and
//! [`Labelled::build`] turns them into an [`Instance`]:
//! * `+0` becomes the depot (node 0); the pickups `+i` become nodes `1..=n`
//!   in increasing `i`, each `-i` node `n + k` beside its pickup `k`.
//! * Explicit weights become a [`Costs::Matrix`] whose row 0 is `+0`'s row
//!   and whose column 0 is `-0`'s column. When every leg into `-0` costs 0
//!   the route is [`Route::Open`] (it ends at the last delivery).
//! * `EUC_2D` weights are TSPLIB's rounded Euclidean lengths; with `-0` at
//!   `+0`'s place the tour is closed, elsewhere the legs into `-0` are
//!   priced from its own coordinates.
//!
//! The file's labels stay on the instance ([`Instance::labels`]) so that
//! output can name the tour in them.

pub mod json;
pub mod text;
mod weights;

pub use weights::WeightFormat;

use super::error::DataError;
use crate::instance::{Costs, Instance, Route, rounded_euclidean};
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

/// A node label: `+i` or `-i`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub(crate) struct Label {
    pub pair: u32,
    pub delivery: bool,
}

impl Label {
    /// `+3` or `-3`: a sign, then decimal digits (nothing else).
    pub fn parse(s: &str) -> Option<Label> {
        let (delivery, digits) = match s.as_bytes().first()? {
            b'+' => (false, &s[1..]),
            b'-' => (true, &s[1..]),
            _ => return None,
        };
        if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        Some(Label {
            pair: digits.parse().ok()?,
            delivery,
        })
    }

    fn text(self) -> String {
        format!("{}{}", if self.delivery { '-' } else { '+' }, self.pair)
    }
}

/// What a TSPPD file says, in its own node order.
pub(crate) struct Labelled {
    pub name: String,
    /// Node labels in the file's order, each with the line that declared it.
    pub nodes: Vec<(Label, usize)>,
    /// Where the node list came from, for errors (`NODE_COORD_SECTION`, `nodes`).
    pub nodes_field: &'static str,
    /// Coordinates in the file's node order, when given.
    pub coords: Option<Vec<[f32; 2]>>,
    pub weights: Weights,
}

pub(crate) enum Weights {
    /// The full [dim, dim] matrix in the file's node order, row-major.
    Explicit(Vec<f64>),
    /// TSPLIB's `EUC_2D`: nint of the Euclidean distance of the coordinates.
    RoundedEuclidean,
}

impl Labelled {
    /// Checks the labels pair up and builds the instance. `line` is where to
    /// point errors that concern the whole file.
    pub fn build(self, path: &Path, line: usize) -> Result<Instance, DataError> {
        let field = self.nodes_field;
        let err = |line: usize, msg: String| DataError::invalid(path, line, Some(field.to_string()), msg);
        let index: HashMap<Label, usize> = self.nodes.iter().enumerate().map(|(k, (l, _))| (*l, k)).collect();
        for &(label, ln) in &self.nodes {
            let partner = Label {
                delivery: !label.delivery,
                ..label
            };
            if !index.contains_key(&partner) {
                return Err(err(
                    ln,
                    format!(
                        "node `{}` has no `{}`: every pickup +i needs its delivery -i",
                        label.text(),
                        partner.text()
                    ),
                ));
            }
        }
        let start = Label {
            pair: 0,
            delivery: false,
        };
        let Some(&s) = index.get(&start) else {
            return Err(err(line, "no `+0`: the route's start must be a node".into()));
        };
        let e = index[&Label {
            pair: 0,
            delivery: true,
        }];
        let mut pairs: Vec<u32> = self
            .nodes
            .iter()
            .filter(|(l, _)| !l.delivery && l.pair != 0)
            .map(|(l, _)| l.pair)
            .collect();
        pairs.sort_unstable();
        if pairs.is_empty() {
            return Err(err(line, "no pickup-delivery pair besides +0/-0".into()));
        }
        // file[v] = the file's index of project node v; the end is handled apart.
        let n = pairs.len();
        let mut file = vec![s];
        let of = |pair: u32, delivery: bool| index[&Label { pair, delivery }];
        file.extend(pairs.iter().map(|&p| of(p, false)));
        file.extend(pairs.iter().map(|&p| of(p, true)));
        let labels: Vec<String> = file.iter().map(|&k| self.nodes[k].0.text()).collect();

        let dim = self.nodes.len();
        let coords = self.coords.as_ref();
        let xy: Vec<[f32; 2]> = match coords {
            Some(c) => file.iter().map(|&k| c[k]).collect(),
            None => vec![[0.0; 2]; 2 * n + 1],
        };
        let (costs, route) = match &self.weights {
            Weights::RoundedEuclidean => {
                let c = coords.ok_or_else(|| err(line, "EUC_2D weights need NODE_COORD_SECTION".into()))?;
                if c[e] == c[s] {
                    (Costs::RoundedEuclidean, Route::Closed)
                } else {
                    let m = 2 * n + 1;
                    let mut w = vec![0.0; m * m];
                    for a in 0..m {
                        for b in 0..m {
                            let to = if b == 0 { c[e] } else { xy[b] };
                            w[a * m + b] = if a == b { 0.0 } else { rounded_euclidean(xy[a], to) };
                        }
                    }
                    (Costs::Matrix(Arc::new(w)), Route::Closed)
                }
            }
            Weights::Explicit(full) => {
                let m = 2 * n + 1;
                let mut w = vec![0.0; m * m];
                for a in 0..m {
                    for b in 0..m {
                        let to = if b == 0 { e } else { file[b] };
                        w[a * m + b] = if a == b { 0.0 } else { full[file[a] * dim + to] };
                    }
                }
                let open = (1..m).all(|a| w[a * m] == 0.0);
                (
                    Costs::Matrix(Arc::new(w)),
                    if open { Route::Open } else { Route::Closed },
                )
            }
        };
        let inst = Instance::new(self.name, xy[0], &xy[1..=n], &xy[n + 1..])
            .and_then(|i| i.with_costs(costs))
            .map_err(|e| err(line, e.to_string()))?
            .with_route(route)
            .with_labels(labels);
        Ok(if coords.is_some() { inst } else { inst.without_coords() })
    }
}

/// Reads a TSPPD file of either form, picked by content: the JSON twin when
/// the text is one JSON object with `"nodes"`, TSPLIB otherwise.
pub fn parse_tsppd(path: &Path, text: &str) -> Result<Instance, DataError> {
    if json::looks_like(text) {
        json::parse(path, text)
    } else {
        text::parse(path, text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels() {
        assert_eq!(
            Label::parse("+12"),
            Some(Label {
                pair: 12,
                delivery: false
            })
        );
        assert_eq!(Label::parse("-0").map(Label::text).as_deref(), Some("-0"));
        for bad in ["12", "+", "-x", "+1.5", "++1", " +1", ""] {
            assert_eq!(Label::parse(bad), None, "{bad}");
        }
    }
}
