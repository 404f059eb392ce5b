//! The PDTSP instance: a depot, `n` pickups and their `n` deliveries.

use thiserror::Error;

/// The role of a node, which is also its *cluster id* in the CAADRL model:
/// the encoder's intra-cluster attention and the dual decoder group nodes by it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Role {
    Depot = 0,
    Pickup = 1,
    Delivery = 2,
}

impl Role {
    /// The cluster id fed to the model: 0 depot, 1 pickup, 2 delivery.
    pub fn cluster_id(self) -> u8 {
        self as u8
    }
}

/// Why a set of coordinates is not an instance.
#[derive(Debug, Error, PartialEq)]
pub enum InstanceError {
    #[error("{pickups} pickups but {deliveries} deliveries: each pickup needs exactly one delivery")]
    CountMismatch { pickups: usize, deliveries: usize },
    #[error("an instance needs at least one pickup-delivery pair")]
    Empty,
    #[error("{field} has a non-finite coordinate ({value})")]
    NonFinite { field: String, value: f32 },
}

/// One PDTSP instance. Coordinates are `f32` (what the model consumes); every
/// cost computed from them accumulates in `f64`.
#[derive(Clone, Debug, PartialEq)]
pub struct Instance {
    pub name: String,
    /// [2n + 1] coordinates in node order: depot, pickups 1..=n, deliveries n+1..=2n.
    coords: Vec<[f32; 2]>,
}

impl Instance {
    /// Builds an instance from the depot, the pickups and the deliveries
    /// (`deliveries[i]` pairs with `pickups[i]`), refusing mismatched counts,
    /// empty instances and non-finite coordinates.
    pub fn new(
        name: impl Into<String>,
        depot: [f32; 2],
        pickups: &[[f32; 2]],
        deliveries: &[[f32; 2]],
    ) -> Result<Self, InstanceError> {
        if pickups.len() != deliveries.len() {
            return Err(InstanceError::CountMismatch {
                pickups: pickups.len(),
                deliveries: deliveries.len(),
            });
        }
        if pickups.is_empty() {
            return Err(InstanceError::Empty);
        }
        let mut coords = Vec::with_capacity(2 * pickups.len() + 1);
        coords.push(depot);
        coords.extend_from_slice(pickups);
        coords.extend_from_slice(deliveries);
        let inst = Instance {
            name: name.into(),
            coords,
        };
        for (node, xy) in inst.coords.iter().enumerate() {
            if let Some(&value) = xy.iter().find(|v| !v.is_finite()) {
                return Err(InstanceError::NonFinite {
                    field: inst.node_label(node),
                    value,
                });
            }
        }
        Ok(inst)
    }

    /// Number of pickup-delivery pairs `n`.
    pub fn n_pairs(&self) -> usize {
        (self.coords.len() - 1) / 2
    }

    /// Number of nodes including the depot, `2n + 1`.
    pub fn n_nodes(&self) -> usize {
        self.coords.len()
    }

    /// [2n + 1] coordinates in node order.
    pub fn coords(&self) -> &[[f32; 2]] {
        &self.coords
    }

    pub fn depot(&self) -> [f32; 2] {
        self.coords[0]
    }

    /// [n] pickup coordinates; `pickups()[i]` is node `i + 1`.
    pub fn pickups(&self) -> &[[f32; 2]] {
        &self.coords[1..=self.n_pairs()]
    }

    /// [n] delivery coordinates; `deliveries()[i]` is node `n + i + 1`.
    pub fn deliveries(&self) -> &[[f32; 2]] {
        &self.coords[self.n_pairs() + 1..]
    }

    pub fn role(&self, node: usize) -> Role {
        role_of(node, self.n_pairs())
    }

    /// The other node of a customer's pair (`None` for the depot).
    pub fn partner(&self, node: usize) -> Option<usize> {
        let n = self.n_pairs();
        match role_of(node, n) {
            Role::Depot => None,
            Role::Pickup => Some(node + n),
            Role::Delivery => Some(node - n),
        }
    }

    /// Euclidean distance between two nodes, in `f64`.
    pub fn dist(&self, a: usize, b: usize) -> f64 {
        let [ax, ay] = self.coords[a];
        let [bx, by] = self.coords[b];
        (ax as f64 - bx as f64).hypot(ay as f64 - by as f64)
    }

    /// The full [2n + 1, 2n + 1] distance matrix, row-major, for solvers that
    /// look distances up many times.
    pub fn distance_matrix(&self) -> Vec<f64> {
        let m = self.n_nodes();
        let mut d = vec![0.0; m * m];
        for a in 0..m {
            for b in (a + 1)..m {
                let v = self.dist(a, b);
                d[a * m + b] = v;
                d[b * m + a] = v;
            }
        }
        d
    }

    /// Human-readable name of a node's field in the interchange format, for errors.
    pub fn node_label(&self, node: usize) -> String {
        let n = self.n_pairs();
        match role_of(node, n) {
            Role::Depot => "depot".to_string(),
            Role::Pickup => format!("pickups[{}]", node - 1),
            Role::Delivery => format!("deliveries[{}]", node - n - 1),
        }
    }
}

/// Role of `node` in an instance with `n` pairs.
pub fn role_of(node: usize, n: usize) -> Role {
    if node == 0 {
        Role::Depot
    } else if node <= n {
        Role::Pickup
    } else {
        Role::Delivery
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_convention() {
        let inst = Instance::new("t", [0.5, 0.5], &[[0.0, 0.0], [1.0, 0.0]], &[[0.0, 1.0], [1.0, 1.0]]).unwrap();
        assert_eq!(inst.n_pairs(), 2);
        assert_eq!(inst.n_nodes(), 5);
        assert_eq!(inst.role(0), Role::Depot);
        assert_eq!(inst.role(2), Role::Pickup);
        assert_eq!(inst.role(3), Role::Delivery);
        assert_eq!(inst.partner(1), Some(3));
        assert_eq!(inst.partner(4), Some(2));
        assert_eq!(inst.coords()[4], [1.0, 1.0]);
        assert_eq!(inst.deliveries()[1], [1.0, 1.0]);
        assert!((inst.dist(1, 3) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn refuses_bad_coordinates() {
        assert_eq!(
            Instance::new("t", [0.0, 0.0], &[[0.0, 0.0]], &[]),
            Err(InstanceError::CountMismatch {
                pickups: 1,
                deliveries: 0
            })
        );
        assert_eq!(Instance::new("t", [0.0, 0.0], &[], &[]), Err(InstanceError::Empty));
        let err = Instance::new("t", [0.0, 0.0], &[[0.0, 0.0]], &[[f32::NAN, 0.0]]).unwrap_err();
        assert!(err.to_string().contains("deliveries[0]"), "{err}");
    }
}
