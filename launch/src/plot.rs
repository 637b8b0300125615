//! A small drawing layer over plotters' bitmap backend: the world map and time series of the
//! thesis's figures (2.4, 2.6, 3.3-3.9, chapter 4).
//!
//! Two kinds of figure:
//!
//! - [`WorldMap`]: a map in metres with equal aspect (one metre is the same number of pixels
//!   along x and y, see [`equal_aspect`]). Layers are collected first ([`WorldMap::obstacles`],
//!   [`WorldMap::drones`], [`WorldMap::lidar`], ...), then [`WorldMap::save`] fits the view to
//!   the bounding box of everything drawn and paints the layers in a fixed back-to-front order
//!   (obstacles, polytopes, dashed ellipses, LiDAR, paths, trajectories, tethers, points,
//!   ground station, drones), whatever the order they were added in. The legend sits in a strip
//!   right of the map, so it never covers the chain.
//! - [`time_series`] and [`time_series_panels`]: one or more stacked panels sharing the time
//!   axis, with dashed horizontal bound lines ([`HLine`]).
//!
//! Colours: drone `i` (1-based, leader = 1) is drawn in [`drone_color`]`(i)`, a palette of 16
//! distinct colours that avoids the obstacle blue and red; sensor `i` uses the colour of its
//! drone and the ground-station sensor ([`GROUND_STATION_SENSOR`]) is grey. Text uses DejaVu
//! Sans, compiled into the binary (`launch/assets/`), so no system font is needed.
//!
//! Nothing here panics on bad data: non-finite coordinates are skipped, an empty figure gets a
//! unit view, and every failure is a [`PlotError`] naming the output file.
//!
//! A few items are used only by tests (the in-memory rendering [`WorldMap::render_rgb`] /
//! [`time_series_rgb`] and what checks its pixels) or only by the documentation figures, which
//! are drawn by tests (`docs/strategies.md`): they carry
//! `#[cfg_attr(not(test), allow(dead_code))]`, so an unused item anywhere else still warns.
//!
//! Where things are: this file holds what every figure shares (the embedded font, errors and
//! rendering, colours, the geometry of the view and its axes, the figure style and title);
//! `plot/legend.rs` the point markers, point labels and legends; `plot/map.rs` the world map
//! and its layers, painted by `plot/map/paint.rs`; `plot/time_series.rs` the stacked
//! time-series panels. Everything a caller uses is re-exported here (`crate::plot::WorldMap`).

use plotters::coord::Shift;
use plotters::coord::ranged1d::{KeyPointHint, NoDefaultFormatting, Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use stem_core::Vec2;
use stem_core::geometry::Ellipse;
use stem_core::lidar::GROUND_STATION_SENSOR;

mod legend;
mod map;
mod time_series;

pub use legend::{LegendEntry, Marker, Swatch};
pub use map::WorldMap;
#[allow(unused_imports)] // the type of `Series::kind`, which no caller names yet
pub use time_series::LineKind;
pub use time_series::{HLine, Panel, Series, VLine, time_series_panels};
#[cfg_attr(not(test), allow(unused_imports))]
// the one-panel shorthand and in-memory rendering
pub use time_series::{time_series, time_series_rgb};

/// Font family name the embedded DejaVu Sans is registered under.
pub const FONT: &str = "sans-serif";

/// DejaVu Sans (Bitstream Vera licence, see `launch/assets/LICENSE-DejaVu.txt`).
static DEJAVU_SANS: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers the embedded font once; false if it could not be parsed.
fn font_ready() -> bool {
    static READY: OnceLock<bool> = OnceLock::new();
    *READY.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, DEJAVU_SANS).is_ok()
    })
}

// ---------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------

/// What went wrong while producing a figure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlotErrorKind {
    /// The output file cannot be written: wrong extension, missing permission, a directory in
    /// the way. The user can fix it by choosing another path.
    Output,
    /// Drawing or encoding failed for another reason (an internal failure).
    Draw,
}

/// A figure could not be produced; the message names the output file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PlotError {
    /// The file that was being written (empty for in-memory rendering).
    pub path: PathBuf,
    /// Output or drawing failure.
    pub kind: PlotErrorKind,
    /// What happened, one line.
    pub message: String,
}

impl PlotError {
    fn output(path: &Path, message: impl Into<String>) -> Self {
        Self {
            path: path.to_path_buf(),
            kind: PlotErrorKind::Output,
            message: message.into(),
        }
    }

