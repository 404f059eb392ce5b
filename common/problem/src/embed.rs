//! Coordinates fitted to an instance's own costs (classical multidimensional
//! scaling), for a policy that reads coordinates on an instance priced by a
//! travel-time matrix: the plane in which Euclidean distances best match the
//! costs, where the file's coordinates may match them poorly (or be absent).

use crate::instance::Instance;

/// Power-iteration rounds per eigenvector; the matrices have 2n + 1 <= a few
/// hundred rows, and the top two eigenvalues of a distance matrix's Gram
/// matrix stand well apart from the rest.
const ROUNDS: usize = 300;

/// [2n + 1] points whose Euclidean distances approximate the instance's costs:
/// the top two eigenvectors of the double-centred squared cost matrix (made
/// symmetric by averaging both directions; the depot's distances are its
/// legs out, since an open route's legs back cost nothing), scaled by the
/// square roots of their eigenvalues. Deterministic; the scale is the costs'.
pub fn fitted_coords(inst: &Instance) -> Vec<[f32; 2]> {
    let m = inst.n_nodes();
    let d = |a: usize, b: usize| match (a, b) {
        _ if a == b => 0.0,
        (0, x) | (x, 0) => inst.dist(0, x),
        _ => 0.5 * (inst.dist(a, b) + inst.dist(b, a)),
    };
    // B = -1/2 J D^2 J with J = I - 11'/m.
    let mut g: Vec<f64> = (0..m * m).map(|k| d(k / m, k % m).powi(2)).collect();
    let row: Vec<f64> = (0..m)
        .map(|i| g[i * m..(i + 1) * m].iter().sum::<f64>() / m as f64)
        .collect();
    let all = row.iter().sum::<f64>() / m as f64;
    for i in 0..m {
        for j in 0..m {
            g[i * m + j] = -0.5 * (g[i * m + j] - row[i] - row[j] + all);
        }
    }
    let mut out = vec![[0.0f32; 2]; m];
    for axis in 0..2 {
        // A start with no symmetry of its own, so it is not orthogonal to the answer.
        let mut v: Vec<f64> = (0..m).map(|i| 1.0 + ((i * 7 + axis * 3) % 11) as f64).collect();
        let mut lambda = 0.0;
        for _ in 0..ROUNDS {
            let w: Vec<f64> = (0..m).map(|i| (0..m).map(|j| g[i * m + j] * v[j]).sum()).collect();
            let norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm == 0.0 {
                break;
            }
            lambda = norm;
            v = w.iter().map(|x| x / norm).collect();
        }
        for (point, vi) in out.iter_mut().zip(&v) {
            point[axis] = (vi * lambda.sqrt()) as f32;
        }
        // Deflate: the next round finds the next eigenvector.
        for i in 0..m {
            for j in 0..m {
                g[i * m + j] -= lambda * v[i] * v[j];
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Costs, Route};
    use std::sync::Arc;

    #[test]
    fn planar_costs_are_recovered_up_to_a_rigid_motion() {
        let pts = [[0.0f32, 0.0], [3.0, 0.0], [0.0, 4.0], [3.0, 4.0], [1.0, 2.0]];
        let inst = Instance::new("p", pts[0], &pts[1..3], &pts[3..]).unwrap();
        let fit = fitted_coords(&inst);
        for a in 0..5 {
            for b in 0..5 {
                let e = (fit[a][0] - fit[b][0]).hypot(fit[a][1] - fit[b][1]) as f64;
                assert!(
                    (e - inst.dist(a, b)).abs() < 1e-3,
                    "{a}-{b}: {e} vs {}",
                    inst.dist(a, b)
                );
            }
        }
        // An open route of the same matrix embeds the same way: the legs out of the depot count.
        let m: Vec<f64> = (0..25).map(|k| inst.dist(k / 5, k % 5)).collect();
        let open = inst
            .clone()
            .with_costs(Costs::Matrix(Arc::new(m)))
            .unwrap()
            .with_route(Route::Open);
        let again = fitted_coords(&open);
        let e = (again[0][0] - again[4][0]).hypot(again[0][1] - again[4][1]) as f64;
        assert!((e - inst.dist(0, 4)).abs() < 1e-3);
    }
}
