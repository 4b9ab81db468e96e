//! A tiny SVG builder shared by the applications' `render_svg`: world coordinates
//! (metres, y up) mapped onto a pixel canvas, with lines, circles, polylines,
//! rectangles and text. No dependencies; output is a standalone SVG document.

use std::fmt::Write;

/// An SVG document under construction, mapping a world rectangle onto the canvas.
pub struct Svg {
    body: String,
    x0: f64,
    y1: f64,
    scale: f64,
    width: f64,
    height: f64,
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

impl Svg {
    /// A canvas `width_px` wide showing world x ∈ [x0, x1], y ∈ [y0, y1] (y up).
    pub fn new(x0: f64, x1: f64, y0: f64, y1: f64, width_px: f64) -> Self {
        let scale = width_px / (x1 - x0).max(1e-9);
        Svg {
            body: String::new(),
            x0,
            y1,
            scale,
            width: width_px,
            height: (y1 - y0) * scale,
        }
    }

    fn px(&self, x: f64, y: f64) -> (f64, f64) {
        ((x - self.x0) * self.scale, (self.y1 - y) * self.scale)
    }

    /// A line segment.
    pub fn line(&mut self, a: [f64; 2], b: [f64; 2], stroke: &str, width_m: f64) -> &mut Self {
        let (ax, ay) = self.px(a[0], a[1]);
        let (bx, by) = self.px(b[0], b[1]);
        let w = (width_m * self.scale).max(0.5);
        let _ = write!(
            self.body,
            r#"<line x1="{ax:.1}" y1="{ay:.1}" x2="{bx:.1}" y2="{by:.1}" stroke="{stroke}" stroke-width="{w:.1}" stroke-linecap="round"/>"#
        );
        self
    }

    /// A circle (filled with `fill`, outlined with `stroke`; use "none" for neither).
    pub fn circle(&mut self, c: [f64; 2], r_m: f64, fill: &str, stroke: &str) -> &mut Self {
        let (cx, cy) = self.px(c[0], c[1]);
        let r = (r_m * self.scale).max(0.5);
        let _ = write!(
            self.body,
            r#"<circle cx="{cx:.1}" cy="{cy:.1}" r="{r:.1}" fill="{fill}" stroke="{stroke}" stroke-width="1.5"/>"#
        );
        self
    }

    /// An axis-aligned rectangle between two corners.
    pub fn rect(&mut self, a: [f64; 2], b: [f64; 2], fill: &str) -> &mut Self {
        let (ax, ay) = self.px(a[0].min(b[0]), a[1].max(b[1]));
        let w = (a[0] - b[0]).abs() * self.scale;
        let h = (a[1] - b[1]).abs() * self.scale;
        let _ = write!(
            self.body,
            r#"<rect x="{ax:.1}" y="{ay:.1}" width="{w:.1}" height="{h:.1}" fill="{fill}"/>"#
        );
        self
    }

    /// A polyline through the points.
    pub fn polyline(&mut self, pts: &[[f64; 2]], stroke: &str, width_m: f64) -> &mut Self {
        if pts.is_empty() {
            return self;
        }
        let mut d = String::new();
        for p in pts {
            let (x, y) = self.px(p[0], p[1]);
            let _ = write!(d, "{x:.1},{y:.1} ");
        }
        let w = (width_m * self.scale).max(0.5);
        let _ = write!(
            self.body,
            r#"<polyline points="{}" fill="none" stroke="{stroke}" stroke-width="{w:.1}" stroke-linejoin="round"/>"#,
            d.trim_end()
        );
        self
    }

    /// Text at a world position (font size in pixels).
    pub fn text(&mut self, at: [f64; 2], size_px: f64, fill: &str, s: &str) -> &mut Self {
        let (x, y) = self.px(at[0], at[1]);
        let _ = write!(
            self.body,
            r#"<text x="{x:.1}" y="{y:.1}" font-family="sans-serif" font-size="{size_px:.0}" fill="{fill}">{}</text>"#,
            esc(s)
        );
        self
    }

    /// The finished document.
    pub fn finish(&self) -> String {
        format!(
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w:.0}" height="{h:.0}" viewBox="0 0 {w:.0} {h:.0}"><rect width="100%" height="100%" fill="white"/>{}</svg>"#,
            self.body,
            w = self.width,
            h = self.height
        )
    }
}
