//! The world map: a map of the world in metres with equal aspect, built from layers
//! ([`WorldMap`]'s builder methods: obstacles, chain, LiDAR readings, free space, paths, ...)
//! and painted back to front by `map/paint.rs`.

use super::legend::{LegendEntry, Marker, Swatch};
use super::{
    Bounds, FigureStyle, GROUND_STATION_SENSOR_COLOR, KNOWN_EDGE, KNOWN_FILL, OBSTACLE_ALPHA,
    POLYGON_ALPHA, PlotError, Projection, UNKNOWN_EDGE, UNKNOWN_FILL, darken, drone_color, lighten,
    render_buffer, render_file, sensor_color,
};
use plotters::prelude::*;
use std::path::Path;
use stem_core::Vec2;
use stem_core::freespace::{MergedReading, PairPolygon};
use stem_core::geometry::{ConvexPolygon, Ellipse};
use stem_core::lidar::{GROUND_STATION_SENSOR, Scan};
use stem_core::scenario::Obstacle;

mod paint;

/// One thing drawn on the map, in data units.
#[derive(Clone, Debug)]
enum Layer {
    Ellipse {
        e: Ellipse,
        known: bool,
    },
    Polygon {
        vertices: Vec<Vec2>,
        color: RGBColor,
    },
    DashedEllipse {
        e: Ellipse,
        color: RGBColor,
    },
    /// A dashed polyline (closed if its first and last points coincide).
    #[cfg_attr(not(test), allow(dead_code))] // used by the docs figures (tests) only
    DashedLine {
        points: Vec<Vec2>,
        color: RGBColor,
    },
    /// Text centred on a point, on a translucent white box, above everything.
    #[cfg_attr(not(test), allow(dead_code))] // used by the docs figures (tests) only
    Text {
        p: Vec2,
        text: String,
        color: RGBColor,
    },
    Scan {
        scan: Scan,
        color: RGBColor,
        max_range: bool,
    },
    /// Free points of one colour (merged LiDAR readings); `widen`: they enlarge the view.
    Dots {
        points: Vec<Vec2>,
        color: RGBColor,
        radius: f64,
        widen: bool,
    },
    Path {
        points: Vec<Vec2>,
        color: RGBColor,
        radius: f64,
    },
    Trajectory {
        points: Vec<Vec2>,
        color: RGBColor,
        /// A marker at every point (predicted trajectories), with its size in pixels.
        marker: Option<(Marker, f64)>,
    },
    Segments {
        segments: Vec<(Vec2, Vec2)>,
        color: RGBColor,
        width: u32,
    },
    Point {
        p: Vec2,
        marker: Marker,
        color: RGBColor,
        size: f64,
        label: Option<String>,
        /// Label centred under the marker instead of beside it, up right.
        label_below: bool,
        /// Painted above every other layer (the chain: drones and ground station).
        on_top: bool,
    },
}

impl Layer {
    /// Painting order, back to front.
    fn z(&self) -> u8 {
        match self {
            Layer::Ellipse { .. } => 0,
            Layer::Polygon { .. } => 1,
            Layer::DashedEllipse { .. } | Layer::DashedLine { .. } => 2,
            Layer::Text { .. } => 11,
            Layer::Scan {
                max_range: true, ..
            } => 3,
            Layer::Scan {
                max_range: false, ..
            } => 4,
            Layer::Dots { widen: false, .. } => 3,
            Layer::Dots { widen: true, .. } => 4,
            Layer::Path { .. } => 5,
            Layer::Trajectory { .. } => 6,
            Layer::Segments { .. } => 7,
            Layer::Point {
                marker: Marker::Dot,
                ..
            } => 8,
            Layer::Point { on_top: false, .. } => 9,
            Layer::Point { on_top: true, .. } => 10,
        }
    }

