//! Painting a [`WorldMap`]: the title and the legend strip, the axes fitted to everything
//! drawn, then the layers back to front ([`Layer::z`]), then the point labels and texts above
//! every layer, and the legend last.

use super::{HIT_PX, Layer, MAX_RANGE_FADE, MAX_RANGE_PX, WorldMap, ellipse_outline};
use crate::plot::legend::{
    LegendEntry, Marker, PendingLabel, draw_label, draw_legend_in, draw_marker, legend_width,
};
use crate::plot::{
    KNOWN_EDGE, KNOWN_FILL, OBSTACLE_ALPHA, POLYGON_ALPHA, Projection, Root, TickedAxis,
    UNKNOWN_EDGE, UNKNOWN_FILL, chart_builder, dash_segments, decimals, equal_aspect, font, frame,
    legend_gap, lighten, msg, nice_step, plot_size, ticks, titled_body,
};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use stem_core::Vec2;
use stem_core::geometry::Ellipse;
use stem_core::lidar::Scan;

/// Where the parts of a map figure go: the chart (axes and plotting area) and the legend strip
/// right of it, with the legend rows in the order they are listed.
struct MapLayout<'a> {
    /// The chart: axes, tick labels and the plotting area.
    chart: Root<'a>,
    /// The strip right of the chart.
    legend_area: Root<'a>,
    /// The legend rows, by rank.
    legend: Vec<LegendEntry>,
}

impl WorldMap {
    /// Paints the whole map on `root`; returns the projection of its plotting area.
    pub(super) fn paint(&self, root: &Root<'_>) -> Result<Projection, String> {
        let px = self.style.font_px;
        let layout = self.layout(root)?;
        let proj = self.draw_axes(root, &layout.chart)?;
        let mut painter = LayerPainter::new(root, proj, px);
        for layer in self.back_to_front() {
            painter.paint(layer)?;
        }
        painter.draw_labels_and_texts()?;
        draw_legend_in(root, &layout.legend_area, &layout.legend, px)?;
        Ok(proj)
    }

    /// Paints the background and the title, and splits the rest between the chart and a legend
    /// strip as wide as its widest row (at most a third of the figure).
    fn layout<'a>(&self, root: &Root<'a>) -> Result<MapLayout<'a>, String> {
        let px = self.style.font_px;
        let body = titled_body(root, &self.title, &self.style)?;
        let (bw, _) = body.dim_in_pixel();
        let legend = self.ranked_legend();
        let lw = legend_width(root, &legend, px, bw / 3);
        let (chart, legend_area) =
            body.split_horizontally(bw.saturating_sub(lw + legend_gap(lw, px)));
        Ok(MapLayout {
            chart,
            legend_area,
            legend,
        })
    }

    /// The legend rows sorted by rank, in the order they were added within a rank.
    fn ranked_legend(&self) -> Vec<LegendEntry> {
        let mut ranked: Vec<&(u8, LegendEntry)> = self.legend.iter().collect();
        ranked.sort_by_key(|(rank, _)| *rank);
        ranked.into_iter().map(|(_, e)| e.clone()).collect()
    }

    /// Fits the view to the padded bounding box of the layers on the plotting area of
    /// `chart_area` (equal aspect, one tick step on both axes), draws the grid, the axes and
    /// the frame, and returns the projection of the plotting area.
    fn draw_axes(&self, root: &Root<'_>, chart_area: &Root<'_>) -> Result<Projection, String> {
        let px = self.style.font_px;
        let y_label_w = (px * 4.2) as u32;
        let x_label_h = (px * 2.8) as u32;
        // Measure the plotting area, then fit the view to it.
        let (pw, ph) = plot_size(chart_area, x_label_h, y_label_w, px)?;
        let view = equal_aspect(
            self.padded_bounds(),
            f64::from(pw.saturating_sub(1)),
            f64::from(ph.saturating_sub(1)),
        );
        let step = nice_step(
            view.width().max(view.height()),
            (pw.max(ph) / 90).max(2) as usize,
        );
        let xt = ticks(view.x_min, view.x_max, step);
        let yt = ticks(view.y_min, view.y_max, step);
        let dec = decimals(step);
        let mut chart = chart_builder(chart_area, x_label_h, y_label_w, px)
            .build_cartesian_2d(
                TickedAxis::new(view.x_min, view.x_max, xt, dec),
                TickedAxis::new(view.y_min, view.y_max, yt, dec),
            )
            .map_err(msg)?;
        chart
            .configure_mesh()
            .x_desc("x [m]")
            .y_desc("y [m]")
            .label_style(font(px))
            .axis_desc_style(font(px * 1.1))
            .bold_line_style(RGBColor(225, 225, 225).stroke_width(1))
            .light_line_style(TRANSPARENT)
            .axis_style(RGBColor(90, 90, 90))
            .draw()
            .map_err(msg)?;
        let proj = Projection::from_area(chart.plotting_area(), view);
        frame(root, chart.plotting_area().get_pixel_range())?;
        Ok(proj)
    }

    /// The layers in painting order (stable: in the order added within a kind).
    fn back_to_front(&self) -> Vec<&Layer> {
        let mut order: Vec<&Layer> = self.layers.iter().collect();
        order.sort_by_key(|l| l.z());
        order
    }
}

