//! Parsers for the infix and the prefix formula syntax.
//!
//! [`parse_formula`] takes an explicit [`Syntax`]; [`parse_formula_auto`] tries
//! infix first and falls back to prefix (the two agree where both apply, e.g.
//! `G(x1)`). Errors carry the 1-based column of the offending character.

use super::formula::{Cmp, Formula, Syntax};

/// A formula syntax error at a 1-based column.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("column {column}: {message}")]
pub struct FormulaError {
    /// 1-based column (in characters) of the offending token.
    pub column: usize,
    /// What is wrong.
    pub message: String,
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Ident(String),
    Num(f64),
    LParen,
    RParen,
    Comma,
    Not,
    And,
    Or,
    Implies,
    Gt,
    Lt,
    End,
}

impl Tok {
    fn describe(&self) -> String {
        match self {
            Tok::Ident(s) => format!("'{s}'"),
            Tok::Num(n) => format!("number {n}"),
            Tok::LParen => "'('".into(),
            Tok::RParen => "')'".into(),
            Tok::Comma => "','".into(),
            Tok::Not => "'!'".into(),
            Tok::And => "'&'".into(),
            Tok::Or => "'|'".into(),
            Tok::Implies => "'->'".into(),
            Tok::Gt => "'>'".into(),
            Tok::Lt => "'<'".into(),
            Tok::End => "end of formula".into(),
        }
    }
}

/// Words reserved by the grammar; they cannot name a variable.
pub const RESERVED: [&str; 8] = ["X", "F", "G", "U", "true", "false", "True", "False"];

fn lex(src: &str) -> Result<Vec<(Tok, usize)>, FormulaError> {
    let chars: Vec<char> = src.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let col = i + 1;
        let next = chars.get(i + 1).copied();
        if c.is_whitespace() {
            i += 1;
            continue;
        }
        let (tok, len) = match c {
            '(' => (Tok::LParen, 1),
            ')' => (Tok::RParen, 1),
            ',' => (Tok::Comma, 1),
            '!' | '~' | '¬' => (Tok::Not, 1),
            '&' | '∧' => (Tok::And, if next == Some('&') { 2 } else { 1 }),
            '|' | '∨' => (Tok::Or, if next == Some('|') { 2 } else { 1 }),
            '→' => (Tok::Implies, 1),
            '-' if next == Some('>') => (Tok::Implies, 2),
            '=' if next == Some('>') => (Tok::Implies, 2),
            '>' => (Tok::Gt, 1),
            '<' => (Tok::Lt, 1),
            c if c.is_ascii_digit() || c == '.' || c == '-' || c == '+' => {
                let mut j = i + 1;
                while j < chars.len() {
                    let d = chars[j];
                    let exp_sign = (d == '-' || d == '+') && matches!(chars[j - 1], 'e' | 'E');
                    if d.is_ascii_digit() || d == '.' || d == 'e' || d == 'E' || exp_sign {
                        j += 1;
                    } else {
                        break;
                    }
                }
                let text: String = chars[i..j].iter().collect();
                match text.parse::<f64>() {
                    Ok(v) if v.is_finite() => (Tok::Num(v), j - i),
                    _ => {
                        return Err(FormulaError {
                            column: col,
                            message: format!("'{text}' is not a finite number"),
                        });
                    }
                }
            }
            c if c.is_alphabetic() || c == '_' => {
                let mut j = i + 1;
                while j < chars.len() && (chars[j].is_alphanumeric() || chars[j] == '_') {
                    j += 1;
                }
                (Tok::Ident(chars[i..j].iter().collect()), j - i)
            }
            other => {
                return Err(FormulaError {
                    column: col,
                    message: format!("unexpected character '{other}'"),
                });
            }
        };
        out.push((tok, col));
        i += len;
    }
    out.push((Tok::End, chars.len() + 1));
    Ok(out)
}

struct Parser {
    toks: Vec<(Tok, usize)>,
    pos: usize,
    depth: usize,
}

/// Deepest nesting accepted (the parser is recursive; this bounds its stack).
pub const MAX_NESTING: usize = 256;

impl Parser {
    fn peek(&self) -> &Tok {
        &self.toks[self.pos.min(self.toks.len() - 1)].0
    }
    fn peek2(&self) -> &Tok {
        &self.toks[(self.pos + 1).min(self.toks.len() - 1)].0
    }
    fn col(&self) -> usize {
        self.toks[self.pos.min(self.toks.len() - 1)].1
    }
    fn enter(&mut self) -> Result<(), FormulaError> {
        self.depth += 1;
        if self.depth > MAX_NESTING {
            return self.err(format!(
                "formula nested too deeply (more than {MAX_NESTING} levels)"
            ));
        }
        Ok(())
    }