    /// Adds the layer to the view box. Max-range LiDAR readings do not widen the view.
    fn extend(&self, b: &mut Bounds) {
        match self {
            Layer::Ellipse { e, .. } | Layer::DashedEllipse { e, .. } => {
                b.include_bounds(&Bounds::of_ellipse(e));
            }
            Layer::Polygon { vertices: v, .. }
            | Layer::Path { points: v, .. }
            | Layer::Trajectory { points: v, .. }
            | Layer::Dots {
                points: v,
                widen: true,
                ..
            } => v.iter().for_each(|p| b.include_point(*p)),
            Layer::Dots { widen: false, .. } => {}
            Layer::Scan {
                scan, max_range, ..
            } => {
                if !max_range {
                    (0..scan.len()).filter(|i| !scan.is_max(*i)).for_each(|i| {
                        b.include_point(scan.point(i));
                    });
                }
            }
            Layer::Segments { segments, .. } => segments.iter().for_each(|(p, q)| {
                b.include_point(*p);
                b.include_point(*q);
            }),
            Layer::Point { p, .. } | Layer::Text { p, .. } => b.include_point(*p),
            Layer::DashedLine { points, .. } => points.iter().for_each(|p| b.include_point(*p)),
        }
    }
}

/// Boundary of `e` as `n` points (not closed).
fn ellipse_outline(e: &Ellipse, n: usize) -> Vec<Vec2> {
    (0..n)
        .map(|k| e.boundary_point(std::f64::consts::TAU * k as f64 / n as f64))
        .collect()
}

/// A map of the world in metres, equal aspect, with a legend right of it.
///
/// Collect layers with the builder methods (each returns `&mut Self`), then call
/// [`WorldMap::save`]. Every layer adds its legend entry the first time it is used.
#[derive(Clone, Debug)]
pub struct WorldMap {
    title: String,
    style: FigureStyle,
    layers: Vec<Layer>,
    /// Legend rows with their rank: rows are listed by rank, then in the order added.
    legend: Vec<(u8, LegendEntry)>,
    /// Metres added around the bounding box (at least this, or 4% of its larger side).
    pad: f64,
}

/// Marker sizes on the map, pixels (circumradius).
const DRONE_PX: f64 = 13.0;
const TARGET_PX: f64 = 9.0;
const STAR_PX: f64 = 14.0;
const GOAL_PX: f64 = 5.0;
/// Size of the crosses of the leader's mission targets in the run figures.
const CROSS_PX: f64 = 14.0;
const HIT_PX: f64 = 2.5;
/// Dot radius of the first pair's merged readings; later pairs' dots are smaller.
const READING_PX: f64 = 4.2;
/// Cross size of the MPC's predicted positions.
const PREDICTED_PX: f64 = 5.0;
const MAX_RANGE_PX: f64 = 1.0;
/// How far towards white max-range readings are faded.
const MAX_RANGE_FADE: f64 = 0.55;

impl WorldMap {
    /// An empty map titled `title`, default [`FigureStyle`] (1200 x 1000).
    pub fn new(title: impl Into<String>) -> Self {
        Self::with_style(title, FigureStyle::default())
    }

    /// An empty map titled `title` with `style`.
    pub fn with_style(title: impl Into<String>, style: FigureStyle) -> Self {
        Self {
            title: title.into(),
            style,
            layers: Vec::new(),
            legend: Vec::new(),
            pad: 1.0,
        }
    }

    /// Adds a legend row of `rank` unless its label exists. Ranks: 0 obstacles, 1 ground
    /// station, 2 drones, 3 tethers, 4 targets, 5 goals, 6 polytopes, 7 ellipses, 8 paths,
    /// 9 trajectories, 10-11 LiDAR, 12 rows added by hand.
    fn add_legend(&mut self, rank: u8, label: impl Into<String>, swatch: Swatch) {
        let label = label.into();
        if !self.legend.iter().any(|(_, e)| e.label == label) {
            self.legend.push((rank, LegendEntry { label, swatch }));
        }
    }

    /// Sets the minimum margin in metres around everything drawn (default 1 m).
    #[cfg_attr(not(test), allow(dead_code))] // used by the docs figures (tests) only
    pub fn pad(&mut self, metres: f64) -> &mut Self {
        if metres.is_finite() && metres >= 0.0 {
            self.pad = metres;
        }
        self
    }

