//! Tests of the feature engine: names, values, roles, layouts and the matrix's
//! de-duplication.

use super::layout::same_layouts;
use super::*;
use crate::app::{Element, Geom, Observable, Scene};

fn el(name: &str, roles: &[&str], geom: Geom) -> Element {
    Element {
        name: name.into(),
        roles: roles.iter().map(|r| r.to_string()).collect(),
        geom,
    }
}

/// A UAV-like scene with `n` buildings (boxes with roles `building` and
/// `obstacle`, the latter shared with the ground plane).
fn city(n: usize, uav_x: f64) -> Scene {
    let mut elements = vec![
        el(
            "uav",
            &["aircraft"],
            Geom::Point {
                p: [uav_x, 0.0, 50.0],
            },
        ),
        el(
            "heading",
            &["aircraft"],
            Geom::Vector {
                origin: [uav_x, 0.0, 50.0],
                v: [1.0, 0.0, 0.0],
            },
        ),
        el(
            "ground",
            &["obstacle"],
            Geom::Plane {
                point: [0.0; 3],
                normal: [0.0, 0.0, 1.0],
            },
        ),
        el(
            "goal",
            &[],
            Geom::Point {
                p: [100.0, 0.0, 50.0],
            },
        ),
    ];
    for i in 0..n {
        elements.push(el(
            &format!("building {i}"),
            &["building", "obstacle"],
            Geom::Box {
                center: [20.0 + 40.0 * i as f64, 0.0, 10.0],
                half: [5.0, 5.0, 10.0],
                yaw: 0.0,
            },
        ));
    }
    Scene {
        elements,
        observables: vec![Observable {
            name: "wind".into(),
            unit: "m/s".into(),
            value: uav_x / 10.0,
        }],
    }
}

#[test]
fn varying_element_sets_are_reached_through_roles() {
    let scenes = vec![city(0, 0.0), city(1, 10.0), city(2, 70.0), city(2, 5.0)];
    let norm = normalise_layouts(&scenes);
    assert!(same_layouts(&norm));
    let names: Vec<&str> = norm[0].elements.iter().map(|e| e.name.as_str()).collect();
    assert!(names.contains(&"building closest to uav"), "{names:?}");
    assert!(names.contains(&"building furthest from goal"), "{names:?}");
    assert!(
        !names.iter().any(|n| n.starts_with("building 0")),
        "{names:?}"
    );
    // The ground is no reference of `obstacle` (it is one); vectors are none at all.
    assert!(!names.contains(&"obstacle closest to ground"), "{names:?}");
    assert!(!names.iter().any(|n| n.ends_with(" heading")), "{names:?}");
    let (m, _) = FeatureMatrix::from_scenes(&scenes, &FeatureConfig::default()).unwrap();
    let f = m
        .find("Distance(uav, building closest to uav)")
        .unwrap_or_else(|| {
            panic!(
                "{:?}",
                m.features.iter().map(|f| &f.name).collect::<Vec<_>>()
            )
        });
    // No building: missing. Uav at x = 10: building 0 (x 15..25, z 0..20) is
    // √(5² + 30²) away; at x = 70: building 1 (x 55..65) is √(5² + 30²) too.
    assert!(m.value(f, 0).is_nan());
    let d = (25.0f64 + 900.0).sqrt();
    assert!((m.value(f, 1) - d).abs() < 1e-4, "{}", m.value(f, 1));
    assert!((m.value(f, 2) - d).abs() < 1e-4, "{}", m.value(f, 2));
    let far = m.find("Distance(uav, building furthest from uav)").unwrap();
    // Uav at x = 5: building 1 (x 55..65) is the furthest, √(50² + 30²).
    assert!((m.value(far, 3) - (2500.0f64 + 900.0).sqrt()).abs() < 1e-4);
    // Unchanged layouts are not touched.
    let same = vec![city(1, 0.0), city(1, 3.0)];
    assert_eq!(normalise_layouts(&same)[1], same[1].clone());
}

fn scene(ball: [f64; 2], radius: f64) -> Scene {
    let wall = |n: &str, a: [f64; 2], b: [f64; 2]| {
        el(
            n,
            &["wall"],
            Geom::Segment {
                a: [a[0], a[1], 0.0],
                b: [b[0], b[1], 0.0],
            },
        )
    };
    Scene {
        elements: vec![
            el("origin", &[], Geom::Point { p: [0.0; 3] }),
            el(
                "ball",
                &[],
                Geom::Circle {
                    center: [ball[0], ball[1], 0.0],
                    radius,
                },
            ),
            el(
                "target",
                &[],
                Geom::Circle {
                    center: [0.5, 0.5, 0.0],
                    radius: 0.1,
                },
            ),
            wall("north wall", [-1.0, 1.0], [1.0, 1.0]),
            wall("south wall", [-1.0, -1.0], [1.0, -1.0]),
            wall("east wall", [1.0, -1.0], [1.0, 1.0]),
        ],
        observables: vec![Observable {
            name: "ball mass".into(),
            unit: "kg".into(),
            value: radius * 10.0,
        }],
    }
}

