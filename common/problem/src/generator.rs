//! The two instance generators of `shared/data/README.md`, `cluster` and
//! `uniform`, drawn from NumPy's `default_rng` stream (see [`crate::rng`]) in
//! the README's order, so a (distribution, n, seed) triple names the same
//! instances everywhere, including the public validation files; and this
//! project's `local` (meal delivery: each order delivered near where it was
//! picked up), drawn from the same stream in the order its doc gives.

use crate::instance::{Instance, Route};
use crate::rng::Pcg64;
use std::fmt;
use std::str::FromStr;

/// How customer coordinates are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Distribution {
    /// Depot fixed at (0.5, 0.5); pickups ~ N((0.25, 0.25), 0.1^2 I), deliveries
    /// ~ N((0.75, 0.75), 0.1^2 I), each coordinate clipped to [0, 1]. This is
    /// the CAADRL authors' generator.
    Cluster,
    /// Depot, pickups and deliveries uniform on the unit square.
    Uniform,
    /// Depot and pickups uniform on the unit square; each delivery its
    /// pickup plus an offset ~ N(0, LOCAL_SPREAD^2 I), each coordinate
    /// clipped to [0, 1]: orders taken to customers near the restaurant they
    /// came from, as in meal delivery (the TSPPD library's grubhub set).
    /// Drawn in this order: the depot's x and y, the pickups (n x 2
    /// uniforms), then the offsets (n x 2 normals, row-major).
    Local,
}

/// The standard deviation of a `local` delivery's offset from its pickup,
/// per axis: a median pickup-to-delivery distance of about 0.25 of the
/// square's side after clipping (1.18 sigma, 0.29, before), the grubhub
/// set's median, against 0.52 for two independent uniform points.
pub const LOCAL_SPREAD: f64 = 0.25;

impl Distribution {
    pub const ALL: [Distribution; 3] = [Distribution::Cluster, Distribution::Uniform, Distribution::Local];

    pub fn name(self) -> &'static str {
        match self {
            Distribution::Cluster => "cluster",
            Distribution::Uniform => "uniform",
            Distribution::Local => "local",
        }
    }

    /// How many of the unit square's symmetries, in
    /// [`crate::symmetry::symmetry`]'s order, map this generator's
    /// distribution onto itself: all 8 for `uniform` and `local` (a uniform
    /// square and an isotropic offset); for `cluster`
    /// (pickups around (0.25, 0.25), deliveries around (0.75, 0.75)) only
    /// the identity and the swap of x and y, the others move the clusters.
    pub fn symmetries_kept(self) -> usize {
        match self {
            Distribution::Cluster => 2,
            Distribution::Uniform | Distribution::Local => 8,
        }
    }
}

impl fmt::Display for Distribution {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Distribution {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "cluster" => Ok(Distribution::Cluster),
            "uniform" => Ok(Distribution::Uniform),
            "local" => Ok(Distribution::Local),
            _ => Err(format!(
                "unknown distribution `{s}`: expected `cluster`, `uniform` or `local`"
            )),
        }
    }
}

/// An instance class such as `pdp20-cluster`: `pdpM` has M = 2n customer
/// nodes; a suffix `-open` (`pdp30-uniform-open`) makes every route end at its
/// last delivery, the reward of couriers who do not return.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct ProblemClass {
    /// Number of pickup-delivery pairs n (M / 2).
    pub n_pairs: usize,
    pub distribution: Distribution,
    pub route: Route,
}

impl ProblemClass {
    /// A class of closed tours, the paper's setting.
    pub fn new(n_pairs: usize, distribution: Distribution) -> Self {
        ProblemClass {
            n_pairs,
            distribution,
            route: Route::Closed,
        }
    }

    pub fn with_route(self, route: Route) -> Self {
        ProblemClass { route, ..self }
    }

    /// Number of customer nodes M = 2n.
    pub fn customers(&self) -> usize {
        2 * self.n_pairs
    }
}

impl fmt::Display for ProblemClass {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "pdp{}-{}", self.customers(), self.distribution)?;
        match self.route {
            Route::Closed => Ok(()),
            Route::Open => f.write_str("-open"),
        }
    }
}

