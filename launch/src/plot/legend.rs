//! Point markers, point labels and legends: what the map and the time series both draw
//! next to their data.
//!
//! A legend is a list of [`LegendEntry`] rows, each a [`Swatch`] (a sample of how the thing is
//! drawn) and a label; it is drawn in a boxed strip right of the chart ([`draw_legend_in`]).
//! Point labels are placed after every marker is drawn, each at the first spot around its
//! marker that no label took before ([`draw_label`]).

use super::{Root, dash_segments, font, msg};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// Shape of a point marker; sizes are in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Marker {
    /// A filled disc.
    Dot,
    /// A filled disc with a black rim (targets).
    #[cfg_attr(not(test), allow(dead_code))] // for tracked targets; the run figures use stars
    BigDot,
    /// A filled upward triangle with a black outline (drones, ground station).
    Triangle,
    /// A filled five-pointed star with a black outline (optimal configurations).
    Star,
    /// An x-shaped cross.
    Cross,
}

/// The sample drawn in front of a legend label.
#[derive(Clone, Debug, PartialEq)]
pub enum Swatch {
    /// A filled square with an outline.
    Fill {
        /// Fill colour (drawn with `alpha`).
        fill: RGBColor,
        /// Opacity of the fill.
        alpha: f64,
        /// Outline colour.
        edge: RGBColor,
    },
    /// A marker.
    Marker {
        /// Shape.
        marker: Marker,
        /// Colour.
        color: RGBColor,
        /// Size, pixels.
        size: f64,
    },
    /// A solid line.
    Line {
        /// Colour.
        color: RGBColor,
        /// Width, pixels.
        width: u32,
    },
    /// A solid line with a marker on it (a predicted trajectory).
    LineMarker {
        /// Colour.
        color: RGBColor,
        /// Shape of the marker.
        marker: Marker,
        /// Size of the marker, pixels.
        size: f64,
    },
    /// A dashed line.
    Dashed {
        /// Colour.
        color: RGBColor,
    },
    /// A row of small dots (LiDAR readings), one per colour.
    Dots {
        /// Colours, left to right.
        colors: Vec<RGBColor>,
        /// Dot radius, pixels.
        radius: f64,
    },
}

/// One legend row.
#[derive(Clone, Debug, PartialEq)]
pub struct LegendEntry {
    /// Text.
    pub label: String,
    /// Sample.
    pub swatch: Swatch,
}

/// Adds an entry unless one with the same label exists.
pub(super) fn push_legend(legend: &mut Vec<LegendEntry>, label: impl Into<String>, swatch: Swatch) {
    let label = label.into();
    if !legend.iter().any(|e| e.label == label) {
        legend.push(LegendEntry { label, swatch });
    }
}

/// Pixel vertices of `marker` of circumradius `r` centred at `c`.
fn marker_polygon(marker: Marker, c: (f64, f64), r: f64) -> Vec<(i32, i32)> {
    let pt = |ang: f64, rad: f64| {
        (
            (c.0 + rad * ang.cos()).round() as i32,
            (c.1 - rad * ang.sin()).round() as i32,
        )
    };
    use std::f64::consts::{FRAC_PI_2, PI};
    match marker {
        Marker::Triangle => (0..3)
            .map(|k| pt(FRAC_PI_2 + k as f64 * 2.0 * PI / 3.0, r))
            .collect(),
        Marker::Star => (0..10)
            .map(|k| {
                pt(
                    FRAC_PI_2 + k as f64 * PI / 5.0,
                    if k % 2 == 0 { r } else { r * 0.45 },
                )
            })
            .collect(),
        Marker::Dot | Marker::BigDot | Marker::Cross => {
            (0..24).map(|k| pt(k as f64 * PI / 12.0, r)).collect()
        }
    }
}

/// Draws `marker` of size `r` (pixels) at pixel `c` on `root`.
pub(super) fn draw_marker(
    root: &Root<'_>,
    marker: Marker,
    c: (f64, f64),
    r: f64,
    color: RGBColor,
) -> Result<(), String> {
    let ci = (c.0.round() as i32, c.1.round() as i32);
    match marker {
        Marker::Dot => root
            .draw(&Circle::new(ci, r.round().max(1.0) as i32, color.filled()))
            .map_err(msg),
        Marker::BigDot => {
            let rr = r.round().max(2.0) as i32;
            root.draw(&Circle::new(ci, rr, color.filled()))
                .map_err(msg)?;
            root.draw(&Circle::new(ci, rr, BLACK.stroke_width(2)))
                .map_err(msg)
        }
        Marker::Triangle | Marker::Star => {
            let poly = marker_polygon(marker, c, r);
            root.draw(&Polygon::new(poly.clone(), color.filled()))
                .map_err(msg)?;
            let mut closed = poly;
            if let Some(first) = closed.first().copied() {
                closed.push(first);
            }
            root.draw(&PathElement::new(closed, BLACK.stroke_width(2)))
                .map_err(msg)
        }
        Marker::Cross => {
            let d = (r * 0.7).round() as i32;
            let st = color.stroke_width(3);
            root.draw(&PathElement::new(
                vec![(ci.0 - d, ci.1 - d), (ci.0 + d, ci.1 + d)],
                st,
            ))
            .map_err(msg)?;
            root.draw(&PathElement::new(
                vec![(ci.0 - d, ci.1 + d), (ci.0 + d, ci.1 - d)],
                st,
            ))
            .map_err(msg)
        }
    }
}

