//! The formula type of LTLf/SLTL, its size and its two printed syntaxes.
//!
//! Start from [`Formula`]. Printing: [`Formula::to_infix`] (readable, minimal
//! parentheses: `G(x8 -> F x9)`) and [`Formula::to_prefix`] (the syntax of the
//! public LTL-learning benchmarks: `G(->(x8,F(x9)))`). Parsing is in `parse.rs`;
//! `parse(print(f)) == f` holds for both syntaxes.

use std::fmt;

/// Comparison of an SLTL predicate `var > c` / `var < c`.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
pub enum Cmp {
    /// `var > c` (strictly greater).
    Gt,
    /// `var < c` (strictly less).
    Lt,
}

impl Cmp {
    /// The printed symbol.
    pub fn symbol(self) -> &'static str {
        match self {
            Cmp::Gt => ">",
            Cmp::Lt => "<",
        }
    }
}

/// A formula of linear temporal logic on finite traces (LTLf), with SLTL predicates.
///
/// Semantics on a finite trace `w` of length `n ≥ 1` at position `i` (`0 ≤ i < n`):
/// `X f` is *strong* next (false at the last position), `F f` / `G f` include the
/// current position, `f U g` is strong until (`g` must eventually hold). A trace
/// satisfies a formula when it holds at position 0.
#[derive(Debug, Clone, PartialEq)]
pub enum Formula {
    /// The constant true.
    True,
    /// The constant false.
    False,
    /// A Boolean proposition (a variable whose values are 0/1).
    Atom(String),
    /// An SLTL predicate over a rational-valued variable: `var > threshold` or `var < threshold`.
    Pred {
        /// Variable name.
        var: String,
        /// Comparison.
        cmp: Cmp,
        /// Threshold (finite).
        threshold: f64,
    },
    /// Negation `!f`.
    Not(Box<Formula>),
    /// Conjunction `f & g`.
    And(Box<Formula>, Box<Formula>),
    /// Disjunction `f | g`.
    Or(Box<Formula>, Box<Formula>),
    /// Implication `f -> g`.
    Implies(Box<Formula>, Box<Formula>),
    /// Strong next `X f`.
    Next(Box<Formula>),
    /// Eventually `F f`.
    Finally(Box<Formula>),
    /// Always `G f`.
    Globally(Box<Formula>),
    /// Strong until `f U g`.
    Until(Box<Formula>, Box<Formula>),
}

/// Convenience constructors (used by learners and tests).
impl Formula {
    /// `Atom(name)`.
    pub fn atom(name: impl Into<String>) -> Self {
        Formula::Atom(name.into())
    }
    /// `!f`.
    #[allow(clippy::should_implement_trait)] // a constructor, like the others here, not `ops::Not`
    pub fn not(f: Formula) -> Self {
        Formula::Not(Box::new(f))
    }
    /// `f & g`.
    pub fn and(f: Formula, g: Formula) -> Self {
        Formula::And(Box::new(f), Box::new(g))
    }
    /// `f | g`.
    pub fn or(f: Formula, g: Formula) -> Self {
        Formula::Or(Box::new(f), Box::new(g))
    }
    /// `f -> g`.
    pub fn implies(f: Formula, g: Formula) -> Self {
        Formula::Implies(Box::new(f), Box::new(g))
    }
    /// `X f`.
    pub fn next(f: Formula) -> Self {
        Formula::Next(Box::new(f))
    }
    /// `F f`.
    pub fn finally(f: Formula) -> Self {
        Formula::Finally(Box::new(f))
    }
    /// `G f`.
    pub fn globally(f: Formula) -> Self {
        Formula::Globally(Box::new(f))
    }
    /// `f U g`.
    pub fn until(f: Formula, g: Formula) -> Self {
        Formula::Until(Box::new(f), Box::new(g))
    }

    /// Size = number of nodes of the syntax tree: every constant, atom and
    /// predicate counts 1 (a predicate `x > 0.5` is one node, its threshold is a
    /// parameter), every operator counts 1. E.g. `G(x8 -> F x9)` has size 5,
    /// `(!q U p) | G !q` has size 8.
    pub fn size(&self) -> usize {
        match self {
            Formula::True | Formula::False | Formula::Atom(_) | Formula::Pred { .. } => 1,
            Formula::Not(a) | Formula::Next(a) | Formula::Finally(a) | Formula::Globally(a) => {
                1 + a.size()
            }
            Formula::And(a, b)
            | Formula::Or(a, b)
            | Formula::Implies(a, b)
            | Formula::Until(a, b) => 1 + a.size() + b.size(),
        }
    }