    fn bump(&mut self) -> Tok {
        let t = self.peek().clone();
        if self.pos < self.toks.len() - 1 {
            self.pos += 1;
        }
        t
    }
    fn err<T>(&self, message: impl Into<String>) -> Result<T, FormulaError> {
        Err(FormulaError {
            column: self.col(),
            message: message.into(),
        })
    }
    fn expect(&mut self, t: Tok) -> Result<(), FormulaError> {
        if *self.peek() == t {
            self.bump();
            Ok(())
        } else {
            self.err(format!(
                "expected {} but found {}",
                t.describe(),
                self.peek().describe()
            ))
        }
    }
    fn number(&mut self) -> Result<f64, FormulaError> {
        match self.peek().clone() {
            Tok::Num(v) => {
                self.bump();
                Ok(v)
            }
            t => self.err(format!(
                "expected a threshold number but found {}",
                t.describe()
            )),
        }
    }

    // ---- infix ----
    fn implies(&mut self) -> Result<Formula, FormulaError> {
        self.enter()?;
        let r = self.implies_inner();
        self.depth -= 1;
        r
    }
    fn implies_inner(&mut self) -> Result<Formula, FormulaError> {
        let lhs = self.or()?;
        if *self.peek() == Tok::Implies {
            self.bump();
            let rhs = self.implies()?;
            return Ok(Formula::implies(lhs, rhs));
        }
        Ok(lhs)
    }
    fn or(&mut self) -> Result<Formula, FormulaError> {
        let mut lhs = self.and()?;
        while *self.peek() == Tok::Or {
            self.bump();
            let rhs = self.and()?;
            lhs = Formula::or(lhs, rhs);
        }
        Ok(lhs)
    }
    fn and(&mut self) -> Result<Formula, FormulaError> {
        let mut lhs = self.until()?;
        while *self.peek() == Tok::And {
            self.bump();
            let rhs = self.until()?;
            lhs = Formula::and(lhs, rhs);
        }
        Ok(lhs)
    }
    fn until(&mut self) -> Result<Formula, FormulaError> {
        let lhs = self.unary()?;
        if *self.peek() == Tok::Ident("U".into()) {
            self.bump();
            let rhs = self.until()?;
            return Ok(Formula::until(lhs, rhs));
        }
        Ok(lhs)
    }
    fn unary(&mut self) -> Result<Formula, FormulaError> {
        self.enter()?;
        let r = self.unary_inner();
        self.depth -= 1;
        r
    }
    fn unary_inner(&mut self) -> Result<Formula, FormulaError> {
        match self.peek().clone() {
            Tok::Not => {
                self.bump();
                Ok(Formula::not(self.unary()?))
            }
            Tok::Ident(s) if s == "X" || s == "F" || s == "G" => {
                self.bump();
                let a = self.unary()?;
                Ok(match s.as_str() {
                    "X" => Formula::next(a),
                    "F" => Formula::finally(a),
                    _ => Formula::globally(a),
                })
            }
            _ => self.primary(),
        }
    }
    fn primary(&mut self) -> Result<Formula, FormulaError> {
        match self.peek().clone() {
            Tok::LParen => {
                self.bump();
                let f = self.implies()?;
                self.expect(Tok::RParen)?;
                Ok(f)
            }
            Tok::Ident(s) => {
                if *self.peek2() == Tok::LParen && !RESERVED.contains(&s.as_str()) {
                    return self.err(format!("unknown operator '{s}'"));
                }
                match s.as_str() {
                    "true" | "True" => {
                        self.bump();
                        Ok(Formula::True)
                    }
                    "false" | "False" => {
                        self.bump();
                        Ok(Formula::False)
                    }
                    "U" => self.err("'U' needs a left operand (infix: a U b; prefix: U(a,b))"),
                    _ => {
                        self.bump();
                        let cmp = match self.peek() {
                            Tok::Gt => Some(Cmp::Gt),
                            Tok::Lt => Some(Cmp::Lt),
                            _ => None,
                        };
                        if let Some(cmp) = cmp {
                            self.bump();
                            let threshold = self.number()?;
                            Ok(Formula::Pred {
                                var: s,
                                cmp,
                                threshold,
                            })
                        } else {
                            Ok(Formula::Atom(s))
                        }
                    }
                }
            }
            t => self.err(format!("expected a formula but found {}", t.describe())),
        }
    }