    fn draw(path: &Path, message: impl fmt::Display) -> Self {
        Self {
            path: path.to_path_buf(),
            kind: PlotErrorKind::Draw,
            message: message.to_string(),
        }
    }
}

impl fmt::Display for PlotError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.path.as_os_str().is_empty() {
            write!(f, "cannot draw the figure: {}", self.message)
        } else {
            write!(f, "cannot write {}: {}", self.path.display(), self.message)
        }
    }
}

impl std::error::Error for PlotError {}

/// Checks that `path` can receive a PNG: `.png` extension, parent directory created if missing,
/// file creatable. Leaves an empty file behind on success (the backend overwrites it).
fn prepare_output(path: &Path) -> Result<(), PlotError> {
    let is_png = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !is_png {
        return Err(PlotError::output(path, "the output must be a .png file"));
    }
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| {
            PlotError::output(
                path,
                format!("cannot create directory {}: {e}", parent.display()),
            )
        })?;
    }
    std::fs::File::create(path).map_err(|e| PlotError::output(path, e.to_string()))?;
    Ok(())
}

/// The root drawing area every figure is painted on (pixel coordinates, origin top left).
type Root<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// Renders `paint` into the PNG file `path` of `size` pixels.
fn render_file<T>(
    path: &Path,
    size: (u32, u32),
    paint: impl FnOnce(&Root<'_>) -> Result<T, String>,
) -> Result<T, PlotError> {
    if !font_ready() {
        return Err(PlotError::draw(path, "the embedded font cannot be loaded"));
    }
    check_size(path, size)?;
    prepare_output(path)?;
    let result = {
        let root = BitMapBackend::new(path, size).into_drawing_area();
        paint(&root).and_then(|out| root.present().map(|()| out).map_err(msg))
        // Dropping the backend saves whatever was drawn if `present` was not reached.
    };
    result.map_err(|e| {
        // No half-drawn figure left behind.
        let _ = std::fs::remove_file(path);
        PlotError::draw(path, e)
    })
}

/// Renders `paint` into an RGB buffer (3 bytes per pixel, row-major, top row first).
#[cfg_attr(not(test), allow(dead_code))] // in-memory rendering, for tests
fn render_buffer<T>(
    size: (u32, u32),
    paint: impl FnOnce(&Root<'_>) -> Result<T, String>,
) -> Result<(Vec<u8>, T), PlotError> {
    let none = Path::new("");
    if !font_ready() {
        return Err(PlotError::draw(none, "the embedded font cannot be loaded"));
    }
    check_size(none, size)?;
    let mut buf = vec![0u8; size.0 as usize * size.1 as usize * 3];
    let out = {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        let out = paint(&root).map_err(|e| PlotError::draw(none, e))?;
        root.present().map_err(|e| PlotError::draw(none, e))?;
        out
    };
    Ok((buf, out))
}

/// Smallest and largest accepted figure side, pixels.
pub const SIZE_RANGE: (u32, u32) = (200, 8_000);

fn check_size(path: &Path, (w, h): (u32, u32)) -> Result<(), PlotError> {
    let ok = |v: u32| (SIZE_RANGE.0..=SIZE_RANGE.1).contains(&v);
    if ok(w) && ok(h) {
        Ok(())
    } else {
        Err(PlotError::output(
            path,
            format!(
                "figure size {w}x{h} outside {}..={} pixels per side",
                SIZE_RANGE.0, SIZE_RANGE.1
            ),
        ))
    }
}

/// Turns any displayable plotters error into the message of a [`PlotError`].
fn msg<E: fmt::Display>(e: E) -> String {
    e.to_string()
}

// ---------------------------------------------------------------------------------------------
// Colours
// ---------------------------------------------------------------------------------------------

/// The 16 drone colours, drone 1 (leader) first. Chosen to be distinct from each other, dark
/// enough on white, and away from the obstacle blue and red.
pub const PALETTE: [RGBColor; 16] = [
    RGBColor(0, 150, 60),    // green
    RGBColor(255, 140, 0),   // orange
    RGBColor(148, 0, 211),   // violet
    RGBColor(0, 170, 190),   // teal
    RGBColor(210, 0, 130),   // magenta
    RGBColor(140, 90, 40),   // brown
    RGBColor(130, 185, 0),   // lime
    RGBColor(255, 105, 170), // pink
    RGBColor(0, 90, 70),     // dark green
    RGBColor(200, 160, 0),   // gold
    RGBColor(90, 60, 200),   // indigo
    RGBColor(120, 120, 0),   // olive
    RGBColor(0, 115, 150),   // petrol
    RGBColor(165, 50, 80),   // wine
    RGBColor(230, 90, 20),   // burnt orange
    RGBColor(190, 120, 255), // lilac
];

/// Colour of drone `drone` (1-based, leader = 1); wraps around after 16. Drone 0 (the ground
/// station's number as a sensor) is [`GROUND_STATION_SENSOR_COLOR`].
pub fn drone_color(drone: usize) -> RGBColor {
    if drone == 0 {
        GROUND_STATION_SENSOR_COLOR
    } else {
        PALETTE[(drone - 1) % PALETTE.len()]
    }
}

/// Colour of LiDAR sensor `sensor`: the colour of its drone, grey for the ground station.
pub fn sensor_color(sensor: usize) -> RGBColor {
    if sensor == GROUND_STATION_SENSOR {
        GROUND_STATION_SENSOR_COLOR
    } else {
        drone_color(sensor)
    }
}

/// Colour of the ground station's LiDAR readings.
pub const GROUND_STATION_SENSOR_COLOR: RGBColor = RGBColor(105, 105, 105);
/// Fill of known obstacles (drawn with [`OBSTACLE_ALPHA`]).
pub const KNOWN_FILL: RGBColor = RGBColor(60, 120, 230);
/// Outline of known obstacles.
pub const KNOWN_EDGE: RGBColor = RGBColor(10, 50, 150);
/// Fill of unknown obstacles (drawn with [`OBSTACLE_ALPHA`]).
pub const UNKNOWN_FILL: RGBColor = RGBColor(230, 50, 50);
/// Outline of unknown obstacles.
pub const UNKNOWN_EDGE: RGBColor = RGBColor(140, 15, 15);
/// Opacity of obstacle fills.
pub const OBSTACLE_ALPHA: f64 = 0.55;
/// Opacity of polytope fills.
pub const POLYGON_ALPHA: f64 = 0.22;

/// `c` moved towards white by `f` in `[0, 1]`.
pub fn lighten(c: RGBColor, f: f64) -> RGBColor {
    let f = f.clamp(0.0, 1.0);
    let l = |v: u8| (f64::from(v) + (255.0 - f64::from(v)) * f).round() as u8;
    RGBColor(l(c.0), l(c.1), l(c.2))
}

/// `c` moved towards black by `f` in `[0, 1]`.
pub fn darken(c: RGBColor, f: f64) -> RGBColor {
    let f = 1.0 - f.clamp(0.0, 1.0);
    let d = |v: u8| (f64::from(v) * f).round() as u8;
    RGBColor(d(c.0), d(c.1), d(c.2))
}

// ---------------------------------------------------------------------------------------------
// Geometry of the view
// ---------------------------------------------------------------------------------------------

/// An axis-aligned box in data units. A fresh [`Bounds::EMPTY`] contains nothing; including a
/// point makes it that point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    /// Smallest x.
    pub x_min: f64,
    /// Largest x.
    pub x_max: f64,
    /// Smallest y.
    pub y_min: f64,
    /// Largest y.
    pub y_max: f64,
}

impl Bounds {
    /// The box containing nothing.
    pub const EMPTY: Bounds = Bounds {
        x_min: f64::INFINITY,
        x_max: f64::NEG_INFINITY,
        y_min: f64::INFINITY,
        y_max: f64::NEG_INFINITY,
    };

    /// True if nothing was included.
    pub fn is_empty(&self) -> bool {
        !(self.x_min <= self.x_max && self.y_min <= self.y_max)
    }

    /// Grows the box to contain `(x, y)`; non-finite points are ignored.
    pub fn include(&mut self, x: f64, y: f64) {
        if x.is_finite() && y.is_finite() {
            self.x_min = self.x_min.min(x);
            self.x_max = self.x_max.max(x);
            self.y_min = self.y_min.min(y);
            self.y_max = self.y_max.max(y);
        }
    }

    /// Grows the box to contain `p`.
    pub fn include_point(&mut self, p: Vec2) {
        self.include(p.x, p.y);
    }

    /// Grows the box to contain `other`.
    pub fn include_bounds(&mut self, other: &Bounds) {
        if !other.is_empty() {
            self.include(other.x_min, other.y_min);
            self.include(other.x_max, other.y_max);
        }
    }

    /// Width (0 when empty).
    pub fn width(&self) -> f64 {
        if self.is_empty() {
            0.0
        } else {
            self.x_max - self.x_min
        }
    }

    /// Height (0 when empty).
    pub fn height(&self) -> f64 {
        if self.is_empty() {
            0.0
        } else {
            self.y_max - self.y_min
        }
    }

    /// True if `(x, y)` lies inside (boundary included).
    #[cfg_attr(not(test), allow(dead_code))] // in-memory rendering, for tests
    pub fn contains(&self, x: f64, y: f64) -> bool {
        x >= self.x_min && x <= self.x_max && y >= self.y_min && y <= self.y_max
    }

    /// The box grown by `pad` on every side.
    pub fn padded(&self, pad: f64) -> Bounds {
        Bounds {
            x_min: self.x_min - pad,
            x_max: self.x_max + pad,
            y_min: self.y_min - pad,
            y_max: self.y_max + pad,
        }
    }

    /// The exact bounding box of a rotated ellipse.
    pub fn of_ellipse(e: &Ellipse) -> Bounds {
        let (a, b) = e.semi_axes();
        let (s, c) = e.angle().sin_cos();
        let hx = ((a * c).powi(2) + (b * s).powi(2)).sqrt();
        let hy = ((a * s).powi(2) + (b * c).powi(2)).sqrt();
        let o = e.center();
        let mut out = Bounds::EMPTY;
        out.include(o.x - hx, o.y - hy);
        out.include(o.x + hx, o.y + hy);
        out
    }
}

/// The view of a map: `data` (already padded) widened along its shorter side, about its
/// centre, so that one data unit spans the same number of pixels along x and y on a plotting
/// area whose axes span `px_w` by `px_h` pixels. An empty `data` becomes the unit box around
/// the origin, and a zero extent is widened to one unit first. Pure; O(1).
pub fn equal_aspect(data: Bounds, px_w: f64, px_h: f64) -> Bounds {
    let mut b = if data.is_empty() {
        Bounds {
            x_min: -0.5,
            x_max: 0.5,
            y_min: -0.5,
            y_max: 0.5,
        }
    } else {
        data
    };
    for (lo, hi) in [(&mut b.x_min, &mut b.x_max), (&mut b.y_min, &mut b.y_max)] {
        if *hi - *lo <= 0.0 {
            *lo -= 0.5;
            *hi += 0.5;
        }
    }
    let (px_w, px_h) = (px_w.max(1.0), px_h.max(1.0));
    // Units per pixel: the larger of the two, so that everything fits.
    let upp = (b.width() / px_w).max(b.height() / px_h);
    let (cx, cy) = ((b.x_min + b.x_max) / 2.0, (b.y_min + b.y_max) / 2.0);
    let (hw, hh) = (upp * px_w / 2.0, upp * px_h / 2.0);
    Bounds {
        x_min: cx - hw,
        x_max: cx + hw,
        y_min: cy - hh,
        y_max: cy + hh,
    }
}

/// The "nice" tick step (1, 2, 2.5 or 5 times a power of ten) giving at most `max_ticks`
/// intervals over `span`. Returns 1 for a non-positive or non-finite span.
pub fn nice_step(span: f64, max_ticks: usize) -> f64 {
    if !(span.is_finite() && span > 0.0) {
        return 1.0;
    }
    let raw = span / max_ticks.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw * (1.0 - 1e-9))
        .unwrap_or(10.0 * mag)
}