/// A pixel position rounded to the pixel grid.
fn to_i(p: (f64, f64)) -> (i32, i32) {
    (p.0.round() as i32, p.1.round() as i32)
}

/// Paints layers on the plotting area of a map, and keeps the point labels and the texts to
/// draw once every layer is down (so no marker covers them).
struct LayerPainter<'r, 'a> {
    /// The figure.
    root: &'r Root<'a>,
    /// Data to pixels.
    proj: Projection,
    /// Text size, pixels.
    px: f64,
    /// Point labels still to place.
    labels: Vec<PendingLabel>,
    /// Texts still to draw: text, pixel position, colour.
    texts: Vec<(String, (f64, f64), RGBColor)>,
}

impl<'r, 'a> LayerPainter<'r, 'a> {
    /// A painter for the plotting area that `proj` maps to.
    fn new(root: &'r Root<'a>, proj: Projection, px: f64) -> Self {
        Self {
            root,
            proj,
            px,
            labels: Vec::new(),
            texts: Vec::new(),
        }
    }

    /// Pixel position of `p`, sub-pixel.
    fn project(&self, p: &Vec2) -> (f64, f64) {
        self.proj.project(p.x, p.y)
    }

    /// Pixel of `p`, rounded.
    fn pixel(&self, p: &Vec2) -> (i32, i32) {
        to_i(self.project(p))
    }

    /// True if the pixel position `q` lies on the plotting area (edges included).
    fn inside(&self, q: (f64, f64)) -> bool {
        let (x, y) = (self.proj.px_x, self.proj.px_y);
        q.0 >= f64::from(x.0)
            && q.0 <= f64::from(x.1)
            && q.1 >= f64::from(y.1)
            && q.1 <= f64::from(y.0)
    }

