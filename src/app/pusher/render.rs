//! SVG picture of a Pusher trajectory: pen, target, the arm at the start (light)
//! and at the end (dark), the ball's path with its start and end, and a caption.

use super::geometry::*;
use super::{S_BALL_R, S_BALL_X, S_BALL_Y, S_Q1, S_Q2};
use crate::app::render::Svg;
use crate::traj::Trajectory;

fn arm(svg: &mut Svg, q1: f32, q2: f32, colour: &str) {
    let (e, h) = forward_kinematics(q1, q2);
    let e = [e[0] as f64, e[1] as f64];
    let h = [h[0] as f64, h[1] as f64];
    svg.line([0.0, 0.0], e, colour, 2.0 * LINK_RADIUS as f64);
    svg.line(e, h, colour, 2.0 * LINK_RADIUS as f64);
    svg.circle(h, HAND_RADIUS as f64, colour, "none");
    svg.circle(e, LINK_RADIUS as f64 * 1.2, "#444", "none");
}

/// The picture.
pub fn svg(t: &Trajectory) -> String {
    let m = (PEN_HALF + 2.0 * WALL_HALF_THICK) as f64;
    let mut svg = Svg::new(-m, m, -m - 0.08, m, 600.0);
    let h = PEN_HALF as f64;
    let w = 2.0 * WALL_HALF_THICK as f64;
    svg.rect([-h - w, h], [h + w, h + w], "#8a7f70");
    svg.rect([-h - w, -h], [h + w, -h - w], "#8a7f70");
    svg.rect([h, -h], [h + w, h], "#8a7f70");
    svg.rect([-h - w, -h], [-h, h], "#8a7f70");
    svg.circle([0.0, 0.0], REACH as f64, "none", "#dddddd");
    let target = t
        .tasks
        .first()
        .filter(|v| v.len() >= 2)
        .map_or([0.0, 0.0], |v| [v[0] as f64, v[1] as f64]);
    svg.circle(target, TARGET_RADIUS as f64, "#c8f0c8", "#2a8a2a");
    let valid: Vec<&Vec<f32>> = t.states.iter().filter(|s| s.len() > S_BALL_R).collect();
    if let (Some(first), Some(last)) = (valid.first(), valid.last()) {
        arm(&mut svg, first[S_Q1], first[S_Q2], "#b0c4de");
        arm(&mut svg, last[S_Q1], last[S_Q2], "#34558b");
        let path: Vec<[f64; 2]> = valid
            .iter()
            .map(|s| [s[S_BALL_X] as f64, s[S_BALL_Y] as f64])
            .collect();
        svg.polyline(&path, "#d2691e", 0.004);
        let r = first[S_BALL_R] as f64;
        svg.circle(path[0], r, "#ffd9b3", "#d2691e");
        if let Some(end) = path.last() {
            svg.circle(*end, r, "#d2691e", "#7a3b0e");
        }
    }
    svg.circle([0.0, 0.0], 0.012, "#222", "none");
    let caption = format!(
        "{} · {} · {} after {} steps ({:.1} s)",
        t.app,
        t.policy,
        t.outcome.reason,
        t.outcome.steps,
        t.outcome.steps as f32 * DT
    );
    svg.text([-m + 0.01, -m - 0.05], 16.0, "#222", &caption);
    svg.finish()
}