    // ---- prefix ----
    fn prefix(&mut self) -> Result<Formula, FormulaError> {
        self.enter()?;
        let r = self.prefix_inner();
        self.depth -= 1;
        r
    }
    fn prefix_inner(&mut self) -> Result<Formula, FormulaError> {
        let col = self.col();
        let head = self.bump();
        let op: String = match &head {
            Tok::Ident(s) => {
                if *self.peek() != Tok::LParen {
                    return match s.as_str() {
                        "true" | "True" => Ok(Formula::True),
                        "false" | "False" => Ok(Formula::False),
                        "X" | "F" | "G" | "U" => Err(FormulaError {
                            column: col,
                            message: format!("operator '{s}' needs arguments in parentheses"),
                        }),
                        _ => Ok(Formula::Atom(s.clone())),
                    };
                }
                s.clone()
            }
            Tok::Not => "!".into(),
            Tok::And => "&".into(),
            Tok::Or => "|".into(),
            Tok::Implies => "->".into(),
            Tok::Gt | Tok::Lt => {
                self.expect(Tok::LParen)?;
                let var = match self.bump() {
                    Tok::Ident(v) if !RESERVED.contains(&v.as_str()) => v,
                    t => {
                        self.pos -= 1;
                        return self.err(format!(
                            "expected a variable name but found {}",
                            t.describe()
                        ));
                    }
                };
                self.expect(Tok::Comma)?;
                let threshold = self.number()?;
                self.expect(Tok::RParen)?;
                let cmp = if head == Tok::Gt { Cmp::Gt } else { Cmp::Lt };
                return Ok(Formula::Pred {
                    var,
                    cmp,
                    threshold,
                });
            }
            t => {
                return Err(FormulaError {
                    column: col,
                    message: format!("expected a formula but found {}", t.describe()),
                });
            }
        };
        let arity = match op.as_str() {
            "!" | "X" | "F" | "G" => 1,
            "&" | "|" => 0, // n-ary, at least 2
            "->" | "U" => 2,
            other => {
                return Err(FormulaError {
                    column: col,
                    message: format!("unknown operator '{other}'"),
                });
            }
        };
        self.expect(Tok::LParen)?;
        let mut args = vec![self.prefix()?];
        while *self.peek() == Tok::Comma {
            self.bump();
            args.push(self.prefix()?);
        }
        let close_col = self.col();
        self.expect(Tok::RParen)?;
        let n = args.len();
        let bad = |want: &str| FormulaError {
            column: close_col,
            message: format!("operator '{op}' takes {want} argument(s), got {n}"),
        };
        if arity == 0 {
            if n < 2 {
                return Err(bad("at least 2"));
            }
            let mut it = args.into_iter();
            let mut acc = it.next().ok_or_else(|| bad("at least 2"))?;
            for b in it {
                acc = if op == "&" {
                    Formula::and(acc, b)
                } else {
                    Formula::or(acc, b)
                };
            }
            return Ok(acc);
        }
        if n != arity {
            return Err(bad(&arity.to_string()));
        }
        let mut it = args.into_iter();
        let a = it.next().ok_or_else(|| bad(&arity.to_string()))?;
        Ok(match op.as_str() {
            "!" => Formula::not(a),
            "X" => Formula::next(a),
            "F" => Formula::finally(a),
            "G" => Formula::globally(a),
            _ => {
                let b = it.next().ok_or_else(|| bad("2"))?;
                if op == "->" {
                    Formula::implies(a, b)
                } else {
                    Formula::until(a, b)
                }
            }
        })
    }
}

/// Parses a formula in the given syntax.
pub fn parse_formula(src: &str, syntax: Syntax) -> Result<Formula, FormulaError> {
    let toks = lex(src)?;
    let mut p = Parser {
        toks,
        pos: 0,
        depth: 0,
    };
    if *p.peek() == Tok::End {
        return p.err("empty formula");
    }
    let f = match syntax {
        Syntax::Infix => p.implies()?,
        Syntax::Prefix => p.prefix()?,
    };
    if *p.peek() != Tok::End {
        return p.err(format!(
            "unexpected {} after the end of the formula",
            p.peek().describe()
        ));
    }
    Ok(f)
}

/// Parses infix, or prefix when infix fails; on failure reports the error of the
/// syntax that read further.
pub fn parse_formula_auto(src: &str) -> Result<Formula, FormulaError> {
    match parse_formula(src, Syntax::Infix) {
        Ok(f) => Ok(f),
        Err(e1) => match parse_formula(src, Syntax::Prefix) {
            Ok(f) => Ok(f),
            Err(e2) => Err(if e2.column > e1.column { e2 } else { e1 }),
        },
    }
}
