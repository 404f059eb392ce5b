//! SVG figures without a plotting dependency: training curves (line charts)
//! and routes (depot, pickups, deliveries, pair links and the directed tour).
//! SVG opens in any browser and is diffable text; `learner replay --plot`
//! and `learner eval --plot` write them.

use std::fmt::Write as _;

const WIDTH: f64 = 720.0;
const HEIGHT: f64 = 440.0;
/// Plot area margins: left, right, top, bottom.
const MARGIN: (f64, f64, f64, f64) = (70.0, 20.0, 40.0, 50.0);
/// A curve keeps at most this many points (evenly strided), so long runs stay small files.
const MAX_POINTS: usize = 2000;

pub const BLUE: &str = "#1f63d9";
pub const ORANGE: &str = "#ec7d21";
pub const GREEN: &str = "#1a994d";
pub const GREY: &str = "#808080";
pub const RED: &str = "#c62828";

/// One curve of a line chart.
pub struct Series<'a> {
    pub name: &'a str,
    pub color: &'a str,
    pub points: Vec<(f64, f64)>,
    /// Draw a dot at every point (for sparse series such as validations).
    pub dots: bool,
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

/// About five round tick values covering [lo, hi].
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let raw = (hi - lo) / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

fn label(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e6).contains(&a) {
        format!("{v:.1e}")
    } else {
        let s = format!("{v:.4}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

fn header(s: &mut String, title: &str) {
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{HEIGHT}" viewBox="0 0 {WIDTH} {HEIGHT}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="24" text-anchor="middle" font-size="15">{}</text>"#,
        WIDTH / 2.0,
        escape(title)
    );
}

/// A line chart of `series` (non-finite points are skipped); `None` when no
/// series has a finite point.
pub fn line_chart(title: &str, x_label: &str, y_label: &str, series: &[Series]) -> Option<String> {
    let finite = |&(x, y): &(f64, f64)| x.is_finite() && y.is_finite();
    let all: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .filter(finite)
        .collect();
    if all.is_empty() {
        return None;
    }
    let bounds = |f: fn(&(f64, f64)) -> f64| {
        let lo = all.iter().map(f).fold(f64::INFINITY, f64::min);
        let hi = all.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
        // A flat series still gets a visible range.
        let pad = if hi > lo {
            0.04 * (hi - lo)
        } else {
            lo.abs().max(1.0) * 0.05
        };
        (lo - pad, hi + pad)
    };
    let (x0, x1) = bounds(|p| p.0);
    let (y0, y1) = bounds(|p| p.1);
    let (ml, mr, mt, mb) = MARGIN;
    let (pw, ph) = (WIDTH - ml - mr, HEIGHT - mt - mb);
    let px = |x: f64| ml + (x - x0) / (x1 - x0) * pw;
    let py = |y: f64| mt + ph - (y - y0) / (y1 - y0) * ph;

    let mut s = String::new();
    header(&mut s, title);
    let _ = writeln!(
        s,
        r#"<rect x="{ml}" y="{mt}" width="{pw}" height="{ph}" fill="none" stroke="black"/>"#
    );
    for t in ticks(x0, x1) {
        let x = px(t);
        let _ = writeln!(
            s,
            r##"<line x1="{x:.1}" y1="{mt}" x2="{x:.1}" y2="{:.1}" stroke="#e6e6e6"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
            mt + ph,
            mt + ph + 16.0,
            label(t)
        );
    }
    for t in ticks(y0, y1) {
        let y = py(t);
        let _ = writeln!(
            s,
            r##"<line x1="{ml}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#e6e6e6"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
            ml + pw,
            ml - 6.0,
            y + 4.0,
            label(t)
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
        ml + pw / 2.0,
        HEIGHT - 12.0,
        escape(x_label)
    );
    let _ = writeln!(
        s,
        r#"<text transform="translate(18 {:.1}) rotate(-90)" text-anchor="middle">{}</text>"#,
        mt + ph / 2.0,
        escape(y_label)
    );
    for (k, sr) in series.iter().enumerate() {
        let pts: Vec<(f64, f64)> = sr.points.iter().copied().filter(finite).collect();
        let stride = pts.len().div_ceil(MAX_POINTS).max(1);
        let path: Vec<String> = pts
            .iter()
            .step_by(stride)
            .map(|&(x, y)| format!("{:.1},{:.1}", px(x), py(y)))
            .collect();
        let _ = writeln!(
            s,
            r#"<polyline fill="none" stroke="{}" stroke-width="1.5" points="{}"/>"#,
            sr.color,
            path.join(" ")
        );
        if sr.dots {
            for &(x, y) in &pts {
                let _ = writeln!(
                    s,
                    r#"<circle cx="{:.1}" cy="{:.1}" r="3" fill="{}"/>"#,
                    px(x),
                    py(y),
                    sr.color
                );
            }
        }
        let ly = mt + 16.0 + 16.0 * k as f64;
        let lx = ml + pw - 170.0;
        let _ = writeln!(
            s,
            r#"<line x1="{lx}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{}" stroke-width="2"/><text x="{:.1}" y="{ly:.1}">{}</text>"#,
            ly - 4.0,
            lx + 20.0,
            ly - 4.0,
            sr.color,
            lx + 26.0,
            escape(sr.name)
        );
    }
    s.push_str("</svg>\n");
    Some(s)
}

/// How [`route`] draws a route beyond its coordinates.
#[derive(Clone, Copy, Debug, Default)]
pub struct RouteStyle<'a> {
    /// The route ends at its last delivery: no leg back to the depot.
    pub open: bool,
    /// [2n + 1] the file's own node labels, written beside the nodes instead
    /// of the node numbers.
    pub labels: Option<&'a [String]>,
}

/// A route: `coords` in node order (depot, pickups 1..=n, deliveries n+1..=2n)
/// inside the unit square, `tour` the 2n customers in visiting order. The
/// depot is a black square, pickups blue dots, deliveries orange dots, each
/// pair linked by a faint dashed line, and the tour green with an arrow on
/// every leg (and back to the depot unless the route is open).
pub fn route(title: &str, coords: &[(f64, f64)], tour: &[usize], style: RouteStyle) -> String {
    let nodes = coords.len();
    let n = nodes.saturating_sub(1) / 2;
    let side = HEIGHT - MARGIN.2 - 20.0;
    let (ox, oy) = ((WIDTH - side) / 2.0, MARGIN.2);
    // The unit square, y up; coordinates outside it still land on the canvas's edge region.
    let at = |v: usize| {
        let (x, y) = coords[v];
        (ox + x * side, oy + (1.0 - y) * side)
    };
    let mut s = String::new();
    header(&mut s, title);
    let _ = writeln!(
        s,
        r##"<defs><marker id="arrow" viewBox="0 0 10 10" refX="5" refY="5" markerWidth="7" markerHeight="7" orient="auto"><path d="M0,0 L10,5 L0,10 z" fill="{GREEN}"/></marker></defs>"##
    );
    let _ = writeln!(
        s,
        r##"<rect x="{ox}" y="{oy}" width="{side}" height="{side}" fill="none" stroke="#cccccc"/>"##
    );
    for i in 1..=n.min(nodes.saturating_sub(n + 1)) {
        let ((ax, ay), (bx, by)) = (at(i), at(n + i));
        let _ = writeln!(
            s,
            r#"<line x1="{ax:.1}" y1="{ay:.1}" x2="{bx:.1}" y2="{by:.1}" stroke="{GREY}" stroke-opacity="0.45" stroke-dasharray="4 3"/>"#
        );
    }
    let visit: Vec<usize> = std::iter::once(0)
        .chain(tour.iter().copied().filter(|&v| v < nodes))
        .chain((!style.open).then_some(0))
        .collect();
    for leg in visit.windows(2) {
        let ((ax, ay), (bx, by)) = (at(leg[0]), at(leg[1]));
        // Each leg is drawn as two halves so the arrowhead sits mid-leg.
        let (mx, my) = ((ax + bx) / 2.0, (ay + by) / 2.0);
        let _ = writeln!(
            s,
            r#"<polyline points="{ax:.1},{ay:.1} {mx:.1},{my:.1} {bx:.1},{by:.1}" fill="none" stroke="{GREEN}" stroke-width="2" marker-mid="url(#arrow)"/>"#
        );
    }
    for v in 1..nodes {
        let (x, y) = at(v);
        let color = if v <= n { BLUE } else { ORANGE };
        let _ = writeln!(s, r#"<circle cx="{x:.1}" cy="{y:.1}" r="5" fill="{color}"/>"#);
        if nodes <= 41 {
            let name = match style.labels {
                Some(l) if l.len() == nodes => escape(&l[v]),
                _ => v.to_string(),
            };
            let _ = writeln!(
                s,
                r#"<text x="{:.1}" y="{:.1}" font-size="10">{name}</text>"#,
                x + 6.0,
                y - 6.0
            );
        }
    }
    if nodes > 0 {
        let (x, y) = at(0);
        let _ = writeln!(
            s,
            r#"<rect x="{:.1}" y="{:.1}" width="12" height="12" fill="black"/>"#,
            x - 6.0,
            y - 6.0
        );
    }
    let ly = HEIGHT - 8.0;
    let _ = writeln!(
        s,
        r#"<rect x="10" y="{:.1}" width="10" height="10" fill="black"/><text x="24" y="{ly:.1}">depot</text><circle cx="75" cy="{:.1}" r="5" fill="{BLUE}"/><text x="84" y="{ly:.1}">pickup</text><circle cx="140" cy="{:.1}" r="5" fill="{ORANGE}"/><text x="149" y="{ly:.1}">delivery</text>"#,
        ly - 9.0,
        ly - 4.0,
        ly - 4.0
    );
    s.push_str("</svg>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_inside_the_range() {
        assert_eq!(ticks(0.0, 10.0), vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        let t = ticks(2.23, 2.61);
        assert!(t.iter().all(|&v| (2.23..=2.61).contains(&v)), "{t:?}");
        assert!(t.len() >= 3, "{t:?}");
        assert_eq!(label(0.1 + 0.2), "0.3");
        assert_eq!(label(2e-5), "2.0e-5");
    }

    #[test]
    fn a_chart_draws_each_series_and_skips_non_finite_points() {
        let a = Series {
            name: "mean <cost>",
            color: BLUE,
            points: vec![(1.0, 3.0), (2.0, f64::NAN), (3.0, 2.0)],
            dots: false,
        };
        let b = Series {
            name: "validation",
            color: GREEN,
            points: vec![(3.0, 2.5)],
            dots: true,
        };
        let svg = line_chart("t", "step", "cost", &[a, b]).unwrap();
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert_eq!(svg.matches("<circle").count(), 1);
        assert!(svg.contains("mean &lt;cost&gt;"));
        assert!(!svg.contains("NaN"));
        let empty = Series {
            name: "e",
            color: RED,
            points: vec![(1.0, f64::INFINITY)],
            dots: false,
        };
        assert!(line_chart("t", "x", "y", &[empty]).is_none());
    }

    #[test]
    fn a_route_draws_every_node_pair_and_leg() {
        let coords = [(0.5, 0.5), (0.1, 0.1), (0.9, 0.1), (0.1, 0.9), (0.9, 0.9)];
        let svg = route("r", &coords, &[1, 3, 2, 4], RouteStyle::default());
        assert_eq!(svg.matches("<circle").count(), 4 + 2, "4 customers + 2 in the legend");
        assert_eq!(svg.matches("stroke-dasharray").count(), 2, "two pairs");
        assert_eq!(svg.matches("marker-mid").count(), 5, "depot, 4 customers, back");
        let labels: Vec<String> = ["+0", "+7", "+9", "-7", "-9"].map(String::from).to_vec();
        let open = RouteStyle {
            open: true,
            labels: Some(&labels),
        };
        let svg_open = route("r", &coords, &[1, 3, 2, 4], open);
        assert_eq!(
            svg_open.matches("marker-mid").count(),
            4,
            "no leg back on an open route"
        );
        assert!(
            svg_open.contains(">-9</text>") && !svg_open.contains(">4</text>"),
            "{svg_open}"
        );
        // The first leg leaves the depot (centre of the square).
        let side = HEIGHT - MARGIN.2 - 20.0;
        let depot = format!("{:.1},{:.1}", (WIDTH - side) / 2.0 + 0.5 * side, MARGIN.2 + 0.5 * side);
        assert!(svg.contains(&format!(r#"<polyline points="{depot} "#)), "{svg}");
    }
}