impl FromStr for ProblemClass {
    type Err = String;
    /// Parses `pdpM-DIST` or `pdpM-DIST-open` (for example `pdp20-cluster`);
    /// M must be even and >= 2.
    fn from_str(s: &str) -> Result<Self, String> {
        let usage = || {
            format!(
                "`{s}` is not a problem class: expected pdpM-cluster, pdpM-uniform or pdpM-local with M even, \
                 e.g. pdp20-cluster, and -open for routes that end at their last delivery (pdp30-uniform-open)"
            )
        };
        let (s, route) = match s.strip_suffix("-open") {
            Some(closed) => (closed, Route::Open),
            None => (s, Route::Closed),
        };
        let rest = s.strip_prefix("pdp").ok_or_else(usage)?;
        let (m, dist) = rest.split_once('-').ok_or_else(usage)?;
        let m: usize = m.parse().map_err(|_| usage())?;
        if m < 2 || !m.is_multiple_of(2) {
            return Err(format!(
                "`{s}`: pdpM needs an even number M >= 2 of customer nodes (M = 2n)"
            ));
        }
        Ok(ProblemClass::new(m / 2, dist.parse()?).with_route(route))
    }
}

impl TryFrom<String> for ProblemClass {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

impl From<ProblemClass> for String {
    fn from(c: ProblemClass) -> String {
        c.to_string()
    }
}

/// An endless, seeded stream of instances of one class. Instance `k` is named
/// `{prefix}-{k:04}`.
pub struct Generator {
    class: ProblemClass,
    rng: Pcg64,
    prefix: String,
    counter: usize,
}

impl Generator {
    /// The stream of `numpy.random.default_rng(seed)`, as the data README's files.
    pub fn new(class: ProblemClass, seed: u64) -> Self {
        Self::with_rng(class, Pcg64::seed(seed), format!("{class}-{seed}"))
    }

    /// A stream from any generator state, e.g. `Pcg64::seed_entropy(&[run, actor, worker])`.
    pub fn with_rng(class: ProblemClass, rng: Pcg64, prefix: String) -> Self {
        Generator {
            class,
            rng,
            prefix,
            counter: 0,
        }
    }

    /// Names instances `{prefix}-{k:04}` (the public files use `pdp20-cluster-v`).
    pub fn prefix(mut self, prefix: impl Into<String>) -> Self {
        self.prefix = prefix.into();
        self
    }

    pub fn class(&self) -> ProblemClass {
        self.class
    }

