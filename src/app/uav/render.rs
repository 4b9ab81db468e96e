//! SVG picture of a UAV flight: a top view (x–y) and a side view (horizontal
//! distance from the start – altitude), with the goals (reach radius), buildings,
//! the wind vector, the start and the end marker (a cross when it crashed).

use std::fmt::Write;

use super::idx;
use super::scenario::{GOAL_RADIUS, Mission};
use crate::traj::Trajectory;

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

struct View {
    x0: f32,
    y0: f32,
    w: f32,
    h: f32,
    min: [f32; 2],
    scale: f32,
}

impl View {
    fn new(x0: f32, y0: f32, w: f32, h: f32, pts: &[[f32; 2]]) -> Self {
        let mut lo = [f32::INFINITY; 2];
        let mut hi = [f32::NEG_INFINITY; 2];
        for p in pts.iter().filter(|p| p[0].is_finite() && p[1].is_finite()) {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if !lo[0].is_finite() {
            lo = [0.0, 0.0];
            hi = [1.0, 1.0];
        }
        let pad = 30.0;
        let sx = (w - 2.0 * pad) / (hi[0] - lo[0]).max(1.0);
        let sy = (h - 2.0 * pad) / (hi[1] - lo[1]).max(1.0);
        let scale = sx.min(sy);
        let cx = (lo[0] + hi[0]) / 2.0;
        let cy = (lo[1] + hi[1]) / 2.0;
        let min = [cx - (w / 2.0) / scale, cy - (h / 2.0) / scale];
        Self {
            x0,
            y0,
            w,
            h,
            min,
            scale,
        }
    }
    fn p(&self, x: f32, y: f32) -> (f32, f32) {
        (
            self.x0 + (x - self.min[0]) * self.scale,
            self.y0 + self.h - (y - self.min[1]) * self.scale,
        )
    }
}

fn polyline(out: &mut String, v: &View, pts: &[[f32; 2]], style: &str) {
    let mut d = String::new();
    for p in pts {
        let (x, y) = v.p(p[0], p[1]);
        if x.is_finite() && y.is_finite() {
            let _ = write!(d, "{x:.1},{y:.1} ");
        }
    }
    let _ = writeln!(out, r#"<polyline points="{d}" fill="none" {style}/>"#);
}

/// Renders a trajectory of the UAV application.
pub fn render(t: &Trajectory) -> String {
    render_upto(t, None)
}

/// Renders a trajectory replayed up to control step `upto` (the whole episode
/// without it): the frame is the whole episode's (it does not rescale as the path
/// grows), the path and the end marker stop at `upto`.
pub fn render_upto(full: &Trajectory, upto: Option<usize>) -> String {
    let cut = upto.filter(|&k| k < full.actions.len());
    let shown = cut.map(|k| full.upto(k));
    let t = shown.as_ref().unwrap_or(full);
    let mission = Mission::from_scenario(&t.scenario).ok();
    let (w, h) = (1000.0f32, 480.0f32);
    let mut out = String::new();
    let _ = writeln!(
        out,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(out, r##"<rect width="{w}" height="{h}" fill="#fbfbf8"/>"##);
    let xy: Vec<[f32; 2]> = full
        .states
        .iter()
        .filter(|s| s.len() > idx::Z)
        .map(|s| [s[idx::X], s[idx::Y]])
        .collect();
    let start = full.states.first().filter(|s| s.len() > idx::Z);
    let (sx, sy) = start.map_or((0.0, 0.0), |s| (s[idx::X], s[idx::Y]));
    let side: Vec<[f32; 2]> = full
        .states
        .iter()
        .filter(|s| s.len() > idx::Z)
        .map(|s| [(s[idx::X] - sx).hypot(s[idx::Y] - sy), s[idx::Z]])
        .collect();
    let mut top_pts = xy.clone();
    let mut side_pts = side.clone();
    side_pts.push([0.0, 0.0]);
    if let Some(m) = &mission {
        for g in &m.goals {
            top_pts.push([g[0] - GOAL_RADIUS, g[1] - GOAL_RADIUS]);
            top_pts.push([g[0] + GOAL_RADIUS, g[1] + GOAL_RADIUS]);
            side_pts.push([(g[0] - sx).hypot(g[1] - sy), g[2] + GOAL_RADIUS]);
        }
        for b in &m.buildings {
            top_pts.push([b.center[0] - b.half[0], b.center[1] - b.half[1]]);
            top_pts.push([b.center[0] + b.half[0], b.center[1] + b.half[1]]);
        }
    }
    let top = View::new(10.0, 30.0, 480.0, 440.0, &top_pts);
    let sidev = View::new(510.0, 30.0, 480.0, 440.0, &side_pts);
    // Drawn: the path up to the replayed step (the frame above is the episode's).
    let keep = cut.map_or(xy.len(), |k| (k + 1).min(xy.len()));
    let (xy, side) = (&xy[..keep], &side[..keep.min(side.len())]);
    let title = format!(
        "UAV {} — {} ({} steps, {})",
        t.policy,
        t.outcome.reason,
        t.outcome.steps,
        if t.scenario.stochastic {
            "stochastic"
        } else {
            "deterministic"
        }
    );
    let _ = writeln!(out, r#"<text x="10" y="18">{}</text>"#, esc(&title));
    let _ = writeln!(
        out,
        r##"<text x="14" y="44" fill="#666">top view (x east, y north)</text>"##
    );
    let _ = writeln!(
        out,
        r##"<text x="514" y="44" fill="#666">side view (distance from start, altitude)</text>"##
    );
    let _ = writeln!(
        out,
        r##"<rect x="10" y="30" width="480" height="440" fill="none" stroke="#ccc"/>"##
    );
    let _ = writeln!(
        out,
        r##"<rect x="510" y="30" width="480" height="440" fill="none" stroke="#ccc"/>"##
    );
    // Ground line in the side view.
    let (gx0, gy) = sidev.p(sidev.min[0], 0.0);
    let _ = writeln!(
        out,
        r##"<line x1="{gx0:.1}" y1="{gy:.1}" x2="{:.1}" y2="{gy:.1}" stroke="#8a6" stroke-width="2"/>"##,
        gx0 + sidev.w
    );
    if let Some(m) = &mission {
        for (i, b) in m.buildings.iter().enumerate() {
            let (x, y) = top.p(b.center[0] - b.half[0], b.center[1] + b.half[1]);
            let _ = writeln!(
                out,
                r##"<rect x="{x:.1}" y="{y:.1}" width="{:.1}" height="{:.1}" fill="#bbb" stroke="#777"><title>building_{i} ({:.0} m)</title></rect>"##,
                2.0 * b.half[0] * top.scale,
                2.0 * b.half[1] * top.scale,
                b.height
            );
            let d = (b.center[0] - sx).hypot(b.center[1] - sy);
            let r = b.half[0].max(b.half[1]);
            let (x, y) = sidev.p(d - r, b.height);
            let _ = writeln!(
                out,
                r##"<rect x="{x:.1}" y="{y:.1}" width="{:.1}" height="{:.1}" fill="#ddd" stroke="#999"/>"##,
                2.0 * r * sidev.scale,
                b.height * sidev.scale
            );
        }
        for (i, g) in m.goals.iter().enumerate() {
            let (x, y) = top.p(g[0], g[1]);
            let _ = writeln!(
                out,
                r##"<circle cx="{x:.1}" cy="{y:.1}" r="{:.1}" fill="#fd3" fill-opacity="0.4" stroke="#c90"/><text x="{x:.1}" y="{y:.1}" text-anchor="middle">goal {i}</text>"##,
                GOAL_RADIUS * top.scale
            );
            let (x, y) = sidev.p((g[0] - sx).hypot(g[1] - sy), g[2]);
            let _ = writeln!(
                out,
                r##"<circle cx="{x:.1}" cy="{y:.1}" r="{:.1}" fill="#fd3" fill-opacity="0.4" stroke="#c90"/><text x="{x:.1}" y="{y:.1}" text-anchor="middle">goal {i}</text>"##,
                GOAL_RADIUS * sidev.scale
            );
        }
        // Wind arrow (steady wind, 10 s of drift) from the start, top view.
        let ws = m.wind[0];
        let (vx, vy) = (-ws * m.wind[1].cos(), -ws * m.wind[1].sin());
        let (x1, y1) = top.p(sx, sy);
        let (x2, y2) = top.p(sx + vx * 10.0, sy + vy * 10.0);
        let _ = writeln!(
            out,
            r##"<line x1="{x1:.1}" y1="{y1:.1}" x2="{x2:.1}" y2="{y2:.1}" stroke="#39f" stroke-width="3"><title>wind {ws:.1} m/s</title></line><text x="{x2:.1}" y="{y2:.1}" fill="#39f">wind {ws:.1} m/s</text>"##
        );
    }
    polyline(&mut out, &top, xy, r##"stroke="#c22" stroke-width="2""##);
    polyline(
        &mut out,
        &sidev,
        side,
        r##"stroke="#c22" stroke-width="2""##,
    );
    if let (Some(a), Some(b)) = (xy.first(), xy.last()) {
        let (x, y) = top.p(a[0], a[1]);
        let _ = writeln!(
            out,
            r##"<circle cx="{x:.1}" cy="{y:.1}" r="5" fill="#2a2"/>"##
        );
        let (x, y) = top.p(b[0], b[1]);
        let mark = if t.outcome.reason == "crash" {
            "✕"
        } else {
            "●"
        };
        let _ = writeln!(
            out,
            r##"<text x="{x:.1}" y="{y:.1}" text-anchor="middle" fill="#000">{mark}</text>"##
        );
    }
    let _ = writeln!(out, "</svg>");
    out
}
