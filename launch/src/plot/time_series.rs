//! Time series: one or more stacked panels sharing the time axis ([`time_series_panels`]),
//! each with its curves ([`Series`]), dashed horizontal bounds ([`HLine`]), dotted event lines
//! ([`VLine`]) and its own legend right of it.

use super::legend::{
    LegendEntry, Marker, Swatch, draw_legend_in, draw_marker, legend_width, push_legend,
};
use super::{
    Bounds, FigureStyle, PlotError, Projection, Root, TickedAxis, chart_builder, dash_segments,
    drone_color, font, frame, legend_gap, msg, plot_size, render_buffer, render_file, titled_body,
};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

/// How a [`Series`] is drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LineKind {
    /// A solid line, 2 px.
    Solid,
    /// A dashed line, 2 px (targets, references).
    Dashed,
    /// Unconnected dots (optimal inputs `u*`, per-tick samples).
    Dots,
}

/// One named curve of a panel.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend label.
    pub name: String,
    /// `(t, value)` samples in time order; non-finite samples break the line.
    pub points: Vec<(f64, f64)>,
    /// Colour.
    pub color: RGBColor,
    /// Line or dots.
    pub kind: LineKind,
}

impl Series {
    /// A solid line.
    pub fn line(name: impl Into<String>, points: Vec<(f64, f64)>, color: RGBColor) -> Self {
        Self {
            name: name.into(),
            points,
            color,
            kind: LineKind::Solid,
        }
    }

    /// A dashed line.
    pub fn dashed(name: impl Into<String>, points: Vec<(f64, f64)>, color: RGBColor) -> Self {
        Self {
            name: name.into(),
            points,
            color,
            kind: LineKind::Dashed,
        }
    }

    /// Dots.
    pub fn dots(name: impl Into<String>, points: Vec<(f64, f64)>, color: RGBColor) -> Self {
        Self {
            name: name.into(),
            points,
            color,
            kind: LineKind::Dots,
        }
    }
}

/// A dashed horizontal line across a panel (a bound such as `v_max` or `d_min`, or a mean).
#[derive(Clone, Debug, PartialEq)]
pub struct HLine {
    /// Legend label; lines sharing a label share one legend row (e.g. `±v_max`).
    pub name: String,
    /// Height.
    pub y: f64,
    /// Colour.
    pub color: RGBColor,
}

impl HLine {
    /// A dark grey dashed line at `y`.
    pub fn new(name: impl Into<String>, y: f64) -> Self {
        Self {
            name: name.into(),
            y,
            color: RGBColor(60, 60, 60),
        }
    }
}

/// A dotted vertical line across a panel marking an event (a phase start), labelled at the
/// top of the panel.
#[derive(Clone, Debug, PartialEq)]
pub struct VLine {
    /// Time of the event.
    pub x: f64,
    /// Text written at the top of the line (empty: no text).
    pub label: String,
}

impl VLine {
    /// An event line at `x` labelled `label`.
    pub fn new(x: f64, label: impl Into<String>) -> Self {
        Self {
            x,
            label: label.into(),
        }
    }
}

/// One panel of a time-series figure.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Panel {
    /// Y axis label with unit, e.g. `"v_x [m/s]"`.
    pub y_label: String,
    /// Curves.
    pub series: Vec<Series>,
    /// Dashed horizontal lines.
    pub hlines: Vec<HLine>,
    /// Dotted vertical event lines (drawn under the curves).
    pub vlines: Vec<VLine>,
    /// The legend rows: `None` lists every series and line by name (one row per distinct
    /// name); `Some(rows)` shows exactly `rows` (empty: no legend, e.g. under a panel whose
    /// legend already explains it).
    pub legend: Option<Vec<LegendEntry>>,
    /// Fixed y range; `None` fits every sample. Samples outside are drawn on the nearest edge,
    /// dots as small triangles.
    pub y_range: Option<(f64, f64)>,
}