/// Multiples of `step` inside `[lo, hi]`.
fn ticks(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    // At most 1000 ticks, whatever the inputs (a guard; callers ask for about ten).
    (first..=last).take(1000).map(|k| k as f64 * step).collect()
}

/// Decimals needed to print multiples of `step` exactly (0 for integers, 1 for 2.5, ...).
fn decimals(step: f64) -> usize {
    (0..6)
        .find(|d| ((step * 10f64.powi(*d)).round() - step * 10f64.powi(*d)).abs() < 1e-6)
        .unwrap_or(6) as usize
}

/// Splits the polyline `points` into dashes: segments of `dash` length separated by gaps of
/// `gap`, lengths measured after scaling x by `scale.0` and y by `scale.1` (pixels per unit),
/// so dashes look the same on any axis. The pattern continues across vertices. Returns the
/// dashes in data units; O(points + dashes). Non-positive `dash` yields the segments unbroken.
pub fn dash_segments(
    points: &[(f64, f64)],
    dash: f64,
    gap: f64,
    scale: (f64, f64),
) -> Vec<[(f64, f64); 2]> {
    let mut out = Vec::new();
    if dash <= 0.0 || !(scale.0 > 0.0 && scale.1 > 0.0) {
        out.extend(points.windows(2).map(|w| [w[0], w[1]]));
        return out;
    }
    let gap = gap.max(0.0);
    let period = dash + gap;
    let mut phase = 0.0; // distance travelled within the current period
    for w in points.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = (((b.0 - a.0) * scale.0).powi(2) + ((b.1 - a.1) * scale.1).powi(2)).sqrt();
        if !(len.is_finite() && len > 0.0) {
            continue;
        }
        let at = |s: f64| {
            let t = (s / len).clamp(0.0, 1.0);
            (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t)
        };
        let mut s = 0.0;
        while s < len {
            if phase < dash {
                let end = (s + dash - phase).min(len);
                out.push([at(s), at(end)]);
                phase += end - s;
                s = end;
            } else {
                let end = (s + period - phase).min(len);
                phase += end - s;
                s = end;
            }
            if phase >= period - 1e-12 {
                phase = 0.0;
            }
        }
    }
    out
}

