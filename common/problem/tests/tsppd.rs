//! The TSPPD library's formats (`.tsp` with every TSPLIB weight layout,
//! `EUC_2D`, the JSON twin) and the cost models they bring (explicit and
//! asymmetric matrices, rounded Euclidean, open routes), through the readers
//! and every solver. Brute force is the oracle for optimality.

use problem::data::{parse_tsppd, read_any};
use problem::rng::Pcg64;
use problem::solver::{ExactSolver, HeuristicSolver, local_search, nearest_neighbour};
use problem::{Costs, Instance, Route, check_tour, tour_cost};
use std::path::Path;
use std::sync::Arc;

mod support;
use support::{brute_force, brute_force_each_start};

/// The issue's example: a meal-delivery instance with travel times, an open
/// route (every leg into -0 costs 0).
const EXAMPLE: &str = "NAME: example-2\nTYPE: TSP\nCOMMENT: size=2\nDIMENSION: 6\nEDGE_WEIGHT_TYPE: EXPLICIT\n\
EDGE_WEIGHT_FORMAT : LOWER_DIAG_ROW\nEDGE_WEIGHT_SECTION\n0\n0 0\n410 0 0\n655 0 530 0\n1210 0 1105 1320 0\n\
880 0 1040 1395 690 0\nNODE_COORD_SECTION\n+0 900 420\n-0 900 420\n+1 640 300\n-1 700 20\n+2 60 930\n-2 650 990\n\
PRECEDENCE_SECTION\n+0 -0\n+1 -1\n+2 -2\nEOF\n";

fn parse(text: &str) -> Result<Instance, String> {
    parse_tsppd(Path::new("x.tsp"), text).map_err(|e| e.to_string())
}

#[test]
fn the_example_reads_as_an_open_route_in_the_files_labels() {
    let inst = parse(EXAMPLE).unwrap();
    assert_eq!((inst.name.as_str(), inst.n_pairs()), ("example-2", 2));
    assert_eq!(inst.route(), Route::Open);
    assert_eq!(inst.labels().unwrap(), ["+0", "+1", "+2", "-1", "-2"]);
    // Row +0 of the file: +1 at 410, -1 at 655, +2 at 1210, -2 at 880.
    assert_eq!(
        [inst.dist(0, 1), inst.dist(0, 3), inst.dist(0, 2), inst.dist(0, 4)],
        [410., 655., 1210., 880.]
    );
    assert_eq!(inst.dist(1, 3), 530.0, "+1 -> -1");
    assert_eq!(inst.dist(4, 0), 0.0, "the route ends at its last delivery");
    let best = ExactSolver::default().solve(&inst).unwrap();
    assert_eq!(best.cost, brute_force(&inst));
    // +0 -> +1 -> -1 -> +2 -> -2 = 410 + 530 + 1320 + 690 is the cheapest order.
    assert_eq!((best.tour.as_slice(), best.cost), ([1, 3, 2, 4].as_slice(), 2950.0));
}

/// A symmetric matrix written in one TSPLIB layout.
fn write_layout(name: &str, w: &[Vec<u32>]) -> String {
    let dim = w.len();
    let rows: Vec<String> = (0..dim)
        .map(|i| {
            let cols: Vec<usize> = match name {
                "FULL_MATRIX" => (0..dim).collect(),
                "UPPER_ROW" => (i + 1..dim).collect(),
                "LOWER_ROW" => (0..i).collect(),
                "UPPER_DIAG_ROW" => (i..dim).collect(),
                _ => (0..=i).collect(),
            };
            cols.iter().map(|&j| w[i][j].to_string()).collect::<Vec<_>>().join(" ")
        })
        .filter(|r| !r.is_empty())
        .collect();
    let labels = ["+0", "-0", "+1", "-1", "+2", "-2", "+3", "-3"];
    format!(
        "NAME: m\nTYPE: TSP\nDIMENSION: {dim}\nEDGE_WEIGHT_TYPE: EXPLICIT\nEDGE_WEIGHT_FORMAT: {name}\nEDGE_WEIGHT_SECTION\n{}\n\
NODE_COORD_SECTION\n{}\nPRECEDENCE_SECTION\n+0 -0\n+1 -1\n+2 -2\n+3 -3\nEOF\n",
        rows.join("\n"),
        (0..dim)
            .map(|k| format!("{} {k} {}", labels[k], 2 * k))
            .collect::<Vec<_>>()
            .join("\n")
    )
}

