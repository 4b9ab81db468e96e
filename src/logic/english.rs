//! Pattern-based English rendering of formulas.
//!
//! Start from [`english`]. Variables are described by caller-supplied noun
//! phrases ([`Descriptions`], e.g. `yaw_change` → "a change in yaw"); a variable
//! without a description is named by itself. Common specification patterns get
//! a fixed sentence (the patterns are matched on the syntax tree, with `p`, `q`
//! simple: a proposition, a predicate or a negated proposition):
//!
//! | formula | sentence |
//! |---|---|
//! | `G !p` | P never happens. |
//! | `G p` | P always happens. |
//! | `F p` | P eventually happens. |
//! | `G p \| G !p` | Either p always happens or it never happens. |
//! | `G(p -> q)` | P is always accompanied by q. |
//! | `G(p -> F q)` | Whenever p happens, eventually q happens. |
//! | `G(p -> X q)` | Whenever p happens, q happens at the next step. |
//! | `p U q` | P happens until q happens. |
//! | `(!q U p) \| G !q`, `!(!p U q)` | Q never happens before p. |
//! | `F p \| F q \| …` | Eventually p or q happens. |
//! | `G F p`, `F G p` | P happens at the last step. |
//!
//! Anything else is rendered compositionally ("always, …", "eventually, …",
//! "if …, then …", "… until …").

use std::collections::BTreeMap;

use super::formula::{Cmp, Formula, fmt_threshold};

/// Noun phrases describing variables.
#[derive(Debug, Clone, Default)]
pub struct Descriptions(pub BTreeMap<String, String>);

impl Descriptions {
    /// From a name → description map.
    pub fn from_map(m: &BTreeMap<String, String>) -> Self {
        Descriptions(m.clone())
    }

    fn noun(&self, name: &str) -> String {
        self.0
            .get(name)
            .cloned()
            .unwrap_or_else(|| name.to_string())
    }
}

/// Renders a formula as one English sentence.
pub fn english(f: &Formula, d: &Descriptions) -> String {
    let s = clause(f, d, true);
    // A sentence opening with an undescribed variable name keeps its case (`x0 …`).
    let first = s.split(' ').next().unwrap_or_default();
    let raw_name = f
        .variables()
        .iter()
        .any(|v| v == first && !d.0.contains_key(v));
    let mut out = if raw_name { s.clone() } else { capitalize(&s) };
    if !out.ends_with('.') {
        out.push('.');
    }
    out
}

fn capitalize(s: &str) -> String {
    let mut c = s.chars();
    match c.next() {
        Some(f) => f.to_uppercase().collect::<String>() + c.as_str(),
        None => String::new(),
    }
}

/// Noun phrase of a simple formula (atom, predicate, negated atom/predicate).
fn noun(f: &Formula, d: &Descriptions) -> Option<String> {
    match f {
        Formula::Atom(a) => Some(d.noun(a)),
        Formula::Pred {
            var,
            cmp,
            threshold,
        } => Some(format!(
            "{} {} {}",
            d.noun(var),
            match cmp {
                Cmp::Gt => "above",
                Cmp::Lt => "below",
            },
            fmt_threshold(*threshold)
        )),
        Formula::Not(a) => match a.as_ref() {
            Formula::Atom(_) | Formula::Pred { .. } => {
                noun(a, d).map(|n| format!("the absence of {n}"))
            }
            _ => None,
        },
        _ => None,
    }
}

fn is_simple(f: &Formula) -> bool {
    noun(f, &Descriptions::default()).is_some()
}

fn atomic(f: &Formula) -> bool {
    matches!(f, Formula::Atom(_) | Formula::Pred { .. })
}

/// Flattens a disjunction.
fn disjuncts(f: &Formula) -> Vec<&Formula> {
    match f {
        Formula::Or(a, b) => {
            let mut v = disjuncts(a);
            v.extend(disjuncts(b));
            v
        }
        _ => vec![f],
    }
}

fn list(items: &[String], conj: &str) -> String {
    match items.len() {
        0 => String::new(),
        1 => items[0].clone(),
        2 => format!("{} {conj} {}", items[0], items[1]),
        _ => format!(
            "{}, {conj} {}",
            items[..items.len() - 1].join(", "),
            items[items.len() - 1]
        ),
    }
}