    /// Height of the syntax tree (an atom has depth 0), as in the benchmarks' metadata.
    pub fn depth(&self) -> usize {
        match self {
            Formula::True | Formula::False | Formula::Atom(_) | Formula::Pred { .. } => 0,
            Formula::Not(a) | Formula::Next(a) | Formula::Finally(a) | Formula::Globally(a) => {
                1 + a.depth()
            }
            Formula::And(a, b)
            | Formula::Or(a, b)
            | Formula::Implies(a, b)
            | Formula::Until(a, b) => 1 + a.depth().max(b.depth()),
        }
    }

    /// Names of the variables used (atoms and predicate variables), sorted, without duplicates.
    pub fn variables(&self) -> Vec<String> {
        let mut out = Vec::new();
        self.collect_vars(&mut out);
        out.sort();
        out.dedup();
        out
    }

    fn collect_vars(&self, out: &mut Vec<String>) {
        match self {
            Formula::True | Formula::False => {}
            Formula::Atom(n) => out.push(n.clone()),
            Formula::Pred { var, .. } => out.push(var.clone()),
            Formula::Not(a) | Formula::Next(a) | Formula::Finally(a) | Formula::Globally(a) => {
                a.collect_vars(out)
            }
            Formula::And(a, b)
            | Formula::Or(a, b)
            | Formula::Implies(a, b)
            | Formula::Until(a, b) => {
                a.collect_vars(out);
                b.collect_vars(out);
            }
        }
    }

    /// Prints in the given syntax.
    pub fn to_syntax(&self, syntax: Syntax) -> String {
        match syntax {
            Syntax::Infix => self.to_infix(),
            Syntax::Prefix => self.to_prefix(),
        }
    }

    /// Prints in the prefix syntax of the public benchmarks: `G(->(x8,F(x9)))`,
    /// constants `true`/`false`, predicates `>(x,0.5)` / `<(x,0.5)`.
    pub fn to_prefix(&self) -> String {
        let mut s = String::new();
        self.write_prefix(&mut s);
        s
    }

    fn write_prefix(&self, s: &mut String) {
        let (op, kids): (&str, Vec<&Formula>) = match self {
            Formula::True => return s.push_str("true"),
            Formula::False => return s.push_str("false"),
            Formula::Atom(n) => return s.push_str(n),
            Formula::Pred {
                var,
                cmp,
                threshold,
            } => {
                s.push_str(&format!(
                    "{}({},{})",
                    cmp.symbol(),
                    var,
                    fmt_threshold(*threshold)
                ));
                return;
            }
            Formula::Not(a) => ("!", vec![a]),
            Formula::Next(a) => ("X", vec![a]),
            Formula::Finally(a) => ("F", vec![a]),
            Formula::Globally(a) => ("G", vec![a]),
            Formula::And(a, b) => ("&", vec![a, b]),
            Formula::Or(a, b) => ("|", vec![a, b]),
            Formula::Implies(a, b) => ("->", vec![a, b]),
            Formula::Until(a, b) => ("U", vec![a, b]),
        };
        s.push_str(op);
        s.push('(');
        for (i, k) in kids.iter().enumerate() {
            if i > 0 {
                s.push(',');
            }
            k.write_prefix(s);
        }
        s.push(')');
    }

    /// Prints in readable infix syntax with minimal parentheses.
    ///
    /// Precedence, loosest first: `->` (right-associative), `|`, `&` (both
    /// left-associative), `U` (right-associative), then the prefix operators
    /// `! X F G`. A prefix operator applied to a binary formula is written
    /// `G(a -> b)`.
    pub fn to_infix(&self) -> String {
        let mut s = String::new();
        self.write_infix(&mut s, 0);
        s
    }

    fn prec(&self) -> u8 {
        match self {
            Formula::Implies(..) => 1,
            Formula::Or(..) => 2,
            Formula::And(..) => 3,
            Formula::Until(..) => 4,
            _ => 5,
        }
    }