    /// Adds a legend row by hand (ignored if the label exists).
    pub fn legend_entry(&mut self, label: impl Into<String>, swatch: Swatch) -> &mut Self {
        self.add_legend(12, label, swatch);
        self
    }

    /// A filled ellipse: blue if `known`, red otherwise, translucent, darker outline.
    pub fn obstacle(&mut self, e: &Ellipse, known: bool) -> &mut Self {
        let (label, fill, edge) = if known {
            ("known obstacle", KNOWN_FILL, KNOWN_EDGE)
        } else {
            ("unknown obstacle", UNKNOWN_FILL, UNKNOWN_EDGE)
        };
        self.add_legend(
            0,
            label,
            Swatch::Fill {
                fill,
                alpha: OBSTACLE_ALPHA,
                edge,
            },
        );
        self.layers.push(Layer::Ellipse { e: *e, known });
        self
    }

    /// Every obstacle of a scenario, known in blue and unknown in red.
    pub fn obstacles(&mut self, obstacles: &[Obstacle]) -> &mut Self {
        // Known first so the legend lists them first.
        for o in obstacles
            .iter()
            .filter(|o| o.known)
            .chain(obstacles.iter().filter(|o| !o.known))
        {
            self.obstacle(&o.ellipse, o.known);
        }
        self
    }

    /// The ground station: a black triangle labelled "GS".
    pub fn ground_station(&mut self, p: Vec2) -> &mut Self {
        self.add_legend(
            1,
            "ground station",
            Swatch::Marker {
                marker: Marker::Triangle,
                color: BLACK,
                size: DRONE_PX * 0.8,
            },
        );
        self.layers.push(Layer::Point {
            p,
            marker: Marker::Triangle,
            color: BLACK,
            size: DRONE_PX,
            label: Some("GS".into()),
            label_below: true,
            on_top: true,
        });
        self
    }

    /// The drones at `positions` (leader first): triangles in the drone colours, labelled
    /// "1", "2", ...; one legend row per drone.
    pub fn drones(&mut self, positions: &[Vec2]) -> &mut Self {
        for (k, p) in positions.iter().enumerate() {
            let i = k + 1;
            let color = drone_color(i);
            let label = if i == 1 {
                "drone 1 (leader)".to_string()
            } else {
                format!("drone {i}")
            };
            self.add_legend(
                2,
                label,
                Swatch::Marker {
                    marker: Marker::Triangle,
                    color,
                    size: DRONE_PX * 0.8,
                },
            );
            self.layers.push(Layer::Point {
                p: *p,
                marker: Marker::Triangle,
                color,
                size: DRONE_PX,
                label: Some(i.to_string()),
                label_below: false,
                on_top: true,
            });
        }
        self
    }

    /// The tethers of the chain: black segments joining drone `i` to `i + 1`, and drone `Nd`
    /// to the ground station `gs`.
    pub fn tethers(&mut self, gs: Vec2, positions: &[Vec2]) -> &mut Self {
        if positions.is_empty() {
            return self;
        }
        self.add_legend(
            3,
            "tether",
            Swatch::Line {
                color: BLACK,
                width: 2,
            },
        );
        let mut segments: Vec<(Vec2, Vec2)> = positions.windows(2).map(|w| (w[0], w[1])).collect();
        if let Some(last) = positions.last() {
            segments.push((*last, gs));
        }
        self.layers.push(Layer::Segments {
            segments,
            color: BLACK,
            width: 2,
        });
        self
    }

    /// The readings of LiDAR `sensor` (0 = ground station, `i` = drone `i`): hits as dots in
    /// the sensor's colour; beams that hit nothing (range `R_L`) as small lighter dots that do
    /// not widen the view and are left out where they fall outside it.
    pub fn lidar(&mut self, sensor: usize, scan: &Scan) -> &mut Self {
        self.lidar_hits(sensor, scan);
        if (0..scan.len()).any(|i| scan.is_max(i)) {
            let color = sensor_color(sensor);
            let gs = sensor == GROUND_STATION_SENSOR;
            let r_l = fmt_num(scan.range_max);
            let faded = lighten(color, MAX_RANGE_FADE);
            self.lidar_legend(11, "LiDAR no hit", faded, gs, MAX_RANGE_PX + 0.5, |_| {
                format!("LiDAR no hit (at R_L = {r_l} m)")
            });
            self.layers.push(Layer::Scan {
                scan: scan.clone(),
                color,
                max_range: true,
            });
        }
        self
    }