#[test]
fn every_weight_layout_gives_the_same_instance_and_the_json_twin_too() {
    let mut rng = Pcg64::seed_entropy(&[7]);
    let dim = 8;
    let mut w = vec![vec![0u32; dim]; dim];
    for (i, j) in (0..dim).flat_map(|i| (0..i).map(move |j| (i, j))) {
        let v = 1 + (rng.next_u64() % 999) as u32;
        w[i][j] = v;
        w[j][i] = v;
    }
    let full = parse(&write_layout("FULL_MATRIX", &w)).unwrap();
    assert_eq!(full.route(), Route::Closed, "-0 has real costs here");
    for layout in ["UPPER_ROW", "LOWER_ROW", "UPPER_DIAG_ROW", "LOWER_DIAG_ROW"] {
        let other = parse(&write_layout(layout, &w)).unwrap();
        assert_eq!(other.distance_matrix(), full.distance_matrix(), "{layout}");
    }
    let json = serde_json::json!({
        "name": "m",
        "nodes": ["+0", "-0", "+1", "-1", "+2", "-2", "+3", "-3"],
        "precedence": {"+1": "-1", "+2": "-2", "+3": "-3"},
        "edges": w,
    });
    let twin = parse(&serde_json::to_string_pretty(&json).unwrap()).unwrap();
    assert_eq!(twin.distance_matrix(), full.distance_matrix());
    assert!(!twin.has_coords() && full.has_coords());
    // Closed: the leg into the end (-0) is priced by -0's column.
    assert_eq!(full.dist(2, 0), w[4][1] as f64, "+2 -> -0");
    assert_eq!(full.dist(0, 2), w[0][4] as f64, "+0 -> +2");
    assert_eq!(full.dist(4, 2), w[3][4] as f64, "-1 -> +2");
}

#[test]
fn euc_2d_is_rounded_and_closed_when_the_end_is_the_start() {
    let text = "NAME: random-2-232\nTYPE: TSP\nDIMENSION: 6\nEDGE_WEIGHT_TYPE: EUC_2D\nNODE_COORD_SECTION\n\
+0 224 358\n-0 224 358\n+1 179 754\n-1 738 117\n+2 557 736\n-2 144 640\nPRECEDENCE_SECTION\n+0 -0\n+1 -1\n+2 -2\nEOF\n";
    let inst = parse(text).unwrap();
    assert_eq!((inst.costs(), inst.route()), (&Costs::RoundedEuclidean, Route::Closed));
    assert_eq!(inst.dist(0, 1), (45f64.hypot(396.0) + 0.5).floor()); // 398.5 -> 399 (nint)
    assert_eq!(inst.dist(0, 1), 399.0);
    let best = ExactSolver::default().solve(&inst).unwrap();
    assert_eq!(best.cost, brute_force(&inst));
    assert_eq!(best.cost.fract(), 0.0, "a sum of integers");
    // -0 somewhere else: the legs into the end are priced from there.
    let apart = parse(&text.replace("-0 224 358", "-0 0 0")).unwrap();
    assert_eq!(apart.dist(1, 0), (179f64.hypot(754.0) + 0.5).floor());
    assert_eq!(apart.dist(0, 1), 399.0);
}

