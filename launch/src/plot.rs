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

use plotters::coord::Shift;
use plotters::coord::ranged1d::{KeyPointHint, NoDefaultFormatting, Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::FontStyle;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use stem_core::Vec2;
use stem_core::freespace::{MergedReading, PairPolygon};
use stem_core::geometry::{ConvexPolygon, Ellipse};
use stem_core::lidar::{GROUND_STATION_SENSOR, Scan};
use stem_core::scenario::Obstacle;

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

/// Size in pixels of the plotting area a chart gets on `area` with these label areas (the
/// layout of every chart in this module), measured on a throw-away chart.
fn plot_size(
    area: &Root<'_>,
    x_label_h: u32,
    y_label_w: u32,
    px: f64,
) -> Result<(u32, u32), String> {
    let probe = ChartBuilder::on(area)
        .margin_right((px * 1.2) as u32)
        .margin_top((px * 0.6) as u32)
        .x_label_area_size(x_label_h)
        .y_label_area_size(y_label_w)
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
// Style, markers, legend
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
fn push_legend(legend: &mut Vec<LegendEntry>, label: impl Into<String>, swatch: Swatch) {
    let label = label.into();
    if !legend.iter().any(|e| e.label == label) {
        legend.push(LegendEntry { label, swatch });
    }
}

fn font(px: f64) -> TextStyle<'static> {
    TextStyle::from((FONT, px).into_font()).color(&BLACK)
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
fn draw_marker(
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
type LabelBox = (i32, i32, i32, i32);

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
struct PendingLabel {
    text: String,
    /// Pixel position of the marker.
    at: (f64, f64),
    /// Marker size, pixels.
    size: f64,
    /// Centred below the marker first.
    below: bool,
    /// A label of the chain (drones, GS): placed before the others.
    chain: bool,
}

/// True if two label boxes (grown by `pad` pixels) intersect.
fn boxes_overlap(a: LabelBox, b: LabelBox, pad: i32) -> bool {
    a.0 - pad < b.0 + b.2 + pad
        && b.0 - pad < a.0 + a.2 + pad
        && a.1 - pad < b.1 + b.3 + pad
        && b.1 - pad < a.1 + a.3 + pad
}

/// Draws `text` next to a marker of size `size` at pixel `q`, on a translucent white box so it
/// stays readable over dots and lines. The label goes to the first of its preferred spots
/// (centred below when `below`, else up right, then the other corners) whose box does not
/// overlap a label in `placed`; the box taken is appended to `placed`.
fn draw_label(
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
    let entries: Vec<LegendEntry> = if entries.len() > fit {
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
    };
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
        match &e.swatch {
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
        root.draw_text(&e.label, &text_style, (sx + sw + pad, cy))
            .map_err(msg)?;
    }
    Ok(())
}

/// Width of the legend strip: the widest label plus swatch and padding, within
/// `[8 * px, max_w]` (`max_w` wins when the two conflict).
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

fn legend_width(root: &Root<'_>, entries: &[LegendEntry], px: f64, max_w: u32) -> u32 {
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

// ---------------------------------------------------------------------------------------------
// World map
// ---------------------------------------------------------------------------------------------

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

    fn paint(&self, root: &Root<'_>) -> Result<Projection, String> {
        let st = &self.style;
        let px = st.font_px;
        root.fill(&WHITE).map_err(msg)?;
        let area = root.margin(st.margin, st.margin, st.margin, st.margin);
        let (aw, _) = area.dim_in_pixel();
        let title = fit_title(root, &self.title, st.title_px, aw);
        let body = area.titled(&title, font(st.title_px)).map_err(msg)?;
        let (bw, _) = body.dim_in_pixel();
        let mut ranked: Vec<&(u8, LegendEntry)> = self.legend.iter().collect();
        ranked.sort_by_key(|(rank, _)| *rank);
        let legend: Vec<LegendEntry> = ranked.into_iter().map(|(_, e)| e.clone()).collect();
        let lw = legend_width(root, &legend, px, bw / 3);
        let gap = if lw > 0 { (px as u32).max(8) } else { 0 };
        let (chart_area, legend_area) = body.split_horizontally(bw.saturating_sub(lw + gap));
        let y_label_w = (px * 4.2) as u32;
        let x_label_h = (px * 2.8) as u32;

        // Measure the plotting area, then fit the view to it.
        let (pw, ph) = plot_size(&chart_area, x_label_h, y_label_w, px)?;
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
        let mut chart = ChartBuilder::on(&chart_area)
            .margin_right((px * 1.2) as u32)
            .margin_top((px * 0.6) as u32)
            .x_label_area_size(x_label_h)
            .y_label_area_size(y_label_w)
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
        let (cx, cy) = {
            let (xr, yr) = chart.plotting_area().get_pixel_range();
            ((xr.start, xr.end - 1), (yr.start, yr.end - 1))
        };
        let clip = |p: (f64, f64)| {
            p.0 >= f64::from(cx.0)
                && p.0 <= f64::from(cx.1)
                && p.1 >= f64::from(cy.0)
                && p.1 <= f64::from(cy.1)
        };

        let mut order: Vec<&Layer> = self.layers.iter().collect();
        order.sort_by_key(|l| l.z()); // stable: insertion order within a kind
        let to_i = |p: (f64, f64)| (p.0.round() as i32, p.1.round() as i32);
        let px_of = |v: &Vec2| to_i(proj.project(v.x, v.y));
        let mut labels: Vec<PendingLabel> = Vec::new();
        let mut texts: Vec<(String, (f64, f64), RGBColor)> = Vec::new();
        for layer in order {
            match layer {
                Layer::Ellipse { e, known } => {
                    let (fill, edge) = if *known {
                        (KNOWN_FILL, KNOWN_EDGE)
                    } else {
                        (UNKNOWN_FILL, UNKNOWN_EDGE)
                    };
                    let pts: Vec<(i32, i32)> = ellipse_outline(e, 180).iter().map(px_of).collect();
                    root.draw(&Polygon::new(pts, fill.mix(OBSTACLE_ALPHA).filled()))
                        .map_err(msg)?;
                    // A 2 px outline as two concentric 1 px rings: smoother than a thick path.
                    let (a, b) = e.semi_axes();
                    let one_px = 1.0 / proj.scale().0.max(1e-9);
                    for inset in [0.0, one_px] {
                        if a - inset <= 0.0 || b - inset <= 0.0 {
                            continue;
                        }
                        let ring = Ellipse::new(e.center(), a - inset, b - inset, e.angle());
                        let mut closed: Vec<(i32, i32)> =
                            ellipse_outline(&ring, 360).iter().map(px_of).collect();
                        if let Some(f) = closed.first().copied() {
                            closed.push(f);
                        }
                        root.draw(&PathElement::new(closed, edge.stroke_width(1)))
                            .map_err(msg)?;
                    }
                }
                Layer::Polygon { vertices, color } => {
                    let pts: Vec<(i32, i32)> = vertices.iter().map(px_of).collect();
                    root.draw(&Polygon::new(
                        pts.clone(),
                        color.mix(POLYGON_ALPHA).filled(),
                    ))
                    .map_err(msg)?;
                    let mut closed = pts;
                    if let Some(f) = closed.first().copied() {
                        closed.push(f);
                    }
                    root.draw(&PathElement::new(closed, color.stroke_width(2)))
                        .map_err(msg)?;
                }
                Layer::DashedEllipse { e, color } => {
                    let mut pts: Vec<(f64, f64)> = ellipse_outline(e, 240)
                        .iter()
                        .map(|p| proj.project(p.x, p.y))
                        .collect();
                    if let Some(f) = pts.first().copied() {
                        pts.push(f);
                    }
                    for [a, b] in dash_segments(&pts, 9.0, 6.0, (1.0, 1.0)) {
                        root.draw(&PathElement::new(
                            vec![to_i(a), to_i(b)],
                            color.stroke_width(2),
                        ))
                        .map_err(msg)?;
                    }
                }
                Layer::DashedLine { points, color } => {
                    let pts: Vec<(f64, f64)> =
                        points.iter().map(|p| proj.project(p.x, p.y)).collect();
                    for [a, b] in dash_segments(&pts, 9.0, 6.0, (1.0, 1.0)) {
                        root.draw(&PathElement::new(
                            vec![to_i(a), to_i(b)],
                            color.stroke_width(2),
                        ))
                        .map_err(msg)?;
                    }
                }
                Layer::Text { p, text, color } => {
                    texts.push((text.clone(), proj.project(p.x, p.y), *color));
                }
                Layer::Scan {
                    scan,
                    color,
                    max_range,
                } => {
                    let (c, r) = if *max_range {
                        (lighten(*color, MAX_RANGE_FADE), MAX_RANGE_PX)
                    } else {
                        (*color, HIT_PX)
                    };
                    for i in (0..scan.len()).filter(|i| scan.is_max(*i) == *max_range) {
                        let p = scan.point(i);
                        let q = proj.project(p.x, p.y);
                        if clip(q) {
                            draw_marker(root, Marker::Dot, q, r, c)?;
                        }
                    }
                }
                Layer::Dots {
                    points,
                    color,
                    radius,
                    widen,
                } => {
                    for p in points {
                        let q = proj.project(p.x, p.y);
                        if *widen || clip(q) {
                            draw_marker(root, Marker::Dot, q, *radius, *color)?;
                        }
                    }
                }
                Layer::Path {
                    points,
                    color,
                    radius,
                } => {
                    for p in points {
                        draw_marker(root, Marker::Dot, proj.project(p.x, p.y), *radius, *color)?;
                    }
                }
                Layer::Trajectory {
                    points,
                    color,
                    marker,
                } => {
                    let finite: Vec<&Vec2> = points
                        .iter()
                        .filter(|p| p.x.is_finite() && p.y.is_finite())
                        .collect();
                    let pts: Vec<(i32, i32)> = finite.iter().map(|p| px_of(p)).collect();
                    root.draw(&PathElement::new(pts, color.stroke_width(2)))
                        .map_err(msg)?;
                    if let Some((m, size)) = marker {
                        for p in finite {
                            draw_marker(root, *m, proj.project(p.x, p.y), *size, *color)?;
                        }
                    }
                }
                Layer::Segments {
                    segments,
                    color,
                    width,
                } => {
                    for (a, b) in segments {
                        root.draw(&PathElement::new(
                            vec![px_of(a), px_of(b)],
                            color.stroke_width(*width),
                        ))
                        .map_err(msg)?;
                    }
                }
                Layer::Point {
                    p,
                    marker,
                    color,
                    size,
                    label,
                    label_below,
                    on_top,
                } => {
                    let q = proj.project(p.x, p.y);
                    draw_marker(root, *marker, q, *size, *color)?;
                    if let Some(text) = label {
                        labels.push(PendingLabel {
                            text: text.clone(),
                            at: q,
                            size: *size,
                            below: *label_below,
                            chain: *on_top,
                        });
                    }
                }
            }
        }
        // Labels last, so no marker covers them; drone labels first (they move the least).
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
        let (lx, ly) = legend_area.get_base_pixel();
        let (lwid, lh) = legend_area.dim_in_pixel();
        let top = ly + (px * 0.6) as i32;
        draw_legend(
            root,
            (lx, top, lx + lwid as i32 - 1, ly + lh as i32),
            &legend,
            px,
        )?;
        Ok(proj)
    }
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

/// A number without trailing zeros: 8 -> "8", 2.5 -> "2.5".
fn fmt_num(v: f64) -> String {
    let s = format!("{v:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

// ---------------------------------------------------------------------------------------------
// Time series
// ---------------------------------------------------------------------------------------------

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

fn paint_time_series(
    root: &Root<'_>,
    title: &str,
    x_label: &str,
    panels: &[Panel],
    style: &FigureStyle,
) -> Result<Vec<Projection>, String> {
    let px = style.font_px;
    root.fill(&WHITE).map_err(msg)?;
    let area = root.margin(style.margin, style.margin, style.margin, style.margin);
    let (aw, _) = area.dim_in_pixel();
    let title = fit_title(root, title, style.title_px, aw);
    let body = area.titled(&title, font(style.title_px)).map_err(msg)?;
    if panels.is_empty() {
        return Ok(Vec::new());
    }
    let (x0, x1) = {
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
    };
    // One legend width for all panels, so the time axes line up.
    let mut all_legends: Vec<Vec<LegendEntry>> = Vec::new();
    for p in panels {
        if let Some(rows) = &p.legend {
            all_legends.push(rows.clone());
            continue;
        }
        let mut legend = Vec::new();
        for s in &p.series {
            let swatch = match s.kind {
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
            };
            push_legend(&mut legend, s.name.clone(), swatch);
        }
        for h in &p.hlines {
            push_legend(
                &mut legend,
                h.name.clone(),
                Swatch::Dashed { color: h.color },
            );
        }
        all_legends.push(legend);
    }
    let (bw, _) = body.dim_in_pixel();
    let lw = all_legends
        .iter()
        .map(|l| legend_width(root, l, px, bw / 3))
        .max()
        .unwrap_or(0);
    let gap = if lw > 0 { (px as u32).max(8) } else { 0 };
    let rows = body.split_evenly((panels.len(), 1));
    let mut projections = Vec::with_capacity(panels.len());
    for (k, ((panel, legend), cell)) in panels.iter().zip(&all_legends).zip(&rows).enumerate() {
        let (cw, _) = cell.dim_in_pixel();
        let (chart_area, legend_area) = cell.split_horizontally(cw.saturating_sub(lw + gap));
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
        let last = k + 1 == panels.len();
        let x_label_h = (px * if last { 2.8 } else { 1.8 }) as u32;
        let y_label_w = (px * 4.6) as u32;
        let (pw, ph) = plot_size(&chart_area, x_label_h, y_label_w, px)?;
        let mut chart = ChartBuilder::on(&chart_area)
            .margin_right((px * 1.2) as u32)
            .margin_top((px * 0.6) as u32)
            .x_label_area_size(x_label_h)
            .y_label_area_size(y_label_w)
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
        if last {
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
        let scale = (1.0, 1.0);
        let to_i = |p: (f64, f64)| (p.0.round() as i32, p.1.round() as i32);
        draw_vlines(root, &proj, &panel.vlines, px)?;
        for h in &panel.hlines {
            let a = proj.project(x0, h.y);
            let b = proj.project(x1, h.y);
            for [p, q] in dash_segments(&[a, b], 10.0, 6.0, scale) {
                root.draw(&PathElement::new(
                    vec![to_i(p), to_i(q)],
                    h.color.stroke_width(2),
                ))
                .map_err(msg)?;
            }
        }
        for s in &panel.series {
            // Finite runs of samples, in pixels.
            let mut runs: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
            // Samples beyond a fixed range: on the edge, dots marked as such.
            let mut outside: Vec<(f64, f64)> = Vec::new();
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
            for run in runs.iter().filter(|r| !r.is_empty()) {
                match s.kind {
                    LineKind::Solid => {
                        let pts: Vec<(i32, i32)> = run.iter().map(|p| to_i(*p)).collect();
                        root.draw(&PathElement::new(pts, s.color.stroke_width(2)))
                            .map_err(msg)?;
                    }
                    LineKind::Dashed => {
                        for [p, q] in dash_segments(run, 10.0, 6.0, scale) {
                            root.draw(&PathElement::new(
                                vec![to_i(p), to_i(q)],
                                s.color.stroke_width(2),
                            ))
                            .map_err(msg)?;
                        }
                    }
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
        }
        let (lx, ly) = legend_area.get_base_pixel();
        let (lwid, lh) = legend_area.dim_in_pixel();
        draw_legend(
            root,
            (
                lx,
                ly + (px * 0.6) as i32,
                lx + lwid as i32 - 1,
                ly + lh as i32,
            ),
            legend,
            px,
        )?;
        projections.push(proj);
    }
    Ok(projections)
}

#[cfg(test)]
mod tests;