    /// Only the hits of LiDAR `sensor` (see [`WorldMap::lidar`]); beams that hit nothing are
    /// left out.
    pub fn lidar_hits(&mut self, sensor: usize, scan: &Scan) -> &mut Self {
        if (0..scan.len()).any(|i| !scan.is_max(i)) {
            let color = sensor_color(sensor);
            let gs = sensor == GROUND_STATION_SENSOR;
            self.lidar_legend(10, "LiDAR hits", color, gs, HIT_PX, |gs_seen| {
                if gs_seen {
                    "LiDAR hits (GS grey)".to_string()
                } else {
                    "LiDAR hits".to_string()
                }
            });
            self.layers.push(Layer::Scan {
                scan: scan.clone(),
                color,
                max_range: false,
            });
        }
        self
    }

    /// Adds `color` to the dots of the LiDAR legend row whose label starts with `key` (at most
    /// four drone colours, then the ground station's grey), relabelling it with `label`.
    fn lidar_legend(
        &mut self,
        rank: u8,
        key: &str,
        color: RGBColor,
        gs: bool,
        radius: f64,
        label: impl Fn(bool) -> String,
    ) {
        const MAX_DRONE_DOTS: usize = 4;
        let row = self
            .legend
            .iter_mut()
            .map(|(_, e)| e)
            .find(|e| e.label.starts_with(key));
        let Some(row) = row else {
            self.add_legend(
                rank,
                label(gs),
                Swatch::Dots {
                    colors: vec![color],
                    radius,
                },
            );
            return;
        };
        if let Swatch::Dots { colors, .. } = &mut row.swatch {
            let grey = lighten(GROUND_STATION_SENSOR_COLOR, MAX_RANGE_FADE);
            let is_grey = |c: &RGBColor| *c == GROUND_STATION_SENSOR_COLOR || *c == grey;
            let gs_seen = gs || colors.iter().any(is_grey);
            if !colors.contains(&color) {
                if gs {
                    colors.push(color);
                } else if colors.iter().filter(|c| !is_grey(c)).count() < MAX_DRONE_DOTS {
                    let at = colors.iter().position(is_grey).unwrap_or(colors.len());
                    colors.insert(at, color);
                }
            }
            row.label = label(gs_seen);
        }
    }

    /// The leader's mission targets, visited in order: stars in the leader's colour labelled
    /// "T1", "T2", ...
    pub fn leader_targets(&mut self, targets: &[Vec2]) -> &mut Self {
        self.leader_targets_as(targets, Marker::Star)
    }

    /// The leader's mission targets drawn with `marker` (a [`Marker::Cross`] keeps them apart
    /// from the stars of the configurations C*), labelled "T1", "T2", ...
    pub fn leader_targets_as(&mut self, targets: &[Vec2], marker: Marker) -> &mut Self {
        if targets.is_empty() {
            return self;
        }
        let color = drone_color(1);
        let size = if marker == Marker::Cross {
            CROSS_PX
        } else {
            STAR_PX
        };
        self.add_legend(
            4,
            "leader target (in order)",
            Swatch::Marker {
                marker,
                color,
                size: size * 0.8,
            },
        );
        for (k, t) in targets.iter().enumerate() {
            self.layers.push(Layer::Point {
                p: *t,
                marker,
                color,
                size,
                label: Some(format!("T{}", k + 1)),
                label_below: false,
                on_top: false,
            });
        }
        self
    }

