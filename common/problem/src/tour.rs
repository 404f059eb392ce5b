//! Tour feasibility and cost.
//!
//! A tour lists the `2n` customer nodes in visiting order, without the depot;
//! the closed route is `depot -> tour[0] -> ... -> tour[2n-1] -> depot`.

use crate::instance::{Instance, Role};
use thiserror::Error;

/// Why a tour is not a feasible PDTSP solution of its instance. Positions are
/// 0-based indices into the tour.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum TourError {
    #[error("tour has {got} nodes, expected {expected} (2n customers, depot excluded)")]
    WrongLength { expected: usize, got: usize },
    #[error("tour position {position} holds node {node}, which is not a customer (valid: 1..={max})")]
    UnknownNode { position: usize, node: usize, max: usize },
    #[error("node {node} is visited twice (positions {first} and {second})")]
    RepeatedNode { node: usize, first: usize, second: usize },
    #[error(
        "delivery {delivery} (position {delivery_position}) comes before its pickup {pickup} (position {pickup_position})"
    )]
    PrecedenceViolated {
        pickup: usize,
        delivery: usize,
        pickup_position: usize,
        delivery_position: usize,
    },
}

/// Checks that `tour` visits every customer of `inst` exactly once and each
/// pickup before its delivery.
pub fn check_tour(inst: &Instance, tour: &[usize]) -> Result<(), TourError> {
    let n = inst.n_pairs();
    let expected = 2 * n;
    if tour.len() != expected {
        return Err(TourError::WrongLength {
            expected,
            got: tour.len(),
        });
    }
    let mut position = vec![usize::MAX; 2 * n + 1];
    for (pos, &node) in tour.iter().enumerate() {
        if node == 0 || node > expected {
            return Err(TourError::UnknownNode {
                position: pos,
                node,
                max: expected,
            });
        }
        if position[node] != usize::MAX {
            return Err(TourError::RepeatedNode {
                node,
                first: position[node],
                second: pos,
            });
        }
        position[node] = pos;
        if inst.role(node) == Role::Delivery {
            let pickup = node - n;
            // Length and uniqueness already hold, so an unseen pickup comes later.
            if position[pickup] == usize::MAX {
                let pickup_position = tour.iter().position(|&v| v == pickup).unwrap_or(usize::MAX);
                return Err(TourError::PrecedenceViolated {
                    pickup,
                    delivery: node,
                    pickup_position,
                    delivery_position: pos,
                });
            }
        }
    }
    Ok(())
}

/// The gap of `cost` to `reference` in percent: 100 (cost - reference) / reference,
/// the figure every table and log of the project reports.
pub fn gap_percent(cost: f64, reference: f64) -> f64 {
    100.0 * (cost - reference) / reference
}

/// Cost of the route, summed leg by leg in route order in `f64` (the same
/// order as the references' `math.hypot` sums), by the instance's own costs
/// (the last leg is free on an open route). Does not check feasibility; node
/// indices must be in range.
pub fn tour_cost(inst: &Instance, tour: &[usize]) -> f64 {
    let mut cost = 0.0;
    let mut prev = 0;
    for &node in tour {
        cost += inst.dist(prev, node);
        prev = node;
    }
    cost + inst.dist(prev, 0)
}

/// [`check_tour`] then [`tour_cost`].
pub fn checked_cost(inst: &Instance, tour: &[usize]) -> Result<f64, TourError> {
    check_tour(inst, tour)?;
    Ok(tour_cost(inst, tour))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Instance {
        // depot at origin, pickups (1,0),(1,1); deliveries (0,1),(2,1)
        Instance::new("sq", [0.0, 0.0], &[[1.0, 0.0], [1.0, 1.0]], &[[0.0, 1.0], [2.0, 1.0]]).unwrap()
    }

    #[test]
    fn feasible_tour_and_cost() {
        let inst = square();
        let tour = [1, 2, 4, 3];
        assert_eq!(check_tour(&inst, &tour), Ok(()));
        // 0->1: 1, 1->2: 1, 2->4: 1, 4->3: 2, 3->0: 1
        assert!((tour_cost(&inst, &tour) - 6.0).abs() < 1e-12);
    }

    #[test]
    fn typed_errors() {
        let inst = square();
        assert_eq!(
            check_tour(&inst, &[1, 2, 3]),
            Err(TourError::WrongLength { expected: 4, got: 3 })
        );
        assert_eq!(
            check_tour(&inst, &[1, 2, 0, 3]),
            Err(TourError::UnknownNode {
                position: 2,
                node: 0,
                max: 4
            })
        );
        assert_eq!(
            check_tour(&inst, &[1, 2, 9, 3]),
            Err(TourError::UnknownNode {
                position: 2,
                node: 9,
                max: 4
            })
        );
        assert_eq!(
            check_tour(&inst, &[1, 2, 1, 3]),
            Err(TourError::RepeatedNode {
                node: 1,
                first: 0,
                second: 2
            })
        );
        assert_eq!(
            check_tour(&inst, &[1, 4, 2, 3]),
            Err(TourError::PrecedenceViolated {
                pickup: 2,
                delivery: 4,
                pickup_position: 2,
                delivery_position: 1
            })
        );
    }
}