/// Where a point label sits relative to its marker.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum LabelSpot {
    UpRight,
    DownRight,
    UpLeft,
    DownLeft,
    Below,
}

/// A label's box in pixels: left, top, width, height (text only, without the padding).
pub(super) type LabelBox = (i32, i32, i32, i32);

/// The box of `text` (of pixel size `w` x `h`) at `spot` around a marker of size `size` at
/// pixel `q`.
fn label_box(q: (f64, f64), size: f64, (w, h): (i32, i32), spot: LabelSpot) -> LabelBox {
    let right = (q.0 + size * 0.7).round() as i32;
    let left = (q.0 - size * 0.7).round() as i32 - w;
    let up = (q.1 - size * 0.5).round() as i32 - h;
    let down = (q.1 + size * 0.5).round() as i32;
    let (x, y) = match spot {
        LabelSpot::UpRight => (right, up),
        LabelSpot::DownRight => (right, down),
        LabelSpot::UpLeft => (left, up),
        LabelSpot::DownLeft => (left, down),
        LabelSpot::Below => (
            (q.0.round() as i32) - w / 2,
            (q.1 + size * 1.2).round() as i32,
        ),
    };
    (x, y, w, h)
}

/// A point label waiting to be placed (labels are drawn after every marker).
pub(super) struct PendingLabel {
    /// The label.
    pub(super) text: String,
    /// Pixel position of the marker.
    pub(super) at: (f64, f64),
    /// Marker size, pixels.
    pub(super) size: f64,
    /// Centred below the marker first.
    pub(super) below: bool,
    /// A label of the chain (drones, GS): placed before the others.
    pub(super) chain: bool,
}

/// True if two label boxes (grown by `pad` pixels) intersect.
pub(super) fn boxes_overlap(a: LabelBox, b: LabelBox, pad: i32) -> bool {
    a.0 - pad < b.0 + b.2 + pad
        && b.0 - pad < a.0 + a.2 + pad
        && a.1 - pad < b.1 + b.3 + pad
        && b.1 - pad < a.1 + a.3 + pad
}

/// Draws `text` next to a marker of size `size` at pixel `q`, on a translucent white box so it
/// stays readable over dots and lines. The label goes to the first of its preferred spots
/// (centred below when `below`, else up right, then the other corners) whose box does not
/// overlap a label in `placed`; the box taken is appended to `placed`.
pub(super) fn draw_label(
    root: &Root<'_>,
    text: &str,
    q: (f64, f64),
    size: f64,
    below: bool,
    px: f64,
    placed: &mut Vec<LabelBox>,
) -> Result<(), String> {
    let style = font(px).pos(Pos::new(HPos::Left, VPos::Top));
    let (w, h) = root.estimate_text_size(text, &style).map_err(msg)?;
    let dims = (w as i32, h as i32);
    use LabelSpot::{Below, DownLeft, DownRight, UpLeft, UpRight};
    let spots: [LabelSpot; 5] = if below {
        [Below, UpRight, DownRight, UpLeft, DownLeft]
    } else {
        [UpRight, DownRight, UpLeft, DownLeft, Below]
    };
    let pad = 2;
    let first = label_box(q, size, dims, spots[0]);
    let chosen = spots
        .iter()
        .map(|s| label_box(q, size, dims, *s))
        .find(|b| !placed.iter().any(|p| boxes_overlap(*b, *p, pad)))
        .unwrap_or(first);
    placed.push(chosen);
    let (x, y, w, h) = chosen;
    root.draw(&Rectangle::new(
        [(x - pad, y - pad), (x + w + pad, y + h + pad)],
        WHITE.mix(0.6).filled(),
    ))
    .map_err(msg)?;
    root.draw_text(text, &style, (x, y)).map_err(msg)
}

/// Draws the legend rows in `area` (pixel coordinates of the root), top-aligned, in a box.
fn draw_legend(
    root: &Root<'_>,
    area: (i32, i32, i32, i32),
    entries: &[LegendEntry],
    px: f64,
) -> Result<(), String> {
    if entries.is_empty() {
        return Ok(());
    }
    let (x0, y0, x1, y1) = area;
    let row = (px * 1.6).round() as i32;
    let pad = (px * 0.6).round() as i32;
    // Rows that do not fit are summarised in a last "+ N more" row.
    let fit = ((y1 - y0 - 2 * pad) / row.max(1)).max(1) as usize;
    let entries = rows_that_fit(entries, fit);
    let height = row * entries.len() as i32 + 2 * pad;
    root.draw(&Rectangle::new(
        [(x0, y0), (x1, y0 + height)],
        WHITE.filled(),
    ))
    .map_err(msg)?;
    root.draw(&Rectangle::new(
        [(x0, y0), (x1, y0 + height)],
        RGBColor(160, 160, 160),
    ))
    .map_err(msg)?;
    let sw = (px * 2.2).round() as i32; // swatch width
    let text_style = font(px).pos(Pos::new(HPos::Left, VPos::Center));
    for (k, e) in entries.iter().enumerate() {
        let cy = y0 + pad + row * k as i32 + row / 2;
        let sx = x0 + pad;
        let half = (px * 0.45).round() as i32;
        draw_swatch(root, &e.swatch, (sx, cy), sw, half)?;
        root.draw_text(&e.label, &text_style, (sx + sw + pad, cy))
            .map_err(msg)?;
    }
    Ok(())
}

