use super::*;

/// A valid scenario: three drones, one known obstacle well away from the chain.
const BASE: &str = r#"name = "t"
[chain]
initial = [[3.0, 0.0], [1.5, 0.0], [0.5, 1.5]]
[mission]
targets = [[11.5, 8.5]]
[[obstacle]]
center = [6.0, 4.0]
semi_axes = [1.5, 1.0]
"#;

fn parse(text: &str) -> Result<Scenario, ScenarioError> {
    Scenario::from_toml_str(text, "x.toml")
}

/// The error of `text`, asserting its kind and a single problem.
fn error(text: &str, kind: ErrorKind) -> ScenarioError {
    match parse(text) {
        Ok(s) => panic!("expected an error, got a scenario named {}", s.name),
        Err(e) => {
            assert_eq!(e.kind, kind, "{e}");
            assert_eq!(e.issues.len(), 1, "expected one problem, got:\n{e}");
            e
        }
    }
}

/// `BASE` with `[params]` holding `params`.
fn with_params(params: &str) -> String {
    format!("{BASE}[params]\n{params}\n")
}

fn assert_at(e: &ScenarioError, line: usize, column: usize) {
    assert_eq!(e.issues[0].location, Some(Location { line, column }), "{e}");
}

#[test]
fn valid_file_reports_every_default() {
    let s = parse(BASE).expect("BASE is valid");
    assert_eq!(s.name, "t");
    assert_eq!(s.description, "");
    assert_eq!(s.nd(), 3);
    assert_eq!(s.ground_station, Vec2::zeros());
    assert_eq!(s.initial[0], Vec2::new(3.0, 0.0));
    assert_eq!(s.targets, vec![Vec2::new(11.5, 8.5)]);
    assert_eq!(s.max_ticks, DEFAULT_MAX_TICKS);
    assert_eq!(s.obstacles.len(), 1);
    assert!(s.obstacles[0].known);
    assert_eq!(s.obstacles[0].ellipse.angle(), 0.0);
    assert_eq!(s.params, Params::default());
    assert_eq!(s.lidar, LidarParams::default());
    // 41 [params] fields, 6 [lidar] fields, 17 [plant] fields and the three stage methods,
    // all defaults, in that order.
    assert_eq!(s.param_table().len(), 67);
    assert!(s.param_table().iter().all(|r| r.source == Source::Default));
    assert!(
        s.param_table()[..41]
            .iter()
            .all(|r| r.key.starts_with("params."))
    );
    assert!(
        s.param_table()[41..47]
            .iter()
            .all(|r| r.key.starts_with("lidar."))
    );
    assert!(
        s.param_table()[47..64]
            .iter()
            .all(|r| r.key.starts_with("plant."))
    );
    let methods: Vec<_> = s.param_table()[64..]
        .iter()
        .map(|r| (r.key.as_str(), r.value.as_str()))
        .collect();
    assert_eq!(
        methods,
        [
            ("freespace.method", "\"thesis\""),
            ("mpc.method", "\"thesis\""),
            ("planner.method", "\"thesis\"")
        ]
    );
    assert_eq!(s.methods, Methods::default());
    assert_eq!(s.plant, PlantParams::default());
    assert_eq!(s.plant.model, PlantModel::ControlOriented);
    let ts = &s.param_table()[0];
    assert_eq!((ts.key.as_str(), ts.value.as_str()), ("params.ts", "0.5"));
}

/// `on_unreachable` defaults to `next` with `on_unknown = "replan"` and to `end` with
/// `"stop"`; a written value wins; an unknown one is an error at its place.
#[test]
fn on_unreachable_follows_on_unknown_unless_written() {
    let with = |extra: &str| {
        BASE.replace(
            "targets = [[11.5, 8.5]]",
            &format!("targets = [[11.5, 8.5]]\n{extra}"),
        )
    };
    let s = parse(BASE).expect("valid");
    assert_eq!(
        (s.on_unknown, s.on_unreachable),
        (OnUnknown::Replan, OnUnreachable::Next)
    );
    let s = parse(&with("on_unknown = \"stop\"")).expect("valid");
    assert_eq!(s.on_unreachable, OnUnreachable::End);
    let s = parse(&with("on_unknown = \"stop\"\non_unreachable = \"next\"")).expect("valid");
    assert_eq!(s.on_unreachable, OnUnreachable::Next);
    let e = error(&with("on_unreachable = \"maybe\""), ErrorKind::Syntax);
    assert!(e.to_string().contains("expected `end` or `next`"), "{e}");
    assert_at(&e, 6, 18);
}