    fn write_infix(&self, s: &mut String, min_prec: u8) {
        let p = self.prec();
        let paren = p < min_prec;
        if paren {
            s.push('(');
        }
        match self {
            Formula::True => s.push_str("true"),
            Formula::False => s.push_str("false"),
            Formula::Atom(n) => s.push_str(n),
            Formula::Pred {
                var,
                cmp,
                threshold,
            } => {
                // Parenthesised so that the predicate reads as one unit anywhere.
                s.push_str(&format!(
                    "({} {} {})",
                    var,
                    cmp.symbol(),
                    fmt_threshold(*threshold)
                ))
            }
            Formula::Not(a) | Formula::Next(a) | Formula::Finally(a) | Formula::Globally(a) => {
                let op = match self {
                    Formula::Not(_) => "!",
                    Formula::Next(_) => "X",
                    Formula::Finally(_) => "F",
                    _ => "G",
                };
                s.push_str(op);
                if a.prec() < 5 {
                    s.push('(');
                    a.write_infix(s, 0);
                    s.push(')');
                } else {
                    if op != "!" {
                        s.push(' ');
                    }
                    a.write_infix(s, 5);
                }
            }
            Formula::Implies(a, b) => {
                a.write_infix(s, p + 1);
                s.push_str(" -> ");
                b.write_infix(s, p);
            }
            Formula::Until(a, b) => {
                a.write_infix(s, p + 1);
                s.push_str(" U ");
                b.write_infix(s, p);
            }
            Formula::Or(a, b) | Formula::And(a, b) => {
                a.write_infix(s, p);
                s.push_str(if p == 2 { " | " } else { " & " });
                b.write_infix(s, p + 1);
            }
        }
        if paren {
            s.push(')');
        }
    }
}

/// Shortest decimal that parses back to the same `f64`.
pub(crate) fn fmt_threshold(c: f64) -> String {
    format!("{c}")
}

impl fmt::Display for Formula {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_infix())
    }
}

/// The two printed syntaxes.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    clap::ValueEnum,
    serde::Serialize,
    serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Syntax {
    /// Readable infix: `G(x8 -> F x9)`.
    #[default]
    Infix,
    /// Benchmark prefix: `G(->(x8,F(x9)))`.
    Prefix,
}

/// One operator of the grammar, as listed in a benchmark file's operator section.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Op {
    /// `!`
    Not,
    /// `&`
    And,
    /// `|`
    Or,
    /// `->`
    Implies,
    /// `X`
    Next,
    /// `F`
    Finally,
    /// `G`
    Globally,
    /// `U`
    Until,
}

impl Op {
    /// All operators.
    pub const ALL: [Op; 8] = [
        Op::Not,
        Op::And,
        Op::Or,
        Op::Implies,
        Op::Next,
        Op::Finally,
        Op::Globally,
        Op::Until,
    ];

    /// Parses an operator name as written in benchmark files (`!`, `&`, `|`, `->`,
    /// `X`, `F`, `G`, `U`; also `~`, `&&`, `||`, `=>`).
    pub fn from_token(t: &str) -> Option<Op> {
        Some(match t {
            "!" | "~" => Op::Not,
            "&" | "&&" => Op::And,
            "|" | "||" => Op::Or,
            "->" | "=>" => Op::Implies,
            "X" => Op::Next,
            "F" => Op::Finally,
            "G" => Op::Globally,
            "U" => Op::Until,
            _ => return None,
        })
    }

    /// The printed symbol.
    pub fn symbol(self) -> &'static str {
        match self {
            Op::Not => "!",
            Op::And => "&",
            Op::Or => "|",
            Op::Implies => "->",
            Op::Next => "X",
            Op::Finally => "F",
            Op::Globally => "G",
            Op::Until => "U",
        }
    }

    /// True for unary operators.
    pub fn is_unary(self) -> bool {
        matches!(self, Op::Not | Op::Next | Op::Finally | Op::Globally)
    }
}

/// A set of operators a learner may use (default: all).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OpSet(pub Vec<Op>);

impl Default for OpSet {
    fn default() -> Self {
        OpSet(Op::ALL.to_vec())
    }
}

impl OpSet {
    /// Whether `op` is allowed.
    pub fn contains(&self, op: Op) -> bool {
        self.0.contains(&op)
    }
}
