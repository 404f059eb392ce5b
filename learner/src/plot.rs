//! SVG figures drawn with `plotters` (its SVG backend only): training curves
//! (line charts) and routes (depot, pickups, deliveries, pair links and the
//! directed tour). SVG opens in any browser and is diffable text;
//! `learner replay --plot`, `compare --plot` and `eval --plot` write them.

use plotters::coord::Shift;
use plotters::prelude::*;

const SIZE: (u32, u32) = (720, 440);
/// A curve keeps at most this many points (evenly strided), so long runs stay small files.
const MAX_POINTS: usize = 2000;
const FONT: &str = "sans-serif";

pub const BLUE: RGBColor = RGBColor(0x1f, 0x63, 0xd9);
pub const ORANGE: RGBColor = RGBColor(0xec, 0x7d, 0x21);
pub const GREEN: RGBColor = RGBColor(0x1a, 0x99, 0x4d);
pub const GREY: RGBColor = RGBColor(0x80, 0x80, 0x80);
pub const RED: RGBColor = RGBColor(0xc6, 0x28, 0x28);

/// One curve of a line chart.
pub struct Series<'a> {
    pub name: &'a str,
    pub color: RGBColor,
    pub points: Vec<(f64, f64)>,
    /// Draw a dot at every point (for sparse series such as validations).
    pub dots: bool,
}

type Drawn = Result<(), Box<dyn std::error::Error>>;

/// Draws on an SVG canvas kept in a string. Drawing into memory fails only
/// on a bug; the figure then says so instead of the program stopping.
fn svg(draw: impl FnOnce(&DrawingArea<SVGBackend, Shift>) -> Drawn) -> String {
    let mut out = String::new();
    let result = {
        let root = SVGBackend::with_string(&mut out, SIZE).into_drawing_area();
        root.fill(&WHITE)
            .map_err(Into::into)
            .and_then(|()| draw(&root))
            .and_then(|()| root.present().map_err(Into::into))
    };
    match result {
        Ok(()) => out,
        Err(e) => format!(
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{}" height="{}"><text x="10" y="20">plotting failed: {}</text></svg>"#,
            SIZE.0,
            SIZE.1,
            e.to_string().replace('&', "&amp;").replace('<', "&lt;")
        ),
    }
}