#[test]
fn written_values_are_reported_as_file() {
    let text = format!(
        "{}[lidar]\nrays = 720\n",
        with_params("ts = 0.25\nhorizon = 8")
    );
    let s = parse(&text).expect("valid");
    assert_eq!(s.params.ts, 0.25);
    assert_eq!(s.params.horizon, 8);
    assert_eq!(s.lidar.rays, 720);
    let from_file: Vec<&str> = s
        .param_table()
        .iter()
        .filter(|r| r.source == Source::File)
        .map(|r| r.key.as_str())
        .collect();
    assert_eq!(from_file, ["params.ts", "params.horizon", "lidar.rays"]);
}

#[test]
fn integers_are_accepted_for_reals() {
    let s = parse(&with_params("tether_max = 7")).expect("valid");
    assert_eq!(s.params.tether_max, 7.0);
}

#[test]
fn syntax_error_has_line_and_column() {
    let text = "name = \"t\"\n[chain\ninitial = [[1.0, 0.0]]\n";
    let e = error(text, ErrorKind::Syntax);
    assert_at(&e, 2, 7);
    let shown = e.to_string();
    assert!(shown.starts_with("x.toml:2:7: "), "{shown}");
    assert!(shown.contains("expected `]`"), "{shown}");
    assert!(!shown.contains('\n'), "one line: {shown}");
}

#[test]
fn unknown_key_names_the_key_its_table_and_the_expected_ones() {
    let e = error(&with_params("spee = 1.0"), ErrorKind::Syntax);
    assert_at(&e, 10, 1);
    let shown = e.to_string();
    assert!(shown.contains("unknown field `spee`"), "{shown}");
    assert!(shown.contains("`tether_max`"), "{shown}");
    assert!(shown.contains("(in [params])"), "{shown}");
}

#[test]
fn plant_section_selects_the_model_and_rejects_what_it_does_not_know() {
    let plant = |body: &str| format!("{BASE}[plant]\n{body}\n");
    let s = parse(&plant("model = \"tethered\"\nstate_noise_std = 0.02")).expect("valid");
    assert_eq!(s.plant.model, PlantModel::Tethered);
    assert_eq!(s.plant.state_noise_std, 0.02);
    assert_eq!(s.plant.drone_mass, 1.5);
    let row = s
        .param_table()
        .iter()
        .find(|r| r.key == "plant.model")
        .expect("listed");
    assert_eq!(
        (row.value.as_str(), row.source),
        ("\"tethered\"", Source::File)
    );
    let s = parse(&plant("model = \"control-oriented\"")).expect("valid");
    assert_eq!(s.plant.model, PlantModel::ControlOriented);

    // An unknown model: the value's place, and the two names expected.
    let e = error(&plant("model = \"rigid\""), ErrorKind::Syntax);
    assert_at(&e, 10, 9);
    let shown = e.to_string();
    assert!(
        shown.contains("plant.model: unknown variant `rigid`"),
        "{shown}"
    );
    assert!(
        shown.contains("`control-oriented`") && shown.contains("`tethered`"),
        "{shown}"
    );
    // An unknown key of [plant].
    let e = error(&plant("mass = 1.0"), ErrorKind::Syntax);
    assert_at(&e, 10, 1);
    assert!(e.to_string().contains("unknown field `mass`"), "{e}");
    assert!(e.to_string().contains("(in [plant])"), "{e}");

    let cases = [
        (
            "substep = 0.002",
            "plant.substep = 0.002 s must be at most 0.001 s",
        ),
        ("substep = 0.0", "plant.substep = 0 must be positive"),
        ("drone_mass = 0.0", "plant.drone_mass = 0 must be positive"),
        (
            "winch_torque_min = 0.1",
            "plant.winch_torque_min = 0.1 must be negative",
        ),
        (
            "winch_torque_max = -0.1",
            "plant.winch_torque_max = -0.1 must be positive",
        ),
        (
            "cable_density = -0.01",
            "plant.cable_density = -0.01 must be zero or positive",
        ),
        (
            "tether_stiffness = 0.0",
            "plant.tether_stiffness = 0 must be positive",
        ),
        (
            "winch_inner_radius = 0.03",
            "plant.winch_inner_radius = 0.03 must be less than plant.winch_radius = 0.02",
        ),
        (
            "state_noise_std = -1.0",
            "plant.state_noise_std = -1 must be zero or positive",
        ),
    ];
    for (line, want) in cases {
        let e = error(&plant(line), ErrorKind::Invalid);
        assert!(e.to_string().contains(want), "{line}: {e}");
        assert_at(&e, 10, 1);
    }
    let e = error(&plant("drone_mass = nan"), ErrorKind::Invalid);
    assert!(
        e.to_string().contains("plant.drone_mass must be finite"),
        "{e}"
    );
    for bad in ["-0.1", "1.5"] {
        let e = error(
            &format!("{BASE}[lidar]\ndropout = {bad}\n"),
            ErrorKind::Invalid,
        );
        assert!(e.to_string().contains("lidar.dropout"), "{e}");
        assert!(e.to_string().contains("must be in [0, 1]"), "{e}");
    }
    assert_eq!(
        parse(&format!("{BASE}[lidar]\ndropout = 1.0\n"))
            .expect("valid")
            .lidar
            .dropout,
        1.0
    );
}