    /// Paints one layer (texts and point labels are kept for [`Self::draw_labels_and_texts`]).
    fn paint(&mut self, layer: &Layer) -> Result<(), String> {
        match layer {
            Layer::Ellipse { e, known } => self.obstacle(e, *known),
            Layer::Polygon { vertices, color } => self.polygon(vertices, *color),
            Layer::DashedEllipse { e, color } => self.dashed_ellipse(e, *color),
            Layer::DashedLine { points, color } => {
                let pts: Vec<(f64, f64)> = points.iter().map(|p| self.project(p)).collect();
                self.dashed(&pts, *color)
            }
            Layer::Text { p, text, color } => {
                self.texts.push((text.clone(), self.project(p), *color));
                Ok(())
            }
            Layer::Scan {
                scan,
                color,
                max_range,
            } => self.scan(scan, *color, *max_range),
            Layer::Dots {
                points,
                color,
                radius,
                widen,
            } => self.dots(points, *color, *radius, *widen),
            Layer::Path {
                points,
                color,
                radius,
            } => self.samples(points, *color, *radius),
            Layer::Trajectory {
                points,
                color,
                marker,
            } => self.trajectory(points, *color, *marker),
            Layer::Segments {
                segments,
                color,
                width,
            } => self.segments(segments, *color, *width),
            Layer::Point {
                p,
                marker,
                color,
                size,
                label,
                label_below,
                on_top,
            } => {
                let q = self.project(p);
                draw_marker(self.root, *marker, q, *size, *color)?;
                if let Some(text) = label {
                    self.labels.push(PendingLabel {
                        text: text.clone(),
                        at: q,
                        size: *size,
                        below: *label_below,
                        chain: *on_top,
                    });
                }
                Ok(())
            }
        }
    }

    /// An obstacle: the ellipse filled translucent, blue if `known` and red otherwise, with a
    /// darker 2 px outline.
    fn obstacle(&self, e: &Ellipse, known: bool) -> Result<(), String> {
        let (fill, edge) = if known {
            (KNOWN_FILL, KNOWN_EDGE)
        } else {
            (UNKNOWN_FILL, UNKNOWN_EDGE)
        };
        let pts: Vec<(i32, i32)> = ellipse_outline(e, 180)
            .iter()
            .map(|p| self.pixel(p))
            .collect();
        self.root
            .draw(&Polygon::new(pts, fill.mix(OBSTACLE_ALPHA).filled()))
            .map_err(msg)?;
        // A 2 px outline as two concentric 1 px rings: smoother than a thick path.
        let (a, b) = e.semi_axes();
        let one_px = 1.0 / self.proj.scale().0.max(1e-9);
        for inset in [0.0, one_px] {
            if a - inset <= 0.0 || b - inset <= 0.0 {
                continue;
            }
            let ring = Ellipse::new(e.center(), a - inset, b - inset, e.angle());
            let mut closed: Vec<(i32, i32)> = ellipse_outline(&ring, 360)
                .iter()
                .map(|p| self.pixel(p))
                .collect();
            if let Some(f) = closed.first().copied() {
                closed.push(f);
            }
            self.root
                .draw(&PathElement::new(closed, edge.stroke_width(1)))
                .map_err(msg)?;
        }
        Ok(())
    }

    /// A polygon filled translucent in `color`, with a 2 px outline.
    fn polygon(&self, vertices: &[Vec2], color: RGBColor) -> Result<(), String> {
        let pts: Vec<(i32, i32)> = vertices.iter().map(|p| self.pixel(p)).collect();
        self.root
            .draw(&Polygon::new(
                pts.clone(),
                color.mix(POLYGON_ALPHA).filled(),
            ))
            .map_err(msg)?;
        let mut closed = pts;
        if let Some(f) = closed.first().copied() {
            closed.push(f);
        }
        self.root
            .draw(&PathElement::new(closed, color.stroke_width(2)))
            .map_err(msg)
    }

    /// The outline of `e`, closed and dashed.
    fn dashed_ellipse(&self, e: &Ellipse, color: RGBColor) -> Result<(), String> {
        let mut pts: Vec<(f64, f64)> = ellipse_outline(e, 240)
            .iter()
            .map(|p| self.project(p))
            .collect();
        if let Some(f) = pts.first().copied() {
            pts.push(f);
        }
        self.dashed(&pts, color)
    }

    /// The polyline through the pixel positions `pts`, dashed 2 px.
    fn dashed(&self, pts: &[(f64, f64)], color: RGBColor) -> Result<(), String> {
        for [a, b] in dash_segments(pts, 9.0, 6.0, (1.0, 1.0)) {
            self.root
                .draw(&PathElement::new(
                    vec![to_i(a), to_i(b)],
                    color.stroke_width(2),
                ))
                .map_err(msg)?;
        }
        Ok(())
    }

