//! g2o and TORO reading and writing: round trips, TORO's information order, and every kind of
//! bad input giving an error with the file, the line and what was expected.

use std::path::Path;

use tether::io::{self, Format, InformationPolicy, LoadError, LoadOptions, Measurement};
use tether::pipeline;

fn parse(text: &str) -> Result<(io::Dataset, io::LoadReport), LoadError> {
    io::parse(text, Path::new("input.g2o"), &LoadOptions::default())
}

fn parse_err(text: &str) -> String {
    parse(text).expect_err("must be rejected").to_string()
}

const SMALL_2D: &str = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1.5 -0.25 0.1\nVERTEX_SE2 2 3.0000000000000004 1e-7 -3.1\n\
EDGE_SE2 0 1 1.5 -0.25 0.1 500 1.5 2.5 400 3.5 1000\nEDGE_SE2 1 2 1.4 0.3 2.9 500 0 0 500 0 5000\nFIX 0\n";

const SMALL_3D: &str = "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nVERTEX_SE3:QUAT 1 1 2 3 0.1 0.2 0.3 0.9273618495495703\n\
EDGE_SE3:QUAT 0 1 1 2 3 0.1 0.2 0.3 0.9273618495495703 100 0 0 0 0 0 100 0 0 0 0 100 0 0 0 400 0 0 400 0 400\n";

fn write(dataset: &io::Dataset, format: Format) -> String {
    let mut out = Vec::new();
    io::write_dataset(&mut out, dataset, None, format).unwrap();
    String::from_utf8(out).unwrap()
}

#[test]
fn g2o_round_trip_is_lossless_2d_and_3d() {
    for text in [SMALL_2D, SMALL_3D] {
        let (first, _) = parse(text).unwrap();
        let written = write(&first, Format::G2o);
        let (second, _) = parse(&written).unwrap();
        let strip = |mut d: io::Dataset| {
            d.vertices.iter_mut().for_each(|v| v.line = 0);
            d.edges.iter_mut().for_each(|e| e.line = 0);
            d
        };
        assert_eq!(
            strip(first.clone()),
            strip(second.clone()),
            "numbers must survive exactly"
        );
        // And the text is a fixed point: writing again gives the same bytes.
        assert_eq!(write(&second, Format::G2o), written);
    }
}

#[test]
fn toro_information_order_maps_to_g2o_order() {
    // TORO: Ixx Ixy Iyy Itt Ixt Iyt; g2o: Ixx Ixy Ixt Iyy Iyt Itt.
    let (d, report) = io::parse(
        "VERTEX2 0 0 0 0\nVERTEX2 1 1 0 0\nEDGE2 0 1 1 0 0 11 12 22 33 13 23\n",
        Path::new("x.graph"),
        &LoadOptions::default(),
    )
    .unwrap();
    assert_eq!(report.format, Format::Toro);
    let Measurement::SE2 { information, .. } = d.edges[0].measurement else {
        panic!("2D")
    };
    assert_eq!(information, [11.0, 12.0, 13.0, 22.0, 23.0, 33.0]);
    // Writing TORO restores TORO's order; the round trip g2o -> TORO -> g2o is exact.
    let toro = write(&d, Format::Toro);
    assert!(toro.contains("EDGE2 0 1 1 0 0 11 12 22 33 13 23"), "{toro}");
    let (back, _) = io::parse(&toro, Path::new("x.graph"), &LoadOptions::default()).unwrap();
    assert_eq!(back.edges[0].measurement, d.edges[0].measurement);
}

#[test]
fn toro_content_in_a_g2o_file_is_detected_with_a_warning() {
    let (_, report) = io::parse(
        "VERTEX2 0 0 0 0\nVERTEX2 1 1 0 0\nEDGE2 0 1 1 0 0 1 0 1 1 0 0\n",
        Path::new("M3500a.g2o"),
        &LoadOptions::default(),
    )
    .unwrap();
    assert_eq!(report.format, Format::Toro);
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.contains("named .g2o but holds TORO tags")),
        "{:?}",
        report.warnings
    );
}

