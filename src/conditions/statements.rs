//! Leaf statements "If [condition] then [label] with [performance]" (report §4.6).
//!
//! The condition of a leaf is the conjunction of the tests on its path, simplified:
//! several thresholds on one feature merge into the tightest bounds (`a ≤ x < b`),
//! and repeated binary tests collapse. Quantities print with their units: metres as
//! centimetres below 1 m, angles in degrees, other units as given.

use serde::{Deserialize, Serialize};

use super::tree::{LeafPerformance, Tree};

/// One simplified clause of a leaf's condition.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Condition {
    /// Feature column index.
    pub feature: usize,
    /// Feature name.
    pub name: String,
    /// Unit.
    pub unit: String,
    /// Lower bound (`x >= lower`), continuous features.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lower: Option<f64>,
    /// Upper bound (`x < upper`), continuous features.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub upper: Option<f64>,
    /// Required value of a binary feature.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub is: Option<bool>,
    /// The clause in words.
    pub text: String,
}

/// The statement of one leaf.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Statement {
    /// Leaf node id.
    pub leaf: usize,
    /// The simplified condition, clause by clause.
    pub conditions: Vec<Condition>,
    /// Predicted label (class name or formatted mean).
    pub prediction: String,
    /// Share of the predicted class among the leaf's samples (classification).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub share: Option<f64>,
    /// Training samples in the leaf.
    pub n: usize,
    /// The performance measure in the leaf.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub performance: Option<LeafPerformance>,
    /// The sentence.
    pub text: String,
}

/// Formats a quantity with its unit (`0.021 m` → `2.1 cm`, `12.34 deg` → `12.3°`).
pub fn format_quantity(v: f64, unit: &str) -> String {
    match unit {
        "m" if v.abs() < 1.0 => format!("{} cm", sig(v * 100.0, 3)),
        "deg" | "°" => format!("{}°", sig(v, 3)),
        // `1` is the SI way of writing "dimensionless" (a battery fraction).
        "" | "1" => sig(v, 3),
        "%" => format!("{}%", sig(v, 3)),
        u => format!("{} {u}", sig(v, 3)),
    }
}

/// A number with `digits` significant digits, without trailing zeros.
fn sig(v: f64, digits: i32) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    if v == 0.0 {
        return "0".into();
    }
    let mag = v.abs().log10().floor() as i32;
    let decimals = (digits - 1 - mag).max(0) as usize;
    let s = format!("{v:.decimals$}");
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    };
    if s == "-0" { "0".into() } else { s }
}

fn pct(p: f64) -> String {
    if p.is_finite() {
        format!("{}%", (p * 100.0).round() as i64)
    } else {
        "n/a".into()
    }
}

impl Tree {
    /// The simplified condition of the path from the root to node `leaf`.
    pub fn path_conditions(&self, leaf: usize) -> Vec<Condition> {
        // Parent links.
        let mut parent = vec![None; self.nodes.len()];
        for n in &self.nodes {
            if let Some(s) = &n.split {
                parent[s.left] = Some((n.id, true));
                parent[s.right] = Some((n.id, false));
            }
        }
        let mut path = Vec::new();
        let mut at = leaf;
        while let Some((p, left)) = parent.get(at).copied().flatten() {
            path.push((p, left));
            at = p;
        }
        path.reverse();
        let mut out: Vec<Condition> = Vec::new();
        for (p, left) in path {
            let Some(s) = &self.nodes[p].split else {
                continue;
            };
            let slot = match out.iter().position(|c| c.feature == s.feature) {
                Some(i) => i,
                None => {
                    out.push(Condition {
                        feature: s.feature,
                        name: s.name.clone(),
                        unit: s.unit.clone(),
                        lower: None,
                        upper: None,
                        is: None,
                        text: String::new(),
                    });
                    out.len() - 1
                }
            };
            let c = &mut out[slot];
            match s.threshold {
                Some(t) if left => c.upper = Some(c.upper.map_or(t, |u| u.min(t))),
                Some(t) => c.lower = Some(c.lower.map_or(t, |l| l.max(t))),
                None => {
                    c.is = Some(!left);
                    c.text = if left {
                        s.negation
                            .clone()
                            .unwrap_or_else(|| format!("not {}", s.name))
                    } else {
                        s.name.clone()
                    };
                }
            }
        }
        for c in &mut out {
            if c.is.is_some() {
                continue;
            }
            let q = |v: f64| format_quantity(v, &c.unit);
            c.text = match (c.lower, c.upper) {
                (Some(l), Some(u)) => format!("{} <= {} < {}", q(l), c.name, q(u)),
                (Some(l), None) => format!("{} >= {}", c.name, q(l)),
                (None, Some(u)) => format!("{} < {}", c.name, q(u)),
                (None, None) => c.name.clone(),
            };
        }
        out
    }

