//! A logged route drawn as a Foxglove 3D scene (`foxglove.SceneUpdate`, the
//! type and schema of Foxglove's SDK), so a
//! user opening a run's MCAP log in Foxglove sees the validation route of
//! each evaluation, step after step, in the 3D panel.
//!
//! The unit square of the instance lies in the z = 0 plane of frame `pdp`:
//! the depot is a black cube, pickups blue spheres, deliveries orange spheres,
//! each pickup–delivery pair a faint grey segment, the tour a green closed
//! line with an arrow on every leg for its direction, and a title above.

pub use foxglove::messages::SceneUpdate;
use foxglove::messages::{
    ArrowPrimitive, Color, CubePrimitive, KeyValuePair, LinePrimitive, Point3, Pose, Quaternion, SceneEntity,
    SpherePrimitive, TextPrimitive, Timestamp, Vector3, line_primitive,
};
use proto::v1;

/// The frame every route entity is drawn in.
pub const FRAME: &str = "pdp";

const DEPOT: Color = rgba(0.1, 0.1, 0.1, 1.0);
const PICKUP: Color = rgba(0.12, 0.39, 0.85, 1.0);
const DELIVERY: Color = rgba(0.93, 0.49, 0.13, 1.0);
const PAIR: Color = rgba(0.5, 0.5, 0.5, 0.35);
const TOUR: Color = rgba(0.1, 0.6, 0.3, 1.0);

const fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

fn at(x: f64, y: f64, z: f64, yaw: f64) -> Pose {
    Pose {
        position: Some(Vector3 { x, y, z }),
        // A rotation by `yaw` about z, which points an arrow's +x along a leg.
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: (yaw / 2.0).sin(),
            w: (yaw / 2.0).cos(),
        }),
    }
}

fn cube(size: f64) -> Vector3 {
    Vector3 {
        x: size,
        y: size,
        z: size,
    }
}

/// The gap of `route` to its reference in percent, when it has one.
pub fn gap_percent(route: &v1::Route) -> Option<f64> {
    (route.reference.is_finite() && route.reference > 0.0)
        .then(|| problem::tour::gap_percent(route.cost, route.reference))
}