#[test]
fn toro_3d_round_trip_through_euler_angles() {
    let (d, _) = parse(SMALL_3D).unwrap();
    let (back, _) = io::parse(
        &write(&d, Format::Toro),
        Path::new("x.graph"),
        &LoadOptions::default(),
    )
    .unwrap();
    let (
        Measurement::SE3 {
            pose: a,
            information: ia,
        },
        Measurement::SE3 {
            pose: b,
            information: ib,
        },
    ) = (d.edges[0].measurement, back.edges[0].measurement)
    else {
        panic!("3D")
    };
    assert_eq!(ia, ib);
    let sign = if a[6] * b[6] < 0.0 { -1.0 } else { 1.0 };
    for k in 0..7 {
        let bk = if k >= 3 { sign * b[k] } else { b[k] };
        assert!(
            (a[k] - bk).abs() < 1e-12,
            "component {k}: {} vs {}",
            a[k],
            b[k]
        );
    }
}

#[test]
fn unknown_tags_are_counted_and_reported() {
    let (_, report) = parse("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEQUIV 0 1\nEQUIV 1 0\n# comment\n\n").unwrap();
    assert_eq!(report.unknown_tags.get("EQUIV"), Some(&2));
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.contains("EQUIV") && w.contains("line 4")),
        "{:?}",
        report.warnings
    );
}

#[test]
fn edges_without_vertices_are_initialised_from_odometry() {
    let (d, report) =
        parse("EDGE_SE2 0 1 1 0 1.5707963267948966 1 0 0 1 0 1\nEDGE_SE2 1 2 1 0 0 1 0 0 1 0 1\n")
            .unwrap();
    assert!(report.vertices_from_odometry);
    let p = pipeline::build_problem(&d, tether::factors::ResidualConvention::G2o).unwrap();
    let x2 = p
        .values
        .get(tether::graph::Key(2))
        .unwrap()
        .as_pose2()
        .unwrap();
    assert!((x2.t - nalgebra::Vector2::new(1.0, 1.0)).norm() < 1e-12);
}

#[test]
fn bad_input_names_file_line_and_expectation() {
    let cases: &[(&str, &str)] = &[
        ("", "found none"),
        ("# only a comment\n", "found none"),
        (
            "VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0\n",
            "input.g2o:2:",
        ),
        (
            "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 zero 0\n",
            "input.g2o:2:16: expected a number for the pose, found `zero`",
        ),
        (
            "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0 0\nEDGE_SE2 0 7 1 0 0 1 0 0 1 0 1\n",
            "input.g2o:3:1: edge refers to vertex 7, which is not defined",
        ),
        (
            "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 0 1 0 0\n",
            "input.g2o:2:1: duplicate vertex id 0 (first defined at line 1)",
        ),
        (
            "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 -1 0 1\n",
            "input.g2o:3:1: expected a positive-definite information matrix",
        ),
        (
            "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 nan 0 1\n",
            "input.g2o:3:26: expected a finite number for an information entry, found `nan`",
        ),
        (
            "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 inf 0 1\n",
            "expected a finite number",
        ),
        ("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 0\n", "input.g2o:1:"),
        ("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 0\n", "zero norm"),
        // A zero quaternion is reported at its qx, in every record that holds one.
        (
            "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 0\n",
            "input.g2o:1:25: expected a unit quaternion",
        ),
        (
            "PARAMS_SE3OFFSET 0 0 0 0 0 0 0 0\n",
            "input.g2o:1:26: expected a unit quaternion",
        ),
        (
            "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nEDGE_SE3_PRIOR 0 0 0 0 0 0 0 0 0 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1\n",
            "input.g2o:2:26: expected a unit quaternion",
        ),
        (
            "EDGE_SE3:QUAT 0 1 0 0 0 0 0 0 0 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1\n",
            "input.g2o:1:25: expected a unit quaternion",
        ),
        ("VERTEX_SE2 -1 0 0 0\n", "expected a vertex id"),
        (
            "VERTEX_SE2 18446744073709551616 0 0 0\n",
            "expected a vertex id",
        ),
        ("VERTEX_SE2 0 0 0 0 9\n", "VERTEX_SE2 expects 4 fields"),
        (
            "VERTEX_SE2 0 0 0 0\nVERTEX_SE3:QUAT 1 0 0 0 0 0 0 1\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n",
            "expected vertex 1 to be a SE2 vertex, but it is a SE3 vertex",
        ),
        ("VERTEX_SE2 0 0 0 0\nFIX 3\n", "FIX names vertex 3"),
    ];
    for (text, expected) in cases {
        let message = parse_err(text);
        assert!(message.contains("input.g2o"), "no file name in `{message}`");
        assert!(
            message.contains(expected),
            "`{message}` does not contain `{expected}` for input {text:?}"
        );
    }
}