/// A linear axis whose grid lines and labels sit at given ticks (the same step on x and y of
/// the map), printed with a fixed number of decimals.
struct TickedAxis {
    inner: RangedCoordf64,
    ticks: Vec<f64>,
    decimals: usize,
}

impl TickedAxis {
    fn new(lo: f64, hi: f64, ticks: Vec<f64>, decimals: usize) -> Self {
        Self {
            inner: (lo..hi).into(),
            ticks,
            decimals,
        }
    }

    /// Ticks at a nice step, about one every `px_per_tick` of the axis' `px` pixels.
    fn spaced(lo: f64, hi: f64, px: u32, px_per_tick: u32) -> Self {
        let step = nice_step(hi - lo, (px / px_per_tick.max(1)).max(2) as usize);
        Self::new(lo, hi, ticks(lo, hi, step), decimals(step))
    }
}

/// The layout of every chart in this module on `area`: small margins right and on top, label
/// areas of `x_label_h` pixels under the x axis and `y_label_w` left of the y axis.
fn chart_builder<'a, 'b>(
    area: &'a Root<'b>,
    x_label_h: u32,
    y_label_w: u32,
    px: f64,
) -> ChartBuilder<'a, 'a, BitMapBackend<'b>> {
    let mut builder = ChartBuilder::on(area);
    builder
        .margin_right((px * 1.2) as u32)
        .margin_top((px * 0.6) as u32)
        .x_label_area_size(x_label_h)
        .y_label_area_size(y_label_w);
    builder
}

