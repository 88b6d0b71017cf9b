//! The HTML report parses, is self-contained and has all six figures with data in them.

use crate::common;

use std::path::PathBuf;
use std::process::Command;

/// The `rims-cli` binary of this build.
fn cli() -> PathBuf {
    common::bin("rims-cli")
}

/// The text inside an element, trimmed.
fn text_of(n: roxmltree::Node) -> String {
    n.descendants()
        .filter(|d| d.is_text())
        .filter_map(|d| d.text())
        .collect::<String>()
        .trim()
        .to_string()
}

/// Number of plotted points in an SVG subtree: polyline vertices, circles and rectangles
/// other than the background and the legend box.
fn plotted_points(node: roxmltree::Node) -> usize {
    node.descendants()
        .map(|n| match n.tag_name().name() {
            "polyline" => n
                .attribute("points")
                .map_or(0, |p| p.split_whitespace().count()),
            "circle" => 1,
            _ => 0,
        })
        .sum()
}

#[test]
fn report_has_every_figure_with_data() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("demo");
    let out = Command::new(cli())
        .args(["demo", "--out", out_dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let html = std::fs::read_to_string(out_dir.join("report.html")).unwrap();
    // Self-contained: no scripts, no external resources.
    assert!(!html.contains("<script"), "scripts in the report");
    assert!(!html.contains("src=\""), "external resource in the report");
    assert!(
        !html.contains("href=\"http"),
        "link to the network in the report"
    );
    let text = html.trim_start_matches("<!DOCTYPE html>");
    let doc = roxmltree::Document::parse(text).expect("the report is well-formed");
    let figures: Vec<_> = doc
        .descendants()
        .filter(|n| n.tag_name().name() == "figure")
        .collect();
    assert_eq!(figures.len(), 6, "six figures");
    let titles = [
        "Trajectories",
        "control points",
        "Heading",
        "filter",
        "ZUPT",
        "Rotation rate",
    ];
    for (k, fig) in figures.iter().enumerate() {
        assert_eq!(fig.attribute("id"), Some(format!("fig-{}", k + 1).as_str()));
        let heading: String = fig
            .descendants()
            .find(|n| n.tag_name().name() == "h2")
            .map(text_of)
            .unwrap_or_default();
        assert!(heading.contains(titles[k]), "figure {}: {heading}", k + 1);
        let svg = fig
            .descendants()
            .find(|n| n.tag_name().name() == "svg")
            .unwrap_or_else(|| panic!("figure {} has no svg", k + 1));
        let points = plotted_points(svg);
        assert!(
            points > 20,
            "figure {} has only {points} plotted points",
            k + 1
        );
        let labels: Vec<String> = svg
            .descendants()
            .filter(|n| n.tag_name().name() == "text")
            .map(text_of)
            .collect();
        // Axis labels carry units in parentheses; a legend names the curves.
        assert!(
            labels
                .iter()
                .filter(|l| l.contains('(') && l.contains(')'))
                .count()
                >= 2,
            "figure {}: axis labels {labels:?}",
            k + 1
        );
        assert!(
            !fig.descendants()
                .any(|n| n.attribute("class") == Some("missing")),
            "figure {} says data is missing",
            k + 1
        );
        if k == 0 {
            for m in ["zupt", "rims_single", "rims_pair", "encoder", "fused"] {
                assert!(
                    labels.iter().any(|l| l == m),
                    "legend lacks {m}: {labels:?}"
                );
            }
            assert!(
                labels.iter().any(|l| l.starts_with("CP")),
                "no control points"
            );
        }
    }
}
