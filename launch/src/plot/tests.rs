use super::legend::boxes_overlap;
use super::*;
use stem_core::freespace::MergedReading;
use stem_core::geometry::ConvexPolygon;

/// A run message longer than the figure is cut at a word with an ellipsis; a short title
/// stays whole (thesis-unknown-blocked with replan ran off both sides before).
#[test]
fn a_long_title_is_cut_at_a_word_to_fit() {
    let long = "thesis-unknown-blocked: blocked after 76 ticks (blocked: no admissible configuration in the map (15 mapped obstacles; planner: Solved, the leader 4.17 m from the target at best))";
    let (_, (cut, short)) = render_buffer((1200, 200), |root| {
        Ok((
            fit_title(root, long, 24.0, 1100),
            fit_title(root, "a map", 24.0, 1100),
        ))
    })
    .expect("render");
    assert_eq!(short, "a map");
    assert!(cut.ends_with(" …") && cut.len() < long.len(), "{cut}");
    assert!(long.starts_with(cut.trim_end_matches(" …")), "{cut}");
}

fn unique_dir(tag: &str) -> PathBuf {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    std::env::temp_dir().join(format!("stem-plot-{tag}-{}-{nanos}", std::process::id()))
}

fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).expect("png readable");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
    let be = |s: &[u8]| u32::from_be_bytes([s[0], s[1], s[2], s[3]]);
    (be(&bytes[16..20]), be(&bytes[20..24]))
}

fn rgb_at(buf: &[u8], width: u32, (x, y): (i32, i32)) -> (u8, u8, u8) {
    let i = (y as usize * width as usize + x as usize) * 3;
    (buf[i], buf[i + 1], buf[i + 2])
}

#[test]
fn equal_aspect_gives_one_metre_the_same_pixels_both_ways() {
    let cases = [
        (
            Bounds {
                x_min: -1.0,
                x_max: 16.0,
                y_min: -2.0,
                y_max: 10.0,
            },
            880.0,
            860.0,
        ),
        (
            Bounds {
                x_min: 0.0,
                x_max: 1.0,
                y_min: 0.0,
                y_max: 50.0,
            },
            1100.0,
            300.0,
        ),
        (
            Bounds {
                x_min: -100.0,
                x_max: 100.0,
                y_min: 3.0,
                y_max: 3.0,
            },
            500.0,
            900.0,
        ),
        (Bounds::EMPTY, 640.0, 480.0),
    ];
    for (data, w, h) in cases {
        let v = equal_aspect(data, w, h);
        let (sx, sy) = (w / v.width(), h / v.height());
        // Over the whole view, the pixel length of 1 m differs by < 1 px between axes.
        let longest = v.width().max(v.height());
        assert!(
            (sx - sy).abs() * longest < 1.0,
            "{data:?}: {sx} vs {sy} px/m"
        );
        if !data.is_empty() {
            assert!(
                v.x_min <= data.x_min && v.x_max >= data.x_max,
                "x fits: {v:?}"
            );
            assert!(
                v.y_min <= data.y_min && v.y_max >= data.y_max,
                "y fits: {v:?}"
            );
            // One side is kept, the other widened.
            let kept = (v.width() - data.width()).abs() < 1e-9
                || (v.height() - data.height()).abs() < 1e-9;
            assert!(kept || data.width() == 0.0 || data.height() == 0.0, "{v:?}");
        }
    }
}

#[test]
fn nice_steps_and_decimals() {
    assert_eq!(nice_step(17.0, 10), 2.0);
    assert_eq!(nice_step(100.0, 10), 10.0);
    assert_eq!(nice_step(9.0, 4), 2.5);
    assert_eq!(nice_step(0.0, 10), 1.0);
    assert_eq!(decimals(2.0), 0);
    assert_eq!(decimals(2.5), 1);
    assert_eq!(decimals(0.25), 2);
    assert_eq!(ticks(-1.2, 3.1, 1.0), vec![-1.0, 0.0, 1.0, 2.0, 3.0]);
}

