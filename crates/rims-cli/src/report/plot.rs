//! Figures as data ([`Figure`], [`Panel`], [`Series`]) and their rendering to SVG with
//! plotters' SVG backend.
//!
//! Every method keeps one colour across all figures ([`method_color`]); lines are at least
//! 2 px wide and fonts 14 px or more so the figures read on a laptop screen and in print.

use anyhow::{anyhow, Result};
use plotters::coord::ranged1d::{AsRangedCoord, Ranged, ValueFormatter};
use plotters::prelude::*;

/// How a series is drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Style {
    /// A solid line.
    Line,
    /// A dashed line (fits, references).
    Dashed,
    /// A line with markers at each point.
    LinePoints,
}

/// One named curve.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend entry (none when empty).
    pub name: String,
    /// Colour.
    pub color: RGBColor,
    /// How to draw it.
    pub style: Style,
    /// `(x, y)` in axis units; non-finite points are dropped.
    pub points: Vec<(f64, f64)>,
}

/// A labelled marker (e.g. a control point).
#[derive(Clone, Debug, PartialEq)]
pub struct Annotation {
    /// Position, axis units.
    pub at: (f64, f64),
    /// Label drawn beside the marker.
    pub text: String,
}

/// One set of axes.
#[derive(Clone, Debug, PartialEq)]
pub struct Panel {
    /// Title above the axes.
    pub title: String,
    /// x-axis label, with unit.
    pub x_label: String,
    /// y-axis label, with unit.
    pub y_label: String,
    /// Logarithmic x axis.
    pub x_log: bool,
    /// Logarithmic y axis.
    pub y_log: bool,
    /// Same scale on both axes (maps).
    pub equal_aspect: bool,
    /// Curves.
    pub series: Vec<Series>,
    /// Labelled markers, drawn in black.
    pub annotations: Vec<Annotation>,
    /// Shaded x intervals (e.g. stops), with their legend name.
    pub spans: Vec<(f64, f64)>,
    /// Legend entry for the spans.
    pub span_label: String,
    /// Legend name of the annotations (e.g. "surveyed control points").
    pub annotation_label: String,
    /// Room kept free for the legend above the data, as a fraction of the y span.
    pub legend_room_y: f64,
    /// Room kept free for the legend right of the data, as a fraction of the x span.
    pub legend_room_x: f64,
}

impl Panel {
    /// An empty panel with the given title and axis labels.
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            x_log: false,
            y_log: false,
            equal_aspect: false,
            series: Vec::new(),
            annotations: Vec::new(),
            spans: Vec::new(),
            span_label: String::new(),
            annotation_label: String::new(),
            legend_room_y: 0.25,
            legend_room_x: 0.0,
        }
    }

    /// Number of finite data points over all series and annotations.
    pub fn data_points(&self) -> usize {
        self.series
            .iter()
            .map(|s| s.points.iter().filter(|p| finite(**p)).count())
            .sum::<usize>()
            + self.annotations.len()
    }
}

/// A figure: one or more panels side by side (or stacked when `stacked`).
#[derive(Clone, Debug, PartialEq)]
pub struct Figure {
    /// Anchor id (`fig-1` …).
    pub id: String,
    /// Heading.
    pub title: String,
    /// Caption under the figure.
    pub caption: String,
    /// Panels.
    pub panels: Vec<Panel>,
    /// Stack panels vertically instead of side by side.
    pub stacked: bool,
}

/// The colour of a method (or other named curve) used in every figure.
pub fn method_color(name: &str) -> RGBColor {
    match name {
        "zupt" => RGBColor(230, 130, 0),
        "rims_single" => RGBColor(0, 114, 178),
        "rims_pair" => RGBColor(213, 0, 50),
        "encoder" => RGBColor(0, 150, 90),
        "fused" => RGBColor(120, 60, 160),
        _ => RGBColor(60, 60, 60),
    }
}

/// Extra colours for non-method curves, colour-blind friendly (Okabe–Ito).
pub const PALETTE: [RGBColor; 6] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(86, 180, 233),
    RGBColor(0, 0, 0),
];

const PANEL_W: u32 = 560;
const PANEL_H: u32 = 400;
const FONT: &str = "sans-serif";

fn finite(p: (f64, f64)) -> bool {
    p.0.is_finite() && p.1.is_finite()
}