/// A single-panel time series into the PNG `path` (1200 x 700): series in palette order
/// (series `k` in [`drone_color`]`(k + 1)`), solid; `hlines` dashed dark grey. X axis "t [s]".
#[cfg_attr(not(test), allow(dead_code))] // the one-panel shorthand, used by tests only
pub fn time_series(
    path: &Path,
    title: &str,
    y_label: &str,
    series: &[(String, Vec<(f64, f64)>)],
    hlines: &[(String, f64)],
) -> Result<(), PlotError> {
    let panel = Panel {
        y_label: y_label.to_string(),
        series: series
            .iter()
            .enumerate()
            .map(|(k, (n, pts))| Series::line(n.clone(), pts.clone(), drone_color(k + 1)))
            .collect(),
        hlines: hlines
            .iter()
            .map(|(n, y)| HLine::new(n.clone(), *y))
            .collect(),
        ..Panel::default()
    };
    time_series_panels(
        path,
        title,
        "t [s]",
        &[panel],
        &FigureStyle::sized(1200, 700),
    )
}

/// Stacked panels sharing the time axis (the union of all samples' times) into the PNG `path`,
/// each with its own legend right of it; `x_label` under the bottom panel.
pub fn time_series_panels(
    path: &Path,
    title: &str,
    x_label: &str,
    panels: &[Panel],
    style: &FigureStyle,
) -> Result<(), PlotError> {
    render_file(path, (style.width, style.height), |root| {
        paint_time_series(root, title, x_label, panels, style).map(|_| ())
    })
}

/// [`time_series_panels`] into an RGB buffer; returns it with one projection per panel.
#[cfg_attr(not(test), allow(dead_code))] // in-memory rendering, for tests
pub fn time_series_rgb(
    title: &str,
    x_label: &str,
    panels: &[Panel],
    style: &FigureStyle,
) -> Result<(Vec<u8>, Vec<Projection>), PlotError> {
    render_buffer((style.width, style.height), |root| {
        paint_time_series(root, title, x_label, panels, style)
    })
}

/// Range of `values` padded by 5% (a flat or empty set gets a unit range).
fn padded_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return (0.0, 1.0);
    }
    if hi - lo <= f64::EPSILON * hi.abs().max(1.0) {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

/// Draws the event lines of a panel (dotted grey, full height) and their labels along the top
/// edge, inside the plotting area; a label that would overlap the previous one goes a row lower.
fn draw_vlines(root: &Root<'_>, proj: &Projection, lines: &[VLine], px: f64) -> Result<(), String> {
    let grey = RGBColor(110, 110, 110);
    let b = proj.bounds;
    let style = font(px * 0.85).pos(Pos::new(HPos::Left, VPos::Top));
    let mut sorted: Vec<&VLine> = lines
        .iter()
        .filter(|l| l.x.is_finite() && l.x >= b.x_min && l.x <= b.x_max)
        .collect();
    sorted.sort_by(|a, c| a.x.total_cmp(&c.x));
    // Right end of the last label of each text row.
    let mut rows: Vec<i32> = Vec::new();
    let right_edge = proj.px_x.1;
    for l in sorted {
        let top = proj.project(l.x, b.y_max);
        let bottom = proj.project(l.x, b.y_min);
        for [p, q] in dash_segments(&[top, bottom], 3.0, 4.0, (1.0, 1.0)) {
            root.draw(&PathElement::new(
                vec![
                    (p.0.round() as i32, p.1.round() as i32),
                    (q.0.round() as i32, q.1.round() as i32),
                ],
                grey.stroke_width(1),
            ))
            .map_err(msg)?;
        }
        if l.label.is_empty() {
            continue;
        }
        let (w, h) = root.estimate_text_size(&l.label, &style).map_err(msg)?;
        let (w, h) = (w as i32, h as i32);
        let x_line = top.0.round() as i32;
        // Right of the line, or left of it near the right edge.
        let x = if x_line + 4 + w < right_edge {
            x_line + 4
        } else {
            x_line - 4 - w
        };
        let row = rows.iter().position(|end| *end < x).unwrap_or(rows.len());
        if row == rows.len() {
            rows.push(x + w + 6);
        } else {
            rows[row] = x + w + 6;
        }
        let y = top.1.round() as i32 + 3 + row as i32 * (h + 4);
        root.draw(&Rectangle::new(
            [(x - 2, y - 1), (x + w + 2, y + h + 1)],
            WHITE.mix(0.8).filled(),
        ))
        .map_err(msg)?;
        root.draw_text(&l.label, &style.color(&grey), (x, y))
            .map_err(msg)?;
    }
    Ok(())
}

/// Paints the figure: the title, then every panel (its axes, event lines, bounds, curves and
/// legend) in a row of its own; returns one projection per panel.
fn paint_time_series(
    root: &Root<'_>,
    title: &str,
    x_label: &str,
    panels: &[Panel],
    style: &FigureStyle,
) -> Result<Vec<Projection>, String> {
    let px = style.font_px;
    let body = titled_body(root, title, style)?;
    if panels.is_empty() {
        return Ok(Vec::new());
    }
    let time = time_range(panels);
    // One legend width for all panels, so the time axes line up.
    let legends: Vec<Vec<LegendEntry>> = panels.iter().map(panel_legend).collect();
    let (bw, _) = body.dim_in_pixel();
    let lw = legends
        .iter()
        .map(|l| legend_width(root, l, px, bw / 3))
        .max()
        .unwrap_or(0);
    let gap = legend_gap(lw, px);
    let rows = body.split_evenly((panels.len(), 1));
    let mut projections = Vec::with_capacity(panels.len());
    for (k, ((panel, legend), cell)) in panels.iter().zip(&legends).zip(&rows).enumerate() {
        let (cw, _) = cell.dim_in_pixel();
        let (chart_area, legend_area) = cell.split_horizontally(cw.saturating_sub(lw + gap));
        // The time axis is labelled under the bottom panel only.
        let x_desc = (k + 1 == panels.len()).then_some(x_label);
        let proj = draw_panel_axes(root, &chart_area, panel, time, x_desc, px)?;
        draw_vlines(root, &proj, &panel.vlines, px)?;
        draw_hlines(root, &proj, &panel.hlines)?;
        for s in &panel.series {
            draw_series(root, &proj, s)?;
        }
        draw_legend_in(root, &legend_area, legend, px)?;
        projections.push(proj);
    }
    Ok(projections)
}

/// The time axis shared by the panels: from the first to the last finite sample time of any
/// series (a unit range when there is none, widened by one unit when it is a single instant).
fn time_range(panels: &[Panel]) -> (f64, f64) {
    let mut t = panels
        .iter()
        .flat_map(|p| p.series.iter())
        .flat_map(|s| s.points.iter().map(|q| q.0))
        .filter(|t| t.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), t| {
            (a.min(t), b.max(t))
        });
    if t.0 > t.1 {
        t = (0.0, 1.0);
    } else if t.1 - t.0 <= 0.0 {
        t = (t.0 - 0.5, t.1 + 0.5);
    }
    t
}