#[test]
fn dashes_alternate_and_cover_half_the_length() {
    let segs = dash_segments(
        &[(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)],
        2.0,
        2.0,
        (1.0, 1.0),
    );
    let total: f64 = segs
        .iter()
        .map(|[a, b]| ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt())
        .sum();
    assert!((total - 10.0).abs() < 1e-9, "dashed length {total}");
    assert!((segs[0][0].0 - 0.0).abs() < 1e-12 && (segs[0][1].0 - 2.0).abs() < 1e-12);
    assert!((segs[1][0].0 - 4.0).abs() < 1e-12);
    // Scaling x by 2 halves the dash length in data units.
    let scaled = dash_segments(&[(0.0, 0.0), (10.0, 0.0)], 2.0, 2.0, (2.0, 1.0));
    assert!((scaled[0][1].0 - 1.0).abs() < 1e-12);
}

#[test]
fn ellipse_bounds_are_exact() {
    let e = Ellipse::new(Vec2::new(1.0, 2.0), 2.0, 1.0, std::f64::consts::FRAC_PI_2);
    let b = Bounds::of_ellipse(&e);
    assert!((b.x_min - 0.0).abs() < 1e-12 && (b.x_max - 2.0).abs() < 1e-12);
    assert!((b.y_min - 0.0).abs() < 1e-12 && (b.y_max - 4.0).abs() < 1e-12);
}

#[test]
fn map_pixels_show_known_blue_and_unknown_red_at_true_scale() {
    let known = Ellipse::new(Vec2::new(3.0, 3.0), 1.5, 1.0, 0.3);
    let unknown = Ellipse::new(Vec2::new(-2.0, 4.0), 1.0, 1.0, 0.0);
    let mut map = WorldMap::with_style("test", FigureStyle::sized(600, 500));
    map.obstacle(&known, true).obstacle(&unknown, false);
    map.ground_station(Vec2::zeros());
    let (buf, proj) = map.render_rgb().expect("renders");
    assert_eq!(buf.len(), 600 * 500 * 3);
    let (r, g, b) = rgb_at(&buf, 600, proj.pixel(known.center()));
    assert!(
        b > 150 && b > r + 40 && b > g + 20,
        "known centre blue-ish: {r},{g},{b}"
    );
    let (r, g, b) = rgb_at(&buf, 600, proj.pixel(unknown.center()));
    assert!(
        r > 150 && r > g + 40 && r > b + 40,
        "unknown centre red-ish: {r},{g},{b}"
    );
    // The unknown circle is round on screen: equal horizontal and vertical radius in px.
    let (sx, sy) = proj.scale();
    assert!((sx - sy).abs() * 2.0 < 1.0, "{sx} vs {sy} px/m");
    let first = buf.chunks(3).next().map(|p| (p[0], p[1], p[2]));
    assert!(
        buf.chunks(3).any(|p| Some((p[0], p[1], p[2])) != first),
        "not uniform"
    );
}

#[test]
fn projection_matches_plotters_axes() {
    // The tick label "0" of x sits under the pixel column of x = 0: check via a vertical
    // grid line drawn by plotters at x = 0 (light grey) above the bottom edge.
    let mut map = WorldMap::with_style("axes", FigureStyle::sized(500, 400));
    map.path(&[Vec2::new(-3.0, -2.0), Vec2::new(3.0, 2.0)]);
    let (buf, proj) = map.render_rgb().expect("renders");
    let (x, _) = proj.pixel(Vec2::new(0.0, 0.0));
    let (_, y) = proj.pixel(Vec2::new(0.0, -1.5));
    let hit = (x - 1..=x + 1).any(|xx| {
        let (r, g, b) = rgb_at(&buf, 500, (xx, y));
        r == g && g == b && r < 240 && r > 150
    });
    assert!(hit, "grid line at x = 0 near column {x}");
}