fn random_matrix_instance(rng: &mut Pcg64, n: usize, route: Route) -> Instance {
    let m = 2 * n + 1;
    let w: Vec<f64> = (0..m * m)
        .map(|k| {
            if k / m == k % m {
                0.0
            } else {
                (rng.next_u64() % 1000) as f64
            }
        })
        .collect();
    let xy = vec![[0.0f32; 2]; n];
    Instance::new("asym", [0.0; 2], &xy, &xy)
        .unwrap()
        .with_costs(Costs::Matrix(Arc::new(w)))
        .unwrap()
        .with_route(route)
}

#[test]
fn solvers_are_exact_feasible_and_never_worse_on_asymmetric_and_open_instances() {
    let mut rng = Pcg64::seed_entropy(&[33]);
    let dp = ExactSolver::default();
    for n in 1..=5 {
        for route in [Route::Closed, Route::Open] {
            for _ in 0..12 {
                let inst = random_matrix_instance(&mut rng, n, route);
                assert!(!inst.is_symmetric());
                let best = brute_force(&inst);
                let exact = dp.solve(&inst).unwrap();
                check_tour(&inst, &exact.tour).unwrap();
                assert_eq!(exact.cost, best, "n={n} {route:?}");
                let each = dp.solve_each_start(&inst).unwrap();
                for (row, bf) in each.iter().zip(brute_force_each_start(&inst)) {
                    check_tour(&inst, &row.tour).unwrap();
                    assert!(
                        (row.cost - bf).abs() < 1e-9,
                        "n={n} {route:?}: from {} {} vs {bf}",
                        row.tour[0],
                        row.cost
                    );
                }
                let nn = nearest_neighbour(&inst);
                let searched = local_search(&inst, &nn);
                check_tour(&inst, &searched).unwrap();
                assert!(
                    tour_cost(&inst, &searched) <= tour_cost(&inst, &nn),
                    "local search got longer"
                );
                let h = HeuristicSolver::default().solve(&inst);
                check_tour(&inst, &h.tour).unwrap();
                assert_eq!(h.cost, tour_cost(&inst, &h.tour));
                assert!(h.cost >= best);
            }
        }
    }
}

#[test]
fn an_open_route_costs_its_closed_tour_less_the_last_leg() {
    let inst = parse(EXAMPLE).unwrap();
    let closed = inst.clone().with_route(Route::Closed);
    let tour = [2, 1, 4, 3];
    // Closed, the legs into node 0 are the file's column -0: zeros here.
    assert_eq!(tour_cost(&closed, &tour), tour_cost(&inst, &tour));
    let euclid = Instance::new("e", [0.0, 0.0], &[[3.0, 4.0]], &[[6.0, 8.0]]).unwrap();
    assert_eq!(tour_cost(&euclid, &[1, 2]), 20.0);
    assert_eq!(tour_cost(&euclid.with_route(Route::Open), &[1, 2]), 10.0);
}