/// A tick label: plain decimals without trailing zeros for ordinary magnitudes, scientific
/// notation (`1e-5`, `2.5e4`) for very small or large ones.
pub fn tick(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        let s = format!("{v:.1e}");
        return s.replace(".0e", "e");
    }
    let digits = if a >= 100.0 {
        0
    } else {
        (3.0 - a.log10().floor()).clamp(0.0, 6.0) as usize
    };
    let s = format!("{v:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Render a figure to an SVG document.
pub fn render_svg(fig: &Figure) -> Result<String> {
    let n = fig.panels.len().max(1) as u32;
    let size = if fig.stacked {
        (PANEL_W * 2, PANEL_H * n)
    } else if n == 1 {
        (PANEL_W * 2, (PANEL_H as f64 * 1.5) as u32)
    } else {
        (PANEL_W * n, PANEL_H)
    };
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("plot: {e}"))?;
        let areas = if fig.stacked {
            root.split_evenly((n as usize, 1))
        } else {
            root.split_evenly((1, n as usize))
        };
        for (area, panel) in areas.iter().zip(&fig.panels) {
            draw_panel(area, panel).map_err(|e| anyhow!("plot {}: {e}", fig.id))?;
        }
        root.present().map_err(|e| anyhow!("plot: {e}"))?;
    }
    Ok(svg)
}

type Area<'a> = DrawingArea<SVGBackend<'a>, plotters::coord::Shift>;

fn bounds(panel: &Panel) -> ((f64, f64), (f64, f64)) {
    let mut xs = (f64::INFINITY, f64::NEG_INFINITY);
    let mut ys = (f64::INFINITY, f64::NEG_INFINITY);
    let mut add = |(x, y): (f64, f64)| {
        if !finite((x, y)) || (panel.x_log && x <= 0.0) || (panel.y_log && y <= 0.0) {
            return;
        }
        xs = (xs.0.min(x), xs.1.max(x));
        ys = (ys.0.min(y), ys.1.max(y));
    };
    for s in &panel.series {
        for p in &s.points {
            add(*p);
        }
    }
    for a in &panel.annotations {
        add(a.at);
    }
    let fix = |r: (f64, f64), log: bool, room: f64| -> (f64, f64) {
        if !r.0.is_finite() {
            return if log { (1.0, 10.0) } else { (0.0, 1.0) };
        }
        if log {
            let (lo, hi) = (r.0.ln(), r.1.ln().max(r.0.ln() + 1e-3));
            let pad = 0.05 * (hi - lo);
            return ((lo - pad).exp(), (hi + pad + room * (hi - lo)).exp());
        }
        let span = (r.1 - r.0).max(1e-9 * r.0.abs().max(1.0));
        let pad = 0.05 * span;
        (r.0 - pad, r.1 + pad + room * span)
    };
    // Each legend entry takes about 7 % of a panel's height.
    let entries = panel.series.iter().filter(|s| !s.name.is_empty()).count()
        + usize::from(!panel.span_label.is_empty())
        + usize::from(!panel.annotation_label.is_empty());
    let room_y = if panel.legend_room_y > 0.0 {
        panel.legend_room_y.max(0.13 * entries as f64)
    } else {
        0.0
    };
    (
        fix(xs, panel.x_log, panel.legend_room_x),
        fix(ys, panel.y_log, room_y),
    )
}

/// Widen the smaller extent so one metre is as long on both axes.
fn equalize(x: (f64, f64), y: (f64, f64), px_w: f64, px_h: f64) -> ((f64, f64), (f64, f64)) {
    let (sx, sy) = ((x.1 - x.0) / px_w, (y.1 - y.0) / px_h);
    if sx > sy {
        let half = 0.5 * sx * px_h;
        let c = 0.5 * (y.0 + y.1);
        (x, (c - half, c + half))
    } else {
        let half = 0.5 * sy * px_w;
        let c = 0.5 * (x.0 + x.1);
        ((c - half, c + half), y)
    }
}

const X_LABEL_AREA: u32 = 50;
const Y_LABEL_AREA: u32 = 80;
const MARGIN: u32 = 14;
const CAPTION: u32 = 30;

fn draw_panel(area: &Area, panel: &Panel) -> Result<()> {
    let ((x0, x1), (y0, y1)) = bounds(panel);
    let ((x0, x1), (y0, y1)) = if panel.equal_aspect {
        let (w, h) = area.dim_in_pixel();
        let pw = w.saturating_sub(Y_LABEL_AREA + 2 * MARGIN).max(10) as f64;
        let ph = h
            .saturating_sub(X_LABEL_AREA + 2 * MARGIN + CAPTION)
            .max(10) as f64;
        equalize((x0, x1), (y0, y1), pw, ph)
    } else {
        ((x0, x1), (y0, y1))
    };
    match (panel.x_log, panel.y_log) {
        (false, false) => draw_in(area, panel, x0..x1, y0..y1),
        (true, false) => draw_in(area, panel, (x0..x1).log_scale(), y0..y1),
        (false, true) => draw_in(area, panel, x0..x1, (y0..y1).log_scale()),
        (true, true) => draw_in(area, panel, (x0..x1).log_scale(), (y0..y1).log_scale()),
    }
}

