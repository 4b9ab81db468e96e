//! Traces and samples, and their two input formats.
//!
//! Start from [`Sample`]: named variables ([`Variable`], Boolean or numeric),
//! positive and negative [`Trace`]s. [`Sample::from_trace_format`] reads the public
//! benchmark `.trace` format, [`Sample::from_json`] the JSON format;
//! [`Sample::from_path`] picks by content. Errors ([`InputError`]) name the line
//! and column (or, for JSON structure errors, the JSON path).

use std::collections::BTreeMap;

use super::formula::{Op, OpSet};
use super::parse::RESERVED;

/// One finite trace: `steps[i][v]` is the value of variable `v` at position `i`.
/// Boolean variables hold 0.0/1.0.
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    /// Values per position (outer) and variable (inner); at least one position.
    pub steps: Vec<Vec<f64>>,
}

impl Trace {
    /// Number of positions.
    pub fn len(&self) -> usize {
        self.steps.len()
    }
    /// Whether the trace has no positions (never true for parsed traces).
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }
    /// Builds a Boolean trace from rows of 0/1.
    pub fn from_bools(rows: &[Vec<bool>]) -> Self {
        Trace {
            steps: rows
                .iter()
                .map(|r| r.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect())
                .collect(),
        }
    }
}

/// Kind of a variable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum VarKind {
    /// Every value is 0 or 1: used as a proposition (atom).
    Boolean,
    /// Rational-valued: used through SLTL predicates `x > c`, `x < c`.
    Numeric,
}

/// A named variable of a sample.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Variable {
    /// Name used in formulas.
    pub name: String,
    /// Boolean or numeric (decided from the values).
    pub kind: VarKind,
}

/// A labelled sample of traces over named variables.
#[derive(Debug, Clone, Default)]
pub struct Sample {
    /// Variables, in column order of the trace steps.
    pub vars: Vec<Variable>,
    /// Whether variable names were given by the input (false: default names `x0, x1, …`).
    pub explicit_names: bool,
    /// Positive traces.
    pub positives: Vec<Trace>,
    /// Negative traces.
    pub negatives: Vec<Trace>,
    /// Operators the file allows the learner to use (None: all).
    pub operators: Option<OpSet>,
    /// Human descriptions of variables (noun phrases), for English rendering.
    pub descriptions: BTreeMap<String, String>,
    /// Generating formula given by the file, if any (benchmark metadata, unparsed).
    pub expected: Option<String>,
    /// Depth given by the file, if any (benchmark metadata).
    pub depth: Option<usize>,
    /// Number of `::k` lasso suffixes dropped (only with [`LassoPolicy::Truncate`]).
    pub lassos_dropped: usize,
}

/// What to do with a `::k` lasso suffix in a `.trace` file (it marks an infinite
/// trace `u v^ω`, which finite-trace semantics cannot represent).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum LassoPolicy {
    /// Refuse the file with an error naming the line and column (default).
    #[default]
    Reject,
    /// Drop the suffix and read the listed steps as a finite trace.
    Truncate,
}

/// An input error, with position.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputError {
    /// Error at a line and column of the input (both 1-based).
    #[error("line {line}, column {column}: {message}")]
    At {
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What is wrong.
        message: String,
    },
    /// Error about the sample as a whole or a JSON path.
    #[error("{0}")]
    Invalid(String),
}

fn at(line: usize, column: usize, message: impl Into<String>) -> InputError {
    InputError::At {
        line,
        column,
        message: message.into(),
    }
}

/// Default variable names: `x0, x1, …` (as in the benchmarks' generating formulas).
pub fn default_names(n: usize) -> Vec<String> {
    (0..n).map(|i| format!("x{i}")).collect()
}

/// Letters accepted as aliases of `x0, x1, …` when a file gives no alphabet (the
/// benchmark tools' default alphabet `p, q, r, …`).
pub const DEFAULT_LETTERS: [&str; 8] = ["p", "q", "r", "s", "t", "u", "v", "w"];

fn valid_name(s: &str) -> bool {
    let mut cs = s.chars();
    matches!(cs.next(), Some(c) if c.is_alphabetic() || c == '_')
        && cs.all(|c| c.is_alphanumeric() || c == '_')
        && !RESERVED.contains(&s)
}

impl Sample {
    /// Index of a variable by name; without an explicit alphabet, `p, q, r, …`
    /// also name `x0, x1, x2, …`.
    pub fn var_index(&self, name: &str) -> Option<usize> {
        if let Some(i) = self.vars.iter().position(|v| v.name == name) {
            return Some(i);
        }
        if !self.explicit_names
            && let Some(i) = DEFAULT_LETTERS.iter().position(|l| *l == name)
            && i < self.vars.len()
        {
            return Some(i);
        }
        None
    }