#[test]
fn malformed_files_are_refused_naming_line_and_field() {
    let cases: [(String, &str); 12] = [
        (
            EXAMPLE.replace("EDGE_WEIGHT_FORMAT : LOWER_DIAG_ROW", "EDGE_WEIGHT_FORMAT : FUNCTION"),
            "x.tsp:6: field `EDGE_WEIGHT_FORMAT`: `FUNCTION` is not supported",
        ),
        (
            EXAMPLE.replace("PRECEDENCE_SECTION\n", "TOUR_SECTION\n"),
            "field `TOUR_SECTION`: unknown section",
        ),
        (
            EXAMPLE.replace("655 0 530 0\n", "655 0 530\n"),
            "x.tsp:11: field `EDGE_WEIGHT_SECTION`: row 4 has 3 weights",
        ),
        (
            EXAMPLE.replace("DIMENSION: 6", "DIMENSION: 8"),
            "x.tsp:4: field `DIMENSION`: says 8 nodes but the file lists 6",
        ),
        (
            EXAMPLE.replace("+2 60 930", "2 60 930"),
            "x.tsp:19: field `NODE_COORD_SECTION`: `2` is not a node label",
        ),
        (
            EXAMPLE.replace("-2 650 990", "-3 650 990").replace("+2 -2\n", ""),
            "field `NODE_COORD_SECTION`: node `+2` has no `-2`",
        ),
        (
            EXAMPLE.replace("+2 -2\n", "+2 -2\n+3 -3\n"),
            "x.tsp:25: field `PRECEDENCE_SECTION`: node `+3` is not in NODE_COORD_SECTION",
        ),
        (EXAMPLE.replace("+2 -2\n", "+2 -1\n"), "this reader takes pairs `+i -i`"),
        (
            EXAMPLE.replace("410 0 0", "-410 0 0"),
            "x.tsp:10: field `EDGE_WEIGHT_SECTION`: weight `-410` is not a finite, non-negative cost",
        ),
        (EXAMPLE.replace("410 0 0", "4x0 0 0"), "`4x0` is not a number"),
        (
            EXAMPLE.replace("-1 700 20", "+1 700 20"),
            "x.tsp:18: field `NODE_COORD_SECTION`: node `+1` is listed twice (first on line 17)",
        ),
        (
            EXAMPLE.replace("PRECEDENCE_SECTION\n+0 -0\n+1 -1\n+2 -2\n", ""),
            "field `PRECEDENCE_SECTION`: missing",
        ),
    ];
    for (text, want) in &cases {
        let got = parse(text).unwrap_err();
        assert!(got.contains(want), "wanted `{want}`, got `{got}`");
    }
    let twin = r#"{"name": "j", "nodes": ["+0", "-0", "+1", "-1"],
 "edges": [[0, 0, 1, 2], [0, 0, 0, 0], [1, 0, 0, 3]]}"#;
    let got = parse(twin).unwrap_err();
    assert!(got.contains("x.tsp:2: field `edges`: 3 rows for 4 nodes"), "{got}");
    let twin = r#"{"nodes": ["+0", "-0", "+1", "+1"], "edges": []}"#;
    assert!(
        parse(twin)
            .unwrap_err()
            .contains("field `nodes[3]`: \"+1\" is listed twice")
    );
    let twin = r#"{"nodes": ["+0", "-0", "+1", "-1"], "edges": [[0,0,1,2],[0,0,0,0],[1,0,0,"a"],[2,0,3,0]]}"#;
    assert!(parse(twin).unwrap_err().contains("field `edges[2][3]`"));
    let broken = "{\"name\": \"j\",\n \"nodes\": [\"+0\", \"-0\",\n \"+1\" \"-1\"]}";
    let got = parse(broken).unwrap_err();
    assert!(got.starts_with("x.tsp:3: ") && got.contains("not valid JSON"), "{got}");
}

#[test]
fn read_any_picks_the_format_by_content() {
    let dir = tempfile::tempdir().unwrap();
    let tsp = dir.path().join("a.txt");
    std::fs::write(&tsp, EXAMPLE).unwrap();
    let d = read_any(&tsp).unwrap();
    assert_eq!(d.items[0].route(), Route::Open);
    let twin = dir.path().join("b.json");
    std::fs::write(
        &twin,
        r#"{"name": "b", "nodes": ["+0", "-0", "+1", "-1"], "precedence": {"+1": "-1"},
            "edges": [[0, 0, 1, 2], [0, 0, 0, 0], [1, 0, 0, 3], [2, 0, 3, 0]]}"#,
    )
    .unwrap();
    let b = &read_any(&twin).unwrap().items[0];
    assert_eq!((b.name.as_str(), b.route(), b.dist(1, 2)), ("b", Route::Open, 3.0));
    let lines = dir.path().join("c.jsonl");
    std::fs::write(
        &lines,
        "{\"name\": \"c\", \"depot\": [0, 0], \"pickups\": [[1, 0]], \"deliveries\": [[1, 1]], \"route\": \"open\"}\n",
    )
    .unwrap();
    let c = &read_any(&lines).unwrap().items[0];
    assert_eq!((c.route(), tour_cost(c, &[1, 2])), (Route::Open, 2.0));
}