    /// A configuration `C` (leader first), one marker per drone in the drone colours: use
    /// [`Marker::BigDot`] for the tracked targets `C*` and [`Marker::Star`] for a planner's
    /// optimal configuration. `legend` names the set ("targets C*").
    pub fn configuration(&mut self, c: &[Vec2], marker: Marker, legend: &str) -> &mut Self {
        let size = if marker == Marker::Star {
            STAR_PX
        } else {
            TARGET_PX
        };
        self.add_legend(
            4,
            legend,
            Swatch::Marker {
                marker,
                color: drone_color(1),
                size: size * 0.8,
            },
        );
        for (k, p) in c.iter().enumerate() {
            self.layers.push(Layer::Point {
                p: *p,
                marker,
                color: drone_color(k + 1),
                size,
                label: None,
                label_below: false,
                on_top: false,
            });
        }
        self
    }

    /// The goals `x_g` of the drones (leader first): small dots in the drone colours.
    pub fn goals(&mut self, goals: &[Vec2]) -> &mut Self {
        self.add_legend(
            5,
            "goals x_g",
            Swatch::Marker {
                marker: Marker::Dot,
                color: drone_color(1),
                size: GOAL_PX,
            },
        );
        for (k, p) in goals.iter().enumerate() {
            self.layers.push(Layer::Point {
                p: *p,
                marker: Marker::Dot,
                color: drone_color(k + 1),
                size: GOAL_PX,
                label: None,
                label_below: false,
                on_top: false,
            });
        }
        self
    }

    /// A filled translucent polygon (vertices in order) with an outline in `color`.
    pub fn polygon(&mut self, vertices: &[Vec2], color: RGBColor) -> &mut Self {
        if vertices.len() >= 3 {
            self.layers.push(Layer::Polygon {
                vertices: vertices.to_vec(),
                color,
            });
        }
        self
    }

    /// The free-space polytopes `D_j`, one per tether: `D_j` in the colour of drone `j`.
    pub fn polytopes(&mut self, polytopes: &[ConvexPolygon]) -> &mut Self {
        if !polytopes.is_empty() {
            self.add_legend(
                6,
                "polytope D_j (colour of drone j)",
                Swatch::Fill {
                    fill: drone_color(1),
                    alpha: POLYGON_ALPHA * 1.5,
                    edge: drone_color(1),
                },
            );
        }
        for (k, poly) in polytopes.iter().enumerate() {
            self.polygon(&poly.vertices, drone_color(k + 1));
        }
        self
    }

    /// An ellipse drawn as a dashed outline in `color` (free-space optimal ellipses).
    pub fn dashed_ellipse(&mut self, e: &Ellipse, color: RGBColor) -> &mut Self {
        self.layers.push(Layer::DashedEllipse { e: *e, color });
        self
    }

    /// The obstacles the LiDARs mapped and the planner avoided (`on_unknown = "replan"`),
    /// dashed dark red, as `[cx, cy, a, b, angle]` rows.
    pub fn mapped_obstacles(&mut self, rows: &[[f64; 5]]) -> &mut Self {
        let color = RGBColor(150, 20, 20);
        let mut any = false;
        for e in rows.iter().filter_map(stem_core::map::row_ellipse) {
            self.dashed_ellipse(&e, color);
            any = true;
        }
        if any {
            self.add_legend(0, "mapped obstacle (replan)", Swatch::Dashed { color });
        }
        self
    }

    /// The free-space optimal LP ellipses, one per tether (`None` where the LP had no
    /// solution), dashed in the colour of drone `j`.
    pub fn optimal_ellipses(&mut self, ellipses: &[Option<Ellipse>]) -> &mut Self {
        if ellipses.iter().any(Option::is_some) {
            self.add_legend(7, "optimal LP ellipse", Swatch::Dashed { color: BLACK });
        }
        for (k, e) in ellipses.iter().enumerate() {
            if let Some(e) = e {
                self.dashed_ellipse(e, darken(drone_color(k + 1), 0.2));
            }
        }
        self
    }

    /// A path `Γ`: small black dots, legend "path Γ".
    pub fn path(&mut self, points: &[Vec2]) -> &mut Self {
        self.samples(points, "path Γ", BLACK, 2.0)
    }

