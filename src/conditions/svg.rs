//! SVG drawing of a tree in the style of the report's Figure 13: one box per split
//! with its test, edges labelled yes/no, and each leaf with a pie of its class
//! distribution (classification) or a bar of its mean with the 95 % interval
//! (regression), plus its statement's performance.

use std::fmt::Write;

use super::format_quantity;
use super::tree::Tree;

const PALETTE: [&str; 10] = [
    "#4e79a7", "#f28e2b", "#59a14f", "#e15759", "#76b7b2", "#edc948", "#b07aa1", "#ff9da7",
    "#9c755f", "#bab0ac",
];
const LEAF_W: f64 = 230.0;
const LEVEL_H: f64 = 150.0;
const BOX_W: f64 = 210.0;

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Splits text into lines of at most `width` characters at spaces.
fn wrap(s: &str, width: usize) -> Vec<String> {
    let mut lines = Vec::new();
    let mut cur = String::new();
    for w in s.split(' ') {
        if !cur.is_empty() && cur.chars().count() + 1 + w.chars().count() > width {
            lines.push(std::mem::take(&mut cur));
        }
        if !cur.is_empty() {
            cur.push(' ');
        }
        cur.push_str(w);
    }
    if !cur.is_empty() {
        lines.push(cur);
    }
    lines
}