#[test]
fn unknown_key_in_an_obstacle_names_the_obstacle() {
    let text = format!("{BASE}colour = \"red\"\n");
    let e = error(&text, ErrorKind::Syntax);
    assert_at(&e, 9, 1);
    assert!(e.to_string().contains("(in [obstacle 1])"), "{e}");
}

#[test]
fn wrong_type_names_the_key() {
    let e = error(&with_params("ts = \"fast\""), ErrorKind::Syntax);
    assert_at(&e, 10, 6);
    let shown = e.to_string();
    assert!(
        shown.contains("params.ts: invalid type: string \"fast\""),
        "{shown}"
    );
    let e = error(&with_params("horizon = -3"), ErrorKind::Syntax);
    assert!(
        e.to_string().contains("params.horizon: invalid value"),
        "{e}"
    );
}

#[test]
fn missing_required_key_is_named() {
    let e = error(&BASE.replacen("name = \"t\"\n", "", 1), ErrorKind::Syntax);
    assert!(e.to_string().contains("missing field `name`"), "{e}");
}

#[test]
fn nan_and_infinity_are_rejected_where_they_are() {
    let e = error(&with_params("ts = nan"), ErrorKind::Invalid);
    assert_at(&e, 10, 1);
    assert!(e.to_string().contains("params.ts must be finite"), "{e}");

    let text = BASE.replace("[1.5, 0.0]", "[1.5, -inf]");
    let e = error(&text, ErrorKind::Invalid);
    assert_at(&e, 3, 24);
    assert!(
        e.to_string()
            .contains("drone 2 position = (1.5, -inf) must be finite"),
        "{e}"
    );

    let e = error(
        &BASE.replace("[6.0, 4.0]", "[6.0, +nan]"),
        ErrorKind::Invalid,
    );
    assert_at(&e, 7, 1);
    assert!(e.to_string().contains("obstacle 1 center"), "{e}");

    let e = error(&format!("{BASE}angle = inf\n"), ErrorKind::Invalid);
    assert!(
        e.to_string()
            .contains("obstacle 1 angle = inf must be finite"),
        "{e}"
    );

    // An overflowing literal is caught by the TOML parser itself.
    let text = BASE.replace("[[11.5, 8.5]]", "[[1e400, 8.5]]");
    let e = error(&text, ErrorKind::Syntax);
    let want = "x.toml:5:13: mission.targets: floating-point number overflowed";
    assert!(e.to_string().contains(want), "{e}");

    let text = format!("{BASE}[lidar]\nnoise_std = nan\n");
    let e = error(&text, ErrorKind::Invalid);
    assert!(
        e.to_string().contains("lidar.noise_std must be finite"),
        "{e}"
    );

    let text = BASE.replace("[chain]\n", "[chain]\nground_station = [nan, 0.0]\n");
    let e = error(&text, ErrorKind::Invalid);
    assert!(
        e.to_string()
            .contains("chain.ground_station = (NaN, 0) must be finite"),
        "{e}"
    );
}

