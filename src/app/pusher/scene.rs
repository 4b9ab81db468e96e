//! The Pusher scene at mission start (report §4.5.1): arm segments, hand, elbow,
//! origin, ball centre and edge, target centre and edge, the four walls (inner
//! faces) with their centres, the pen corners, all labelled by role (closest to /
//! furthest from the ball, the target and the hand), plus non-geometric observables.

use super::geometry::*;
use super::scenario::{Params, dist};
use crate::app::{Element, Geom, Observable, Scene};

fn p3(p: [f32; 2]) -> [f64; 3] {
    [p[0] as f64, p[1] as f64, 0.0]
}

fn el(name: &str, roles: Vec<String>, geom: Geom) -> Element {
    Element {
        name: name.into(),
        roles,
        geom,
    }
}

/// Role labels for a family of candidates (walls or corners): for each reference
/// point, the closest and the furthest member.
fn roles(family: &str, members: &[[f32; 2]], refs: &[(&str, [f32; 2])]) -> Vec<Vec<String>> {
    let mut out = vec![Vec::new(); members.len()];
    for (rname, r) in refs {
        let d: Vec<f32> = members.iter().map(|m| dist(*m, *r)).collect();
        // Ties break on the lowest index, so labels are stable.
        let mut lo = 0;
        let mut hi = 0;
        for i in 1..d.len() {
            if d[i] < d[lo] {
                lo = i;
            }
            if d[i] > d[hi] {
                hi = i;
            }
        }
        out[lo].push(format!("{family} closest to {rname}"));
        out[hi].push(format!("{family} furthest from {rname}"));
    }
    out
}

/// The scene of validated parameters.
pub fn scene(p: &Params) -> Scene {
    let (elbow, hand) = forward_kinematics(p.q1, p.q2);
    let ball = [p.ball_x, p.ball_y];
    let target = [p.target_x, p.target_y];
    let origin = [0.0, 0.0];
    let mut e = vec![
        el("origin", vec![], Geom::Point { p: p3(origin) }),
        el(
            "upper arm",
            vec![],
            Geom::Segment {
                a: p3(origin),
                b: p3(elbow),
            },
        ),
        el(
            "forearm",
            vec![],
            Geom::Segment {
                a: p3(elbow),
                b: p3(hand),
            },
        ),
        el("elbow", vec![], Geom::Point { p: p3(elbow) }),
        el("hand", vec![], Geom::Point { p: p3(hand) }),
        el("ball center", vec![], Geom::Point { p: p3(ball) }),
        el(
            "ball edge",
            vec![],
            Geom::Circle {
                center: p3(ball),
                radius: p.ball_radius as f64,
            },
        ),
        el("target center", vec![], Geom::Point { p: p3(target) }),
        el(
            "target edge",
            vec![],
            Geom::Circle {
                center: p3(target),
                radius: TARGET_RADIUS as f64,
            },
        ),
        el(
            "ball to target",
            vec![],
            Geom::Vector {
                origin: p3(ball),
                v: p3([target[0] - ball[0], target[1] - ball[1]]),
            },
        ),
    ];
    let h = PEN_HALF;
    let refs = [("ball", ball), ("target", target), ("hand", hand)];
    let walls = [
        ("east wall", [h, -h], [h, h], [h, 0.0]),
        ("west wall", [-h, -h], [-h, h], [-h, 0.0]),
        ("north wall", [-h, h], [h, h], [0.0, h]),
        ("south wall", [-h, -h], [h, -h], [0.0, -h]),
    ];
    // A wall's distance to a point is the distance to its inner face (a segment).
    let wall_roles = {
        let mut out = vec![Vec::new(); 4];
        for (rname, r) in &refs {
            let d: Vec<f32> = walls
                .iter()
                .map(|w| point_segment_distance(*r, w.1, w.2))
                .collect();
            let mut lo = 0;
            let mut hi = 0;
            for i in 1..4 {
                if d[i] < d[lo] {
                    lo = i;
                }
                if d[i] > d[hi] {
                    hi = i;
                }
            }
            out[lo].push(format!("wall closest to {rname}"));
            out[hi].push(format!("wall furthest from {rname}"));
        }
        out
    };
    for (i, (name, a, b, c)) in walls.iter().enumerate() {
        e.push(el(
            name,
            wall_roles[i].clone(),
            Geom::Segment {
                a: p3(*a),
                b: p3(*b),
            },
        ));
        let centre_roles = wall_roles[i]
            .iter()
            .map(|r| r.replacen("wall", "wall center", 1))
            .collect();
        e.push(el(
            &format!("{name} center"),
            centre_roles,
            Geom::Point { p: p3(*c) },
        ));
    }
    let corners = [
        ("north-east corner", [h, h]),
        ("north-west corner", [-h, h]),
        ("south-west corner", [-h, -h]),
        ("south-east corner", [h, -h]),
    ];
    let pts: Vec<[f32; 2]> = corners.iter().map(|c| c.1).collect();
    let corner_roles = roles("corner", &pts, &refs);
    for (i, (name, c)) in corners.iter().enumerate() {
        e.push(el(name, corner_roles[i].clone(), Geom::Point { p: p3(*c) }));
    }
    let ob = |name: &str, unit: &str, value: f32| Observable {
        name: name.into(),
        unit: unit.into(),
        value: value as f64,
    };
    Scene {
        elements: e,
        observables: vec![
            ob("ball radius", "m", p.ball_radius),
            ob("ball mass", "kg", p.ball_mass()),
            ob("ball density", "kg/m3", p.ball_density),
            ob("shoulder angle", "rad", p.q1),
            ob("elbow angle", "rad", p.q2),
        ],
    }
}