#[test]
fn non_positive_definite_policies_repair_or_drop() {
    let text = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 -1 0 1\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n";
    let options = |p| LoadOptions {
        information_policy: p,
        format: None,
    };
    let (repaired, report) = io::parse(
        text,
        Path::new("x.g2o"),
        &options(InformationPolicy::Repair),
    )
    .unwrap();
    assert_eq!(report.non_positive_definite, 1);
    assert!(
        repaired.edges[0]
            .measurement
            .information3()
            .unwrap()
            .cholesky()
            .is_some()
    );
    let (dropped, report) =
        io::parse(text, Path::new("x.g2o"), &options(InformationPolicy::Drop)).unwrap();
    assert_eq!(dropped.edges.len(), 1);
    assert_eq!(report.dropped_edges.len(), 1);
}

#[test]
fn reads_city10000_with_its_published_counts() {
    let Some(path) = crate::common::shared_dataset("se-sync/city10000.g2o") else {
        return;
    };
    let (d, _) = io::load(&path, &LoadOptions::default()).unwrap();
    assert_eq!((d.vertices.len(), d.edges.len()), (10000, 20687));
}

#[test]
fn absurd_lines_give_clear_errors() {
    let dir = std::env::temp_dir().join(format!("tether-absurd-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let load = |name: &str, text: &[u8]| {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        io::load(&path, &LoadOptions::default())
            .map(|_| ())
            .unwrap_err()
            .to_string()
    };
    // A 2 MB line is refused without reading it whole.
    let mut long = b"VERTEX_SE2 0 0 0 0\nEDGE_SE2 ".to_vec();
    long.extend(std::iter::repeat_n(b'1', 2_000_000));
    assert!(
        load("long.g2o", &long)
            .contains("long.g2o:2:65537: expected a line of at most 65536 bytes")
    );
    // Not UTF-8.
    assert!(
        load("binary.g2o", b"VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 \xff 0 0\n")
            .contains("binary.g2o:2:14: expected UTF-8 text")
    );
    // The largest id is fine; one above it is not.
    assert!(parse("VERTEX_SE2 18446744073709551615 0 0 0\n").is_ok());
    // An information entry of 1e308 overflows the PD check and is reported, not turned into NaN.
    let huge = parse_err(
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1e308 1e308 0 1e308 0 1e308\n",
    );
    assert!(huge.contains("positive-definite"), "{huge}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn isam_square_root_information_and_landmarks() {
    // ODOMETRY's entries are the upper-triangular R with Ω = RᵀR (row-first sxx sxy sxt syy syt stt).
    let text = "ODOMETRY 0 1 1 0 0 2 1 0 3 0 4\nLANDMARK 1 7 2 0.5 1.5 0.5 2\n";
    let (d, report) = io::parse(text, Path::new("x.txt"), &LoadOptions::default()).unwrap();
    assert_eq!(report.format, Format::Isam);
    let Measurement::SE2 { information, .. } = d.edges[0].measurement else {
        panic!("2D")
    };
    // R = [[2,1,0],[0,3,0],[0,0,4]]: RᵀR = [[4,2,0],[2,10,0],[0,0,16]].
    assert_eq!(information, [4.0, 2.0, 0.0, 10.0, 0.0, 16.0]);
    let Measurement::SE2XY { information, .. } = d.edges[1].measurement else {
        panic!("landmark")
    };
    assert_eq!(information, [2.25, 0.75, 4.25]);
    // Landmarks are numbered apart from poses, as iSAM's loader keeps them: landmark 7 is the
    // vertex one past the poses (0, 1) plus 7.
    assert_eq!((d.edges[1].from, d.edges[1].to), (1, 2 + 7));
    // Landmarks are initialised from their first sighting: pose 1 is at (1, 0), so l = (3, 0.5).
    let p = pipeline::build_problem(&d, tether::factors::ResidualConvention::G2o).unwrap();
    assert_eq!(
        p.values
            .get(tether::graph::Key(9))
            .unwrap()
            .as_point2()
            .unwrap(),
        &nalgebra::Vector2::new(3.0, 0.5)
    );
    // Writing iSAM recovers the square roots.
    let written = write(&d, Format::Isam);
    assert_eq!(
        written,
        "ODOMETRY 0 1 1 0 0 2 1 0 3 0 4\nLANDMARK 1 7 2 0.5 1.5 0.5 2\n"
    );
    // A landmark whose number equals a pose id is its own variable (was: "edge connects
    // vertex 1 to itself"), and the file round-trips byte for byte.
    let same =
        "ODOMETRY 0 1 1 0 0 2 1 0 3 0 4\nLANDMARK 1 1 2 0.5 1.5 0.5 2\nLANDMARK 0 0 1 1 1 0 1\n";
    let (d, _) = io::parse(same, Path::new("s.txt"), &LoadOptions::default()).unwrap();
    let p = pipeline::build_problem(&d, tether::factors::ResidualConvention::G2o).unwrap();
    assert_eq!(p.values.len(), 4, "two poses and two landmarks");
    assert!(
        p.values
            .get(tether::graph::Key(1))
            .unwrap()
            .as_pose2()
            .is_some()
    );
    assert!(
        p.values
            .get(tether::graph::Key(3))
            .unwrap()
            .as_point2()
            .is_some()
    );
    assert_eq!(write(&d, Format::Isam), same);
}

#[test]
fn edge2_alone_is_ambiguous_until_the_format_is_given() {
    let text = "EDGE2 0 1 1 0 0 4 0 3 5 0 0.1\n"; // PD read either way
    let err = io::parse(text, Path::new("w.txt"), &LoadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("may be TORO") && err.contains("--format"),
        "{err}"
    );
    let isam = io::parse(
        text,
        Path::new("w.txt"),
        &LoadOptions {
            format: Some(Format::Isam),
            ..LoadOptions::default()
        },
    )
    .unwrap()
    .0;
    let toro = io::parse(
        text,
        Path::new("w.txt"),
        &LoadOptions {
            format: Some(Format::Toro),
            ..LoadOptions::default()
        },
    )
    .unwrap()
    .0;
    assert_ne!(isam.edges[0].measurement, toro.edges[0].measurement);
}

/// GTSAM's `BR` lines in a TORO file: landmarks need no vertex lines, bad deviations are errors
/// naming the line and column, an id that is a pose cannot be a landmark, and the optimised
/// landmarks are written back as VERTEX_XY in g2o.
#[test]
fn gtsam_bearing_range_lines() {
    let text = "VERTEX2 0 0 0 0\nVERTEX2 1 1 0 0\nEDGE2 0 1 1 0 0 100 0 100 100 0 0\n\
                BR 0 7 0.7853981633974483 1.4142135623730951 0.01 0.05\nBR 1 7 1.5707963267948966 1 0.01 0.05\n";
    let (dataset, report) = parse(text).unwrap();
    assert_eq!(dataset.format, Format::Toro);
    assert_eq!(report.tag_counts["BR"], 2);
    assert_eq!(
        write(&dataset, Format::Toro),
        text,
        "round trip byte for byte"
    );
    let mut p =
        pipeline::build_problem(&dataset, tether::factors::ResidualConvention::G2o).unwrap();
    let start = p
        .values
        .get(tether::graph::Key(7))
        .unwrap()
        .as_point2()
        .copied()
        .unwrap();
    assert!(
        (start - nalgebra::Vector2::new(1.0, 1.0)).norm() < 1e-12,
        "first sighting: {start}"
    );
    tether::solve::optimize(&p.graph, &mut p.values, &p.fixed, &Default::default()).unwrap();
    let mut out = Vec::new();
    io::write_dataset(&mut out, &dataset, Some(&p.values), Format::G2o).unwrap();
    let written = String::from_utf8(out).unwrap();
    assert!(written.contains("VERTEX_XY 7 "), "{written}");
    assert!(written.contains("BR 0 7 0.7853981633974483 1.4142135623730951 0.01 0.05"));
    let (again, _) = parse(&written).unwrap();
    let content = |d: &io::Dataset| -> Vec<(u64, u64, io::Measurement)> {
        d.edges
            .iter()
            .map(|e| (e.from, e.to, e.measurement))
            .collect()
    };
    assert_eq!(content(&again), content(&dataset));

    let e = parse_err("VERTEX2 0 0 0 0\nBR 0 7 0.1 2 0 0.05\n");
    assert!(
        e.contains(":2:") && e.contains("positive standard deviation"),
        "{e}"
    );
    let e = parse_err("VERTEX2 0 0 0 0\nBR 0 7 0.1 -2 0.01 0.05\n");
    assert!(e.contains("non-negative range"), "{e}");
    let e = parse_err("VERTEX2 0 0 0 0\nVERTEX2 1 1 0 0\nBR 0 1 0.1 2 0.01 0.05\n");
    assert!(e.contains("expected vertex 1 to be a XY vertex"), "{e}");
    let e = parse_err("VERTEX2 0 0 0 0\nBR 0 7 0.1 2 0.01\n");
    assert!(e.contains("BR expects 6 fields"), "{e}");
}

/// g2o's 2D prior and bearing-only edges: read, written back byte for byte, and solved — the
/// priors anchor the graph (no gauge vertex is added), bearings from three poses triangulate
/// the landmark.
#[test]
fn g2o_prior_and_bearing_edges() {
    let text = "VERTEX_SE2 0 0.1 -0.1 0.05\nVERTEX_SE2 1 2 0 0\nVERTEX_SE2 2 4 0.5 0\nVERTEX_XY 9 1 1\n\
EDGE_SE2 0 1 2 0 0 100 0 0 100 0 100\nEDGE_SE2 1 2 2 0 0 100 0 0 100 0 100\n\
EDGE_PRIOR_SE2 0 0 0 0 1000 0 0 1000 0 1000\nEDGE_PRIOR_SE2_XY 2 4 0 50 0 50\n\
EDGE_BEARING_SE2_XY 0 9 0.7853981633974483 400\nEDGE_BEARING_SE2_XY 1 9 1.5707963267948966 400\n\
EDGE_BEARING_SE2_XY 2 9 2.356194490161863 400\n";
    let (dataset, report) = parse(text).unwrap();
    assert_eq!(report.tag_counts["EDGE_PRIOR_SE2"], 1);
    assert_eq!(report.tag_counts["EDGE_BEARING_SE2_XY"], 3);
    assert_eq!(
        write(&dataset, Format::G2o),
        text,
        "round trip byte for byte"
    );
    let mut p =
        pipeline::build_problem(&dataset, tether::factors::ResidualConvention::G2o).unwrap();
    let s =
        tether::solve::optimize(&p.graph, &mut p.values, &p.fixed, &Default::default()).unwrap();
    assert!(s.gauge_fixed.is_empty(), "the prior is the gauge: {s}");
    assert!(s.converged && s.final_chi2 < 1e-12, "{s}");
    let l = p
        .values
        .get(tether::graph::Key(9))
        .unwrap()
        .as_point2()
        .copied()
        .unwrap();
    assert!((l - nalgebra::Vector2::new(2.0, 2.0)).norm() < 1e-6, "{l}");
    let e = parse_err("VERTEX_SE2 0 0 0 0\nEDGE_PRIOR_SE2 0 0 0 0 1 0 0 1 0\n");
    assert!(e.contains("EDGE_PRIOR_SE2 expects 10 fields"), "{e}");
    let e = parse_err("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0 0\nEDGE_BEARING_SE2_XY 0 1 0.2 4\n");
    assert!(e.contains("expected vertex 1 to be a XY vertex"), "{e}");
}

/// g2o's 3D landmark tags with a sensor offset: `PARAMS_SE3OFFSET`, `VERTEX_TRACKXYZ`,
/// `EDGE_SE3_TRACKXYZ` and `EDGE_SE3_PRIOR`, from measurements made at known poses: read,
/// written back byte for byte, and solved from perturbed vertices back to the truth.
#[test]
fn g2o_3d_points_priors_and_sensor_offsets() {
    use nalgebra::{UnitQuaternion, Vector3, Vector6};
    use tether::geometry::SE3;
    let q = |p: &SE3| {
        let r = p.rotation;
        format!(
            "{} {} {} {} {} {} {}",
            p.translation.x, p.translation.y, p.translation.z, r.i, r.j, r.k, r.w
        )
    };
    let truth: Vec<SE3> = (0..3)
        .map(|k| {
            SE3::exp(&Vector6::new(
                k as f64,
                0.2 * k as f64,
                0.1,
                0.1 * k as f64,
                -0.2,
                0.3,
            ))
        })
        .collect();
    let offset = SE3::new(
        UnitQuaternion::from_euler_angles(0.0, 0.2, 0.1),
        Vector3::new(0.1, 0.0, 0.2),
    );
    let landmark = Vector3::new(1.5, 2.0, 0.5);
    let nudge = SE3::exp(&Vector6::new(0.05, -0.03, 0.02, 0.01, 0.02, -0.01));
    let info6 = "100 0 0 0 0 0 100 0 0 0 0 100 0 0 0 400 0 0 400 0 400";
    let mut text = format!("PARAMS_SE3OFFSET 3 {}\n", q(&offset));
    for (k, x) in truth.iter().enumerate() {
        text += &format!("VERTEX_SE3:QUAT {k} {}\n", q(&x.compose(&nudge)));
    }
    text += "VERTEX_TRACKXYZ 10 1.2 2.3 0.4\n";
    for k in 0..2 {
        text += &format!(
            "EDGE_SE3:QUAT {k} {} {} {info6}\n",
            k + 1,
            q(&truth[k].between(&truth[k + 1]))
        );
    }
    for (k, x) in truth.iter().enumerate() {
        let z = x.compose(&offset).inverse().act(&landmark);
        text += &format!(
            "EDGE_SE3_TRACKXYZ {k} 10 3 {} {} {} 50 0 0 50 0 50\n",
            z.x, z.y, z.z
        );
    }
    text += &format!(
        "EDGE_SE3_PRIOR 0 3 {} {info6}\n",
        q(&truth[0].compose(&offset))
    );
    let (dataset, report) = parse(&text).unwrap();
    assert_eq!(report.tag_counts["EDGE_SE3_TRACKXYZ"], 3);
    assert_eq!(dataset.offsets.len(), 1);
    assert_eq!(
        write(&dataset, Format::G2o),
        text,
        "round trip byte for byte"
    );
    for conv in [
        tether::factors::ResidualConvention::G2o,
        tether::factors::ResidualConvention::Lie,
    ] {
        let mut p = pipeline::build_problem(&dataset, conv).unwrap();
        let s = tether::solve::optimize(&p.graph, &mut p.values, &p.fixed, &Default::default())
            .unwrap();
        assert!(s.gauge_fixed.is_empty(), "the prior anchors the graph");
        assert!(s.initial_chi2 > 1.0 && s.final_chi2 < 1e-12, "{s}");
        let l = p
            .values
            .get(tether::graph::Key(10))
            .unwrap()
            .as_point3()
            .copied()
            .unwrap();
        assert!((l - landmark).norm() < 1e-6, "{l}");
        let x2 = p
            .values
            .get(tether::graph::Key(2))
            .unwrap()
            .as_pose3()
            .copied()
            .unwrap();
        assert!(x2.between(&truth[2]).log().norm() < 1e-6);
    }
    let e = parse_err(
        "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nVERTEX_TRACKXYZ 1 0 0 1\nEDGE_SE3_TRACKXYZ 0 1 7 0 0 1 1 0 0 1 0 1\n",
    );
    assert!(
        e.contains(":3:") && e.contains("no PARAMS_SE3OFFSET line defines it"),
        "{e}"
    );
    let e = parse_err("PARAMS_SE3OFFSET 0 0 0 0 0 0 0 0\nVERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\n");
    assert!(e.contains("zero norm"), "{e}");
}

/// iSAM's `POINT3`: points are numbered apart from poses (here point 1 and pose 1 both exist),
/// so point `p` becomes vertex `1 + max pose id + p`; written back as iSAM the numbers return,
/// and as g2o the points are seen through an identity `PARAMS_SE3OFFSET`.
#[test]
fn isam_point3_has_its_own_numbering() {
    let text = "EDGE3 0 1 1 0 0 0 0 0.1 10 0 0 0 0 0 10 0 0 0 0 10 0 0 0 20 0 0 20 0 20\n\
                POINT3 1 1 2 0.5 -1 3 0 0 3 0 3\nPOINT3 0 1 3 0.5 -1 3 0 0 3 0 3\n";
    let (dataset, _) = parse(text).unwrap();
    assert_eq!(dataset.format, Format::Isam);
    assert_eq!(dataset.isam_point_base(), 2);
    assert!(
        dataset.edges[1..].iter().all(|e| e.to == 3),
        "point 1 is vertex 3"
    );
    let mut p =
        pipeline::build_problem(&dataset, tether::factors::ResidualConvention::G2o).unwrap();
    assert_eq!(p.values.len(), 3);
    tether::solve::optimize(&p.graph, &mut p.values, &p.fixed, &Default::default()).unwrap();
    let isam = write(&dataset, Format::Isam);
    assert!(isam.contains("POINT3 1 1 2 0.5 -1 3 0 0 3 0 3"), "{isam}");
    let (again, _) = parse(&isam).unwrap();
    assert_eq!(again.edges[1..], dataset.edges[1..]);
    let mut g2o = Vec::new();
    io::write_dataset(&mut g2o, &dataset, Some(&p.values), Format::G2o).unwrap();
    let g2o = String::from_utf8(g2o).unwrap();
    assert!(
        g2o.starts_with("PARAMS_SE3OFFSET 0 0 0 0 0 0 0 1\n"),
        "{g2o}"
    );
    assert!(
        g2o.contains("VERTEX_TRACKXYZ 3 ")
            && g2o.contains("EDGE_SE3_TRACKXYZ 1 3 0 2 0.5 -1 9 0 0 9 0 9"),
        "{g2o}"
    );
    let (from_g2o, _) = parse(&g2o).unwrap();
    let q = pipeline::build_problem(&from_g2o, tether::factors::ResidualConvention::G2o).unwrap();
    let (a, b) = (
        p.graph.chi2(&p.values).unwrap(),
        q.graph.chi2(&p.values).unwrap(),
    );
    assert!((a - b).abs() <= 1e-12 * a.max(1.0), "{a} vs {b}");
}
