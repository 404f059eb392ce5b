//! The generators follow shared/data/README.md: they reproduce the public
//! files from their seeds, and the cluster generator's moments match the
//! definition.

mod support;

use problem::data::read_instances;
use problem::{Distribution, Generator, ProblemClass};

#[test]
fn reproduces_every_public_file_from_its_seed() {
    for (class, seed) in support::CLASSES {
        let path = support::data_dir().join(format!("{class}-v.jsonl"));
        let file = read_instances(&path).unwrap().strict().unwrap();
        let generated: Vec<_> = Generator::new(class.parse().unwrap(), seed)
            .prefix(format!("{class}-v"))
            .take(file.len())
            .collect();
        assert_eq!(file.len(), 100);
        for (a, b) in file.iter().zip(&generated) {
            assert_eq!(a, b, "{class}: instance {} differs from the generator", a.name);
        }
    }
}

/// Mean and standard deviation of N(mu, sigma^2) clipped to [0, 1].
fn clipped_normal_moments(mu: f64, sigma: f64) -> (f64, f64) {
    // Numerical integration: simple and transparent for a test.
    let steps = 200_000;
    let (lo, hi) = (mu - 12.0 * sigma, mu + 12.0 * sigma);
    let h = (hi - lo) / steps as f64;
    let (mut m1, mut m2) = (0.0, 0.0);
    for k in 0..steps {
        let x = lo + (k as f64 + 0.5) * h;
        let pdf = (-0.5 * ((x - mu) / sigma).powi(2)).exp() / (sigma * (2.0 * std::f64::consts::PI).sqrt());
        let c = x.clamp(0.0, 1.0);
        m1 += c * pdf * h;
        m2 += c * c * pdf * h;
    }
    (m1, (m2 - m1 * m1).sqrt())
}

#[test]
fn cluster_generator_moments_match_the_definition() {
    let class = ProblemClass::new(50, Distribution::Cluster);
    let instances: Vec<_> = Generator::new(class, 99).take(400).collect();
    let groups = [
        (
            "pickups",
            0.25,
            instances.iter().flat_map(|i| i.pickups().to_vec()).collect::<Vec<_>>(),
        ),
        (
            "deliveries",
            0.75,
            instances
                .iter()
                .flat_map(|i| i.deliveries().to_vec())
                .collect::<Vec<_>>(),
        ),
    ];
    for (what, mu, pts) in groups {
        let (em, es) = clipped_normal_moments(mu, 0.1);
        for axis in 0..2 {
            let xs: Vec<f64> = pts.iter().map(|p| p[axis] as f64).collect();
            let n = xs.len() as f64; // 20000
            let mean = xs.iter().sum::<f64>() / n;
            let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
            // 5 standard errors: se(mean) = sd/sqrt(n) = 7e-4, se(sd) ~ sd/sqrt(2n) = 5e-4
            assert!(
                (mean - em).abs() < 5.0 * es / n.sqrt(),
                "{what} axis {axis}: mean {mean}, expected {em}"
            );
            assert!(
                (sd - es).abs() < 5.0 * es / (2.0 * n).sqrt(),
                "{what} axis {axis}: sd {sd}, expected {es}"
            );
            assert!(xs.iter().all(|x| (0.0..=1.0).contains(x)));
        }
    }
    assert!(instances.iter().all(|i| i.depot() == [0.5, 0.5]));
}
