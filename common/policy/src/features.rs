//! From instances to the model's input tensors.

use super::config::InputFeatures;
use problem::instance::Instance;
use problem::symmetry::symmetry;

/// The instance's coordinates as the model sees them: unchanged inside the
/// unit square (the generators' range); otherwise shifted and scaled by one
/// factor (aspect kept, [`model_scale`]) into it, so TSPLIB files with large
/// coordinates work.
pub fn model_coords(inst: &Instance) -> Vec<[f32; 2]> {
    let c = inst.coords();
    let Some((lo, scale)) = placement(inst) else {
        return c.to_vec();
    };
    c.iter()
        .map(|p| [(p[0] - lo[0]) / scale, (p[1] - lo[1]) / scale])
        .collect()
}

/// The factor [`model_coords`] divides the instance's coordinates by: 1
/// inside the unit square, else the larger side of their bounding box. A
/// length of the instance over this factor is a length in the model's plane.
pub fn model_scale(inst: &Instance) -> f32 {
    placement(inst).map_or(1.0, |(_, scale)| scale)
}

/// The corner and the factor that bring the coordinates into the unit
/// square; `None` when they already lie in it.
fn placement(inst: &Instance) -> Option<([f32; 2], f32)> {
    let c = inst.coords();
    let inside = c.iter().all(|p| p.iter().all(|v| (0.0..=1.0).contains(v)));
    if inside {
        return None;
    }
    let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
    for p in c {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    Some((lo, (hi[0] - lo[0]).max(hi[1] - lo[1]).max(f32::MIN_POSITIVE)))
}

/// Batched features of instances that share n.
/// `depot`: [B, 1, f_depot] row-major; `nodes`: [B, 2n, f_node].
#[derive(Clone, Debug)]
pub struct Features {
    pub depot: Vec<f32>,
    pub nodes: Vec<f32>,
    pub batch: usize,
    pub n_pairs: usize,
}

/// Builds the features of `instances`, each mapped by symmetry `sym[i]` first
/// (x8 augmentation; pass 0 for none).
pub fn features(instances: &[&Instance], syms: &[usize], kind: InputFeatures) -> Features {
    let n = instances[0].n_pairs();
    let mut depot = Vec::new();
    let mut nodes = Vec::new();
    for (inst, &s) in instances.iter().zip(syms) {
        assert_eq!(inst.n_pairs(), n, "a batch holds instances of one size");
        let c: Vec<[f32; 2]> = model_coords(inst).into_iter().map(|p| symmetry(s, p)).collect();
        let mean = |range: std::ops::Range<usize>| {
            let k = range.len() as f32;
            let (sx, sy) = c[range].iter().fold((0.0, 0.0), |a, p| (a.0 + p[0], a.1 + p[1]));
            [sx / k, sy / k]
        };
        let (pickup_mean, delivery_mean) = (mean(1..n + 1), mean(n + 1..2 * n + 1));
        match kind {
            InputFeatures::Rich | InputFeatures::Paired => {
                let eight = |p: [f32; 2], out: &mut Vec<f32>| {
                    for i in 0..8 {
                        out.extend_from_slice(&symmetry(i, p));
                    }
                };
                eight(c[0], &mut depot);
                for (j, &p) in c.iter().enumerate().skip(1) {
                    eight(p, &mut nodes);
                    let (demand, m) = if j <= n {
                        (1.0, pickup_mean)
                    } else {
                        (-1.0, delivery_mean)
                    };
                    nodes.push(demand);
                    nodes.extend_from_slice(&m);
                    if kind == InputFeatures::Paired {
                        eight(c[inst.partner(j).expect("a customer")], &mut nodes);
                    }
                }
            }
            InputFeatures::Simple => {
                depot.extend_from_slice(&[c[0][0], c[0][1], 0.0]);
                for (j, &p) in c.iter().enumerate().skip(1) {
                    nodes.extend_from_slice(&[p[0], p[1], if j <= n { 1.0 } else { 2.0 }]);
                }
            }
        }
    }
    Features {
        depot,
        nodes,
        batch: instances.len(),
        n_pairs: n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paired_features_append_the_partners_transforms_to_rich_ones() {
        let inst = Instance::new("t", [0.5, 0.5], &[[0.1, 0.2], [0.3, 0.4]], &[[0.9, 0.8], [0.7, 0.6]]).unwrap();
        let rich = features(&[&inst], &[3], InputFeatures::Rich);
        let paired = features(&[&inst], &[3], InputFeatures::Paired);
        let (fr, fp) = (InputFeatures::Rich.node_dim(), InputFeatures::Paired.node_dim());
        assert_eq!(rich.depot, paired.depot);
        for j in 1..=4 {
            let (r, p) = (&rich.nodes[(j - 1) * fr..j * fr], &paired.nodes[(j - 1) * fp..j * fp]);
            assert_eq!(&p[..fr], r, "node {j}: the rich part");
            // The partner's own rich features start with the same eight transforms.
            let k = inst.partner(j).unwrap();
            assert_eq!(&p[fr..], &rich.nodes[(k - 1) * fr..(k - 1) * fr + 16], "node {j}");
        }
    }
}