fn draw_in<XR, YR>(area: &Area, panel: &Panel, x: XR, y: YR) -> Result<()>
where
    XR: AsRangedCoord<Value = f64>,
    YR: AsRangedCoord<Value = f64>,
    XR::CoordDescType: Ranged<ValueType = f64> + ValueFormatter<f64>,
    YR::CoordDescType: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let e = |e: &dyn std::fmt::Display| anyhow!("{e}");
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, (FONT, 18).into_font())
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(x, y)
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(205, 205, 205))
        .x_labels(8)
        .y_labels(8)
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .draw()
        .map_err(|x| e(&x))?;

    let (y_lo, y_hi) = {
        let r = chart.y_range();
        (r.start, r.end)
    };
    if !panel.spans.is_empty() {
        let shade = RGBColor(120, 120, 120).mix(0.18).filled();
        let legend = chart
            .draw_series(
                panel
                    .spans
                    .iter()
                    .filter(|s| s.0.is_finite() && s.1.is_finite())
                    .map(|&(a, b)| Rectangle::new([(a, y_lo), (b, y_hi)], shade)),
            )
            .map_err(|x| e(&x))?;
        if !panel.span_label.is_empty() {
            legend
                .label(panel.span_label.as_str())
                .legend(move |(px, py)| Rectangle::new([(px, py - 6), (px + 20, py + 6)], shade));
        }
    }

    for s in &panel.series {
        let pts: Vec<(f64, f64)> = s.points.iter().copied().filter(|p| finite(*p)).collect();
        let color = s.color;
        let line = color.stroke_width(2);
        let drawn = match s.style {
            Style::Line => chart
                .draw_series(LineSeries::new(pts, line))
                .map_err(|x| e(&x))?,
            Style::Dashed => chart
                .draw_series(DashedLineSeries::new(pts, 8, 5, line))
                .map_err(|x| e(&x))?,
            Style::LinePoints => {
                chart
                    .draw_series(LineSeries::new(pts.clone(), line))
                    .map_err(|x| e(&x))?;
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 4, color.filled())))
                    .map_err(|x| e(&x))?
            }
        };
        if s.name.is_empty() {
            continue;
        }
        let (outer, middle, dot) = legend_styles(s.style, color);
        drawn.label(s.name.as_str()).legend(move |(px, py)| {
            EmptyElement::at((px, py))
                + PathElement::new(vec![(0, 0), (8, 0)], outer)
                + PathElement::new(vec![(12, 0), (20, 0)], outer)
                + PathElement::new(vec![(8, 0), (12, 0)], middle)
                + Circle::new((10, 0), 4, dot)
        });
    }

    if !panel.annotations.is_empty() {
        let drawn = chart
            .draw_series(panel.annotations.iter().filter(|a| finite(a.at)).map(|a| {
                EmptyElement::at(a.at)
                    + Circle::new((0, 0), 5, BLACK.stroke_width(2))
                    + Text::new(a.text.clone(), (7, -18), (FONT, 14).into_font())
            }))
            .map_err(|x| e(&x))?;
        if !panel.annotation_label.is_empty() {
            drawn
                .label(panel.annotation_label.as_str())
                .legend(|(px, py)| Circle::new((px + 10, py), 5, BLACK.stroke_width(2)));
        }
    }

    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(120, 120, 120))
        .label_font((FONT, 14))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|x| e(&x))?;
    Ok(())
}

/// Styles of a legend glyph: the outer line segments, the middle segment (a gap for dashed
/// lines) and a marker; unused parts are transparent.
fn legend_styles(style: Style, color: RGBColor) -> (ShapeStyle, ShapeStyle, ShapeStyle) {
    let line = color.stroke_width(2);
    let none = ShapeStyle {
        color: color.mix(0.0),
        filled: false,
        stroke_width: 0,
    };
    match style {
        Style::Line => (line, line, none),
        Style::Dashed => (line, none, none),
        Style::LinePoints => (line, line, color.filled()),
    }
}