#[test]
fn png_file_has_the_requested_size() {
    let dir = unique_dir("map");
    let path = dir.join("sub").join("map.png");
    let mut map = WorldMap::with_style("file", FigureStyle::sized(640, 480));
    map.obstacle(&Ellipse::new(Vec2::new(1.0, 1.0), 1.0, 0.5, 0.0), true);
    map.save(&path).expect("saves");
    assert_eq!(png_size(&path), (640, 480));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn output_errors_name_the_file() {
    let map = WorldMap::new("x");
    let err = map
        .save(Path::new("/proc/definitely/not/here.png"))
        .expect_err("unwritable");
    assert_eq!(err.kind, PlotErrorKind::Output);
    assert!(
        err.to_string().contains("/proc/definitely/not/here.png"),
        "{err}"
    );
    let err = map.save(Path::new("world.jpg")).expect_err("not png");
    assert_eq!(err.kind, PlotErrorKind::Output);
    let mut small = WorldMap::with_style("x", FigureStyle::sized(10, 10));
    small.pad(1.0);
    assert_eq!(
        small.render_rgb().map(|_| ()).expect_err("tiny").kind,
        PlotErrorKind::Output
    );
}

#[test]
fn time_series_panels_render() {
    let dir = unique_dir("ts");
    let path = dir.join("v.png");
    let v: Vec<(f64, f64)> = (0..50)
        .map(|k| (k as f64 * 0.5, (k as f64 * 0.2).sin()))
        .collect();
    time_series(
        &path,
        "velocity",
        "v_x [m/s]",
        &[("drone 1".into(), v.clone())],
        &[("v_max".into(), 1.0), ("v_max".into(), -1.0)],
    )
    .expect("writes");
    assert_eq!(png_size(&path), (1200, 700));
    let panels = vec![
        Panel {
            y_label: "x [m]".into(),
            series: vec![
                Series::line("drone 1", v.clone(), drone_color(1)),
                Series::dashed("target 1", vec![(0.0, 0.5), (24.5, 0.5)], drone_color(1)),
            ],
            ..Panel::default()
        },
        Panel {
            y_label: "y [m]".into(),
            series: vec![Series::dots("u*", v, drone_color(2))],
            hlines: vec![HLine::new("bound", 2.0)],
            ..Panel::default()
        },
    ];
    let (buf, projs) =
        time_series_rgb("positions", "t [s]", &panels, &FigureStyle::sized(800, 600))
            .expect("renders");
    assert_eq!(projs.len(), 2);
    // The dashed bound at y = 2 of panel 2 is dark grey somewhere along its row.
    let (_, y) = projs[1].pixel(Vec2::new(0.0, 2.0));
    let (xa, _) = projs[1].pixel(Vec2::new(0.0, 2.0));
    let (xb, _) = projs[1].pixel(Vec2::new(24.5, 2.0));
    let dark = (xa..xb)
        .filter(|x| rgb_at(&buf, 800, (*x, y)).0 < 100)
        .count();
    assert!(dark > (xb - xa) as usize / 3, "dashed line present: {dark}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every layer and both figure kinds. Writes into `$STEM_PLOT_DIR` and keeps the files when
/// that variable is set (to look at them), else into a temporary directory it removes.
#[test]
fn showcase_renders_every_layer() {
    let keep = std::env::var_os("STEM_PLOT_DIR").map(PathBuf::from);
    let dir = keep.clone().unwrap_or_else(|| unique_dir("showcase"));
    let p = |x: f64, y: f64| Vec2::new(x, y);
    let chain = [p(6.0, 5.0), p(4.0, 3.2), p(2.0, 1.5)];
    let gs = p(0.0, 0.0);
    let rock = Ellipse::new(p(5.0, 1.0), 1.2, 0.8, 0.2);
    let mut map = WorldMap::new("showcase: every layer");
    map.obstacle(&rock, true)
        .obstacle(&Ellipse::new(p(2.0, 4.5), 1.0, 1.0, 0.0), false)
        .ground_station(gs)
        .drones(&chain)
        .tethers(gs, &chain);
    let pair = |a: Vec2, b: Vec2| {
        let d = b - a;
        Ellipse::new((a + b) / 2.0, d.norm() / 2.0 + 0.4, 0.6, d.y.atan2(d.x))
    };
    let ellipses = [
        pair(chain[0], chain[1]),
        pair(chain[1], chain[2]),
        pair(chain[2], gs),
    ];
    let polys: Vec<ConvexPolygon> = ellipses
        .iter()
        .map(|e| {
            let v = (0..8)
                .map(|k| e.boundary_point(std::f64::consts::TAU * f64::from(k) / 8.0))
                .map(|q| e.center() + (q - e.center()) * 1.25)
                .collect();
            ConvexPolygon::from_ccw(v)
        })
        .collect();
    let some: Vec<Option<Ellipse>> = ellipses.iter().copied().map(Some).collect();
    map.polytopes(&polys).optimal_ellipses(&some);
    let path: Vec<Vec2> = (0..30)
        .map(|k| p(0.35 * f64::from(k), 0.3 * f64::from(k)))
        .collect();
    map.path(&path);
    map.configuration(
        &[p(10.0, 9.0), p(8.0, 7.2), p(5.5, 5.5)],
        Marker::BigDot,
        "targets C*",
    );
    map.configuration(
        &[p(10.5, 8.0), p(8.5, 6.5), p(6.0, 5.0)],
        Marker::Star,
        "optimal C*",
    );
    map.goals(&[p(7.0, 6.0), p(5.0, 4.3), p(3.0, 2.5)]);
    for (k, c) in chain.iter().enumerate() {
        let traj: Vec<Vec2> = (0..20).map(|t| c - p(0.1, 0.05) * f64::from(t)).collect();
        map.trajectory(k + 1, &traj);
    }
    map.point(p(9.0, 2.0), Marker::Cross, BLACK, 8.0, Some("label"));
    let scan = stem_core::lidar::Lidar::new(&stem_core::scenario::LidarParams::default()).scan(
        chain[0],
        &[rock],
        0,
        1,
    );
    map.lidar(1, &scan);
    let merged: Vec<MergedReading> = (0..scan.len())
        .map(|i| MergedReading {
            point: scan.point(i) + p(0.0, -6.0),
            sensor: 0,
            beam: i as u32,
            hit: !scan.is_max(i),
        })
        .collect();
    map.merged_readings(2, &merged, true);
    map.predicted(1, &[chain[0], p(6.3, 5.2), p(6.6, 5.4), p(6.9, 5.5)]);
    map.samples(
        &[p(1.0, 6.0), p(1.5, 6.0), p(2.0, 6.0)],
        "backtrack path",
        RGBColor(120, 120, 120),
        4.0,
    );
    map.text(p(8.0, 1.0), "T1", BLACK);
    map.dashed_polyline(&[p(7.0, 0.0), p(9.0, 0.0), p(8.0, 1.5), p(7.0, 0.0)], BLACK);
    let proj = map.save(&dir.join("showcase-map.png")).expect("map");
    let (sx, sy) = proj.scale();
    assert!((sx - sy).abs() < 0.05, "{sx} vs {sy}");

    let t: Vec<f64> = (0..120).map(|k| f64::from(k) * 0.5).collect();
    let sig =
        |f: f64, a: f64| -> Vec<(f64, f64)> { t.iter().map(|t| (*t, a * (t * f).sin())).collect() };
    let panel = |label: &str, bound: f64| Panel {
        y_label: label.into(),
        series: (1..=3)
            .map(|i| {
                Series::line(
                    format!("drone {i}"),
                    sig(0.1 * i as f64, 0.9),
                    drone_color(i),
                )
            })
            .chain([Series::dots("u* drone 1", sig(0.1, 0.7), drone_color(1))])
            .chain([Series::dashed(
                "target 1",
                vec![(0.0, 0.5), (59.5, 0.5)],
                drone_color(1),
            )])
            .collect(),
        hlines: vec![HLine::new("±v_max", bound), HLine::new("±v_max", -bound)],
        vlines: vec![VLine::new(20.0, "phase 2"), VLine::new(21.0, "close event")],
        ..Panel::default()
    };
    time_series_panels(
        &dir.join("showcase-velocities.png"),
        "velocities",
        "t [s]",
        &[panel("v_x [m/s]", 1.0), panel("v_y [m/s]", 1.0)],
        &FigureStyle::sized(1200, 900),
    )
    .expect("panels");
    time_series(
        &dir.join("showcase-distance.png"),
        "inter-drone distances",
        "distance [m]",
        &[
            ("|P1 - P2|".into(), sig(0.05, 3.0)),
            ("|P2 - P3|".into(), sig(0.07, 2.5)),
        ],
        &[("d_min".into(), 1.5)],
    )
    .expect("single");
    if keep.is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn labels_keep_clear_of_each_other() {
    // Regression: a leader at its mission target printed "1" over "T1" ("11").
    let mut map = WorldMap::with_style("labels", FigureStyle::sized(500, 400));
    let at = Vec2::new(2.0, 2.0);
    map.leader_targets_as(&[at], Marker::Cross);
    map.drones(&[at]);
    map.ground_station(Vec2::zeros());
    let (buf, proj) = map.render_rgb().expect("renders");
    let (x, y) = proj.pixel(at);
    // Both labels are drawn: dark text pixels up right of the marker (the drone's "1",
    // placed first) and elsewhere around it (the target's "T1").
    let dark = |x0: i32, y0: i32, x1: i32, y1: i32| {
        let mut n = 0;
        for yy in y0.max(0)..y1.min(400) {
            for xx in x0.max(0)..x1.min(500) {
                let (r, g, b) = rgb_at(&buf, 500, (xx, yy));
                if r < 60 && g < 60 && b < 60 {
                    n += 1;
                }
            }
        }
        n
    };
    let up_right = dark(x + 9, y - 30, x + 40, y - 6);
    // Below the marker's outline, or up left of it.
    let others = dark(x - 60, y + 12, x + 60, y + 40) + dark(x - 60, y - 30, x - 14, y - 6);
    assert!(up_right > 5, "drone label up right: {up_right}");
    assert!(others > 5, "target label moved aside: {others}");
    let a = (0, 0, 10, 10);
    assert!(boxes_overlap(a, (9, 9, 5, 5), 0));
    assert!(!boxes_overlap(a, (13, 0, 5, 5), 0));
    assert!(boxes_overlap(a, (11, 0, 5, 5), 2));
}

#[test]
fn panels_draw_event_lines_fixed_ranges_and_custom_legends() {
    let pts: Vec<(f64, f64)> = (0..40).map(|k| (f64::from(k), 1.0)).collect();
    let mut spike = pts.clone();
    spike[20].1 = 50.0;
    let color = drone_color(3);
    let panel = Panel {
        y_label: "ms".into(),
        series: vec![Series::dots("tick", spike, color)],
        vlines: vec![
            VLine::new(10.0, "T2: backtrack_3"),
            VLine::new(11.0, "exit"),
        ],
        legend: Some(vec![LegendEntry {
            label: "only row".into(),
            swatch: Swatch::Dashed { color: BLACK },
        }]),
        y_range: Some((0.0, 5.0)),
        ..Panel::default()
    };
    let (buf, projs) =
        time_series_rgb("x", "t [s]", &[panel], &FigureStyle::sized(800, 500)).expect("renders");
    let proj = projs[0];
    assert_eq!((proj.bounds.y_min, proj.bounds.y_max), (0.0, 5.0));
    // The event line: grey pixels along the column of t = 10, low in the panel (below
    // its label).
    let (x, y_top) = proj.pixel(Vec2::new(10.0, 5.0));
    let (_, y_bottom) = proj.pixel(Vec2::new(10.0, 0.0));
    let grey = ((y_top + 60)..y_bottom)
        .filter(|y| {
            let (r, g, b) = rgb_at(&buf, 800, (x, *y));
            r == g && g == b && r < 150
        })
        .count();
    assert!(grey > 20, "dotted event line: {grey} px");
    // The spike is off the scale: a triangle in the series colour at the top edge.
    let (sx, _) = proj.pixel(Vec2::new(20.0, 5.0));
    let near_top = (y_top..y_top + 12)
        .flat_map(|y| (sx - 4..=sx + 4).map(move |x| (x, y)))
        .filter(|q| rgb_at(&buf, 800, *q) == (color.0, color.1, color.2))
        .count();
    assert!(near_top > 10, "off-scale marker: {near_top} px");
}

#[test]
fn smallest_figure_with_a_long_legend_renders() {
    // Regression: the legend width bounds conflicted (min > max) on small figures, and
    // more rows than fit must be summarised, not overflow.
    let mut map = WorldMap::with_style("small", FigureStyle::sized(SIZE_RANGE.0, SIZE_RANGE.0));
    let chain: Vec<Vec2> = (1..=16).map(|k| Vec2::new(f64::from(k), 0.0)).collect();
    map.drones(&chain).tethers(Vec2::zeros(), &chain);
    let (buf, _) = map.render_rgb().expect("renders");
    assert_eq!(buf.len(), 200 * 200 * 3);
}