    /// Path samples as dots of `radius` pixels in `color`, with the legend row `legend` (e.g. a
    /// backtrack path next to the path `Γ`). Drawn under the tethers and the chain.
    pub fn samples(
        &mut self,
        points: &[Vec2],
        legend: &str,
        color: RGBColor,
        radius: f64,
    ) -> &mut Self {
        self.add_legend(
            8,
            legend,
            Swatch::Marker {
                marker: Marker::Dot,
                color,
                size: radius.max(2.5),
            },
        );
        self.layers.push(Layer::Path {
            points: points.to_vec(),
            color,
            radius,
        });
        self
    }

    /// The trajectory of drone `drone` (1-based): a polyline in its colour.
    pub fn trajectory(&mut self, drone: usize, points: &[Vec2]) -> &mut Self {
        self.add_legend(
            9,
            "trajectory (drone colour)",
            Swatch::Line {
                color: drone_color(1),
                width: 2,
            },
        );
        self.layers.push(Layer::Trajectory {
            points: points.to_vec(),
            color: drone_color(drone),
            marker: None,
        });
        self
    }

    /// The trajectory the MPC predicts for drone `drone` (1-based) over its horizon, first
    /// point the current position: a line with a cross at every predicted position, in the
    /// drone's colour (the thesis's "line with '*'", figures 4.2 and 4.9).
    pub fn predicted(&mut self, drone: usize, points: &[Vec2]) -> &mut Self {
        self.add_legend(
            9,
            "MPC prediction",
            Swatch::LineMarker {
                color: drone_color(1),
                marker: Marker::Cross,
                size: PREDICTED_PX,
            },
        );
        self.layers.push(Layer::Trajectory {
            points: points.to_vec(),
            color: darken(drone_color(drone), 0.15),
            marker: Some((Marker::Cross, PREDICTED_PX)),
        });
        self
    }

    /// A polyline in `color` without a legend row.
    #[cfg_attr(not(test), allow(dead_code))] // used by the docs figures (tests) only
    pub fn polyline(&mut self, points: &[Vec2], color: RGBColor) -> &mut Self {
        self.layers.push(Layer::Trajectory {
            points: points.to_vec(),
            color,
            marker: None,
        });
        self
    }

    /// The merged readings `L_{j,j+1}` of pair `pair` (1-based, the tether of drone `pair`), as
    /// dots in the colour of drone `pair` (thesis figures 3.4, 4.2, 4.8). Readings that hit
    /// nothing (at `R_L` from their sensor) are drawn smaller and lighter, only if `no_hits`,
    /// and do not widen the view. Later pairs get smaller dots, so a reading shared by two
    /// pairs (a hit of the drone between them) shows as a dot in a ring.
    pub fn merged_readings(
        &mut self,
        pair: usize,
        readings: &[MergedReading],
        no_hits: bool,
    ) -> &mut Self {
        let color = drone_color(pair);
        let radius = (READING_PX - 0.8 * pair.saturating_sub(1) as f64).max(HIT_PX * 0.7);
        let hits: Vec<Vec2> = readings.iter().filter(|r| r.hit).map(|r| r.point).collect();
        if !hits.is_empty() {
            self.reading_legend(10, "merged readings L_j,j+1", color);
            self.layers.push(Layer::Dots {
                points: hits,
                color,
                radius,
                widen: true,
            });
        }
        let misses: Vec<Vec2> = readings
            .iter()
            .filter(|r| !r.hit)
            .map(|r| r.point)
            .collect();
        if no_hits && !misses.is_empty() {
            let faded = lighten(color, MAX_RANGE_FADE);
            self.reading_legend(11, "merged readings at R_L (no hit)", faded);
            self.layers.push(Layer::Dots {
                points: misses,
                color: faded,
                radius: MAX_RANGE_PX + 0.5,
                widen: false,
            });
        }
        self
    }

    /// Adds `color` to the dots of the legend row `label` (created at `rank` if missing), at
    /// most four colours.
    fn reading_legend(&mut self, rank: u8, label: &str, color: RGBColor) {
        let row = self
            .legend
            .iter_mut()
            .map(|(_, e)| e)
            .find(|e| e.label == label);
        match row {
            Some(LegendEntry {
                swatch: Swatch::Dots { colors, .. },
                ..
            }) => {
                if colors.len() < 4 && !colors.contains(&color) {
                    colors.push(color);
                }
            }
            Some(_) => {}
            None => self.add_legend(
                rank,
                label,
                Swatch::Dots {
                    colors: vec![color],
                    radius: HIT_PX,
                },
            ),
        }
    }