#[test]
fn names_are_unique_and_stable_across_scenes() {
    let cfg = FeatureConfig::default();
    let a = FeatureSchema::new(&scene([0.1, 0.2], 0.05), &cfg).unwrap();
    let b = FeatureSchema::new(&scene([-0.7, 0.4], 0.08), &cfg).unwrap();
    let names = a.names();
    assert_eq!(names, b.names());
    let set: std::collections::HashSet<_> = names.iter().collect();
    assert_eq!(set.len(), names.len());
    for expected in [
        "ball mass",
        "Distance(ball center, target center)",
        "Distance(ball edge, target edge)",
        "Distance(ball center, wall closest to target)",
        "AbsAngle(ball center, target center)",
        "Distance(origin, target center) < Distance(ball center, target edge)",
    ] {
        assert!(names.contains(&expected), "missing {expected}");
    }
}

#[test]
fn values_match_geometry_and_roles_resolve_per_scene() {
    let cfg = FeatureConfig::default();
    let s = scene([0.0, 0.8], 0.1);
    let schema = FeatureSchema::new(&s, &cfg).unwrap();
    let v = schema.values(&s).unwrap();
    let at = |n: &str| v[schema.names().iter().position(|x| *x == n).unwrap()];
    assert!((at("Distance(origin, ball center)") - 0.8).abs() < 1e-6);
    assert!((at("Distance(origin, ball edge)") - 0.7).abs() < 1e-6);
    // Ball centre (0, 0.8) is 0.2 from the north wall, the one closest to the ball.
    assert!((at("Distance(origin, wall closest to ball)") - 1.0).abs() < 1e-6);
    assert!((at("Distance(target center, wall furthest from ball)") - 1.5).abs() < 1e-6);
    assert!((at("AbsAngle(origin, ball center)") - 90.0).abs() < 1e-4);
    assert_eq!(
        at("Distance(origin, ball center) < Distance(origin, ball edge)"),
        0.0
    );
}

#[test]
fn matrix_drops_constant_and_duplicates_but_keeps_names() {
    let scenes: Vec<Scene> = (0..130)
        .map(|i| {
            let t = i as f64 / 130.0;
            scene([t - 0.5, 0.3 * t], 0.02 + 0.05 * t)
        })
        .collect();
    let cfg = FeatureConfig::default();
    let (m, schema) = FeatureMatrix::from_scenes(&scenes, &cfg).unwrap();
    assert_eq!(m.generated, schema.names().len());
    assert_eq!(
        m.generated,
        m.n_features() + m.dropped_constant + m.dropped_duplicate
    );
    // Target is fixed: its coordinates are constant and dropped.
    assert!(m.find("X(target center)").is_none());
    // Radius(ball) equals ball mass / 10 only in value, not bits, so both stay;
    // `ball mass` comes first.
    assert!(m.find("ball mass").is_some());
    // Every dropped duplicate is findable by name, and equals its kept column.
    let (full, _) = FeatureMatrix::from_scenes(
        &scenes,
        &FeatureConfig {
            dedup: false,
            ..cfg.clone()
        },
    )
    .unwrap();
    for (k, info) in m.features.iter().enumerate() {
        for alias in &info.aliases {
            assert!(m.features.iter().all(|f| f.name != *alias), "{alias}");
            let j = full.find(alias).unwrap();
            for s in 0..scenes.len() {
                assert_eq!(
                    full.value(j, s).to_bits(),
                    m.value(k, s).to_bits(),
                    "{alias}"
                );
            }
        }
    }
    // There are duplicates, and the alias counts add up: the wall closest to the
    // origin is always the north wall (all three walls are 1 m from the origin, and
    // a tie keeps the first member), so its distances duplicate the north wall's.
    // The base element's name comes first and is kept; the role's is its alias.
    assert!(m.dropped_duplicate > 0, "no duplicate dropped");
    assert_eq!(
        m.features.iter().map(|f| f.aliases.len()).sum::<usize>(),
        m.dropped_duplicate
    );
    let (kept, alias) = (
        "Distance(ball center, north wall)",
        "Distance(ball center, wall closest to origin)",
    );
    let k = m.find(kept).unwrap_or_else(|| panic!("{kept} was dropped"));
    assert_eq!(m.features[k].name, kept);
    assert!(
        m.features[k].aliases.iter().any(|a| a == alias),
        "{alias} is no alias of {kept}: {:?}",
        m.features[k].aliases
    );
    assert_eq!(m.find(alias), Some(k));
    // The kept column is the generated one (it varies), and the alias's generated
    // column equals it bit for bit.
    let (jk, ja) = (full.find(kept).unwrap(), full.find(alias).unwrap());
    assert_ne!(jk, ja);
    for s in 0..scenes.len() {
        assert_eq!(m.value(k, s).to_bits(), full.value(jk, s).to_bits());
        assert_eq!(full.value(ja, s).to_bits(), full.value(jk, s).to_bits());
    }
    assert!((m.value(k, 0) - 1.0).abs() < 1e-6, "{}", m.value(k, 0));
    assert!(m.value(k, 129) < 0.71, "{}", m.value(k, 129));
    // Column values agree with the per-scene computation.
    let vals = schema.values(&scenes[77]).unwrap();
    let names = schema.names();
    for (k, info) in m.features.iter().enumerate().step_by(97) {
        let j = names.iter().position(|n| *n == info.name).unwrap();
        assert_eq!(m.value(k, 77) as f32, vals[j] as f32, "{}", info.name);
    }
}