    /// Draws the next instance, consuming the stream in the README's order.
    pub fn next_instance(&mut self) -> Instance {
        let n = self.class.n_pairs;
        let rng = &mut self.rng;
        let (depot, pickups, deliveries) = match self.class.distribution {
            Distribution::Cluster => {
                let depot = [0.5, 0.5];
                let pickups = points(n, || clip01(rng.normal(0.25, 0.1)));
                let deliveries = points(n, || clip01(rng.normal(0.75, 0.1)));
                (depot, pickups, deliveries)
            }
            Distribution::Uniform => {
                let depot = [rng.uniform(0.0, 1.0) as f32, rng.uniform(0.0, 1.0) as f32];
                let pickups = points(n, || rng.uniform(0.0, 1.0));
                let deliveries = points(n, || rng.uniform(0.0, 1.0));
                (depot, pickups, deliveries)
            }
            Distribution::Local => {
                let depot = [rng.uniform(0.0, 1.0) as f32, rng.uniform(0.0, 1.0) as f32];
                let pickups = points(n, || rng.uniform(0.0, 1.0));
                let offsets = points(n, || rng.normal(0.0, LOCAL_SPREAD));
                let deliveries = pickups
                    .iter()
                    .zip(&offsets)
                    .map(|(p, o)| [0, 1].map(|a| clip01((p[a] + o[a]) as f64) as f32))
                    .collect();
                (depot, pickups, deliveries)
            }
        };
        let name = format!("{}-{:04}", self.prefix, self.counter);
        self.counter += 1;
        Instance::new(name, depot, &pickups, &deliveries)
            .expect("generated coordinates are finite and paired")
            .with_route(self.class.route)
    }
}

impl Iterator for Generator {
    type Item = Instance;
    fn next(&mut self) -> Option<Instance> {
        Some(self.next_instance())
    }
}

/// [n] points, coordinates drawn row-major (x then y), as NumPy fills (n, 2).
fn points(n: usize, mut draw: impl FnMut() -> f64) -> Vec<[f32; 2]> {
    (0..n).map(|_| [draw() as f32, draw() as f32]).collect()
}

fn clip01(v: f64) -> f64 {
    v.clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_problem_classes() {
        let c: ProblemClass = "pdp20-cluster".parse().unwrap();
        assert_eq!(c, ProblemClass::new(10, Distribution::Cluster));
        assert_eq!(c.to_string(), "pdp20-cluster");
        assert!("pdp21-cluster".parse::<ProblemClass>().unwrap_err().contains("even"));
        assert!("pdp20-gauss".parse::<ProblemClass>().unwrap_err().contains("gauss"));
        assert!("tsp20".parse::<ProblemClass>().is_err());
        let open: ProblemClass = "pdp30-uniform-open".parse().unwrap();
        assert_eq!(
            open,
            ProblemClass::new(15, Distribution::Uniform).with_route(Route::Open)
        );
        assert_eq!(open.to_string(), "pdp30-uniform-open");
        // The same coordinates as the closed class, priced without the way back.
        let a = Generator::new(open, 5).next_instance();
        let b = Generator::new(ProblemClass::new(15, Distribution::Uniform), 5).next_instance();
        assert_eq!((a.coords(), a.route()), (b.coords(), Route::Open));
        assert!("pdp30-uniform-closed".parse::<ProblemClass>().is_err());
    }

    #[test]
    fn same_seed_same_instances() {
        let c = ProblemClass::new(7, Distribution::Uniform);
        let a: Vec<Instance> = Generator::new(c, 3).take(5).collect();
        let b: Vec<Instance> = Generator::new(c, 3).take(5).collect();
        let other: Vec<Instance> = Generator::new(c, 4).take(5).collect();
        assert_eq!(a, b);
        assert_ne!(a[0].coords(), other[0].coords());
        assert_eq!(a[4].name, "pdp14-uniform-3-0004");
    }

    /// The symmetries a class keeps leave the mean pickup and delivery where
    /// the generator puts them; the next one does not.
    #[test]
    fn symmetries_kept_map_the_distribution_onto_itself() {
        use crate::symmetry::symmetry;
        for d in Distribution::ALL {
            let insts: Vec<_> = Generator::new(ProblemClass::new(10, d), 3).take(200).collect();
            let mean = |s: usize, pick: fn(&crate::Instance) -> &[[f32; 2]]| -> [f32; 2] {
                let pts: Vec<[f32; 2]> = insts
                    .iter()
                    .flat_map(|i| pick(i).iter().map(|&p| symmetry(s, p)))
                    .collect();
                let k = pts.len() as f32;
                [
                    pts.iter().map(|p| p[0]).sum::<f32>() / k,
                    pts.iter().map(|p| p[1]).sum::<f32>() / k,
                ]
            };
            let moved = |s: usize| {
                let (p0, d0) = (mean(0, crate::Instance::pickups), mean(0, crate::Instance::deliveries));
                let (ps, ds) = (mean(s, crate::Instance::pickups), mean(s, crate::Instance::deliveries));
                [p0[0] - ps[0], p0[1] - ps[1], d0[0] - ds[0], d0[1] - ds[1]]
                    .iter()
                    .fold(0f32, |m, v| m.max(v.abs()))
            };
            let kept = d.symmetries_kept();
            for s in 0..kept {
                assert!(moved(s) < 0.02, "{d}: symmetry {s} moved the means by {}", moved(s));
            }
            if kept < 8 {
                assert!(moved(kept) > 0.2, "{d}: symmetry {kept} keeps the means");
            }
        }
    }

    fn median(mut v: Vec<f64>) -> f64 {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    }

    /// A `local` delivery lies near its own pickup: the median distance is
    /// near the spread's (about 0.25 after clipping), where a `uniform`
    /// instance's pairs are as far apart as any two random points; every
    /// coordinate stays in the unit square.
    #[test]
    fn local_deliveries_lie_near_their_pickups() {
        let pair_distances = |d: Distribution| -> Vec<f64> {
            Generator::new(ProblemClass::new(10, d), 11)
                .take(100)
                .flat_map(|i| (1..=10).map(move |k| i.dist(k, k + 10)))
                .collect()
        };
        let local = median(pair_distances(Distribution::Local));
        let uniform = median(pair_distances(Distribution::Uniform));
        assert!((0.22..0.28).contains(&local), "local median {local}");
        assert!(uniform > 0.45, "uniform median {uniform}");
        for inst in Generator::new(ProblemClass::new(10, Distribution::Local), 12).take(100) {
            assert!(
                inst.coords().iter().flatten().all(|&c| (0.0..=1.0).contains(&c)),
                "{}",
                inst.name
            );
        }
    }

    #[test]
    fn local_classes_parse_and_print() {
        let c: ProblemClass = "pdp20-local-open".parse().unwrap();
        assert_eq!(c, ProblemClass::new(10, Distribution::Local).with_route(Route::Open));
        assert_eq!(c.to_string(), "pdp20-local-open");
        let err = "pdp20-nearby".parse::<ProblemClass>().unwrap_err();
        assert!(err.contains("`local`"), "{err}");
    }
}