    /// Number of variables.
    pub fn width(&self) -> usize {
        self.vars.len()
    }

    /// All traces, positives first.
    pub fn all_traces(&self) -> Vec<&Trace> {
        self.positives.iter().chain(self.negatives.iter()).collect()
    }

    /// Builds a Boolean sample (tests, generators) with default names.
    pub fn boolean(width: usize, positives: Vec<Trace>, negatives: Vec<Trace>) -> Self {
        Sample {
            vars: default_names(width)
                .into_iter()
                .map(|name| Variable {
                    name,
                    kind: VarKind::Boolean,
                })
                .collect(),
            positives,
            negatives,
            ..Default::default()
        }
    }

    /// Checks the sample is non-empty and every trace has the declared width.
    pub fn validate(&self) -> Result<(), InputError> {
        if self.positives.is_empty() && self.negatives.is_empty() {
            return Err(InputError::Invalid("empty sample: no traces".into()));
        }
        for (label, set) in [("positive", &self.positives), ("negative", &self.negatives)] {
            for (i, t) in set.iter().enumerate() {
                if t.is_empty() {
                    return Err(InputError::Invalid(format!(
                        "{label} trace {i} has no positions"
                    )));
                }
                for (j, s) in t.steps.iter().enumerate() {
                    if s.len() != self.width() {
                        return Err(InputError::Invalid(format!(
                            "{label} trace {i} position {j} has {} values, expected {}",
                            s.len(),
                            self.width()
                        )));
                    }
                }
            }
        }
        Ok(())
    }

    /// Reads a file, choosing the JSON reader when the content starts with `{`.
    pub fn from_path(path: &std::path::Path, lasso: LassoPolicy) -> anyhow::Result<Sample> {
        use anyhow::Context;
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let s = if text.trim_start().starts_with('{') {
            Sample::from_json(&text)
        } else {
            Sample::from_trace_format(&text, lasso)
        };
        s.with_context(|| format!("in {}", path.display()))
    }

    /// Parses the benchmark `.trace` format: positives, `---`, negatives, then
    /// optionally `---` operators (comma-separated; `prop` is accepted and
    /// ignored), `---` alphabet (comma-separated names, or a single number: the
    /// generating formula's depth, as in Flie's files), `---` the generating
    /// formula. A trace is `;`-separated steps of `,`-separated 0/1 values.
    pub fn from_trace_format(text: &str, lasso: LassoPolicy) -> Result<Sample, InputError> {
        let mut sections: Vec<Vec<(usize, &str)>> = vec![Vec::new()];
        for (ln, raw) in text.lines().enumerate() {
            let line = raw.trim_end_matches('\r');
            if line.trim() == "---" {
                sections.push(Vec::new());
                continue;
            }
            if line.trim().is_empty() {
                continue;
            }
            if let Some(last) = sections.last_mut() {
                last.push((ln + 1, line));
            }
        }
        if sections.len() < 2 {
            return Err(InputError::Invalid(
                "not a .trace file: expected positive traces, a line '---', then negative traces"
                    .into(),
            ));
        }
        let mut width: Option<(usize, usize)> = None; // (width, line where first seen)
        let mut lassos = 0;
        let mut read_set = |lines: &[(usize, &str)]| -> Result<Vec<Trace>, InputError> {
            let mut out = Vec::new();
            for &(ln, line) in lines {
                let (body, dropped) = split_lasso(line, ln, lasso)?;
                lassos += dropped as usize;
                let t = parse_trace_line(body, ln, &mut width)?;
                out.push(t);
            }
            Ok(out)
        };
        let positives = read_set(&sections[0])?;
        let negatives = read_set(&sections[1])?;
        let Some((w, _)) = width else {
            return Err(InputError::Invalid("empty sample: no traces".into()));
        };
        let mut sample = Sample::boolean(w, positives, negatives);
        sample.lassos_dropped = lassos;
        if let Some(ops) = sections.get(2)
            && !ops.is_empty()
        {
            sample.operators = Some(parse_operator_lines(ops)?);
        }
        if let Some(alpha) = sections.get(3) {
            let joined: Vec<(usize, &str)> = alpha.clone();
            if let [(ln, line)] = joined.as_slice() {
                let t = line.trim();
                if let Ok(d) = t.parse::<usize>() {
                    sample.depth = Some(d);
                } else {
                    let names = parse_alphabet(line, *ln)?;
                    if names.len() != w {
                        return Err(at(
                            *ln,
                            1,
                            format!(
                                "alphabet has {} names but traces have {w} values per step",
                                names.len()
                            ),
                        ));
                    }
                    for (v, n) in sample.vars.iter_mut().zip(names) {
                        v.name = n;
                    }
                    sample.explicit_names = true;
                }
            } else if let Some((ln, _)) = joined.get(1) {
                return Err(at(*ln, 1, "the alphabet section must be a single line"));
            }
        }
        if let Some(f) = sections.get(4)
            && let Some((_, line)) = f.first()
        {
            sample.expected = Some(line.trim().to_string());
        }
        if let Some(extra) = sections.get(5)
            && let Some((ln, _)) = extra.first()
        {
            return Err(at(
                *ln,
                1,
                "unexpected extra section after the formula section",
            ));
        }
        Ok(sample)
    }