/// Size in pixels of the plotting area a chart gets on `area` with these label areas (the
/// layout of [`chart_builder`]), measured on a throw-away chart.
fn plot_size(
    area: &Root<'_>,
    x_label_h: u32,
    y_label_w: u32,
    px: f64,
) -> Result<(u32, u32), String> {
    let probe = chart_builder(area, x_label_h, y_label_w, px)
        .build_cartesian_2d(0f64..1f64, 0f64..1f64)
        .map_err(msg)?;
    Ok(probe.plotting_area().dim_in_pixel())
}

impl Ranged for TickedAxis {
    type FormatOption = NoDefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.inner.map(value, limit)
    }

    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            Vec::new()
        } else {
            self.ticks.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.inner.range()
    }
}

impl ValueFormatter<f64> for TickedAxis {
    fn format(value: &f64) -> String {
        format!("{value}")
    }

    fn format_ext(&self, value: &f64) -> String {
        // Avoid "-0".
        let v = if value.abs() < 1e-9 { 0.0 } else { *value };
        format!("{:.*}", self.decimals, v)
    }
}

/// Maps data coordinates to pixels of a rendered figure, as plotters does for the plotting
/// area: `x_min` to the left edge pixel, `x_max` to the right one, `y_max` to the top row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projection {
    /// The data box shown.
    pub bounds: Bounds,
    /// Pixel column of `x_min` and of `x_max`.
    pub px_x: (i32, i32),
    /// Pixel row of `y_min` (bottom) and of `y_max` (top).
    pub px_y: (i32, i32),
}

