//! Property tests over random graphs: write → read is the identity, an optimum stays put,
//! the order of lines does not change the optimum, and a redundant edge does not raise it.

use std::path::Path;

use proptest::prelude::*;
use tether::factors::ResidualConvention;
use tether::geometry::SE2;
use tether::graph::{Key, Values};
use tether::io::{self, Dataset, Edge, Format, LoadOptions, Measurement, Vertex, VertexValue};
use tether::pipeline;
use tether::sim::{PoseGraphWorld, generate_pose_graph};
use tether::solve::{Options, optimize};

fn parse(text: &str, format: Format) -> Dataset {
    let name = if format == Format::G2o {
        "x.g2o"
    } else {
        "x.graph"
    };
    io::parse(text, Path::new(name), &LoadOptions::default())
        .unwrap()
        .0
}

fn write(d: &Dataset, values: Option<&Values>, format: Format) -> String {
    let mut out = Vec::new();
    io::write_dataset(&mut out, d, values, format).unwrap();
    String::from_utf8(out).unwrap()
}

fn without_lines(mut d: Dataset) -> Dataset {
    d.vertices.iter_mut().for_each(|v| v.line = 0);
    d.edges.iter_mut().for_each(|e| e.line = 0);
    d
}

/// A random 2D graph: a chain plus random closures, random PD information, arbitrary numbers.
fn random_graph() -> impl Strategy<Value = Dataset> {
    (
        3usize..12,
        proptest::collection::vec(
            (
                any::<u8>(),
                any::<u8>(),
                -1e3..1e3f64,
                -1e3..1e3f64,
                -3.1..3.1f64,
                1e-3..1e4f64,
                -0.9..0.9f64,
            ),
            1..20,
        ),
        proptest::collection::vec(-1e6..1e6f64, 36),
    )
        .prop_map(|(n, closures, numbers)| {
            let vertices = (0..n)
                .map(|k| Vertex {
                    id: k as u64 * 7,
                    value: VertexValue::SE2([numbers[k], numbers[k + 12], numbers[k + 24] * 1e-6]),
                    line: 0,
                })
                .collect();
            let mut edges: Vec<Edge> = Vec::new();
            let info = |d: f64, c: f64| [d, c * d * 0.5, 0.0, d * 2.0, 0.0, d * 0.5]; // PD for |c| < 1
            for k in 1..n {
                edges.push(Edge {
                    from: (k as u64 - 1) * 7,
                    to: k as u64 * 7,
                    measurement: Measurement::SE2 {
                        pose: [1.0, 0.1 * k as f64, 0.05],
                        information: info(10.0, 0.1),
                    },
                    line: 0,
                });
            }
            for (a, b, x, y, th, d, c) in closures {
                let (a, b) = (a as usize % n, b as usize % n);
                if a != b {
                    edges.push(Edge {
                        from: a as u64 * 7,
                        to: b as u64 * 7,
                        measurement: Measurement::SE2 {
                            pose: [x, y, th],
                            information: info(d, c),
                        },
                        line: 0,
                    });
                }
            }
            Dataset {
                format: Format::G2o,
                offsets: Vec::new(),
                vertices,
                edges,
                fixed: vec![0],
            }
        })
}

fn solved(d: &Dataset) -> (f64, Values) {
    let mut p = pipeline::build_problem(d, ResidualConvention::G2o).unwrap();
    let s = optimize(&p.graph, &mut p.values, &p.fixed, &Options::default()).unwrap();
    (s.final_chi2, p.values)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn write_then_read_is_the_identity(d in random_graph()) {
        for format in [Format::G2o, Format::Toro] {
            let text = write(&d, None, format);
            let mut back = without_lines(parse(&text, format));
            back.format = d.format;
            let mut expected = d.clone();
            if format == Format::Toro {
                expected.fixed.clear(); // TORO has no FIX line
            }
            prop_assert_eq!(&back, &expected);
            prop_assert_eq!(write(&back, None, format), text);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 8, ..ProptestConfig::default() })]

    #[test]
    fn optimum_is_a_fixed_point_and_order_independent(seed in 0u64..1000, rotate in 1usize..50) {
        let d = generate_pose_graph(PoseGraphWorld::Manhattan, 120, seed);
        let (chi2, values) = solved(&d);
        // Optimising the optimum changes nothing beyond tolerance.
        let at_optimum = parse(&write(&d, Some(&values), Format::G2o), Format::G2o);
        let (again, values2) = solved(&at_optimum);
        prop_assert!((again - chi2).abs() <= 1e-6 * chi2, "{} vs {}", again, chi2);
        for (k, v) in values.iter() {
            let (a, b) = (v.as_pose2().unwrap(), values2.get(k).unwrap().as_pose2().unwrap());
            prop_assert!((a.to_vector() - b.to_vector()).norm() < 1e-5);
        }
        // Reordered vertex and edge lines (vertex 0 stays the gauge via FIX) give the same optimum.
        let mut shuffled = d.clone();
        shuffled.fixed = vec![0];
        let n = shuffled.vertices.len();
        shuffled.vertices.rotate_left(rotate % n);
        shuffled.edges.reverse();
        let mut fixed_original = d.clone();
        fixed_original.fixed = vec![0];
        let (c1, _) = solved(&fixed_original);
        let (c2, _) = solved(&parse(&write(&shuffled, None, Format::G2o), Format::G2o));
        prop_assert!((c1 - c2).abs() <= 1e-6 * c1, "{} vs {}", c1, c2);
    }

    #[test]
    fn a_redundant_edge_does_not_raise_the_minimum(seed in 0u64..1000, a in 0usize..120, b in 0usize..120) {
        prop_assume!(a != b);
        let d = generate_pose_graph(PoseGraphWorld::Manhattan, 120, seed);
        let (chi2, values) = solved(&d);
        // An edge that agrees with the optimum adds nothing to its cost.
        let pose = |k: usize| *values.get(Key(k as u64)).unwrap().as_pose2().unwrap();
        let z: SE2 = pose(a).between(&pose(b));
        let mut more = d.clone();
        more.edges.push(Edge { from: a as u64, to: b as u64, measurement: Measurement::SE2 { pose: [z.t.x, z.t.y, z.theta], information: [100.0, 0.0, 0.0, 100.0, 0.0, 100.0] }, line: 0 });
        let (with_edge, _) = solved(&more);
        prop_assert!(with_edge <= chi2 * (1.0 + 1e-6) + 1e-9, "{} > {}", with_edge, chi2);
    }
}