#[test]
fn semi_axes_must_be_positive() {
    let e = error(
        &BASE.replace("[1.5, 1.0]", "[1.5, 0.0]"),
        ErrorKind::Invalid,
    );
    assert_at(&e, 8, 1);
    assert!(
        e.to_string()
            .contains("obstacle 1 semi_axes = (1.5, 0) must both be positive"),
        "{e}"
    );
    let e = error(
        &BASE.replace("[1.5, 1.0]", "[-1.5, 1.0]"),
        ErrorKind::Invalid,
    );
    assert!(e.to_string().contains("must both be positive"), "{e}");
}

#[test]
fn drone_count_must_be_1_to_16() {
    let e = error(
        &BASE.replace("[[3.0, 0.0], [1.5, 0.0], [0.5, 1.5]]", "[]"),
        ErrorKind::Invalid,
    );
    assert_at(&e, 3, 1);
    assert!(
        e.to_string()
            .contains("lists 0 drones; Nd must be in 1..=16"),
        "{e}"
    );

    // 17 drones on a line 1 m apart, tethers of 1 m.
    let line: Vec<String> = (0..17).map(|i| format!("[{}.0, -1.0]", 17 - i)).collect();
    let text = format!(
        "name = \"t\"\n[chain]\ninitial = [{}]\n[mission]\ntargets = [[5.0, 5.0]]\n",
        line.join(", ")
    );
    let e = error(&text, ErrorKind::Invalid);
    assert!(
        e.to_string()
            .contains("lists 17 drones; Nd must be in 1..=16"),
        "{e}"
    );
    // 16 is fine.
    let text = text.replacen("[17.0, -1.0], ", "", 1);
    assert_eq!(parse(&text).expect("16 drones").nd(), 16);
}

#[test]
fn name_must_be_a_plain_nonempty_word() {
    let e = error(
        &BASE.replace("name = \"t\"", "name = \"  \""),
        ErrorKind::Invalid,
    );
    assert_at(&e, 1, 1);
    assert!(e.to_string().contains("name must not be empty"), "{e}");
    let e = error(
        &BASE.replace("name = \"t\"", "name = \"a/b\""),
        ErrorKind::Invalid,
    );
    assert!(e.to_string().contains("usable as a directory name"), "{e}");
}

#[test]
fn drone_inside_an_inflated_obstacle_is_rejected() {
    // Drone 2 at (1.5, 0) inside a circle of radius 1 about (1.5, 0.5).
    let text = BASE
        .replace("[6.0, 4.0]", "[1.5, 0.5]")
        .replace("[1.5, 1.0]", "[1.0, 1.0]");
    let e = parse(&text).expect_err("drone inside");
    assert!(
        e.to_string()
            .contains("drone 2 at (1.5, 0) is inside known obstacle 1"),
        "{e}"
    );
    assert_eq!(
        e.issues[0].location,
        Some(Location {
            line: 3,
            column: 24
        })
    );

    // Drone 1 at (3, 0) 0.2 m from the ellipse: closer than the 0.25 m radius.
    let text = BASE.replace("[6.0, 4.0]", "[4.7, 0.0]");
    let e = error(&text, ErrorKind::Invalid);
    assert!(
            e.to_string().contains("drone 1 at (3, 0) is 0.200 m from known obstacle 1, closer than params.drone_radius = 0.25 m"),
            "{e}"
        );
    // With a radius of 0.1 m the same place is fine.
    assert!(parse(&format!("{text}[params]\ndrone_radius = 0.1\n")).is_ok());

    // An unknown obstacle counts as well: it is in the true world.
    let text = format!(
        "{}known = false\n",
        BASE.replace("[6.0, 4.0]", "[4.7, 0.0]")
    );
    let e = error(&text, ErrorKind::Invalid);
    assert!(e.to_string().contains("unknown obstacle 1"), "{e}");
}