impl Projection {
    /// Pixel position of `(x, y)`, sub-pixel.
    pub fn project(&self, x: f64, y: f64) -> (f64, f64) {
        let b = &self.bounds;
        let fx = (x - b.x_min) / (b.x_max - b.x_min);
        let fy = (y - b.y_min) / (b.y_max - b.y_min);
        (
            f64::from(self.px_x.0) + fx * f64::from(self.px_x.1 - self.px_x.0),
            f64::from(self.px_y.0) + fy * f64::from(self.px_y.1 - self.px_y.0),
        )
    }

    /// Pixel of `p`, rounded.
    #[cfg_attr(not(test), allow(dead_code))] // in-memory rendering, for tests
    pub fn pixel(&self, p: Vec2) -> (i32, i32) {
        let (x, y) = self.project(p.x, p.y);
        (x.round() as i32, y.round() as i32)
    }

    /// Pixels per data unit along x and y (positive).
    pub fn scale(&self) -> (f64, f64) {
        let b = &self.bounds;
        (
            f64::from((self.px_x.1 - self.px_x.0).abs()) / (b.x_max - b.x_min),
            f64::from((self.px_y.1 - self.px_y.0).abs()) / (b.y_max - b.y_min),
        )
    }

    fn from_area<X>(area: &DrawingArea<BitMapBackend<'_>, X>, bounds: Bounds) -> Self
    where
        X: plotters::coord::CoordTranslate,
    {
        let (xr, yr) = area.get_pixel_range();
        Projection {
            bounds,
            px_x: (xr.start, xr.end - 1),
            px_y: (yr.end - 1, yr.start),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Figure style, text and frame
// ---------------------------------------------------------------------------------------------

/// Size and typography of a figure.
#[derive(Clone, Debug, PartialEq)]
pub struct FigureStyle {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Tick labels, legend and point labels, pixels.
    pub font_px: f64,
    /// Title, pixels.
    pub title_px: f64,
    /// Empty border around the figure, pixels.
    pub margin: u32,
}

impl Default for FigureStyle {
    /// 1200 x 1000 pixels, 18 px text, 24 px title.
    fn default() -> Self {
        Self {
            width: 1200,
            height: 1000,
            font_px: 18.0,
            title_px: 24.0,
            margin: 16,
        }
    }
}

impl FigureStyle {
    /// The default style at another size.
    pub fn sized(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            ..Self::default()
        }
    }
}

/// The text style of `px` pixels in the embedded font, black.
fn font(px: f64) -> TextStyle<'static> {
    TextStyle::from((FONT, px).into_font()).color(&BLACK)
}

/// `title`, cut at a word and ended with an ellipsis where it is wider than `max_w` pixels in
/// the title font (a long run message would run off both sides of the figure).
fn fit_title(root: &Root<'_>, title: &str, px: f64, max_w: u32) -> String {
    let style = font(px);
    let fits = |t: &str| {
        root.estimate_text_size(t, &style)
            .map_or(true, |(w, _)| w <= max_w)
    };
    if fits(title) {
        return title.to_string();
    }
    let words: Vec<&str> = title.split(' ').collect();
    for n in (1..words.len()).rev() {
        let t = format!("{} …", words[..n].join(" "));
        if fits(&t) {
            return t;
        }
    }
    title.to_string()
}

/// Paints the figure's background white and its title (cut to fit, see [`fit_title`]) inside
/// the style's margin; returns the area under the title, where the charts and legends go.
fn titled_body<'a>(root: &Root<'a>, title: &str, style: &FigureStyle) -> Result<Root<'a>, String> {
    root.fill(&WHITE).map_err(msg)?;
    let area = root.margin(style.margin, style.margin, style.margin, style.margin);
    let (aw, _) = area.dim_in_pixel();
    let title = fit_title(root, title, style.title_px, aw);
    area.titled(&title, font(style.title_px)).map_err(msg)
}

/// The pixels between a chart and the legend strip right of it (none without a legend).
fn legend_gap(legend_w: u32, px: f64) -> u32 {
    if legend_w > 0 { (px as u32).max(8) } else { 0 }
}

/// A thin grey frame around a plotting area given by its pixel ranges.
fn frame(
    root: &Root<'_>,
    (xr, yr): (std::ops::Range<i32>, std::ops::Range<i32>),
) -> Result<(), String> {
    root.draw(&Rectangle::new(
        [(xr.start, yr.start), (xr.end - 1, yr.end - 1)],
        RGBColor(90, 90, 90).stroke_width(1),
    ))
    .map_err(msg)
}

#[cfg(test)]
mod tests;
