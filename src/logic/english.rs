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
//! | `G p \| G !p`, `F p -> G p` | Either p always happens or it never happens. |
//! | `G(p -> q)` | P is always accompanied by q. |
//! | `G(p -> F q)` | Whenever p happens, eventually q happens. |
//! | `G(p -> X q)` | Whenever p happens, at the next step q happens. |
//! | `G(p -> G q)` | Once p happens, from then on q always happens. |
//! | `p U q` | P happens until q happens. |
//! | `(!q U p) \| G !q`, `!(!p U q)` | Q never happens before p. |
//! | `F p \| F q \| …` | Eventually p or q happens. |
//! | `G F p`, `F G p` | P happens at the last step. |
//!
//! A predicate reads as a state, not an event: `G(alt < 45)` → "The altitude
//! is always below 45." Anything else is rendered compositionally ("always, …", "eventually, …",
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

/// A simple formula in sentence position: a proposition (an event that
/// "happens"), a predicate (a quantity that "is below 45"), or a negated one.
struct Simple {
    /// Noun phrase of the variable.
    subj: String,
    /// `Some("below 45")` for a predicate.
    rel: Option<String>,
    /// Negated (`!p`).
    neg: bool,
}

impl Simple {
    fn of(f: &Formula, d: &Descriptions) -> Option<Simple> {
        match f {
            Formula::Atom(a) => Some(Simple {
                subj: d.noun(a),
                rel: None,
                neg: false,
            }),
            Formula::Pred {
                var,
                cmp,
                threshold,
            } => Some(Simple {
                subj: d.noun(var),
                rel: Some(format!(
                    "{} {}",
                    match cmp {
                        Cmp::Gt => "above",
                        Cmp::Lt => "below",
                    },
                    fmt_threshold(*threshold)
                )),
                neg: false,
            }),
            Formula::Not(a) => match a.as_ref() {
                Formula::Atom(_) | Formula::Pred { .. } => {
                    Simple::of(a, d).map(|s| Simple { neg: true, ..s })
                }
                _ => None,
            },
            _ => None,
        }
    }

    /// "p happens" / "x is below 45" with an adverb ("always", "never", "eventually", "").
    fn says(&self, adverb: &str) -> String {
        let (adverb, neg) = match (adverb, self.neg) {
            ("never", true) => ("always", false),
            ("always", true) => ("never", false),
            (a, n) => (a, n),
        };
        let adv = if adverb.is_empty() {
            String::new()
        } else {
            format!("{adverb} ")
        };
        match (&self.rel, neg) {
            (None, false) => format!("{} {adv}happens", self.subj),
            (None, true) if adverb.is_empty() => format!("{} does not happen", self.subj),
            (None, true) => format!("{} {adv}fails to happen", self.subj),
            (Some(r), false) => format!("{} is {adv}{r}", self.subj),
            (Some(r), true) => format!("{} is {adv}not {r}", self.subj),
        }
    }

    /// Noun phrase: "a change in yaw", "the altitude below 45", "the absence of p".
    fn noun(&self) -> String {
        let base = match &self.rel {
            None => self.subj.clone(),
            Some(r) => format!("{} {r}", self.subj),
        };
        if self.neg {
            format!("the absence of {base}")
        } else {
            base
        }
    }
}

