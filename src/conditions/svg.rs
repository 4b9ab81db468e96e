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
    tree_svg_highlight(tree, None)
}

/// The node ids from the root to `node` (empty when `node` is not in the tree).
pub fn path_to(tree: &Tree, node: usize) -> Vec<usize> {
    if node >= tree.nodes.len() {
        return Vec::new();
    }
    let mut parent = vec![None; tree.nodes.len()];
    for nd in &tree.nodes {
        if let Some(sp) = &nd.split {
            for c in [sp.left, sp.right] {
                if c < parent.len() {
                    parent[c] = Some(nd.id);
                }
            }
        }
    }
    let mut path = vec![node];
    let mut at = node;
    while let Some(p) = parent[at] {
        path.push(p);
        at = p;
        if path.len() > tree.nodes.len() {
            break;
        }
    }
    path.reverse();
    path
}

/// Draws `tree` with the path from the root to node `highlight` (a statement's
/// leaf) marked: its edges thick and dashed, its boxes with a thick border and a
/// leading ▶, the node itself ringed and captioned — distinguishable without
/// colour. The marked elements carry `class="path"`.
pub fn tree_svg_highlight(tree: &Tree, highlight: Option<usize>) -> String {
    let on_path: Vec<usize> = highlight.map(|h| path_to(tree, h)).unwrap_or_default();
    let marked = |id: usize| on_path.contains(&id);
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
                let style = if marked(node.id) && marked(child) {
                    r##"class="path" stroke="#0b3d91" stroke-width="5" stroke-dasharray="10 4""##
                } else {
                    r##"stroke="#666""##
                };
                let _ = writeln!(
                    s,
                    r##"<line x1="{x1:.1}" y1="{y1:.1}" x2="{x2:.1}" y2="{y2:.1}" {style}/><text x="{:.1}" y="{:.1}" fill="#444" text-anchor="middle">{label}</text>"##,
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
                let test = if marked(node.id) {
                    format!("▶ {test}")
                } else {
                    test
                };
                let lines = wrap(&test, 34);
                let h = 14.0 * lines.len() as f64 + 20.0;
                let style = if marked(node.id) {
                    r##"class="path" fill="#e8eefb" stroke="#0b3d91" stroke-width="4""##
                } else {
                    r##"fill="#f4f4f4" stroke="#333""##
                };
                let _ = writeln!(
                    s,
                    r##"<rect x="{:.1}" y="{:.1}" width="{BOX_W}" height="{h:.1}" rx="6" {style}/>"##,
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
                if marked(node.id) {
                    let _ = writeln!(
                        s,
                        r##"<circle class="path" cx="{cx:.1}" cy="{cy:.1}" r="{:.1}" fill="none" stroke="#0b3d91" stroke-width="4" stroke-dasharray="6 3"/>"##,
                        r + 7.0
                    );
                }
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
                let mut lines = vec![format!(
                    "{}{} (n={})",
                    if marked(node.id) { "▶ " } else { "" },
                    node.prediction,
                    node.n
                )];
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
    if let Some(&h) = on_path.last() {
        let _ = writeln!(
            s,
            r#"<text class="path" x="10" y="40" font-size="12">▶ and the thick dashed edges: the path from the root to node {h} (the statement's {})</text>"#,
            if tree.nodes[h].split.is_none() {
                "leaf"
            } else {
                "node"
            }
        );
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

    /// root 0 → (1: leaf, 2 → (3: leaf, 4: leaf)).
    fn small_tree() -> Tree {
        let split = |left: usize, right: usize, name: &str| {
            serde_json::json!({"feature": 0, "name": name, "unit": "", "binary": false,
                               "threshold": 0.5, "left": left, "right": right, "gain": 0.1})
        };
        let leaf = |id: usize, depth: usize| {
            serde_json::json!({"id": id, "depth": depth, "n": 5, "counts": [3, 2],
                               "prediction": "yes", "value": 0.6, "impurity": 0.4})
        };
        let mut root = leaf(0, 0);
        root["split"] = split(1, 2, "gap");
        let mut mid = leaf(2, 1);
        mid["split"] = split(3, 4, "width");
        serde_json::from_value(serde_json::json!({
            "task": "classification", "label": "success", "classes": ["no", "yes"],
            "params": {"criterion": "gini", "max_depth": 3, "max_leaves": null,
                       "min_samples_leaf": 1, "bins": 16},
            "nodes": [root, leaf(1, 1), mid, leaf(3, 2), leaf(4, 2)]
        }))
        .expect("a tree")
    }

    #[test]
    fn highlight_marks_exactly_the_root_to_leaf_path() {
        let t = small_tree();
        assert_eq!(path_to(&t, 4), vec![0, 2, 4]);
        assert_eq!(path_to(&t, 1), vec![0, 1]);
        assert_eq!(path_to(&t, 0), vec![0]);
        assert!(path_to(&t, 9).is_empty());
        let plain = tree_svg(&t);
        assert!(!plain.contains("class=\"path\""));
        assert!(!plain.contains('▶'));
        let svg = tree_svg_highlight(&t, Some(4));
        // Two boxes (0, 2), two edges (0→2, 2→4), the ring of leaf 4, the caption.
        assert_eq!(svg.matches("rx=\"6\" class=\"path\"").count(), 2, "{svg}");
        assert_eq!(svg.matches("<line").count(), 4);
        assert_eq!(svg.matches("class=\"path\" stroke=").count(), 2, "{svg}");
        assert_eq!(svg.matches("<circle class=\"path\"").count(), 1);
        assert!(svg.contains("▶ gap &lt;"), "{svg}");
        assert!(svg.contains("▶ width &lt;"), "{svg}");
        assert!(svg.contains("the path from the root to node 4 (the statement's leaf)"));
        // Leaf 1 is not on the path: its text has no marker.
        assert_eq!(svg.matches("▶ yes (n=5)").count(), 1);
    }
}