/// The legend rows of a panel: its own rows if it has them, else one row per distinct name of
/// its series and lines.
fn panel_legend(panel: &Panel) -> Vec<LegendEntry> {
    if let Some(rows) = &panel.legend {
        return rows.clone();
    }
    let mut legend = Vec::new();
    for s in &panel.series {
        push_legend(&mut legend, s.name.clone(), series_swatch(s));
    }
    for h in &panel.hlines {
        push_legend(
            &mut legend,
            h.name.clone(),
            Swatch::Dashed { color: h.color },
        );
    }
    legend
}

/// The legend sample of a series: its line, dashes or dot.
fn series_swatch(s: &Series) -> Swatch {
    match s.kind {
        LineKind::Solid => Swatch::Line {
            color: s.color,
            width: 2,
        },
        LineKind::Dashed => Swatch::Dashed { color: s.color },
        LineKind::Dots => Swatch::Marker {
            marker: Marker::Dot,
            color: s.color,
            size: 3.0,
        },
    }
}

/// Draws the axes of one panel on `chart_area` (time range `(x0, x1)`, the panel's fixed y
/// range or its samples' padded range), with the grid, the y label, `x_desc` under the time
/// axis if given, and the frame; returns the projection of the plotting area.
fn draw_panel_axes(
    root: &Root<'_>,
    chart_area: &Root<'_>,
    panel: &Panel,
    (x0, x1): (f64, f64),
    x_desc: Option<&str>,
    px: f64,
) -> Result<Projection, String> {
    let (y0, y1) = match panel.y_range {
        Some((lo, hi)) if lo.is_finite() && hi.is_finite() && hi > lo => (lo, hi),
        _ => padded_range(
            panel
                .series
                .iter()
                .flat_map(|s| s.points.iter().map(|q| q.1))
                .chain(panel.hlines.iter().map(|h| h.y)),
        ),
    };
    let x_label_h = (px * if x_desc.is_some() { 2.8 } else { 1.8 }) as u32;
    let y_label_w = (px * 4.6) as u32;
    let (pw, ph) = plot_size(chart_area, x_label_h, y_label_w, px)?;
    let mut chart = chart_builder(chart_area, x_label_h, y_label_w, px)
        .build_cartesian_2d(
            TickedAxis::spaced(x0, x1, pw, 110),
            TickedAxis::spaced(y0, y1, ph, 55),
        )
        .map_err(msg)?;
    let mut mesh = chart.configure_mesh();
    mesh.y_desc(panel.y_label.as_str())
        .label_style(font(px))
        .axis_desc_style(font(px * 1.1))
        .bold_line_style(RGBColor(225, 225, 225).stroke_width(1))
        .light_line_style(TRANSPARENT)
        .axis_style(RGBColor(90, 90, 90));
    if let Some(x_label) = x_desc {
        mesh.x_desc(x_label);
    }
    mesh.draw().map_err(msg)?;
    let view = Bounds {
        x_min: x0,
        x_max: x1,
        y_min: y0,
        y_max: y1,
    };
    let proj = Projection::from_area(chart.plotting_area(), view);
    frame(root, chart.plotting_area().get_pixel_range())?;
    Ok(proj)
}