#[test]
fn ground_station_inside_an_obstacle_is_rejected() {
    let text = BASE.replace("[chain]\n", "[chain]\nground_station = [6.0, 4.5]\n");
    let e = parse(&text).expect_err("GS inside");
    assert!(
        e.to_string()
            .contains("the ground station at (6, 4.5) is inside known obstacle 1"),
        "{e}"
    );
    assert_eq!(e.issues[0].location, Some(Location { line: 3, column: 1 }));
}

#[test]
fn overlapping_vehicles_are_rejected() {
    let text = BASE.replace("[1.5, 0.0]", "[2.7, 0.0]");
    let e = error(&text, ErrorKind::Invalid);
    assert!(
        e.to_string()
            .contains("drone 1 at (3, 0) and drone 2 at (2.7, 0) overlap: 0.300 m apart"),
        "{e}"
    );
    assert_at(&e, 3, 24);
    // Closer than d_min (1.5 m) but not overlapping: accepted (the MPC restores d_min).
    let s = parse(&BASE.replace("[1.5, 0.0]", "[2.0, 0.0]")).expect("1 m apart is fine");
    assert_eq!(s.initial[1], Vec2::new(2.0, 0.0));
    // Drone Nd on the ground station.
    let e = error(
        &BASE.replace("[0.5, 1.5]", "[0.0, 0.1]"),
        ErrorKind::Invalid,
    );
    assert!(
        e.to_string()
            .contains("drone 3 at (0, 0.1) and the ground station at (0, 0) overlap"),
        "{e}"
    );
}

#[test]
fn tethers_longer_than_tether_max_are_rejected() {
    let text = BASE.replace("[[3.0, 0.0], [1.5, 0.0]", "[[10.0, 0.0], [1.5, 0.0]");
    let e = error(&text, ErrorKind::Invalid);
    assert!(
            e.to_string().contains("tether 1 from drone 1 at (10, 0) to drone 2 at (1.5, 0) is 8.500 m long, more than params.tether_max = 8 m"),
            "{e}"
        );
    // The last tether reaches the ground station: 7.5 m is fine with the default 8 m...
    let text = BASE.replace("[0.5, 1.5]]", "[0.5, 1.5]]\nground_station = [-7.0, 1.5]");
    assert!(parse(&text).is_ok());
    // ...and too long with 7 m.
    let e = error(
        &format!("{text}[params]\ntether_max = 7.0\n"),
        ErrorKind::Invalid,
    );
    assert!(
            e.to_string().contains(
                "tether 3 from drone 3 at (0.5, 1.5) to the ground station at (-7, 1.5) is 7.500 m long, more than params.tether_max = 7 m"
            ),
            "{e}"
        );
}

#[test]
fn tether_crossing_an_obstacle_is_rejected() {
    // Tether 1 from (3, 0) to (1.5, 0) crosses a thin ellipse about (2.25, 0).
    let text = BASE
        .replace("[6.0, 4.0]", "[2.25, 0.0]")
        .replace("[1.5, 1.0]", "[0.1, 0.5]");
    let e = error(&text, ErrorKind::Invalid);
    assert!(
        e.to_string().contains(
            "tether 1 from drone 1 at (3, 0) to drone 2 at (1.5, 0) crosses known obstacle 1"
        ),
        "{e}"
    );
    assert_at(&e, 3, 12);
}

#[test]
fn targets_are_required_and_must_be_outside_known_obstacles() {
    let e = error(&BASE.replace("[[11.5, 8.5]]", "[]"), ErrorKind::Invalid);
    assert!(e.to_string().contains("mission.targets is empty"), "{e}");
    assert_at(&e, 5, 1);

    let text = BASE.replace("[[11.5, 8.5]]", "[[11.5, 8.5], [6.0, 4.2]]");
    let e = error(&text, ErrorKind::Invalid);
    assert!(
        e.to_string()
            .contains("target 2 at (6, 4.2) is inside known obstacle 1"),
        "{e}"
    );
    assert_at(&e, 5, 25);

    // Inside an unknown obstacle is allowed: the planner cannot know (thesis 4.2).
    let text = format!("{text}known = false\n");
    assert!(parse(&text).is_ok());
}