    /// Parses the JSON format:
    ///
    /// ```json
    /// {"positive_traces": [{"x0": [0,1,1], "speed": [0.2, 0.5, 0.9]}, …],
    ///  "negative_traces": [ … ],
    ///  "traces": [ … ],                       // unlabelled (unsupervised mode)
    ///  "descriptions": {"x0": "a change in yaw"},
    ///  "operators": ["G", "F", "!", "&"]}
    /// ```
    ///
    /// A trace is an object mapping each variable to its values over time (all
    /// the same length; numbers or booleans), or an array of steps (arrays of
    /// values) with the names in `"alphabet"` (default `x0, x1, …`). A variable
    /// whose values are all 0/1 (or booleans) is Boolean, otherwise numeric.
    /// `"traces"` are appended to the positives (unsupervised and one-class modes
    /// use all traces).
    pub fn from_json(text: &str) -> Result<Sample, InputError> {
        let v: serde_json::Value = serde_json::from_str(text)
            .map_err(|e| at(e.line(), e.column(), format!("invalid JSON: {e}")))?;
        let obj = v
            .as_object()
            .ok_or_else(|| InputError::Invalid("JSON input must be an object".into()))?;
        const KNOWN: [&str; 7] = [
            "positive_traces",
            "negative_traces",
            "traces",
            "descriptions",
            "operators",
            "alphabet",
            "formula",
        ];
        for k in obj.keys() {
            if !KNOWN.contains(&k.as_str()) {
                return Err(InputError::Invalid(format!(
                    "unknown field '{k}' (expected one of {})",
                    KNOWN.join(", ")
                )));
            }
        }
        let alphabet: Option<Vec<String>> = match obj.get("alphabet") {
            None => None,
            Some(a) => Some(
                a.as_array()
                    .ok_or_else(|| InputError::Invalid("alphabet: must be a list of names".into()))?
                    .iter()
                    .enumerate()
                    .map(|(i, n)| {
                        n.as_str().map(str::to_string).ok_or_else(|| {
                            InputError::Invalid(format!("alphabet[{i}]: must be a string"))
                        })
                    })
                    .collect::<Result<_, _>>()?,
            ),
        };
        let mut names: Option<Vec<String>> = alphabet.clone();
        let mut raw: [Vec<Vec<Vec<f64>>>; 2] = [Vec::new(), Vec::new()];
        for (slot, key) in [
            (0usize, "positive_traces"),
            (1, "negative_traces"),
            (0, "traces"),
        ] {
            let Some(list) = obj.get(key) else { continue };
            let list = list
                .as_array()
                .ok_or_else(|| InputError::Invalid(format!("{key}: must be a list of traces")))?;
            for (i, t) in list.iter().enumerate() {
                let path = format!("{key}[{i}]");
                let steps = json_trace(t, &path, &mut names)?;
                raw[slot].push(steps);
            }
        }
        let names = names.ok_or_else(|| InputError::Invalid("empty sample: no traces".into()))?;
        for n in &names {
            if !valid_name(n) {
                return Err(InputError::Invalid(format!(
                    "variable name '{n}' is not an identifier (letters, digits, '_') or is reserved (X, F, G, U, true, false)"
                )));
            }
        }
        let width = names.len();
        let [pos, neg] = raw;
        let mut boolean = vec![true; width];
        for steps in pos.iter().chain(neg.iter()) {
            for s in steps {
                for (v, &x) in s.iter().enumerate() {
                    if x != 0.0 && x != 1.0 {
                        boolean[v] = false;
                    }
                }
            }
        }
        let mut sample = Sample {
            vars: names
                .into_iter()
                .zip(boolean)
                .map(|(name, b)| Variable {
                    name,
                    kind: if b {
                        VarKind::Boolean
                    } else {
                        VarKind::Numeric
                    },
                })
                .collect(),
            explicit_names: true,
            positives: pos.into_iter().map(|steps| Trace { steps }).collect(),
            negatives: neg.into_iter().map(|steps| Trace { steps }).collect(),
            ..Default::default()
        };
        if alphabet.is_none()
            && sample
                .vars
                .iter()
                .map(|v| v.name.clone())
                .eq(default_names(width))
        {
            sample.explicit_names = false;
        }
        if let Some(d) = obj.get("descriptions") {
            let d = d.as_object().ok_or_else(|| {
                InputError::Invalid("descriptions: must be an object name -> text".into())
            })?;
            for (k, v) in d {
                let text = v.as_str().ok_or_else(|| {
                    InputError::Invalid(format!("descriptions.{k}: must be a string"))
                })?;
                if sample.var_index(k).is_none() {
                    return Err(InputError::Invalid(format!(
                        "descriptions.{k}: no such variable"
                    )));
                }
                sample.descriptions.insert(k.clone(), text.to_string());
            }
        }
        if let Some(ops) = obj.get("operators") {
            let ops = ops.as_array().ok_or_else(|| {
                InputError::Invalid("operators: must be a list of operator names".into())
            })?;
            let mut set = Vec::new();
            for (i, o) in ops.iter().enumerate() {
                let s = o.as_str().ok_or_else(|| {
                    InputError::Invalid(format!("operators[{i}]: must be a string"))
                })?;
                if s == "prop" {
                    continue;
                }
                let op = Op::from_token(s).ok_or_else(|| {
                    InputError::Invalid(format!(
                        "operators[{i}]: unknown operator '{s}' (known: !, &, |, ->, X, F, G, U)"
                    ))
                })?;
                if !set.contains(&op) {
                    set.push(op);
                }
            }
            sample.operators = Some(OpSet(set));
        }
        if let Some(f) = obj.get("formula").and_then(|f| f.as_str()) {
            sample.expected = Some(f.to_string());
        }
        sample.validate()?;
        Ok(sample)
    }
}