/// A pixel position rounded to the pixel grid.
fn to_i(p: (f64, f64)) -> (i32, i32) {
    (p.0.round() as i32, p.1.round() as i32)
}

/// Draws the pixel polyline `pts` dashed 2 px in `color` (10 px dashes, 6 px gaps).
fn draw_dashed(root: &Root<'_>, pts: &[(f64, f64)], color: RGBColor) -> Result<(), String> {
    for [p, q] in dash_segments(pts, 10.0, 6.0, (1.0, 1.0)) {
        root.draw(&PathElement::new(
            vec![to_i(p), to_i(q)],
            color.stroke_width(2),
        ))
        .map_err(msg)?;
    }
    Ok(())
}

/// Draws the horizontal bound lines of a panel, dashed, across the whole time axis.
fn draw_hlines(root: &Root<'_>, proj: &Projection, lines: &[HLine]) -> Result<(), String> {
    let b = proj.bounds;
    for h in lines {
        let a = proj.project(b.x_min, h.y);
        let c = proj.project(b.x_max, h.y);
        draw_dashed(root, &[a, c], h.color)?;
    }
    Ok(())
}

/// Points in pixels, sub-pixel, in order.
type PixelLine = Vec<(f64, f64)>;

/// The samples of `s` in pixels: its runs of finite samples (a non-finite one breaks the line)
/// with the values clamped to the panel's y range, and the dots outside that range, on its edge.
fn series_pixels(s: &Series, proj: &Projection) -> (Vec<PixelLine>, PixelLine) {
    let (y0, y1) = (proj.bounds.y_min, proj.bounds.y_max);
    let mut runs: Vec<PixelLine> = vec![Vec::new()];
    let mut outside: PixelLine = Vec::new();
    for &(t, v) in &s.points {
        if t.is_finite() && v.is_finite() {
            let vc = v.clamp(y0, y1);
            if vc != v && s.kind == LineKind::Dots {
                outside.push(proj.project(t, vc));
                continue;
            }
            if let Some(run) = runs.last_mut() {
                run.push(proj.project(t, vc));
            }
        } else if runs.last().is_some_and(|r| !r.is_empty()) {
            runs.push(Vec::new());
        }
    }
    (runs, outside)
}

/// Draws one curve of a panel: its runs as a line, dashes or dots, and its dots beyond a fixed
/// y range as small triangles on the edge.
fn draw_series(root: &Root<'_>, proj: &Projection, s: &Series) -> Result<(), String> {
    let (runs, outside) = series_pixels(s, proj);
    for run in runs.iter().filter(|r| !r.is_empty()) {
        match s.kind {
            LineKind::Solid => {
                let pts: Vec<(i32, i32)> = run.iter().map(|p| to_i(*p)).collect();
                root.draw(&PathElement::new(pts, s.color.stroke_width(2)))
                    .map_err(msg)?;
            }
            LineKind::Dashed => draw_dashed(root, run, s.color)?,
            LineKind::Dots => {
                for p in run {
                    draw_marker(root, Marker::Dot, *p, 3.0, s.color)?;
                }
            }
        }
    }
    for p in &outside {
        draw_marker(root, Marker::Triangle, (p.0, p.1 + 5.0), 6.0, s.color)?;
    }
    Ok(())
}