#[test]
fn max_ticks_must_be_positive() {
    let text = BASE.replace("[[11.5, 8.5]]", "[[11.5, 8.5]]\nmax_ticks = 0");
    let e = error(&text, ErrorKind::Invalid);
    assert!(e.to_string().contains("mission.max_ticks = 0"), "{e}");
    assert_at(&e, 6, 1);
    let text = BASE.replace("[[11.5, 8.5]]", "[[11.5, 8.5]]\nmax_ticks = 12");
    assert_eq!(parse(&text).expect("valid").max_ticks, 12);
}

/// Issue 17, item 4: values whose size drives memory or time have bounds, each in the
/// message (before: `ts = 1e9` aborted `stem sim` on a 1.9e13-byte allocation, `range =
/// 1e300` spun the free space forever, `max_ticks = 1e15` grew the recording unbounded).
#[test]
fn values_that_drive_memory_or_time_are_bounded() {
    let with = |section: &str, line: &str| format!("{BASE}[{section}]\n{line}\n");
    for (text, want) in [
        (with("params", "ts = 1e9"), "at most 10000 per tick"),
        (with("params", "ts = 100.01"), "at most 10000 per tick"),
        (with("lidar", "range = 1e300"), "at most 1000 m"),
        (
            with("lidar", "range = 1000.0\n[params]\nepsilon = 0.01"),
            "growth steps",
        ),
        (
            BASE.replace(
                "[[11.5, 8.5]]",
                "[[11.5, 8.5]]\nmax_ticks = 1000000000000000",
            ),
            "must be in 1..=50000",
        ),
        (
            BASE.replace(
                "[[11.5, 8.5]]",
                &format!("[{}]", vec!["[11.5, 8.5]"; 10_001].join(", ")),
            ),
            "10001 targets; at most 10000",
        ),
        (
            format!(
                "{BASE}{}",
                "[[obstacle]]\ncenter = [60.0, 40.0]\nsemi_axes = [0.5, 0.5]\n".repeat(1000)
            ),
            "1001 obstacles; at most 1000",
        ),
    ] {
        let e = error(&text, ErrorKind::Invalid);
        assert!(e.to_string().contains(want), "{want}: {e}");
    }
    // At the bounds: valid.
    assert!(parse(&with("params", "ts = 100.0")).is_ok());
    assert!(parse(&with("lidar", "range = 1000.0")).is_ok());
    let text = BASE.replace("[[11.5, 8.5]]", "[[11.5, 8.5]]\nmax_ticks = 50000");
    assert_eq!(parse(&text).expect("valid").max_ticks, 50_000);
}