fn simple(f: &Formula, d: &Descriptions) -> Option<Simple> {
    Simple::of(f, d)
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

/// "either p always happens or it never happens" for `p` atomic.
fn either(p: &Formula, d: &Descriptions) -> Option<String> {
    let s = simple(p, d)?;
    if !atomic(p) {
        return None;
    }
    Some(match &s.rel {
        None => format!("either {} or it never happens", s.says("always")),
        Some(r) => format!("either {} or it is never {r}", s.says("always")),
    })
}

fn pattern(f: &Formula, d: &Descriptions) -> Option<String> {
    use Formula as L;
    match f {
        L::Globally(a) => match a.as_ref() {
            p if simple(p, d).is_some() => Some(simple(p, d)?.says("always")),
            L::Implies(p, q) => {
                let sp = simple(p, d)?;
                match q.as_ref() {
                    L::Finally(q) => Some(format!(
                        "whenever {}, eventually {}",
                        sp.says(""),
                        simple(q, d)?.says("")
                    )),
                    L::Next(q) => Some(format!(
                        "whenever {}, at the next step {}",
                        sp.says(""),
                        simple(q, d)?.says("")
                    )),
                    L::Globally(q) => Some(format!(
                        "once {}, from then on {}",
                        sp.says(""),
                        simple(q, d)?.says("always")
                    )),
                    q => {
                        let sq = simple(q, d)?;
                        if sq.neg {
                            let pos = Simple { neg: false, ..sq };
                            Some(format!(
                                "{} is never accompanied by {}",
                                sp.noun(),
                                pos.noun()
                            ))
                        } else {
                            Some(format!(
                                "{} is always accompanied by {}",
                                sp.noun(),
                                sq.noun()
                            ))
                        }
                    }
                }
            }
            L::Finally(p) => Some(format!("{} at the last step", simple(p, d)?.says(""))),
            _ => None,
        },
        L::Finally(a) => match a.as_ref() {
            p if simple(p, d).is_some() => Some(simple(p, d)?.says("eventually")),
            L::Globally(p) => Some(format!("{} at the last step", simple(p, d)?.says(""))),
            L::And(p, q) => Some(format!(
                "{} and {} eventually happen together",
                simple(p, d)?.noun(),
                simple(q, d)?.noun()
            )),
            _ => None,
        },
        L::Or(a, b) => {
            // Either always p or never p.
            if let (L::Globally(x), L::Globally(y)) = (a.as_ref(), b.as_ref()) {
                match (x.as_ref(), y.as_ref()) {
                    (p, L::Not(q)) | (L::Not(q), p) if p == q.as_ref() => return either(p, d),
                    _ => {}
                }
            }
            // Precedence: (!q U p) | G !q.
            if let (L::Until(nq, p), L::Globally(nq2)) = (a.as_ref(), b.as_ref())
                && let L::Not(q) = nq.as_ref()
                && nq == nq2
            {
                return Some(format!(
                    "{} before {}",
                    simple(q, d)?.says("never"),
                    simple(p, d)?.noun()
                ));
            }
            // Disjunction of existence.
            let ds = disjuncts(f);
            if ds.len() >= 2 {
                let names: Option<Vec<String>> = ds
                    .iter()
                    .map(|x| match x {
                        L::Finally(p) if atomic(p) => simple(p, d).map(|s| s.noun()),
                        _ => None,
                    })
                    .collect();
                if let Some(names) = names {
                    return Some(format!("eventually {} happens", list(&names, "or")));
                }
            }
            None
        }
        L::And(a, b) => match (a.as_ref(), b.as_ref()) {
            (L::Finally(p), L::Finally(q)) if atomic(p) && atomic(q) => Some(format!(
                "both {} and {} eventually happen",
                simple(p, d)?.noun(),
                simple(q, d)?.noun()
            )),
            _ => None,
        },
        L::Not(a) => match a.as_ref() {
            // Precedence: !(!p U q) — q does not come first.
            L::Until(np, q) => match np.as_ref() {
                L::Not(p) => Some(format!(
                    "{} before {}",
                    simple(q, d)?.says("never"),
                    simple(p, d)?.noun()
                )),
                _ => None,
            },
            L::Finally(p) => Some(simple(p, d)?.says("never")),
            _ => None,
        },
        L::Until(a, b) => {
            let (sa, sb) = (simple(a, d)?, simple(b, d)?);
            Some(format!("{} until {}", sa.says(""), sb.says("")))
        }
        L::Implies(p, q) => match (p.as_ref(), q.as_ref()) {
            // F p -> G p: either always or never.
            (L::Finally(x), L::Globally(y)) if x == y => either(x, d),
            (L::Finally(x), y) if x.as_ref() == y => {
                let s = simple(y, d)?;
                Some(format!("if {}, it does so from the start", s.says("ever")))
            }
            (p, q) => {
                let (sp, sq) = (simple(p, d)?, simple(q, d)?);
                Some(format!(
                    "if {} at the start, then {} too",
                    sp.says(""),
                    sq.says("")
                ))
            }
        },
        _ => None,
    }
}

/// Pushes a negation one level inwards for reading (`!(a -> b)` = `a & !b`,
/// De Morgan, `!F a` = `G !a`, `!G a` = `F !a`, `!!a` = `a`); None if no rule applies.
fn push_not(a: &Formula) -> Option<Formula> {
    use Formula as L;
    Some(match a {
        L::Implies(x, y) => L::and((**x).clone(), L::not((**y).clone())),
        L::And(x, y) => L::or(L::not((**x).clone()), L::not((**y).clone())),
        L::Or(x, y) => L::and(L::not((**x).clone()), L::not((**y).clone())),
        L::Finally(x) => L::globally(L::not((**x).clone())),
        L::Globally(x) => L::finally(L::not((**x).clone())),
        L::Not(x) => (**x).clone(),
        _ => return None,
    })
}

fn clause(f: &Formula, d: &Descriptions, top: bool) -> String {
    if let Some(s) = pattern(f, d) {
        return s;
    }
    use Formula as L;
    if let L::Not(a) = f
        && let Some(g) = push_not(a)
    {
        return clause(&g, d, top);
    }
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
        L::Atom(_) | L::Pred { .. } | L::Not(_) if simple(f, d).is_some() => {
            let c = simple(f, d).map(|s| s.says("")).unwrap_or_default();
            if top { format!("{c} at the start") } else { c }
        }
        L::Not(a) => format!("it is not the case that {}", sub(a)),
        L::Atom(_) | L::Pred { .. } => String::new(),
        L::And(a, b) => format!("{} and {}", sub(a), sub(b)),
        L::Or(a, b) => format!("{} or {}", sub(a), sub(b)),
        L::Implies(a, b) => format!("if {}, then {}", sub(a), sub(b)),
        L::Next(a) => format!("at the next step, {}", sub(a)),
        L::Finally(a) => format!("eventually, {}", sub(a)),
        L::Globally(a) => format!("always, {}", sub(a)),
        L::Until(a, b) => format!("{} until {}", sub(a), sub(b)),
    }
}