    /// The free space of a chain (thesis figures 3.4-3.6, 4.1): for every pair `j` (tether
    /// `j`), the polygon `D_j` translucent and its optimal LP ellipse dashed, both in the colour
    /// of drone `j`, and the merged readings `merged[j]` as in [`WorldMap::merged_readings`]
    /// (`no_hits`: also the readings at `R_L`). `merged` may be shorter than `pairs` (or
    /// empty: polygons and ellipses only).
    pub fn free_space(
        &mut self,
        pairs: &[PairPolygon],
        merged: &[Vec<MergedReading>],
        no_hits: bool,
    ) -> &mut Self {
        let polys: Vec<ConvexPolygon> = pairs.iter().map(|p| p.polygon.clone()).collect();
        let ellipses: Vec<Option<Ellipse>> = pairs.iter().map(|p| p.ellipse).collect();
        self.polytopes(&polys).optimal_ellipses(&ellipses);
        for (k, m) in merged.iter().enumerate() {
            self.merged_readings(k + 1, m, no_hits);
        }
        self
    }

    /// A dashed polyline in `color` without a legend row; repeat the first point at the end to
    /// close it.
    #[cfg_attr(not(test), allow(dead_code))] // used by the docs figures (tests) only
    pub fn dashed_polyline(&mut self, points: &[Vec2], color: RGBColor) -> &mut Self {
        if points.len() >= 2 {
            self.layers.push(Layer::DashedLine {
                points: points.to_vec(),
                color,
            });
        }
        self
    }

    /// `text` centred on `p` in `color`, on a translucent white box, drawn above everything
    /// (names of regions, e.g. triangle labels).
    #[cfg_attr(not(test), allow(dead_code))] // used by the docs figures (tests) only
    pub fn text(&mut self, p: Vec2, text: impl Into<String>, color: RGBColor) -> &mut Self {
        self.layers.push(Layer::Text {
            p,
            text: text.into(),
            color,
        });
        self
    }

    /// A single marker of `size` pixels, with an optional text label beside it.
    #[cfg_attr(not(test), allow(dead_code))] // used by the docs figures (tests) only
    pub fn point(
        &mut self,
        p: Vec2,
        marker: Marker,
        color: RGBColor,
        size: f64,
        label: Option<&str>,
    ) -> &mut Self {
        self.layers.push(Layer::Point {
            p,
            marker,
            color,
            size,
            label: label.map(str::to_string),
            label_below: false,
            on_top: false,
        });
        self
    }

    /// The bounding box of everything drawn, before padding (max-range LiDAR readings
    /// excluded).
    pub fn data_bounds(&self) -> Bounds {
        let mut b = Bounds::EMPTY;
        self.layers.iter().for_each(|l| l.extend(&mut b));
        b
    }

    /// The padded box to fit into the view.
    fn padded_bounds(&self) -> Bounds {
        let b = self.data_bounds();
        if b.is_empty() {
            return b;
        }
        b.padded(self.pad.max(0.04 * b.width().max(b.height())))
    }

    /// Draws the map into the PNG file `path` (parent directories are created). Returns the
    /// projection used, so callers can locate things in the picture.
    pub fn save(&self, path: &Path) -> Result<Projection, PlotError> {
        render_file(path, (self.style.width, self.style.height), |root| {
            self.paint(root)
        })
    }

    /// Draws the map into an RGB buffer (3 bytes per pixel, rows top to bottom) of the style's
    /// size; returns it with the projection used.
    #[cfg_attr(not(test), allow(dead_code))] // in-memory rendering, for tests
    pub fn render_rgb(&self) -> Result<(Vec<u8>, Projection), PlotError> {
        render_buffer((self.style.width, self.style.height), |root| {
            self.paint(root)
        })
    }
}

/// A number without trailing zeros: 8 -> "8", 2.5 -> "2.5".
fn fmt_num(v: f64) -> String {
    let s = format!("{v:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}