fn json_value(x: &serde_json::Value, path: &str) -> Result<f64, InputError> {
    match x {
        serde_json::Value::Bool(b) => Ok(if *b { 1.0 } else { 0.0 }),
        serde_json::Value::Number(n) => n
            .as_f64()
            .filter(|v| v.is_finite())
            .ok_or_else(|| InputError::Invalid(format!("{path}: not a finite number"))),
        other => Err(InputError::Invalid(format!(
            "{path}: expected a number or boolean, found {other}"
        ))),
    }
}

/// One JSON trace → steps × variables, checking names/width against earlier traces.
fn json_trace(
    t: &serde_json::Value,
    path: &str,
    names: &mut Option<Vec<String>>,
) -> Result<Vec<Vec<f64>>, InputError> {
    match t {
        serde_json::Value::Object(m) => {
            let mut keys: Vec<String> = m.keys().cloned().collect();
            keys.sort();
            match names {
                None => *names = Some(keys.clone()),
                Some(n) => {
                    let mut a = n.clone();
                    a.sort();
                    if a != keys {
                        return Err(InputError::Invalid(format!(
                            "{path}: mixed width: variables [{}] differ from the first trace's [{}]",
                            keys.join(", "),
                            a.join(", ")
                        )));
                    }
                }
            }
            let order = names.clone().unwrap_or_default();
            let mut series: Vec<Vec<f64>> = Vec::new();
            for name in &order {
                let vals = m.get(name).and_then(|x| x.as_array()).ok_or_else(|| {
                    InputError::Invalid(format!("{path}.{name}: must be a list of values"))
                })?;
                let vals = vals
                    .iter()
                    .enumerate()
                    .map(|(i, x)| json_value(x, &format!("{path}.{name}[{i}]")))
                    .collect::<Result<Vec<_>, _>>()?;
                series.push(vals);
            }
            let len = series.first().map(|s| s.len()).unwrap_or(0);
            if len == 0 {
                return Err(InputError::Invalid(format!(
                    "{path}: a trace needs at least one position"
                )));
            }
            for (name, s) in order.iter().zip(&series) {
                if s.len() != len {
                    return Err(InputError::Invalid(format!(
                        "{path}.{name}: has {} values but '{}' has {len}",
                        s.len(),
                        order[0]
                    )));
                }
            }
            Ok((0..len)
                .map(|i| series.iter().map(|s| s[i]).collect())
                .collect())
        }
        serde_json::Value::Array(steps) => {
            if steps.is_empty() {
                return Err(InputError::Invalid(format!(
                    "{path}: a trace needs at least one position"
                )));
            }
            let mut out = Vec::with_capacity(steps.len());
            for (i, s) in steps.iter().enumerate() {
                let s = s.as_array().ok_or_else(|| {
                    InputError::Invalid(format!("{path}[{i}]: a step must be a list of values"))
                })?;
                let vals = s
                    .iter()
                    .enumerate()
                    .map(|(j, x)| json_value(x, &format!("{path}[{i}][{j}]")))
                    .collect::<Result<Vec<_>, _>>()?;
                match names {
                    None => *names = Some(default_names(vals.len())),
                    Some(n) if n.len() != vals.len() => {
                        return Err(InputError::Invalid(format!(
                            "{path}[{i}]: mixed width: {} values, expected {}",
                            vals.len(),
                            n.len()
                        )));
                    }
                    _ => {}
                }
                out.push(vals);
            }
            Ok(out)
        }
        _ => Err(InputError::Invalid(format!(
            "{path}: a trace must be an object {{\"name\": [values…]}} or a list of steps"
        ))),
    }
}

