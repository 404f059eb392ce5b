//! The PDTSP instance: a depot, `n` pickups and their `n` deliveries, and how
//! its edges are priced.

use std::sync::Arc;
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
    #[error("the cost matrix has {got} entries; {nodes} nodes need {nodes} x {nodes} = {}", nodes * nodes)]
    MatrixSize { nodes: usize, got: usize },
    #[error("the cost from node {from} to node {to} is {value}: costs must be finite and not negative")]
    BadCost { from: usize, to: usize, value: f64 },
}

/// How an instance prices the edge from one node to another.
#[derive(Clone, Debug, PartialEq, Default)]
pub enum Costs {
    /// The float Euclidean length of the coordinates: the paper's setting and
    /// that of every generated instance.
    #[default]
    Euclidean,
    /// TSPLIB's `EUC_2D`: the Euclidean length rounded to the nearest integer.
    RoundedEuclidean,
    /// A given [2n + 1, 2n + 1] matrix, row-major in node order, possibly
    /// asymmetric (travel times). Row 0 prices the legs out of the start,
    /// column 0 the legs into the end, so a route that starts and ends at
    /// different places fits too.
    Matrix(Arc<Vec<f64>>),
}

/// Whether the route returns to the depot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum Route {
    /// `depot -> tour -> depot`: the paper's closed tour.
    #[default]
    Closed,
    /// `depot -> tour`: the route ends at its last delivery (a courier's
    /// shift); the leg back to the depot costs nothing.
    Open,
}

impl Route {
    pub fn name(self) -> &'static str {
        match self {
            Route::Closed => "closed",
            Route::Open => "open",
        }
    }
}

/// One PDTSP instance. Coordinates are `f32` (what the model consumes); every
/// cost accumulates in `f64`.
#[derive(Clone, Debug, PartialEq)]
pub struct Instance {
    pub name: String,
    /// [2n + 1] coordinates in node order: depot, pickups 1..=n, deliveries n+1..=2n.
    coords: Vec<[f32; 2]>,
    costs: Costs,
    route: Route,
    /// False when the file gave costs but no coordinates (then `coords` are
    /// zeros: the solvers work, the policy and plots refuse).
    coords_given: bool,
    /// [2n + 1] the file's own label of each node (`+0`, `+3`, `-3`, ...).
    labels: Option<Arc<Vec<String>>>,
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
            costs: Costs::Euclidean,
            route: Route::Closed,
            coords_given: true,
            labels: None,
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

    /// The same instance priced by `costs`; a matrix must be [2n + 1, 2n + 1]
    /// with finite, non-negative entries (the diagonal is ignored).
    pub fn with_costs(mut self, costs: Costs) -> Result<Self, InstanceError> {
        if let Costs::Matrix(m) = &costs {
            let nodes = self.n_nodes();
            if m.len() != nodes * nodes {
                return Err(InstanceError::MatrixSize { nodes, got: m.len() });
            }
            if let Some(k) = m.iter().position(|v| !v.is_finite() || *v < 0.0) {
                return Err(InstanceError::BadCost {
                    from: k / nodes,
                    to: k % nodes,
                    value: m[k],
                });
            }
        }
        self.costs = costs;
        Ok(self)
    }

    pub fn with_route(mut self, route: Route) -> Self {
        self.route = route;
        self
    }

    /// Marks the coordinates as placeholders: the file priced the edges
    /// without placing the nodes.
    pub fn without_coords(mut self) -> Self {
        self.coords_given = false;
        self
    }

    /// Keeps the file's label of each node, in node order, for output in the
    /// file's own terms. Ignored unless there is one label per node.
    pub fn with_labels(mut self, labels: Vec<String>) -> Self {
        if labels.len() == self.n_nodes() {
            self.labels = Some(Arc::new(labels));
        }
        self
    }

    /// The same pricing, route and labels on other coordinates of the same
    /// size (a symmetry's image).
    pub fn with_coords_of(&self, name: String, coords: Vec<[f32; 2]>) -> Self {
        assert_eq!(coords.len(), self.coords.len(), "an image keeps the node count");
        Instance {
            name,
            coords,
            ..self.clone()
        }
    }

    /// The same instance with its nodes placed at `coords` (fitted to its
    /// costs, say: [`crate::embed::fitted_coords`]); the costs stay its own.
    pub fn placed_at(&self, coords: Vec<[f32; 2]>) -> Self {
        assert_eq!(coords.len(), self.coords.len(), "one point per node");
        Instance {
            coords,
            coords_given: true,
            ..self.clone()
        }
    }