    /// The readings of one scan: its hits, or (`max_range`) its beams that hit nothing, faded
    /// and only where they fall on the plotting area.
    fn scan(&self, scan: &Scan, color: RGBColor, max_range: bool) -> Result<(), String> {
        let (c, r) = if max_range {
            (lighten(color, MAX_RANGE_FADE), MAX_RANGE_PX)
        } else {
            (color, HIT_PX)
        };
        for i in (0..scan.len()).filter(|i| scan.is_max(*i) == max_range) {
            let q = self.project(&scan.point(i));
            if self.inside(q) {
                draw_marker(self.root, Marker::Dot, q, r, c)?;
            }
        }
        Ok(())
    }

    /// Free dots (merged readings); those that do not `widen` the view only where they fall on
    /// the plotting area.
    fn dots(
        &self,
        points: &[Vec2],
        color: RGBColor,
        radius: f64,
        widen: bool,
    ) -> Result<(), String> {
        for p in points {
            let q = self.project(p);
            if widen || self.inside(q) {
                draw_marker(self.root, Marker::Dot, q, radius, color)?;
            }
        }
        Ok(())
    }

    /// The samples of a path, as dots.
    fn samples(&self, points: &[Vec2], color: RGBColor, radius: f64) -> Result<(), String> {
        for p in points {
            draw_marker(self.root, Marker::Dot, self.project(p), radius, color)?;
        }
        Ok(())
    }

    /// A trajectory: a 2 px line through its finite points, with `marker` on every one.
    fn trajectory(
        &self,
        points: &[Vec2],
        color: RGBColor,
        marker: Option<(Marker, f64)>,
    ) -> Result<(), String> {
        let finite: Vec<&Vec2> = points
            .iter()
            .filter(|p| p.x.is_finite() && p.y.is_finite())
            .collect();
        let pts: Vec<(i32, i32)> = finite.iter().map(|p| self.pixel(p)).collect();
        self.root
            .draw(&PathElement::new(pts, color.stroke_width(2)))
            .map_err(msg)?;
        if let Some((m, size)) = marker {
            for p in finite {
                draw_marker(self.root, m, self.project(p), size, color)?;
            }
        }
        Ok(())
    }

    /// Straight segments (tethers).
    fn segments(
        &self,
        segments: &[(Vec2, Vec2)],
        color: RGBColor,
        width: u32,
    ) -> Result<(), String> {
        for (a, b) in segments {
            self.root
                .draw(&PathElement::new(
                    vec![self.pixel(a), self.pixel(b)],
                    color.stroke_width(width),
                ))
                .map_err(msg)?;
        }
        Ok(())
    }

    /// The point labels, placed clear of each other (the chain's first: they move the least),
    /// then the texts, each centred on a translucent white box.
    fn draw_labels_and_texts(self) -> Result<(), String> {
        let Self {
            root,
            px,
            mut labels,
            texts,
            ..
        } = self;
        labels.sort_by_key(|l| !l.chain);
        let mut placed = Vec::new();
        for l in labels {
            draw_label(root, &l.text, l.at, l.size, l.below, px, &mut placed)?;
        }
        let style = font(px).pos(Pos::new(HPos::Center, VPos::Center));
        for (text, q, color) in texts {
            let (w, h) = root.estimate_text_size(&text, &style).map_err(msg)?;
            let (x, y) = (q.0.round() as i32, q.1.round() as i32);
            let (hw, hh) = (w as i32 / 2 + 3, h as i32 / 2 + 2);
            root.draw(&Rectangle::new(
                [(x - hw, y - hh), (x + hw, y + hh)],
                WHITE.mix(0.75).filled(),
            ))
            .map_err(msg)?;
            root.draw_text(&text, &style.color(&color), (x, y))
                .map_err(msg)?;
        }
        Ok(())
    }
}