/// Draws `tree` as a standalone SVG document.
pub fn tree_svg(tree: &Tree) -> String {
    let n = tree.nodes.len();
    let mut x = vec![0.0f64; n];
    // Leaves evenly spaced in pre-order; internal nodes centred over their children.
    let mut next_leaf = 0.0;
    fn place(t: &Tree, i: usize, x: &mut [f64], next: &mut f64) {
        match &t.nodes[i].split {
            Some(s) => {
                place(t, s.left, x, next);
                place(t, s.right, x, next);
                x[i] = (x[s.left] + x[s.right]) / 2.0;
            }
            None => {
                x[i] = *next * LEAF_W + LEAF_W / 2.0;
                *next += 1.0;
            }
        }
    }
    if n > 0 {
        place(tree, 0, &mut x, &mut next_leaf);
    }
    let width = (next_leaf.max(1.0) * LEAF_W).max(2.0 * LEAF_W);
    let height = (tree.depth() as f64 + 1.0) * LEVEL_H + 150.0;
    let y = |d: usize| 80.0 + d as f64 * LEVEL_H;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="11">"#
    );
    let _ = writeln!(
        s,
        r#"<text x="10" y="20" font-size="14" font-weight="bold">Decision tree for {} ({}, depth ≤ {}, min leaf {})</text>"#,
        esc(&tree.label),
        tree.task,
        tree.params.max_depth,
        tree.params.min_samples_leaf
    );
    for node in &tree.nodes {
        if let Some(sp) = &node.split {
            for (child, label) in [(sp.left, "yes"), (sp.right, "no")] {
                let (x1, y1) = (x[node.id], y(node.depth) + 30.0);
                let (x2, y2) = (x[child], y(node.depth + 1) - 30.0);
                let _ = writeln!(
                    s,
                    r##"<line x1="{x1:.1}" y1="{y1:.1}" x2="{x2:.1}" y2="{y2:.1}" stroke="#666"/><text x="{:.1}" y="{:.1}" fill="#444" text-anchor="middle">{label}</text>"##,
                    (x1 + x2) / 2.0 + if label == "yes" { -12.0 } else { 12.0 },
                    (y1 + y2) / 2.0
                );
            }
        }
    }
    for node in &tree.nodes {
        let (cx, cy) = (x[node.id], y(node.depth));
        match &node.split {
            Some(sp) => {
                let test = match sp.threshold {
                    Some(t) => format!("{} < {}?", sp.name, format_quantity(t, &sp.unit)),
                    None => format!("{}?", sp.name),
                };
                let lines = wrap(&test, 34);
                let h = 14.0 * lines.len() as f64 + 20.0;
                let _ = writeln!(
                    s,
                    r##"<rect x="{:.1}" y="{:.1}" width="{BOX_W}" height="{h:.1}" rx="6" fill="#f4f4f4" stroke="#333"/>"##,
                    cx - BOX_W / 2.0,
                    cy - h / 2.0
                );
                for (k, l) in lines.iter().enumerate() {
                    let _ = writeln!(
                        s,
                        r#"<text x="{cx:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
                        cy - h / 2.0 + 16.0 + 14.0 * k as f64,
                        esc(l)
                    );
                }
                let _ = writeln!(
                    s,
                    r##"<text x="{cx:.1}" y="{:.1}" text-anchor="middle" fill="#666">n={}</text>"##,
                    cy + h / 2.0 - 4.0,
                    node.n
                );
            }
            None => {
                let r = 26.0;
                if !node.counts.is_empty() {
                    let total: usize = node.counts.iter().sum();
                    let mut a0 = -std::f64::consts::FRAC_PI_2;
                    for (c, &k) in node.counts.iter().enumerate() {
                        if k == 0 || total == 0 {
                            continue;
                        }
                        let frac = k as f64 / total as f64;
                        let color = PALETTE[c % PALETTE.len()];
                        if frac >= 0.9999 {
                            let _ = writeln!(
                                s,
                                r##"<circle cx="{cx:.1}" cy="{cy:.1}" r="{r}" fill="{color}" stroke="#fff"/>"##
                            );
                            continue;
                        }
                        let a1 = a0 + frac * std::f64::consts::TAU;
                        let large = u8::from(frac > 0.5);
                        let _ = writeln!(
                            s,
                            r##"<path d="M{cx:.1},{cy:.1} L{:.2},{:.2} A{r},{r} 0 {large} 1 {:.2},{:.2} Z" fill="{color}" stroke="#fff"/>"##,
                            cx + r * a0.cos(),
                            cy + r * a0.sin(),
                            cx + r * a1.cos(),
                            cy + r * a1.sin()
                        );
                        a0 = a1;
                    }
                } else {
                    // Regression: bar of the mean between the tree's min and max leaf mean.
                    let means: Vec<f64> = tree
                        .nodes
                        .iter()
                        .filter(|n| n.split.is_none())
                        .map(|n| n.value)
                        .collect();
                    let lo = means.iter().copied().fold(f64::INFINITY, f64::min).min(0.0);
                    let hi = means.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    let span = if hi > lo { hi - lo } else { 1.0 };
                    let bh = 2.0 * r * ((node.value - lo) / span).clamp(0.02, 1.0);
                    let _ = writeln!(
                        s,
                        r##"<rect x="{:.1}" y="{:.1}" width="24" height="{bh:.1}" fill="{}"/><rect x="{:.1}" y="{:.1}" width="24" height="{:.1}" fill="none" stroke="#333"/>"##,
                        cx - 12.0,
                        cy + r - bh,
                        PALETTE[0],
                        cx - 12.0,
                        cy - r,
                        2.0 * r
                    );
                }
                let mut lines = vec![format!("{} (n={})", node.prediction, node.n)];
                if let Some(p) = &node.performance {
                    lines.push(if p.binary {
                        format!(
                            "{} {:.0}% [{:.0}–{:.0}%]",
                            p.name,
                            p.mean * 100.0,
                            p.lo * 100.0,
                            p.hi * 100.0
                        )
                    } else {
                        format!("{} {}", p.name, format_quantity(p.mean, &p.unit))
                    });
                }
                for (k, l) in lines.iter().enumerate() {
                    let _ = writeln!(
                        s,
                        r#"<text x="{cx:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
                        cy + r + 16.0 + 14.0 * k as f64,
                        esc(l)
                    );
                }
            }
        }
    }
    // Legend of class colours.
    let ly = height - 20.0;
    for (c, name) in tree.classes.iter().enumerate() {
        let lx = 10.0 + 120.0 * c as f64;
        let _ = writeln!(
            s,
            r#"<rect x="{lx}" y="{:.1}" width="12" height="12" fill="{}"/><text x="{:.1}" y="{ly:.1}">{}</text>"#,
            ly - 10.0,
            PALETTE[c % PALETTE.len()],
            lx + 16.0,
            esc(name)
        );
    }
    s.push_str("</svg>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wraps_at_spaces() {
        assert_eq!(wrap("aa bb cc", 5), vec!["aa bb", "cc"]);
        assert_eq!(esc("a < b & c"), "a &lt; b &amp; c");
    }
}