#[test]
fn only_regular_files_of_bounded_size_are_read() {
    let dir = std::env::temp_dir().join(format!("stem-scenario-read-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    // A directory, and a file one byte over the bound.
    let e = Scenario::load(&dir).expect_err("a directory");
    assert!(e.to_string().contains("not a regular file"), "{e}");
    let big = dir.join("big.toml");
    let _ = std::fs::write(&big, vec![b'#'; (MAX_FILE_BYTES + 1) as usize]);
    let e = Scenario::load(&big).expect_err("too big");
    assert!(e.to_string().contains("at most 1048576 bytes"), "{e}");
    let ok = dir.join("ok.toml");
    let _ = std::fs::write(&ok, BASE);
    assert!(Scenario::load(&ok).is_ok());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn invalid_parameters_are_rejected_with_their_value() {
    let cases = [
        ("ts = 0.0", "params.ts = 0 must be positive"),
        ("ts = -0.5", "params.ts = -0.5 must be positive"),
        ("horizon = 0", "params.horizon = 0 must be in 1..=100"),
        ("horizon = 1000", "params.horizon = 1000 must be in 1..=100"),
        ("tau = 0.0", "params.tau = 0 must be positive"),
        ("substep = 0.0", "params.substep = 0 must be positive"),
        (
            "substep = 0.02",
            "params.substep = 0.02 s must be at most 0.01 s",
        ),
        (
            "ts = 0.005",
            "params.substep = 0.01 s must not exceed params.ts = 0.005 s",
        ),
        ("v_max = 0.0", "params.v_max = 0 must be positive"),
        ("a_max = -2.0", "params.a_max = -2 must be positive"),
        (
            "a_margin = 1.5",
            "params.a_margin = 1.5 must be at most half of params.a_max = 2",
        ),
        (
            "v_margin = 0.6",
            "params.v_margin = 0.6 must be at most half of params.v_max = 1",
        ),
        ("tether_max = 0.0", "params.tether_max = 0 must be positive"),
        (
            "tether_min = 9.0",
            "params.tether_min = 9 must not exceed params.tether_max = 8",
        ),
        (
            "tether_min = -1.0",
            "params.tether_min = -1 must be zero or positive",
        ),
        (
            "d_min = -0.1",
            "params.d_min = -0.1 must be zero or positive",
        ),
        ("k_pos = 0.0", "params.k_pos = 0 must be positive"),
        ("k_vel = -4.0", "params.k_vel = -4 must be positive"),
        ("np = 2", "params.np = 2 must be in 3..=256"),
        ("epsilon = 0.0", "params.epsilon = 0 must be positive"),
        (
            "goal_spacing = 0",
            "params.goal_spacing = 0 must be at least 1",
        ),
        ("v_follow = 0", "params.v_follow = 0 must be at least 1"),
        (
            "v_backtrack = 0",
            "params.v_backtrack = 0 must be at least 1",
        ),
        ("ellipse_q = 0.0", "params.ellipse_q = 0 must be positive"),
        (
            "drone_radius = -0.25",
            "params.drone_radius = -0.25 must be zero or positive",
        ),
        (
            "d_emergency = -0.5",
            "params.d_emergency = -0.5 must be zero or positive",
        ),
        (
            "goal_tolerance = 0.0",
            "params.goal_tolerance = 0 must be positive",
        ),
        ("q_weight = 0.0", "params.q_weight = 0 must be positive"),
    ];
    for (line, want) in cases {
        let e = error(&with_params(line), ErrorKind::Invalid);
        assert!(e.to_string().contains(want), "{line}: {e}");
        assert_at(&e, 10, 1);
    }
    let lidar = [
        ("rays = 0", "lidar.rays = 0 must be in 1..=1440"),
        ("rays = 1441", "lidar.rays = 1441 must be in 1..=1440"),
        ("range = 0.0", "lidar.range = 0 must be positive"),
        (
            "noise_std = -0.01",
            "lidar.noise_std = -0.01 must be zero or positive",
        ),
    ];
    for (line, want) in lidar {
        let e = error(&format!("{BASE}[lidar]\n{line}\n"), ErrorKind::Invalid);
        assert!(e.to_string().contains(want), "{line}: {e}");
        assert_at(&e, 10, 1);
    }
    // Boundary values that are allowed.
    let s = parse(&with_params(
        "substep = 0.01\nd_min = 0.0\ntether_min = 8.0",
    ))
    .expect("valid");
    assert_eq!(s.params.tether_min, 8.0);
    assert!(parse(&format!("{BASE}[lidar]\nrays = 1440\n")).is_ok());
}

#[test]
fn every_problem_of_a_pass_is_listed_on_its_own_line() {
    let e = parse(&with_params("ts = -1.0\nv_max = 0.0")).expect_err("two problems");
    assert_eq!(e.issues.len(), 2);
    let shown = e.to_string();
    let lines: Vec<&str> = shown.lines().collect();
    assert_eq!(lines.len(), 2, "{shown}");
    assert!(lines[0].starts_with("x.toml:10:1: params.ts"), "{shown}");
    assert!(lines[1].starts_with("x.toml:11:1: params.v_max"), "{shown}");
}

#[test]
fn long_lists_are_cut() {
    let many: Vec<String> = (0..30)
        .map(|_| "[[obstacle]]\ncenter = [50.0, 50.0]\nsemi_axes = [0.0, 1.0]".into())
        .collect();
    let e = parse(&format!("{BASE}{}\n", many.join("\n"))).expect_err("30 problems");
    assert_eq!(e.issues.len(), 30);
    let shown = e.to_string();
    assert_eq!(shown.lines().count(), MAX_LISTED_ISSUES + 1);
    assert!(shown.ends_with("x.toml: and 10 more problems"), "{shown}");
}

#[test]
fn location_counts_characters_from_one() {
    let text = "ab\né = 1\n";
    assert_eq!(
        Location::from_offset(text, 0),
        Location { line: 1, column: 1 }
    );
    assert_eq!(
        Location::from_offset(text, 3),
        Location { line: 2, column: 1 }
    );
    // Byte 5 is the space after the two-byte `é`: column 2; byte 6 is `=`: column 3.
    let at = |o| Location::from_offset(text, o);
    assert_eq!(at(5), Location { line: 2, column: 2 });
    assert_eq!(at(6), Location { line: 2, column: 3 });
    // Inside a multi-byte character, and past the end, clamp.
    assert_eq!(at(4), Location { line: 2, column: 1 });
    assert_eq!(
        Location::from_offset(text, 99),
        Location { line: 3, column: 1 }
    );
}

#[test]
fn load_names_a_missing_file() {
    let path = std::path::Path::new("/nonexistent/dir/scenario.toml");
    let e = Scenario::load(path).expect_err("missing");
    assert_eq!(e.kind, ErrorKind::Io);
    let shown = e.to_string();
    assert!(
        shown.starts_with("/nonexistent/dir/scenario.toml: cannot read the scenario file"),
        "{shown}"
    );
}

#[test]
fn from_raw_validates_without_places() {
    let mut raw = RawScenario::from_toml_str(BASE, "x.toml").expect("parses");
    assert!(Scenario::from_raw(&raw, "generated").is_ok());
    raw.chain.initial[0] = [f64::NAN, 0.0];
    let e = Scenario::from_raw(&raw, "generated").expect_err("nan");
    assert_eq!(e.issues[0].location, None);
    assert!(
        e.to_string().starts_with("generated: drone 1 position"),
        "{e}"
    );
}

/// `[freespace]`, `[mpc]` and `[planner]` choose each stage's method; the thesis's is the
/// default, a file may name it, an unknown method is an error naming the key and the choices.
#[test]
fn stage_methods_are_chosen_by_name() {
    let s = parse(&format!("{BASE}[freespace]\nmethod = \"corridor\"\n")).expect("corridor");
    assert_eq!(s.methods.freespace, FreeSpaceMethod::Corridor);
    assert_eq!(s.methods.mpc, MpcMethod::Thesis);
    let row = s
        .param_table()
        .iter()
        .find(|r| r.key == "freespace.method")
        .expect("row");
    assert_eq!(
        (row.value.as_str(), row.source),
        ("\"corridor\"", Source::File)
    );
    let text = format!(
        "{BASE}[freespace]\nmethod = \"thesis\"\n[mpc]\nmethod = \"thesis\"\n[planner]\nmethod = \"thesis\"\n"
    );
    assert_eq!(parse(&text).expect("thesis").methods, Methods::default());
    let e = error(
        &format!("{BASE}[mpc]\nmethod = \"pid\"\n"),
        ErrorKind::Syntax,
    );
    let shown = e.to_string();
    assert!(
        shown.contains("mpc.method")
            && shown.contains("unknown variant `pid`")
            && shown.contains("thesis"),
        "{shown}"
    );
    let e = error(
        &format!("{BASE}[freespace]\nmetod = \"corridor\"\n"),
        ErrorKind::Syntax,
    );
    assert!(e.to_string().contains("metod"), "{e}");
    // A generated file leaves the sections out when nothing is set.
    let raw: RawScenario = toml::from_str(BASE).expect("raw");
    let written = toml::to_string(&raw).expect("write");
    assert!(
        !written.contains("[freespace]") && !written.contains("[mpc]"),
        "{written}"
    );
}