/// A Pusher-style scene: `ball center`/`ball edge` as separate elements and the
/// role `wall closest to ball` moving between walls from scene to scene.
fn role_scene(ball_y: f64) -> Scene {
    let closest_north = ball_y > 0.0;
    let wall = |n: &str, y: f64, closest: bool| {
        let roles: &[&str] = if closest {
            &["wall closest to ball"]
        } else {
            &[]
        };
        el(
            n,
            roles,
            Geom::Segment {
                a: [-1.0, y, 0.0],
                b: [1.0, y, 0.0],
            },
        )
    };
    Scene {
        elements: vec![
            el("origin", &[], Geom::Point { p: [0.0; 3] }),
            el(
                "ball center",
                &[],
                Geom::Point {
                    p: [0.0, ball_y, 0.0],
                },
            ),
            el(
                "ball edge",
                &[],
                Geom::Circle {
                    center: [0.0, ball_y, 0.0],
                    radius: 0.1,
                },
            ),
            wall("north wall", 1.0, closest_north),
            wall("south wall", -1.0, !closest_north),
        ],
        observables: vec![],
    }
}

#[test]
fn per_scene_roles_and_split_circle_names() {
    let cfg = FeatureConfig::default();
    let a = role_scene(0.5);
    let b = role_scene(-0.7);
    let schema = FeatureSchema::new(&a, &cfg).unwrap();
    let names = schema.names();
    assert!(
        !names.iter().any(|n| n.contains("edge center")),
        "{names:?}"
    );
    // Centre and edge of the ball are one object: no distance between them.
    assert!(!names.contains(&"Distance(ball center, ball edge)"));
    let at = |s: &Scene, n: &str| {
        let v = schema.values(s).unwrap();
        v[names
            .iter()
            .position(|x| *x == n)
            .unwrap_or_else(|| panic!("{n}"))]
    };
    let n = "Distance(origin, wall closest to ball)";
    assert!((at(&a, n) - 1.0).abs() < 1e-9);
    assert!((at(&b, n) - 1.0).abs() < 1e-9);
    let n = "Distance(ball edge, wall closest to ball)";
    assert!((at(&a, n) - 0.4).abs() < 1e-6, "{}", at(&a, n));
    assert!((at(&b, n) - 0.2).abs() < 1e-6, "{}", at(&b, n));
    // The role must exist in every scene.
    let mut c = role_scene(0.5);
    c.elements[3].roles.clear();
    assert!(FeatureMatrix::from_scenes(&[a, c], &cfg).is_err());
}

#[test]
fn layout_mismatch_keeps_only_what_every_scene_has() {
    // An element that is not in every scene and has no role cannot mean the same
    // thing everywhere: it is left out (and so is an observable some scenes lack).
    let mut b = scene([0.0, 0.0], 0.1);
    b.elements[1].name = "puck".into();
    b.observables.clear();
    let cfg = FeatureConfig {
        dedup: false,
        ..FeatureConfig::default()
    };
    let (m, _) = FeatureMatrix::from_scenes(&[scene([0.3, 0.0], 0.1), b], &cfg).unwrap();
    let all: Vec<&str> = m
        .features
        .iter()
        .flat_map(|f| std::iter::once(f.name.as_str()).chain(f.aliases.iter().map(|a| a.as_str())))
        .collect();
    assert!(
        !all.iter().any(|n| n.contains("ball") || n.contains("puck")),
        "{all:?}"
    );
    assert!(all.iter().any(|n| n.contains("origin")), "{all:?}");
    assert!(FeatureMatrix::from_scenes(&[], &FeatureConfig::default()).is_err());
}