/// `entries` cut to `fit` rows: when there are more, the first `fit - 1` and a last row
/// "+ N more" for the rest.
fn rows_that_fit(entries: &[LegendEntry], fit: usize) -> Vec<LegendEntry> {
    if entries.len() > fit {
        let mut shown = entries[..fit - 1].to_vec();
        shown.push(LegendEntry {
            label: format!("+ {} more", entries.len() - (fit - 1)),
            swatch: Swatch::Dots {
                colors: vec![],
                radius: 1.0,
            },
        });
        shown
    } else {
        entries.to_vec()
    }
}

/// Draws the sample `swatch` of a legend row: `sw` pixels wide from `sx`, centred on row `cy`,
/// filled samples `half` pixels above and below it.
fn draw_swatch(
    root: &Root<'_>,
    swatch: &Swatch,
    (sx, cy): (i32, i32),
    sw: i32,
    half: i32,
) -> Result<(), String> {
    match swatch {
        Swatch::Fill { fill, alpha, edge } => {
            let r = [(sx, cy - half), (sx + sw, cy + half)];
            root.draw(&Rectangle::new(r, fill.mix(*alpha).filled()))
                .map_err(msg)?;
            root.draw(&Rectangle::new(r, edge.stroke_width(2)))
                .map_err(msg)?;
        }
        Swatch::Marker {
            marker,
            color,
            size,
        } => {
            draw_marker(
                root,
                *marker,
                (f64::from(sx + sw / 2), f64::from(cy)),
                *size,
                *color,
            )?;
        }
        Swatch::Line { color, width } => {
            root.draw(&PathElement::new(
                vec![(sx, cy), (sx + sw, cy)],
                color.stroke_width(*width),
            ))
            .map_err(msg)?;
        }
        Swatch::LineMarker {
            color,
            marker,
            size,
        } => {
            root.draw(&PathElement::new(
                vec![(sx, cy), (sx + sw, cy)],
                color.stroke_width(2),
            ))
            .map_err(msg)?;
            draw_marker(
                root,
                *marker,
                (f64::from(sx + sw / 2), f64::from(cy)),
                *size,
                *color,
            )?;
        }
        Swatch::Dashed { color } => {
            let segs = dash_segments(
                &[
                    (f64::from(sx), f64::from(cy)),
                    (f64::from(sx + sw), f64::from(cy)),
                ],
                8.0,
                5.0,
                (1.0, 1.0),
            );
            for [a, b] in segs {
                root.draw(&PathElement::new(
                    vec![(a.0 as i32, a.1 as i32), (b.0 as i32, b.1 as i32)],
                    color.stroke_width(2),
                ))
                .map_err(msg)?;
            }
        }
        Swatch::Dots { colors, radius } => {
            let n = colors.len().max(1) as i32;
            for (j, c) in colors.iter().enumerate() {
                let x = sx + sw * (2 * j as i32 + 1) / (2 * n);
                root.draw(&Circle::new(
                    (x, cy),
                    radius.round().max(1.0) as i32,
                    c.filled(),
                ))
                .map_err(msg)?;
            }
        }
    }
    Ok(())
}

/// Draws the legend `entries` at the top of `area`, the strip right of a chart (a little below
/// its top edge, so that the first row lines up with the plotting area).
pub(super) fn draw_legend_in(
    root: &Root<'_>,
    area: &Root<'_>,
    entries: &[LegendEntry],
    px: f64,
) -> Result<(), String> {
    let (lx, ly) = area.get_base_pixel();
    let (lwid, lh) = area.dim_in_pixel();
    let top = ly + (px * 0.6) as i32;
    draw_legend(
        root,
        (lx, top, lx + lwid as i32 - 1, ly + lh as i32),
        entries,
        px,
    )
}

/// Width of the legend strip: the widest label plus swatch and padding, within
/// `[8 * px, max_w]` (`max_w` wins when the two conflict).
pub(super) fn legend_width(root: &Root<'_>, entries: &[LegendEntry], px: f64, max_w: u32) -> u32 {
    if entries.is_empty() {
        return 0;
    }
    let style = font(px);
    let widest = entries
        .iter()
        .filter_map(|e| root.estimate_text_size(&e.label, &style).ok())
        .map(|(w, _)| w)
        .max()
        .unwrap_or(0);
    let w = f64::from(widest) + px * (2.2 + 3.0 * 0.6) + 4.0;
    // Not `clamp`: on a small figure the lower bound can exceed `max_w`.
    (w.ceil() as u32).max((px * 8.0) as u32).min(max_w.max(1))
}