fn split_lasso(line: &str, ln: usize, policy: LassoPolicy) -> Result<(&str, bool), InputError> {
    match line.find("::") {
        None => Ok((line, false)),
        Some(idx) => match policy {
            LassoPolicy::Reject => Err(at(
                ln,
                line[..idx].chars().count() + 1,
                format!(
                    "lasso suffix '{}' marks an infinite trace; LTLf learning reads finite traces only \
                     (use --lasso truncate to read the listed steps as a finite trace)",
                    line[idx..].trim()
                ),
            )),
            LassoPolicy::Truncate => {
                let k = line[idx + 2..].trim();
                if k.parse::<usize>().is_err() {
                    return Err(at(
                        ln,
                        line[..idx].chars().count() + 3,
                        format!("bad lasso index '{k}'"),
                    ));
                }
                Ok((&line[..idx], true))
            }
        },
    }
}

fn parse_trace_line(
    line: &str,
    ln: usize,
    width: &mut Option<(usize, usize)>,
) -> Result<Trace, InputError> {
    let mut steps = Vec::new();
    let mut col = 1usize;
    for step in line.split(';') {
        let mut vals = Vec::new();
        let step_col = col;
        for v in step.split(',') {
            let lead = v.len() - v.trim_start().len();
            let t = v.trim();
            let c = col + lead;
            match t {
                "0" => vals.push(0.0),
                "1" => vals.push(1.0),
                "" => return Err(at(ln, c, "missing value (expected 0 or 1)")),
                other => return Err(at(ln, c, format!("'{other}' is not a 0/1 value"))),
            }
            col += v.chars().count() + 1;
        }
        match width {
            None => *width = Some((vals.len(), ln)),
            Some((w, wl)) if *w != vals.len() => {
                return Err(at(
                    ln,
                    step_col,
                    format!(
                        "mixed width: this step has {} values but line {wl} has {w}",
                        vals.len()
                    ),
                ));
            }
            _ => {}
        }
        steps.push(vals);
    }
    Ok(Trace { steps })
}

fn parse_operator_lines(lines: &[(usize, &str)]) -> Result<OpSet, InputError> {
    let mut set = Vec::new();
    for &(ln, line) in lines {
        let mut col = 1;
        for tok in line.split(',') {
            let lead = tok.len() - tok.trim_start().len();
            let t = tok.trim();
            if !t.is_empty() && t != "prop" && t != "true" && t != "false" {
                let op = Op::from_token(t).ok_or_else(|| {
                    at(
                        ln,
                        col + lead,
                        format!("unknown operator '{t}' (known: !, &, |, ->, X, F, G, U, prop)"),
                    )
                })?;
                if !set.contains(&op) {
                    set.push(op);
                }
            }
            col += tok.chars().count() + 1;
        }
    }
    Ok(OpSet(set))
}

fn parse_alphabet(line: &str, ln: usize) -> Result<Vec<String>, InputError> {
    let mut out: Vec<String> = Vec::new();
    let mut col = 1;
    for tok in line.split(',') {
        let lead = tok.len() - tok.trim_start().len();
        let t = tok.trim();
        if !valid_name(t) {
            return Err(at(
                ln,
                col + lead,
                format!("'{t}' is not a valid variable name (identifier, not X/F/G/U/true/false)"),
            ));
        }
        if out.iter().any(|n| n == t) {
            return Err(at(ln, col + lead, format!("duplicate variable name '{t}'")));
        }
        out.push(t.to_string());
        col += tok.chars().count() + 1;
    }
    Ok(out)
}
