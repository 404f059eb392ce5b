//! The exact DP against brute force and the shared optima; the heuristic's
//! feasibility and its bound by the nearest-neighbour tour on every shared file.

mod support;
use support::{brute_force, brute_force_each_start};

use problem::solver::{ExactSolver, HeuristicSolver, local_search, nearest_neighbour};
use problem::{Distribution, Generator, ProblemClass, check_tour, tour_cost};

#[test]
fn dp_equals_brute_force_for_small_n() {
    let dp = ExactSolver::default();
    for n in 1..=4 {
        for dist in Distribution::ALL {
            for inst in Generator::new(ProblemClass::new(n, dist), 1000 + n as u64).take(25) {
                let sol = dp.solve(&inst).unwrap();
                check_tour(&inst, &sol.tour).unwrap();
                let bf = brute_force(&inst);
                assert!(
                    (sol.cost - bf).abs() < 1e-12,
                    "{}: dp {} brute force {bf}",
                    inst.name,
                    sol.cost
                );
            }
        }
    }
}

#[test]
fn dp_each_start_equals_brute_force_from_every_pickup() {
    let dp = ExactSolver::default();
    for n in 1..=4 {
        for dist in Distribution::ALL {
            for inst in Generator::new(ProblemClass::new(n, dist), 2000 + n as u64).take(25) {
                let rows = dp.solve_each_start(&inst).unwrap();
                let bf = brute_force_each_start(&inst);
                assert_eq!(rows.len(), n);
                for (i, (row, best)) in rows.iter().zip(&bf).enumerate() {
                    check_tour(&inst, &row.tour).unwrap();
                    assert_eq!(row.tour[0], i + 1, "{}: row {i} starts elsewhere", inst.name);
                    assert_eq!(row.cost, tour_cost(&inst, &row.tour));
                    assert!(
                        (row.cost - best).abs() < 1e-12,
                        "{} from pickup {}: dp {} brute force {best}",
                        inst.name,
                        i + 1,
                        row.cost
                    );
                }
                let shortest = rows.iter().map(|r| r.cost).fold(f64::INFINITY, f64::min);
                assert!((shortest - dp.solve(&inst).unwrap().cost).abs() < 1e-12);
            }
        }
    }
}

#[test]
fn dp_reproduces_the_shared_optima() {
    let dp = ExactSolver::default();
    for class in ["pdp10-cluster", "pdp10-uniform", "pdp20-cluster", "pdp20-uniform"] {
        let (insts, refs) = support::shared_set(class);
        for (inst, r) in insts.iter().zip(&refs) {
            assert_eq!(inst.name, r.name);
            assert_eq!(r.optimal, Some(true));
            let sol = dp.solve(inst).unwrap();
            assert!(
                (sol.cost - r.cost).abs() < 1e-6,
                "{}: dp {} reference {}",
                inst.name,
                sol.cost,
                r.cost
            );
        }
    }
}

#[test]
fn heuristic_is_feasible_and_never_worse_than_nearest_neighbour_on_every_shared_file() {
    for (class, _) in support::CLASSES {
        let (insts, refs) = support::shared_set(class);
        let mut gap = 0.0;
        for (inst, r) in insts.iter().zip(&refs) {
            // Few rounds keep the test quick; the NN bound holds for any number.
            let sol = HeuristicSolver {
                iterations: Some(20),
                seed: 1,
            }
            .solve(inst);
            check_tour(inst, &sol.tour).unwrap_or_else(|e| panic!("{}: {e}", inst.name));
            assert!((tour_cost(inst, &sol.tour) - sol.cost).abs() < 1e-12);
            let nn = tour_cost(inst, &nearest_neighbour(inst));
            assert!(
                sol.cost <= nn + 1e-12,
                "{}: heuristic {} > nearest neighbour {nn}",
                inst.name,
                sol.cost
            );
            // The references are optimal (pdp10/20) or best known: a heuristic
            // may tie them, but beating an optimum would mean a cost bug.
            if r.optimal == Some(true) {
                assert!(
                    sol.cost >= r.cost - 1e-6,
                    "{}: {} below the optimum {}",
                    inst.name,
                    sol.cost,
                    r.cost
                );
            }
            gap += (sol.cost - r.cost) / r.cost;
        }
        eprintln!("{class}: heuristic mean gap {:.3} %", 100.0 * gap / insts.len() as f64);
    }
}

#[test]
fn local_search_keeps_feasibility_from_random_feasible_starts() {
    // Random feasible starts (a shuffled pickup order, each delivery placed at a
    // random later position) exercise moves the constructions rarely trigger.
    let mut rng = problem::rng::Pcg64::seed(7);
    for n in 1..=30 {
        for inst in Generator::new(ProblemClass::new(n, Distribution::Uniform), n as u64).take(5) {
            let mut tour: Vec<usize> = Vec::new();
            let mut pickups: Vec<usize> = (1..=n).collect();
            for i in (1..n).rev() {
                let j = (rng.next_u64() % (i as u64 + 1)) as usize;
                pickups.swap(i, j);
            }
            for p in pickups {
                let at = (rng.next_u64() % (tour.len() as u64 + 1)) as usize;
                tour.insert(at, p);
                let after = at + 1 + (rng.next_u64() % (tour.len() - at) as u64) as usize;
                tour.insert(after, p + n);
            }
            check_tour(&inst, &tour).unwrap();
            let before = tour_cost(&inst, &tour);
            let improved = local_search(&inst, &tour);
            check_tour(&inst, &improved).unwrap_or_else(|e| panic!("{}: {e}", inst.name));
            assert!(tour_cost(&inst, &improved) <= before + 1e-12);
        }
    }
}

#[test]
fn improve_polishes_a_tour_past_local_search_and_never_lengthens_it() {
    // pdp80's size, from nearest-neighbour tours: local search stops at a
    // local optimum that ruin and recreate can still leave.
    let mut searched = 0.0;
    let mut improved = 0.0;
    for inst in Generator::new(ProblemClass::new(40, Distribution::Uniform), 80).take(4) {
        let start = nearest_neighbour(&inst);
        let local = local_search(&inst, &start);
        let only_local = HeuristicSolver::improve(&inst, &start, 0, 3);
        assert_eq!(only_local.tour, local, "{}: 0 rounds is local search", inst.name);
        let sol = HeuristicSolver::improve(&inst, &start, 60, 3);
        check_tour(&inst, &sol.tour).unwrap_or_else(|e| panic!("{}: {e}", inst.name));
        assert!((tour_cost(&inst, &sol.tour) - sol.cost).abs() < 1e-12);
        assert!(
            sol.cost <= tour_cost(&inst, &local) + 1e-12,
            "{}: longer than local search",
            inst.name
        );
        assert_eq!(
            HeuristicSolver::improve(&inst, &start, 60, 3),
            sol,
            "{}: not deterministic",
            inst.name
        );
        searched += tour_cost(&inst, &local);
        improved += sol.cost;
    }
    assert!(
        improved < searched * 0.995,
        "60 rounds gave {improved}, local search alone {searched} (summed over 4 instances)"
    );
}