    /// One statement per leaf, in pre-order.
    pub fn statements(&self) -> Vec<Statement> {
        self.leaves()
            .into_iter()
            .map(|leaf| {
                let node = &self.nodes[leaf];
                let conditions = self.path_conditions(leaf);
                let cond = if conditions.is_empty() {
                    "any scenario".to_string()
                } else {
                    conditions
                        .iter()
                        .map(|c| c.text.as_str())
                        .collect::<Vec<_>>()
                        .join(" and ")
                };
                let perf = node.performance.as_ref();
                let classification = self.task == "classification";
                let then = match perf {
                    // A success-labelled tree reads "then success 12% (n=143, 95% CI …)".
                    Some(p) if classification && p.binary && p.name == self.label => format!(
                        "{} {} (n={}, 95% CI {}–{})",
                        p.name,
                        pct(p.mean),
                        node.n,
                        pct(p.lo),
                        pct(p.hi)
                    ),
                    _ => {
                        let head = if classification {
                            format!("{} ({} of n={})", node.prediction, pct(node.value), node.n)
                        } else {
                            format!("{} = {} (n={})", self.label, node.prediction, node.n)
                        };
                        match perf {
                            Some(p) if p.name == self.label && !classification => head,
                            Some(p) if p.binary => format!(
                                "{head} with {} {} (95% CI {}–{})",
                                pct(p.mean),
                                p.name,
                                pct(p.lo),
                                pct(p.hi)
                            ),
                            Some(p) => format!(
                                "{head} with mean {} {} (95% CI {}–{})",
                                p.name,
                                format_quantity(p.mean, &p.unit),
                                format_quantity(p.lo, &p.unit),
                                format_quantity(p.hi, &p.unit)
                            ),
                            None => head,
                        }
                    }
                };
                Statement {
                    leaf,
                    text: format!("If {cond} then {then}"),
                    conditions,
                    prediction: node.prediction.clone(),
                    share: classification.then_some(node.value),
                    n: node.n,
                    performance: node.performance.clone(),
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conditions::tree::{Node, Split, TreeParams};

    fn leaf(id: usize, depth: usize, n: usize, mean: f64) -> Node {
        Node {
            id,
            depth,
            n,
            counts: vec![n - (mean * n as f64) as usize, (mean * n as f64) as usize],
            prediction: if mean >= 0.5 {
                "success".into()
            } else {
                "failure".into()
            },
            value: mean.max(1.0 - mean),
            impurity: 0.0,
            performance: Some(LeafPerformance {
                name: "success".into(),
                unit: String::new(),
                binary: true,
                mean,
                lo: (mean - 0.05).max(0.0),
                hi: mean + 0.05,
                n,
            }),
            split: None,
        }
    }

    fn split(
        id: usize,
        depth: usize,
        name: &str,
        unit: &str,
        t: Option<f64>,
        l: usize,
        r: usize,
    ) -> Node {
        let mut n = leaf(id, depth, 300, 0.5);
        n.split = Some(Split {
            feature: name.len(),
            name: name.into(),
            unit: unit.into(),
            binary: t.is_none(),
            negation: t.is_none().then(|| name.replace(" < ", " >= ")),
            threshold: t,
            left: l,
            right: r,
            gain: 0.1,
        });
        n
    }

    #[test]
    fn statements_merge_thresholds_and_use_units() {
        // radius < 0.03 → (radius < 0.021 → leaf | radius >= 0.021 → (D(t,b) < 0.2 → leaf | leaf)) | leaf
        let nodes = vec![
            split(0, 0, "ball radius", "m", Some(0.03), 1, 6),
            split(1, 1, "ball radius", "m", Some(0.021), 2, 3),
            leaf(2, 2, 50, 0.9),
            split(
                3,
                2,
                "Distance(target center, ball center)",
                "m",
                Some(0.2),
                4,
                5,
            ),
            leaf(4, 3, 60, 0.5),
            leaf(5, 3, 143, 0.12),
            split(6, 1, "Distance(a, b) < Distance(c, d)", "", None, 7, 8),
            leaf(7, 2, 40, 0.3),
            leaf(8, 2, 30, 0.7),
        ];
        let tree = Tree {
            task: "classification".into(),
            label: "success".into(),
            unit: String::new(),
            classes: vec!["failure".into(), "success".into()],
            params: TreeParams::default(),
            nodes,
        };
        let st = tree.statements();
        assert_eq!(st.len(), 5);
        assert_eq!(
            st[0].text,
            "If ball radius < 2.1 cm then success 90% (n=50, 95% CI 85%–95%)"
        );
        assert_eq!(
            st[2].text,
            "If 2.1 cm <= ball radius < 3 cm and Distance(target center, ball center) >= 20 cm \
             then success 12% (n=143, 95% CI 7%–17%)"
        );
        assert_eq!(st[3].conditions[1].text, "Distance(a, b) >= Distance(c, d)");
        assert_eq!(st[4].conditions[1].text, "Distance(a, b) < Distance(c, d)");
        assert_eq!(st[4].conditions[0].text, "ball radius >= 3 cm");
    }

    #[test]
    fn quantities_print_with_units() {
        assert_eq!(format_quantity(0.021, "m"), "2.1 cm");
        assert_eq!(format_quantity(1.5, "m"), "1.5 m");
        assert_eq!(format_quantity(-37.26, "deg"), "-37.3°");
        assert_eq!(format_quantity(0.4, ""), "0.4");
        assert_eq!(format_quantity(0.314, "1"), "0.314");
        assert_eq!(format_quantity(2.0, "kg"), "2 kg");
    }
}
