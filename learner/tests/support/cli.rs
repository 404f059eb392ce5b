//! Running the `learner` binary as a user does, and reading what it said.

use std::path::Path;
use std::process::{Command, Output};

pub fn learner(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(args)
        .output()
        .expect("learner runs")
}

/// Its stdout and stderr together.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

pub fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// The legs of a route figure (`--plot`): one arrowhead, an SVG polygon, each.
pub fn arrowheads(svg: &str) -> usize {
    svg.matches("<polygon").count()
}

/// The contents of a figure's `<text>` elements, trimmed.
pub fn svg_texts(svg: &str) -> Vec<String> {
    svg.split("<text")
        .skip(1)
        .filter_map(|t| Some(t.split_once('>')?.1.split("</text>").next()?.trim().to_string()))
        .collect()
}