/// The range of `values` with a margin; a flat series still gets a visible one.
fn padded(values: impl Iterator<Item = f64> + Clone) -> std::ops::Range<f64> {
    let lo = values.clone().fold(f64::INFINITY, f64::min);
    let hi = values.fold(f64::NEG_INFINITY, f64::max);
    let pad = if hi > lo {
        0.04 * (hi - lo)
    } else {
        lo.abs().max(1.0) * 0.05
    };
    lo - pad..hi + pad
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
    let xs = padded(all.iter().map(|p| p.0));
    let ys = padded(all.iter().map(|p| p.1));
    Some(svg(|root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, (FONT, 16))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(64)
            .build_cartesian_2d(xs, ys)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .light_line_style(RGBColor(0xf0, 0xf0, 0xf0))
            .draw()?;
        for s in series {
            let points: Vec<(f64, f64)> = s.points.iter().copied().filter(finite).collect();
            let stride = points.len().div_ceil(MAX_POINTS).max(1);
            let color = s.color;
            chart
                .draw_series(LineSeries::new(
                    points.iter().copied().step_by(stride),
                    color.stroke_width(2),
                ))?
                .label(s.name)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
            if s.dots {
                chart.draw_series(points.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(GREY)
            .label_font((FONT, 12))
            .draw()?;
        Ok(())
    }))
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

/// A route: `coords` in node order (depot, pickups 1..=n, deliveries n+1..=2n),
/// `tour` the 2n customers in visiting order. The depot is a black square,
/// pickups blue dots, deliveries orange dots, each pair linked by a faint
/// dashed line, and the tour green with an arrowhead in the middle of every
/// leg (and back to the depot unless the route is open).
pub fn route(title: &str, coords: &[(f64, f64)], tour: &[usize], style: RouteStyle) -> String {
    let nodes = coords.len();
    let n = nodes.saturating_sub(1) / 2;
    // The unit square, or more where nodes lie outside it, with equal axes.
    let lo = coords.iter().flat_map(|&(x, y)| [x, y]).fold(0.0, f64::min);
    let hi = coords.iter().flat_map(|&(x, y)| [x, y]).fold(1.0, f64::max);
    let span = hi - lo;
    let range = lo - 0.03 * span..hi + 0.03 * span;
    let visit: Vec<usize> = std::iter::once(0)
        .chain(tour.iter().copied().filter(|&v| v < nodes))
        .chain((!style.open).then_some(0))
        .collect();
    svg(|root| {
        // A square plot area: the canvas is wider than tall.
        let area = root.titled(title, (FONT, 16))?;
        let side = SIZE.1 as i32 - 70;
        let left = (SIZE.0 as i32 - side) / 2;
        let mut chart = ChartBuilder::on(&area)
            .margin_top(10)
            .margin_bottom(30)
            .margin_left(left)
            .margin_right(left)
            .build_cartesian_2d(range.clone(), range)?;
        // The unit square the generators draw in, faintly.
        let square = RGBColor(0xcc, 0xcc, 0xcc).stroke_width(1);
        chart.draw_series(std::iter::once(Rectangle::new([(0.0, 0.0), (1.0, 1.0)], square)))?;
        let pair = GREY.mix(0.5).stroke_width(1);
        for i in 1..=n.min(nodes.saturating_sub(n + 1)) {
            chart.draw_series(DashedLineSeries::new([coords[i], coords[n + i]], 4, 3, pair))?;
        }
        let head = 0.025 * span;
        for leg in visit.windows(2) {
            let ((ax, ay), (bx, by)) = (coords[leg[0]], coords[leg[1]]);
            chart.draw_series(LineSeries::new([(ax, ay), (bx, by)], GREEN.stroke_width(2)))?;
            let len = (bx - ax).hypot(by - ay);
            if len > 1e-9 {
                // An arrowhead at the leg's middle, pointing along it.
                let (dx, dy) = ((bx - ax) / len, (by - ay) / len);
                let (mx, my) = ((ax + bx) / 2.0, (ay + by) / 2.0);
                let tip = (mx + dx * head / 2.0, my + dy * head / 2.0);
                let back = |side: f64| (mx - dx * head / 2.0 - dy * side, my - dy * head / 2.0 + dx * side);
                let arrow = vec![tip, back(0.35 * head), back(-0.35 * head)];
                chart.draw_series(std::iter::once(Polygon::new(arrow, GREEN.filled())))?;
            }
        }
        let label = |v: usize| match style.labels {
            Some(l) if l.len() == nodes => l[v].clone(),
            _ => v.to_string(),
        };
        // Labels only where they stay readable.
        let labelled = nodes <= 41;
        for (v, &at) in coords.iter().enumerate().skip(1) {
            let color = if v <= n { BLUE } else { ORANGE };
            let text = if labelled { label(v) } else { String::new() };
            chart.draw_series(std::iter::once(
                EmptyElement::at(at) + Circle::new((0, 0), 5, color.filled()) + Text::new(text, (6, -14), (FONT, 10)),
            ))?;
        }
        if nodes > 0 {
            chart.draw_series(std::iter::once(
                EmptyElement::at(coords[0]) + Rectangle::new([(-6, -6), (6, 6)], BLACK.filled()),
            ))?;
        }
        // The legend, in the canvas's bottom-left corner.
        let y = SIZE.1 as i32 - 14;
        let font = (FONT, 12).into_font();
        root.draw(&(EmptyElement::at((10, y)) + Rectangle::new([(0, -5), (10, 5)], BLACK.filled())))?;
        root.draw(&Text::new("depot", (24, y - 6), font.clone()))?;
        root.draw(&Circle::new((80, y), 5, BLUE.filled()))?;
        root.draw(&Text::new("pickup", (89, y - 6), font.clone()))?;
        root.draw(&Circle::new((150, y), 5, ORANGE.filled()))?;
        root.draw(&Text::new("delivery", (159, y - 6), font))?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The SVG elements of a kind whose attributes mention `needle`.
    fn count(svg: &str, element: &str, needle: &str) -> usize {
        svg.split('<')
            .filter(|e| e.starts_with(element) && e.contains(needle))
            .count()
    }

    /// The contents of every `<text>` element, trimmed.
    fn texts(svg: &str) -> Vec<String> {
        svg.split("<text")
            .skip(1)
            .filter_map(|t| Some(t.split_once('>')?.1.split("</text>").next()?.trim().to_string()))
            .collect()
    }

    fn hex(c: RGBColor) -> String {
        format!("#{:02X}{:02X}{:02X}", c.0, c.1, c.2)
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
            points: vec![(3.0, 2.5), (4.0, 2.4)],
            dots: true,
        };
        let svg = line_chart("t", "step", "cost", &[a, b]).unwrap();
        // Each series: its curve and its legend line; the dots only for `dots`.
        assert_eq!(count(&svg, "polyline", &hex(BLUE)), 2, "{svg}");
        assert_eq!(count(&svg, "polyline", &hex(GREEN)), 2, "{svg}");
        assert_eq!(count(&svg, "circle", &hex(GREEN)), 2, "{svg}");
        assert_eq!(count(&svg, "circle", &hex(BLUE)), 0, "{svg}");
        let t = texts(&svg);
        assert!(t.contains(&"mean &lt;cost&gt;".to_string()), "{t:?}");
        assert!(
            t.contains(&"step".to_string()) && t.contains(&"cost".to_string()),
            "axis titles: {t:?}"
        );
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
    fn a_long_curve_is_thinned_to_at_most_max_points() {
        let s = Series {
            name: "loss",
            color: RED,
            points: (0..10 * MAX_POINTS).map(|i| (i as f64, (i as f64).sin())).collect(),
            dots: false,
        };
        let svg = line_chart("t", "x", "y", &[s]).unwrap();
        let curve = svg
            .split('<')
            .filter(|e| e.starts_with("polyline") && e.contains(&hex(RED)))
            .map(|e| e.split("points=\"").nth(1).unwrap().split('"').next().unwrap())
            .max_by_key(|p| p.len())
            .unwrap();
        let n = curve.split_whitespace().count();
        assert!(n > MAX_POINTS / 2 && n <= MAX_POINTS, "{n} points");
    }

    #[test]
    fn a_route_draws_every_node_pair_and_leg() {
        let coords = [(0.5, 0.5), (0.1, 0.1), (0.9, 0.1), (0.1, 0.9), (0.9, 0.9)];
        let svg = route("r", &coords, &[1, 3, 2, 4], RouteStyle::default());
        // Four customers and two legend dots; one arrowhead per leg: depot,
        // 4 customers, back.
        assert_eq!(count(&svg, "circle", &hex(BLUE)), 2 + 1, "{svg}");
        assert_eq!(count(&svg, "circle", &hex(ORANGE)), 2 + 1, "{svg}");
        assert_eq!(count(&svg, "polygon", &hex(GREEN)), 5, "{svg}");
        assert_eq!(count(&svg, "polyline", &hex(GREEN)), 5, "{svg}");
        // Two pairs, each a dashed line of several grey pieces.
        assert!(count(&svg, "polyline", &hex(GREY)) >= 2 * 2, "{svg}");
        let t = texts(&svg);
        assert!(
            t.contains(&"3".to_string()) && t.contains(&"depot".to_string()),
            "{t:?}"
        );
        let labels: Vec<String> = ["+0", "+7", "+9", "-7", "-9"].map(String::from).to_vec();
        let open = RouteStyle {
            open: true,
            labels: Some(&labels),
        };
        let svg_open = route("r", &coords, &[1, 3, 2, 4], open);
        assert_eq!(
            count(&svg_open, "polygon", &hex(GREEN)),
            4,
            "no leg back on an open route"
        );
        let t = texts(&svg_open);
        assert!(t.contains(&"-9".to_string()) && !t.contains(&"4".to_string()), "{t:?}");
    }
}