    pub fn costs(&self) -> &Costs {
        &self.costs
    }

    pub fn route(&self) -> Route {
        self.route
    }

    pub fn has_coords(&self) -> bool {
        self.coords_given
    }

    /// [2n + 1] the file's label of each node, when it came from a labelled file.
    pub fn labels(&self) -> Option<&[String]> {
        self.labels.as_deref().map(Vec::as_slice)
    }

    /// True when every edge costs the same both ways, which the 2-opt moves
    /// of the local search rely on to price a reversal in O(1).
    pub fn is_symmetric(&self) -> bool {
        match (&self.costs, self.route) {
            (_, Route::Open) => false,
            (Costs::Euclidean | Costs::RoundedEuclidean, Route::Closed) => true,
            (Costs::Matrix(m), Route::Closed) => {
                let k = self.n_nodes();
                (0..k).all(|a| (a + 1..k).all(|b| m[a * k + b] == m[b * k + a]))
            }
        }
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

    /// The cost of the leg from node `a` to node `b`, in `f64`, by the
    /// instance's [`Costs`]; a leg back to the depot costs 0 on an open route.
    pub fn dist(&self, a: usize, b: usize) -> f64 {
        if b == 0 && a != 0 && self.route == Route::Open {
            return 0.0;
        }
        let (p, q) = (self.coords[a], self.coords[b]);
        match &self.costs {
            Costs::Euclidean => euclidean(p, q),
            Costs::RoundedEuclidean => rounded_euclidean(p, q),
            Costs::Matrix(m) => m[a * self.coords.len() + b],
        }
    }

    /// The full [2n + 1, 2n + 1] cost matrix, row-major (`d[a * (2n+1) + b]`
    /// is the leg a -> b), for solvers that look costs up many times.
    pub fn distance_matrix(&self) -> Vec<f64> {
        let m = self.n_nodes();
        let mut d = vec![0.0; m * m];
        for a in 0..m {
            for b in 0..m {
                if a != b {
                    d[a * m + b] = self.dist(a, b);
                }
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

/// The float Euclidean distance of two points, in `f64`.
pub fn euclidean([ax, ay]: [f32; 2], [bx, by]: [f32; 2]) -> f64 {
    (ax as f64 - bx as f64).hypot(ay as f64 - by as f64)
}

/// TSPLIB's `EUC_2D` length: nint(x) = (int)(x + 0.5); lengths are never negative.
pub(crate) fn rounded_euclidean(a: [f32; 2], b: [f32; 2]) -> f64 {
    (euclidean(a, b) + 0.5).floor()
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
    fn costs_and_routes() {
        let inst = Instance::new("t", [0.0, 0.0], &[[3.0, 4.4]], &[[0.0, 1.0]]).unwrap();
        assert!((inst.dist(0, 1) - 3.0f64.hypot(4.4f32 as f64)).abs() < 1e-12);
        assert!(inst.is_symmetric());
        let rounded = inst.clone().with_costs(Costs::RoundedEuclidean).unwrap();
        assert_eq!(rounded.dist(0, 1), 5.0); // nint(5.35)
        assert_eq!(rounded.dist(2, 0), 1.0);
        let open = rounded.clone().with_route(Route::Open);
        assert_eq!(open.dist(2, 0), 0.0);
        assert_eq!(open.dist(0, 2), 1.0, "only the legs into the depot are free");
        assert!(!open.is_symmetric());
        let m = vec![0.0, 1.0, 2.0, 3.0, 0.0, 5.0, 6.0, 7.0, 0.0];
        let asym = inst.clone().with_costs(Costs::Matrix(Arc::new(m))).unwrap();
        assert_eq!((asym.dist(1, 2), asym.dist(2, 1)), (5.0, 7.0));
        assert!(!asym.is_symmetric());
        assert_eq!(asym.distance_matrix()[5], 5.0);
        let e = inst
            .clone()
            .with_costs(Costs::Matrix(Arc::new(vec![0.0; 4])))
            .unwrap_err();
        assert_eq!(e, InstanceError::MatrixSize { nodes: 3, got: 4 });
        let e = inst.with_costs(Costs::Matrix(Arc::new(vec![
            0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        ])));
        assert!(e.unwrap_err().to_string().contains("from node 0 to node 1 is -1"));
    }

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