fn pattern(f: &Formula, d: &Descriptions) -> Option<String> {
    use Formula as L;
    match f {
        L::Globally(a) => match a.as_ref() {
            L::Not(p) if atomic(p) => Some(format!("{} never happens", noun(p, d)?)),
            p if is_simple(p) => Some(format!("{} always happens", noun(p, d)?)),
            L::Implies(p, q) if is_simple(p) => match q.as_ref() {
                q if is_simple(q) => Some(format!(
                    "{} is always accompanied by {}",
                    noun(p, d)?,
                    noun(q, d)?
                )),
                L::Finally(q) if is_simple(q) => Some(format!(
                    "whenever {} happens, eventually {} happens",
                    noun(p, d)?,
                    noun(q, d)?
                )),
                L::Next(q) if is_simple(q) => Some(format!(
                    "whenever {} happens, {} happens at the next step",
                    noun(p, d)?,
                    noun(q, d)?
                )),
                L::Not(q) if atomic(q) => Some(format!(
                    "{} is never accompanied by {}",
                    noun(p, d)?,
                    noun(q, d)?
                )),
                _ => None,
            },
            L::Finally(p) if is_simple(p) => {
                Some(format!("{} happens at the last step", noun(p, d)?))
            }
            _ => None,
        },
        L::Finally(a) => match a.as_ref() {
            p if is_simple(p) => Some(format!("{} eventually happens", noun(p, d)?)),
            L::Globally(p) if is_simple(p) => {
                Some(format!("{} happens at the last step", noun(p, d)?))
            }
            L::And(p, q) if is_simple(p) && is_simple(q) => Some(format!(
                "{} and {} eventually happen together",
                noun(p, d)?,
                noun(q, d)?
            )),
            _ => None,
        },
        L::Or(a, b) => {
            // Either always p or never p.
            if let (L::Globally(x), L::Globally(y)) = (a.as_ref(), b.as_ref()) {
                let (pos, neg) = match (x.as_ref(), y.as_ref()) {
                    (p, L::Not(q)) if p == q.as_ref() => (Some(p), true),
                    (L::Not(q), p) if p == q.as_ref() => (Some(p), true),
                    _ => (None, false),
                };
                if let (Some(p), true) = (pos, neg)
                    && is_simple(p)
                {
                    return Some(format!(
                        "either {} always happens or it never happens",
                        noun(p, d)?
                    ));
                }
            }
            // Precedence: (!q U p) | G !q.
            if let (L::Until(nq, p), L::Globally(nq2)) = (a.as_ref(), b.as_ref())
                && let (L::Not(q), true) = (nq.as_ref(), nq == nq2)
                && is_simple(q)
                && is_simple(p)
            {
                return Some(format!(
                    "{} never happens before {}",
                    noun(q, d)?,
                    noun(p, d)?
                ));
            }
            // Disjunction of existence.
            let ds = disjuncts(f);
            if ds.len() >= 2
                && ds
                    .iter()
                    .all(|x| matches!(x, L::Finally(p) if is_simple(p)))
            {
                let names: Option<Vec<String>> = ds
                    .iter()
                    .map(|x| match x {
                        L::Finally(p) => noun(p, d),
                        _ => None,
                    })
                    .collect();
                return Some(format!("eventually {} happens", list(&names?, "or")));
            }
            None
        }
        L::And(a, b) => match (a.as_ref(), b.as_ref()) {
            (L::Finally(p), L::Finally(q)) if is_simple(p) && is_simple(q) => Some(format!(
                "both {} and {} eventually happen",
                noun(p, d)?,
                noun(q, d)?
            )),
            _ => None,
        },
        L::Not(a) => match a.as_ref() {
            // Precedence: !(!p U q) — q does not come first.
            L::Until(np, q) => match np.as_ref() {
                L::Not(p) if is_simple(p) && is_simple(q) => Some(format!(
                    "{} never happens before {}",
                    noun(q, d)?,
                    noun(p, d)?
                )),
                _ => None,
            },
            L::Finally(p) if is_simple(p) => Some(format!("{} never happens", noun(p, d)?)),
            _ => None,
        },
        L::Until(a, b) => match (a.as_ref(), b.as_ref()) {
            (L::Not(p), q) if atomic(p) && is_simple(q) => Some(format!(
                "{} does not happen until {} happens",
                noun(p, d)?,
                noun(q, d)?
            )),
            (p, q) if is_simple(p) && is_simple(q) => Some(format!(
                "{} happens until {} happens",
                noun(p, d)?,
                noun(q, d)?
            )),
            _ => None,
        },
        L::Implies(p, q) if is_simple(p) && is_simple(q) => Some(format!(
            "if {} happens at the start, so does {}",
            noun(p, d)?,
            noun(q, d)?
        )),
        _ => None,
    }
}

fn clause(f: &Formula, d: &Descriptions, top: bool) -> String {
    if let Some(s) = pattern(f, d) {
        return s;
    }
    use Formula as L;
    let sub = |g: &Formula| clause(g, d, false);
    match f {
        L::True => {
            if top {
                "anything may happen (no constraint)".into()
            } else {
                "true".into()
            }
        }
        L::False => "nothing satisfies this".into(),
        L::Atom(_) | L::Pred { .. } => {
            let n = noun(f, d).unwrap_or_default();
            if top {
                format!("{n} happens at the start")
            } else {
                format!("{n} happens")
            }
        }
        L::Not(a) => match a.as_ref() {
            L::Atom(_) | L::Pred { .. } => {
                format!("{} does not happen", noun(a, d).unwrap_or_default())
            }
            _ => format!("it is not the case that {}", sub(a)),
        },
        L::And(a, b) => format!("{} and {}", sub(a), sub(b)),
        L::Or(a, b) => format!("{} or {}", sub(a), sub(b)),
        L::Implies(a, b) => format!("if {}, then {}", sub(a), sub(b)),
        L::Next(a) => format!("at the next step, {}", sub(a)),
        L::Finally(a) => format!("eventually, {}", sub(a)),
        L::Globally(a) => format!("always, {}", sub(a)),
        L::Until(a, b) => format!("{} until {}", sub(a), sub(b)),
    }
}