/// The scene of `route` as evaluated at learner step `step`, stamped `time_ns`.
/// The entity id is the instance's name, so each evaluation replaces the last.
pub fn route_scene(route: &v1::Route, step: u64, time_ns: u64) -> SceneUpdate {
    let xy = |node: usize| (route.coords[2 * node], route.coords[2 * node + 1]);
    let nodes = route.coords.len() / 2;
    let n = nodes.saturating_sub(1) / 2;
    // Saturates in 2106, where Foxglove's u32 seconds end.
    let stamp = Some(Timestamp::new(
        u32::try_from(time_ns / 1_000_000_000).unwrap_or(u32::MAX),
        (time_ns % 1_000_000_000) as u32,
    ));
    let point = |node: usize| {
        let (x, y) = xy(node);
        Point3 { x, y, z: 0.0 }
    };
    let line = |kind: line_primitive::Type, points: Vec<Point3>, color: Color, thickness: f64| LinePrimitive {
        r#type: kind as i32,
        pose: Some(at(0.0, 0.0, 0.0, 0.0)),
        thickness,
        scale_invariant: true,
        points,
        color: Some(color),
        ..Default::default()
    };

    let spheres = (1..nodes)
        .map(|v| {
            let (x, y) = xy(v);
            SpherePrimitive {
                pose: Some(at(x, y, 0.0, 0.0)),
                size: Some(cube(0.02)),
                color: Some(if v <= n { PICKUP } else { DELIVERY }),
            }
        })
        .collect();
    let (dx, dy) = xy(0);
    let pairs = (1..=n).flat_map(|i| [point(i), point(n + i)]).collect();
    let route_nodes: Vec<usize> = std::iter::once(0)
        .chain(route.tour.iter().map(|&v| v as usize).filter(|&v| v < nodes))
        .collect();
    let legs: Vec<(usize, usize)> = route_nodes
        .iter()
        .zip(route_nodes.iter().skip(1).chain(std::iter::once(&0)))
        .map(|(&a, &b)| (a, b))
        .collect();
    let arrows = legs
        .iter()
        .filter_map(|&(a, b)| {
            let ((ax, ay), (bx, by)) = (xy(a), xy(b));
            let len = (bx - ax).hypot(by - ay);
            // The arrow ends at the leg's middle, so it never hides a node.
            (len > 1e-9).then(|| ArrowPrimitive {
                pose: Some(at(
                    ax + 0.3 * (bx - ax),
                    ay + 0.3 * (by - ay),
                    0.0,
                    (by - ay).atan2(bx - ax),
                )),
                shaft_length: 0.2 * len,
                shaft_diameter: 0.003,
                head_length: 0.015,
                head_diameter: 0.012,
                color: Some(TOUR),
            })
        })
        .collect();
    let gap = gap_percent(route);
    let title = match gap {
        Some(g) => format!("{}  step {step}  cost {:.4}  gap {g:.2} %", route.instance, route.cost),
        None => format!("{}  step {step}  cost {:.4}", route.instance, route.cost),
    };
    let kv = |key: &str, value: String| KeyValuePair { key: key.into(), value };
    let mut metadata = vec![
        kv("step", step.to_string()),
        kv("instance", route.instance.clone()),
        kv("cost", format!("{}", route.cost)),
    ];
    if let Some(g) = gap {
        metadata.push(kv("reference", format!("{}", route.reference)));
        metadata.push(kv("gap_percent", format!("{g}")));
    }
    SceneUpdate {
        deletions: vec![],
        entities: vec![SceneEntity {
            timestamp: stamp,
            frame_id: FRAME.into(),
            id: route.instance.clone(),
            metadata,
            cubes: vec![CubePrimitive {
                pose: Some(at(dx, dy, 0.0, 0.0)),
                size: Some(cube(0.035)),
                color: Some(DEPOT),
            }],
            spheres,
            lines: vec![
                line(line_primitive::Type::LineList, pairs, PAIR, 1.0),
                line(
                    line_primitive::Type::LineLoop,
                    route_nodes.iter().map(|&v| point(v)).collect(),
                    TOUR,
                    2.5,
                ),
            ],
            arrows,
            texts: vec![TextPrimitive {
                pose: Some(at(0.5, 1.08, 0.0, 0.0)),
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: Some(DEPOT),
                text: title,
            }],
            ..Default::default()
        }],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn route() -> v1::Route {
        // n = 2: depot, pickups 1 2, deliveries 3 4.
        v1::Route {
            instance: "tiny".into(),
            coords: vec![0.5, 0.5, 0.1, 0.1, 0.9, 0.1, 0.1, 0.9, 0.9, 0.9],
            tour: vec![1, 3, 2, 4],
            cost: 3.0,
            reference: 2.5,
        }
    }

    #[test]
    fn the_scene_draws_every_node_pair_and_leg() {
        let s = route_scene(&route(), 7, 1_500_000_000);
        let e = &s.entities[0];
        assert_eq!(e.id, "tiny");
        assert_eq!(e.frame_id, FRAME);
        assert_eq!(e.timestamp.unwrap().sec(), 1);
        assert_eq!(e.timestamp.unwrap().nsec(), 500_000_000);
        assert_eq!(e.cubes.len(), 1);
        assert_eq!(e.spheres.len(), 4);
        let colors: Vec<_> = e.spheres.iter().map(|s| s.color.unwrap().b).collect();
        assert_eq!(colors, vec![PICKUP.b, PICKUP.b, DELIVERY.b, DELIVERY.b]);
        let pairs = &e.lines[0];
        assert_eq!(pairs.points.len(), 4);
        assert_eq!((pairs.points[1].x, pairs.points[1].y), (0.1, 0.9));
        let tour = &e.lines[1];
        assert_eq!(tour.r#type, line_primitive::Type::LineLoop as i32);
        let visited: Vec<(f64, f64)> = tour.points.iter().map(|p| (p.x, p.y)).collect();
        assert_eq!(
            visited,
            vec![(0.5, 0.5), (0.1, 0.1), (0.1, 0.9), (0.9, 0.1), (0.9, 0.9)]
        );
        // Five legs, the last one back to the depot; the first points down-left.
        assert_eq!(e.arrows.len(), 5);
        let q = e.arrows[0].pose.unwrap().orientation.unwrap();
        let yaw = 2.0 * q.z.atan2(q.w);
        assert!((yaw - (-0.4f64).atan2(-0.4)).abs() < 1e-12, "{yaw}");
        assert!(e.texts[0].text.contains("gap 20.00 %"), "{}", e.texts[0].text);
        assert!(e.metadata.iter().any(|kv| kv.key == "step" && kv.value == "7"));
    }

    #[test]
    fn a_route_without_reference_has_no_gap() {
        let mut r = route();
        r.reference = f64::NAN;
        assert_eq!(gap_percent(&r), None);
        let s = route_scene(&r, 1, 0);
        assert!(!s.entities[0].texts[0].text.contains("gap"));
    }
}
