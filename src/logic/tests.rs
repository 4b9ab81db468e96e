//! Tests of the logic module: semantics, parser, input formats, learners.

use std::collections::BTreeMap;
use std::time::Duration;

use proptest::prelude::*;
use rand::{Rng, SeedableRng, rngs::StdRng};

use super::eval::{self, Layout};
use super::*;

fn tr(rows: &[&[u8]]) -> Trace {
    Trace {
        steps: rows
            .iter()
            .map(|r| r.iter().map(|&b| b as f64).collect())
            .collect(),
    }
}

fn p(s: &str) -> Formula {
    match parse_formula_auto(s) {
        Ok(f) => f,
        Err(e) => panic!("parse {s}: {e}"),
    }
}

/// Truth value at position 0 via the bit-parallel evaluator.
fn holds(f: &str, t: &Trace) -> bool {
    let s = Sample::boolean(t.steps[0].len(), vec![t.clone()], vec![]);
    check(&s, &p(f)).expect("eval")[0]
}

// ---------- semantics (hand-checked end-of-trace behaviour) ----------

#[test]
fn next_is_strong_at_the_last_position() {
    let one = tr(&[&[1]]);
    assert!(!holds("X x0", &one), "X at the last position is false");
    assert!(
        !holds("X true", &one),
        "even X true is false at the last position"
    );
    assert!(holds("!X true", &one));
    let two = tr(&[&[0], &[1]]);
    assert!(holds("X x0", &two));
    assert!(!holds("X X x0", &two));
    assert!(!holds("X X true", &two));
}

#[test]
fn until_is_strong_and_finally_globally_include_now() {
    // x0 holds throughout but x1 never: strong until is false.
    let t = tr(&[&[1, 0], &[1, 0], &[1, 0]]);
    assert!(!holds("x0 U x1", &t));
    assert!(holds("G x0", &t));
    assert!(holds("F x0", &t));
    assert!(!holds("F x1", &t));
    // x1 at the last position, x0 before it.
    let t = tr(&[&[1, 0], &[1, 0], &[0, 1]]);
    assert!(holds("x0 U x1", &t));
    assert!(holds("F x1", &t));
    assert!(!holds("G x0", &t));
    // x1 now: until holds regardless of x0; F includes the current position.
    let t = tr(&[&[0, 1]]);
    assert!(holds("x0 U x1", &t));
    assert!(holds("F x1", &t));
    assert!(holds("G x1", &t));
    // x0 gap before x1: false.
    let t = tr(&[&[1, 0], &[0, 0], &[0, 1]]);
    assert!(!holds("x0 U x1", &t));
    // G F p on finite traces: p at the last position.
    assert!(holds("G F x1", &tr(&[&[0, 0], &[0, 1]])));
    assert!(!holds("G F x1", &tr(&[&[0, 1], &[0, 0]])));
}

#[test]
fn multiword_traces_carry_across_words() {
    // 130 positions: x1 only at position 129, x0 everywhere before.
    let mut rows: Vec<Vec<u8>> = (0..130).map(|_| vec![1, 0]).collect();
    rows[129] = vec![0, 1];
    let t = Trace {
        steps: rows
            .iter()
            .map(|r| r.iter().map(|&b| b as f64).collect())
            .collect(),
    };
    assert!(holds("x0 U x1", &t));
    assert!(holds("F x1", &t));
    assert!(!holds("G x0", &t));
    assert!(holds("G(x0 | x1)", &t));
    assert!(holds("X(x0 U x1)", &t));
    // Break x0 at position 64 (second word): until fails, F still holds.
    let mut t2 = t.clone();
    t2.steps[64][0] = 0.0;
    assert!(!holds("x0 U x1", &t2));
    assert!(holds("F x1", &t2));
}

fn arb_formula(props: usize, depth: u32) -> impl Strategy<Value = Formula> {
    let leaf = prop_oneof![
        (0..props).prop_map(|i| Formula::atom(format!("x{i}"))),
        Just(Formula::True),
    ];
    leaf.prop_recursive(depth, 32, 2, |inner| {
        prop_oneof![
            inner.clone().prop_map(Formula::not),
            inner.clone().prop_map(Formula::next),
            inner.clone().prop_map(Formula::finally),
            inner.clone().prop_map(Formula::globally),
            (inner.clone(), inner.clone()).prop_map(|(a, b)| Formula::and(a, b)),
            (inner.clone(), inner.clone()).prop_map(|(a, b)| Formula::or(a, b)),
            (inner.clone(), inner.clone()).prop_map(|(a, b)| Formula::implies(a, b)),
            (inner.clone(), inner).prop_map(|(a, b)| Formula::until(a, b)),
        ]
    })
}

fn random_traces(rng: &mut StdRng, n: usize, props: usize, lo: usize, hi: usize) -> Vec<Trace> {
    (0..n)
        .map(|_| {
            let len = rng.random_range(lo..=hi);
            let q: f64 = rng.random_range(0.15..0.85);
            let rows: Vec<Vec<bool>> = (0..len)
                .map(|_| (0..props).map(|_| rng.random::<f64>() < q).collect())
                .collect();
            Trace::from_bools(&rows)
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, max_global_rejects: 8192, .. ProptestConfig::default() })]

    /// The bit-parallel kernels agree with the textbook semantics, for traces of
    /// one and several words.
    #[test]
    fn bit_parallel_matches_naive(f in arb_formula(3, 4), seed in 0u64..1000) {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut traces = random_traces(&mut rng, 12, 3, 1, 10);
        traces.extend(random_traces(&mut rng, 4, 3, 60, 140));
        let s = Sample::boolean(3, traces.clone(), vec![]);
        let got = check(&s, &f).expect("eval");
        let resolve = |n: &str| s.var_index(n);
        for (t, g) in traces.iter().zip(got) {
            {
                let i = 0usize;
                prop_assert_eq!(g, eval::holds_at_naive(&f, t, i, &resolve), "{} on {:?}", f, t.steps.len());
            }
        }
    }

    /// Printing then parsing returns the same formula, in both syntaxes.
    #[test]
    fn print_parse_round_trip(f in arb_formula(4, 5)) {
        let infix = f.to_infix();
        prop_assert_eq!(parse_formula(&infix, Syntax::Infix).ok(), Some(f.clone()), "infix {}", infix);
        let prefix = f.to_prefix();
        prop_assert_eq!(parse_formula(&prefix, Syntax::Prefix).ok(), Some(f.clone()), "prefix {}", prefix);
        prop_assert_eq!(parse_formula_auto(&prefix).ok(), Some(f.clone()), "auto {}", prefix);
    }

    /// Random formula → random traces labelled by it → the learned formula
    /// separates them and is no larger.
    #[test]
    fn learner_separates_and_is_no_larger(f in arb_formula(3, 3), seed in 0u64..10_000) {
        prop_assume!(f.size() <= 6);
        let mut rng = StdRng::seed_from_u64(seed);
        let traces = random_traces(&mut rng, 30, 3, 1, 8);
        let s0 = Sample::boolean(3, traces.clone(), vec![]);
        let labels = check(&s0, &f).expect("eval");
        let (pos, neg): (Vec<_>, Vec<_>) = traces.into_iter().zip(labels).partition(|(_, l)| *l);
        prop_assume!(!pos.is_empty() && !neg.is_empty());
        let s = Sample::boolean(3, pos.into_iter().map(|x| x.0).collect(), neg.into_iter().map(|x| x.0).collect());
        let cfg = LearnConfig { max_size: f.size(), timeout: Duration::from_secs(20), ..LearnConfig::default() };
        let l = learn_binary(&s, &cfg).expect("learn");
        prop_assert_eq!(l.errors, 0, "{} learned {} for generator {}", l.formula, l.errors, f);
        prop_assert!(l.size <= f.size(), "{} (size {}) larger than {} (size {})", l.formula, l.size, f, f.size());
        prop_assert!(l.optimal);
        // Independent check of the claim with the evaluator.
        let vals = check(&s, &l.formula).expect("eval");
        prop_assert!(vals.iter().enumerate().all(|(i, v)| *v == (i < s.positives.len())));
    }
}

#[test]
fn size_counts_syntax_tree_nodes() {
    assert_eq!(p("x0").size(), 1);
    assert_eq!(p("G(x8 -> F x9)").size(), 5);
    assert_eq!(p("(!x1 U x0) | G !x1").size(), 8);
    assert_eq!(p("G(x > 0.5)").size(), 2);
}

#[test]
fn prefix_benchmark_syntax_parses_like_infix() {
    assert_eq!(
        parse_formula("G(->(x8,F(x9)))", Syntax::Prefix).ok(),
        Some(p("G(x8 -> F x9)"))
    );
    assert_eq!(p("->(F(x1),U(!(x0),x1))"), p("F x1 -> (!x0 U x1)"));
    assert_eq!(
        p("|(G(!(p)),F(&(p,F(q))))").to_prefix(),
        "|(G(!(p)),F(&(p,F(q))))"
    );
    assert_eq!(p("&(a,b,c)"), p("a & b & c"));
    assert_eq!(p("G(x8 -> F x9)").to_infix(), "G(x8 -> F x9)");
    assert_eq!(p("G(x8 -> F x9)").to_prefix(), "G(->(x8,F(x9)))");
    // Predicates.
    let f = p("G(speed > 0.25 -> F(alt < -1.5))");
    assert_eq!(
        parse_formula(&f.to_prefix(), Syntax::Prefix).ok(),
        Some(f.clone())
    );
    assert_eq!(parse_formula(&f.to_infix(), Syntax::Infix).ok(), Some(f));
}

#[test]
fn formula_errors_name_the_column() {
    let e = parse_formula_auto("G(x0 -> Y(x1))").expect_err("unknown op");
    assert!(e.message.contains("unknown operator 'Y'"), "{e}");
    assert_eq!(e.column, 9);
    let e = parse_formula("G(x0 &)", Syntax::Infix).expect_err("dangling");
    assert_eq!(e.column, 7, "{e}");
    assert!(parse_formula("", Syntax::Infix).is_err());
    assert!(parse_formula("x0 x1", Syntax::Infix).is_err());
    let e = parse_formula("->(x0)", Syntax::Prefix).expect_err("arity");
    assert!(e.message.contains("takes 2"), "{e}");
    assert!(
        parse_formula_auto("x0 $ x1")
            .expect_err("char")
            .message
            .contains("'$'")
    );
}

// ---------- input formats ----------

#[test]
fn trace_format_reads_sections_and_names() {
    let s = Sample::from_trace_format(
        "1,0;0,1\n0,1\n---\n0,0;1,1\n---\nG,F,!,U,&,|,->,X,prop\n---\np,q\n",
        LassoPolicy::Reject,
    )
    .expect("parse");
    assert_eq!(s.positives.len(), 2);
    assert_eq!(s.negatives.len(), 1);
    assert_eq!(
        s.vars.iter().map(|v| v.name.as_str()).collect::<Vec<_>>(),
        ["p", "q"]
    );
    assert_eq!(s.operators.as_ref().map(|o| o.0.len()), Some(8));
    // Flie-style: depth number and generating formula.
    let s = Sample::from_trace_format(
        "1,1;0,1\n---\n0,0\n---\n|, !, &\n---\n1\n---\nG(x1)\n",
        LassoPolicy::Reject,
    )
    .expect("parse");
    assert_eq!(s.depth, Some(1));
    assert_eq!(s.expected.as_deref(), Some("G(x1)"));
    assert_eq!(s.var_index("x1"), Some(1));
    assert_eq!(s.var_index("q"), Some(1), "default alphabet alias");
}

/// Traces of `f` on `s` that it misclassifies (true on a negative or false on a positive).
fn misclassified(s: &Sample, f: &str) -> usize {
    recount_errors(s, &p(f))
}

#[test]
fn shared_sample_files_parse() {
    // (file, positives, negatives, trace lengths, the file's formula and how many
    // traces it misclassifies). The Gaglione file is a noisy benchmark: its
    // generating formula `G(!(x0))` is false on its 7th positive (`1,0;…`).
    type Case = (
        &'static str,
        usize,
        usize,
        std::ops::RangeInclusive<usize>,
        Option<(&'static str, usize)>,
    );
    let finite: &[Case] = &[
        ("flie_GX1.trace", 3, 2, 1..=3, Some(("G(x1)", 0))),
        (
            "gaglione_misclass5_ab0000.trace",
            11,
            9,
            5..=5,
            Some(("G(!(x0))", 1)),
        ),
        ("scarlet_Ab0.trace", 10, 10, 5..=5, None),
        ("scarlet_example.trace", 3, 3, 5..=5, None),
    ];
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/ltl");
    let mut seen = Vec::new();
    for e in std::fs::read_dir(&dir).expect("tests/data/ltl") {
        let path = e.expect("entry").path();
        let name = path
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_string();
        let r = Sample::from_path(&path, LassoPolicy::Reject);
        if name.contains("lasso") {
            let e = r.expect_err("a lasso file must be rejected by default");
            assert!(
                format!("{e:#}").contains("lasso suffix '::3'"),
                "{name}: {e:#}"
            );
            let s = Sample::from_path(&path, LassoPolicy::Truncate)
                .unwrap_or_else(|e| panic!("{name} truncated: {e:#}"));
            // Every line had a `::k` suffix: 10 positives and 6 negatives, each read
            // as its 5 listed steps over 3 variables.
            assert_eq!((s.positives.len(), s.negatives.len()), (10, 6), "{name}");
            assert_eq!(s.lassos_dropped, 16, "{name}");
            for t in s.all_traces() {
                assert_eq!(t.steps.len(), 5, "{name}");
                assert!(t.steps.iter().all(|st| st.len() == 3), "{name}");
            }
            assert_eq!(s.depth, Some(3));
            // The first positive `1,1,1;0,1,1;1,1,0;1,1,0;0,0,1` as read.
            assert_eq!(s.positives[0].steps[0], vec![1.0, 1.0, 1.0]);
            assert_eq!(s.positives[0].steps[4], vec![0.0, 0.0, 1.0]);
            // Its formula, stated for the infinite traces, still separates the finite
            // prefixes (checked by hand with finite-trace semantics).
            assert_eq!(s.expected.as_deref(), Some("->(F(x1),U(!(x0),x1))"));
            assert_eq!(misclassified(&s, "->(F(x1),U(!(x0),x1))"), 0, "{name}");
        } else {
            let s = r.unwrap_or_else(|e| panic!("{name}: {e:#}"));
            let Some((_, np, nn, lens, expected)) = finite.iter().find(|c| c.0 == name) else {
                panic!("{name}: not listed in this test");
            };
            assert_eq!((s.positives.len(), s.negatives.len()), (*np, *nn), "{name}");
            assert_eq!(s.lassos_dropped, 0, "{name}");
            for t in s.all_traces() {
                assert!(
                    lens.contains(&t.steps.len()),
                    "{name}: length {}",
                    t.steps.len()
                );
            }
            assert_eq!(s.expected.as_deref(), expected.map(|e| e.0), "{name}");
            if let Some((f, wrong)) = expected {
                assert_eq!(misclassified(&s, f), *wrong, "{name}: {f}");
            }
        }
        seen.push(name);
    }
    seen.sort();
    assert_eq!(
        seen,
        [
            "flie_0007_lasso.trace",
            "flie_GX1.trace",
            "gaglione_misclass5_ab0000.trace",
            "scarlet_Ab0.trace",
            "scarlet_example.trace"
        ]
    );
}

fn trace_err(text: &str) -> String {
    match Sample::from_trace_format(text, LassoPolicy::Reject) {
        Ok(_) => panic!("accepted bad input {text:?}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn bad_trace_input_is_a_clear_error() {
    assert_eq!(
        trace_err("1,0;0,1\n---\n0,1;1\n"),
        "line 3, column 5: mixed width: this step has 1 values but line 1 has 2"
    );
    assert!(
        trace_err("1,0;0,2\n---\n0,1\n").starts_with("line 1, column 7: '2' is not a 0/1 value")
    );
    assert!(
        trace_err("1,0;0,1::1\n---\n0,1\n").starts_with("line 1, column 8: lasso suffix '::1'")
    );
    assert!(
        trace_err("1,0\n---\n0,1\n---\nG,W,F\n")
            .starts_with("line 5, column 3: unknown operator 'W'")
    );
    assert!(trace_err("---\n---\n").contains("empty sample"));
    assert!(trace_err("").contains("not a .trace file"));
    assert!(
        trace_err("1,0\n---\n0,1\n---\nG\n---\np,X\n").contains("'X' is not a valid variable name")
    );
    assert!(trace_err("1,0\n---\n0,1\n---\nG\n---\np,q,r\n").contains("alphabet has 3 names"));
    assert!(trace_err("1,,0\n---\n0,1\n").starts_with("line 1, column 3: missing value"));
}

#[test]
fn json_format_and_its_errors() {
    let s = Sample::from_json(
        r#"{"positive_traces": [{"yaw_change": [0,1,1], "roll_change": [0,1,1]}],
            "negative_traces": [{"yaw_change": [1,0], "roll_change": [0,0]}],
            "descriptions": {"yaw_change": "a change in yaw"}}"#,
    )
    .expect("json");
    assert_eq!(s.vars.len(), 2);
    assert_eq!(s.positives[0].len(), 3);
    assert!(s.vars.iter().all(|v| v.kind == VarKind::Boolean));
    // Numeric signals.
    let s = Sample::from_json(r#"{"positive_traces": [{"speed": [0.5, 2.5]}], "negative_traces": [[[0.1]]], "alphabet": ["speed"]}"#)
        .expect("json numeric");
    assert_eq!(s.vars[0].kind, VarKind::Numeric);
    let err = |t: &str| Sample::from_json(t).expect_err("bad json").to_string();
    assert!(
        err("{\"positive_traces\": [\n  {\"a\": [0,1,]}]}").starts_with("line 2, column"),
        "{}",
        err("{\"positive_traces\": [\n  {\"a\": [0,1,]}]}")
    );
    assert!(err(r#"{"positive_traces": []}"#).contains("empty sample"));
    assert!(
        err(r#"{"positive_traces": [{"a":[0,1]}, {"a":[0], "b":[1]}]}"#).contains("mixed width")
    );
    assert!(err(r#"{"positive_traces": [[[0,1]], [[0]]]}"#).contains("mixed width"));
    assert!(err(r#"{"positive_traces": [{"a":[0,1], "b":[1]}]}"#).contains("has 1 values"));
    assert!(
        err(r#"{"positive_traces": [{"a":[0,1]}], "operators": ["G","W"]}"#)
            .contains("unknown operator 'W'")
    );
    assert!(err(r#"{"positive_traces": [{"a":["x"]}]}"#).contains("positive_traces[0].a[0]"));
    assert!(err(r#"{"positive": []}"#).contains("unknown field 'positive'"));
}

#[test]
fn learner_errors_are_clear() {
    let s = Sample::boolean(1, vec![tr(&[&[1]])], vec![]);
    let e = learn_binary(&s, &LearnConfig::default()).expect_err("one-sided");
    assert!(e.to_string().contains("one-class"), "{e}");
    let s = Sample::from_json(
        r#"{"positive_traces": [{"x": [0.5]}], "negative_traces": [{"x": [0.1]}]}"#,
    )
    .expect("json");
    let e = learn_binary(&s, &LearnConfig::default()).expect_err("numeric");
    assert!(e.to_string().contains("--mode signal"), "{e}");
    let s = Sample::boolean(1, vec![tr(&[&[1]])], vec![tr(&[&[0]])]);
    let e = learn_binary(
        &s,
        &LearnConfig {
            max_error: 1.5,
            ..LearnConfig::default()
        },
    )
    .expect_err("param");
    assert!(e.to_string().contains("max-error"), "{e}");
    let bad = check(&s, &p("G y"));
    assert!(matches!(bad, Err(eval::EvalError::UnknownVariable { .. })));
}

// ---------- learners ----------

#[test]
fn pattern_samples_learned_no_larger_than_generator() {
    for pat in Pattern::ALL {
        for props in [2usize, 3] {
            let f = pat.formula(props);
            let s = generate_sample(&f, props, 10, 5, 16, 3 + props as u64).expect("sample");
            let l = learn_binary(
                &s,
                &LearnConfig {
                    timeout: Duration::from_secs(20),
                    ..LearnConfig::default()
                },
            )
            .expect("learn");
            assert_eq!(l.errors, 0, "{}: learned {}", pat.name(), l.formula);
            assert!(
                l.size <= f.size(),
                "{}: {} (size {}) > {}",
                pat.name(),
                l.formula,
                l.size,
                f.size()
            );
        }
    }
}

#[test]
fn max_error_tolerates_label_noise() {
    let f = p("G !x0");
    let mut s = generate_sample(&f, 2, 40, 5, 12, 11).expect("sample");
    // Swap 2 + 2 traces between the classes (5% label noise).
    for _ in 0..2 {
        let a = s.positives.pop().expect("pos");
        let b = s.negatives.pop().expect("neg");
        s.positives.insert(0, b);
        s.negatives.insert(0, a);
    }
    let exact = learn_binary(
        &s,
        &LearnConfig {
            max_size: 6,
            timeout: Duration::from_secs(10),
            ..LearnConfig::default()
        },
    )
    .expect("learn");
    let noisy = learn_binary(
        &s,
        &LearnConfig {
            max_error: 0.06,
            timeout: Duration::from_secs(10),
            ..LearnConfig::default()
        },
    )
    .expect("learn");
    assert!(
        noisy.errors <= 4 && noisy.within_budget,
        "{} errors {}",
        noisy.formula,
        noisy.errors
    );
    assert!(noisy.size <= 3, "{}", noisy.formula);
    assert!(exact.errors > 0 || exact.size > noisy.size);
}

/// Misclassified traces of `f` on `s`, counted with [`check`] (independent of the
/// learner's own bookkeeping).
fn recount_errors(s: &Sample, f: &Formula) -> usize {
    let np = s.positives.len();
    check(s, f)
        .expect("eval")
        .iter()
        .enumerate()
        .filter(|&(i, &v)| v != (i < np))
        .count()
}

#[test]
fn anytime_search_returns_best_so_far() {
    // A tiny time limit on a sample that needs a large formula: the search is cut
    // short and returns the best formula it has seen.
    let f = p("(!x1 U x0) | G !x1");
    let s = generate_sample(&f, 5, 300, 20, 40, 5).expect("sample");
    let n = s.positives.len() + s.negatives.len();
    let learn = |ms: u64| {
        learn_binary(
            &s,
            &LearnConfig {
                timeout: Duration::from_millis(ms),
                ..LearnConfig::default()
            },
        )
        .expect("learn")
    };
    let l = learn(1);
    assert!(
        l.timed_out,
        "1 ms cannot finish: {} ({} errors)",
        l.formula, l.errors
    );
    assert!(!l.optimal, "{}", l.formula);
    // The reported errors and accuracy are those of the returned formula.
    assert_eq!(recount_errors(&s, &l.formula), l.errors, "{}", l.formula);
    assert!((l.accuracy - (1.0 - l.errors as f64 / n as f64)).abs() < 1e-12);
    assert_eq!(l.size, l.formula.size());
    // At least as good as the better of `true` / `false` (the majority class).
    let majority = s.positives.len().max(s.negatives.len()) as f64 / n as f64;
    assert!(
        l.accuracy >= majority,
        "{} accuracy {} below the majority baseline {majority}",
        l.formula,
        l.accuracy
    );
    // A longer budget explores a superset of the same enumeration: never worse.
    let longer = learn(300);
    assert_eq!(recount_errors(&s, &longer.formula), longer.errors);
    assert!(
        longer.errors <= l.errors,
        "300 ms: {} ({} errors) is worse than 1 ms: {} ({} errors)",
        longer.formula,
        longer.errors,
        l.formula,
        l.errors
    );
}

#[test]
fn signal_learner_picks_thresholds_from_data() {
    let mut rng = StdRng::seed_from_u64(4);
    let mk = |rng: &mut StdRng, peak: bool| {
        let n = rng.random_range(5..12);
        let k = rng.random_range(0..n);
        let steps: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                let speed = if peak && i == k {
                    3.0 + rng.random::<f64>()
                } else {
                    rng.random::<f64>() * 2.0
                };
                let flag = if rng.random::<bool>() { 1.0 } else { 0.0 };
                vec![speed, flag]
            })
            .collect();
        Trace { steps }
    };
    let pos: Vec<Trace> = (0..20).map(|_| mk(&mut rng, true)).collect();
    let neg: Vec<Trace> = (0..20).map(|_| mk(&mut rng, false)).collect();
    let mut s = Sample::boolean(2, pos, neg);
    s.vars[0] = Variable {
        name: "speed".into(),
        kind: VarKind::Numeric,
    };
    s.vars[1].name = "flag".into();
    s.explicit_names = true;
    let l = learn_signal(&s, &LearnConfig::default()).expect("learn");
    assert_eq!(l.errors, 0, "{}", l.formula);
    assert_eq!(l.size, 2, "{}", l.formula);
    match &l.formula {
        Formula::Finally(a) => match a.as_ref() {
            Formula::Pred {
                var,
                cmp: Cmp::Gt,
                threshold,
            } => {
                assert_eq!(var, "speed");
                // Max margin: in the middle half of the gap between the negatives'
                // largest value and the positives' smallest peak, and a round number.
                let hi_neg = s
                    .negatives
                    .iter()
                    .flat_map(|t| t.steps.iter().map(|x| x[0]))
                    .fold(f64::MIN, f64::max);
                let lo_peak = s
                    .positives
                    .iter()
                    .map(|t| t.steps.iter().map(|x| x[0]).fold(f64::MIN, f64::max))
                    .fold(f64::MAX, f64::min);
                let q = (lo_peak - hi_neg) / 4.0;
                assert!(
                    *threshold >= hi_neg + q && *threshold <= lo_peak - q,
                    "threshold {threshold}"
                );
                assert_eq!(
                    (threshold * 10.0).round(),
                    threshold * 10.0,
                    "threshold {threshold}"
                );
            }
            other => panic!("unexpected {other}"),
        },
        other => panic!("unexpected {other}"),
    }
}

#[test]
fn one_class_chain_is_ordered_by_inclusion() {
    // Positives satisfy G(x0 -> x1): whenever x0 then x1 at the same step.
    let mut rng = StdRng::seed_from_u64(9);
    let pos: Vec<Trace> = (0..25)
        .map(|_| {
            let n = rng.random_range(3..9);
            let rows: Vec<Vec<bool>> = (0..n)
                .map(|_| {
                    let x0 = rng.random::<bool>();
                    let x1 = x0 || rng.random::<bool>();
                    vec![x0, x1, rng.random::<bool>()]
                })
                .collect();
            Trace::from_bools(&rows)
        })
        .collect();
    let s = Sample::boolean(3, pos, vec![]);
    let cfg = OneClassConfig {
        max_size: 5,
        timeout: Duration::from_secs(20),
        ..OneClassConfig::default()
    };
    let r = learn_one_class(&s, &cfg, &HammingDistance).expect("one-class");
    assert!(
        r.chain.len() >= 3,
        "{:?}",
        r.chain
            .iter()
            .map(|c| c.formula.to_infix())
            .collect::<Vec<_>>()
    );
    assert_eq!(r.chain[0].formula, Formula::True);
    let uni = Sample::boolean(3, r.universe_traces.clone(), vec![]);
    let langs: Vec<Vec<bool>> = r
        .chain
        .iter()
        .map(|c| check(&uni, &c.formula).expect("eval"))
        .collect();
    for w in langs.windows(2) {
        assert!(
            w[0].iter().zip(&w[1]).all(|(a, b)| *a || !*b),
            "not included"
        );
        assert!(w[0] != w[1], "not strictly more specific");
    }
    for (c, l) in r.chain.iter().zip(&langs) {
        assert!(
            l[..s.positives.len()].iter().all(|&x| x),
            "{} rejects a positive",
            c.formula
        );
    }
    for w in r.chain.windows(2) {
        assert!(w[0].size < w[1].size);
    }
    let last = &r.chain[r.chain.len() - 1].formula;
    assert!(
        check(&s, &p("G(x0 -> x1)"))
            .expect("eval")
            .iter()
            .all(|&x| x)
    );
    // The most specific formula must imply the planted invariant on the universe.
    let planted = check(&uni, &p("G(x0 -> x1)")).expect("eval");
    let lastv = check(&uni, last).expect("eval");
    assert!(
        lastv.iter().zip(&planted).all(|(a, b)| !*a || *b),
        "{last} does not imply the invariant"
    );
}

#[test]
fn unsupervised_recovers_planted_clusters() {
    let mut rng = StdRng::seed_from_u64(21);
    let mut traces = Vec::new();
    let mut truth = Vec::new();
    for c in 0..3 {
        for _ in 0..15 {
            let n = rng.random_range(6..12);
            let rows: Vec<Vec<bool>> = (0..n)
                .map(|_| match c {
                    0 => vec![true, rng.random::<bool>(), rng.random::<bool>()],
                    1 => vec![false, rng.random::<f64>() < 0.5, true],
                    _ => vec![false, false, rng.random::<f64>() < 0.3],
                })
                .collect();
            traces.push(Trace::from_bools(&rows));
            truth.push(c);
        }
    }
    let s = Sample::boolean(3, traces, vec![]);
    let cfg = UnsupervisedConfig {
        k: 3,
        timeout: Duration::from_secs(30),
        ..UnsupervisedConfig::default()
    };
    let r = learn_unsupervised(&s, &cfg, &HammingDistance).expect("unsupervised");
    // Same partition up to relabelling.
    let mut map = BTreeMap::new();
    for (l, t) in r.labels.iter().zip(&truth) {
        let e = map.entry(*l).or_insert(*t);
        assert_eq!(*e, *t, "cluster {l} mixes planted clusters");
    }
    assert_eq!(map.len(), 3);
    assert!(r.score > 0.99, "score {}", r.score);
    for c in &r.clusters {
        assert!(
            (c.accuracy - 1.0).abs() < 1e-9,
            "{} accuracy {}",
            c.formula,
            c.accuracy
        );
    }
}

#[test]
fn english_patterns() {
    let mut d = BTreeMap::new();
    d.insert("yaw_change".to_string(), "a change in yaw".to_string());
    d.insert("roll_change".to_string(), "a change in roll".to_string());
    d.insert("glide".to_string(), "gliding".to_string());
    let d = Descriptions(d);
    assert_eq!(
        english(&p("G(yaw_change -> roll_change)"), &d),
        "A change in yaw is always accompanied by a change in roll."
    );
    assert_eq!(
        english(&p("G glide | G !glide"), &d),
        "Either gliding always happens or it never happens."
    );
    assert_eq!(english(&p("G !glide"), &d), "Gliding never happens.");
    assert_eq!(english(&p("F glide"), &d), "Gliding eventually happens.");
    assert_eq!(
        english(&p("G(yaw_change -> F roll_change)"), &d),
        "Whenever a change in yaw happens, eventually a change in roll happens."
    );
    assert_eq!(
        english(&p("glide U yaw_change"), &d),
        "Gliding happens until a change in yaw happens."
    );
    assert_eq!(
        english(&p("(!glide U yaw_change) | G !glide"), &d),
        "Gliding never happens before a change in yaw."
    );
    assert_eq!(
        english(&p("F x0 | F x1 | F x2"), &Descriptions::default()),
        "Eventually x0, x1, or x2 happens."
    );
    assert!(!english(&p("X(x0 U (x1 & G x2))"), &d).is_empty());
    let mut d2 = BTreeMap::new();
    d2.insert("alt".to_string(), "the altitude".to_string());
    let d2 = Descriptions(d2);
    assert_eq!(
        english(&p("G(alt < 45)"), &d2),
        "The altitude is always below 45."
    );
    assert_eq!(
        english(&p("F(alt > 100)"), &d2),
        "The altitude is eventually above 100."
    );
    assert_eq!(
        english(&p("G !(alt > 100)"), &d2),
        "The altitude is never above 100."
    );
    assert_eq!(
        english(&p("F glide -> G glide"), &d),
        "Either gliding always happens or it never happens."
    );
}

#[test]
fn layout_masks_partial_words() {
    let l = Layout::new(&[3, 64, 65]);
    assert_eq!(l.words(), 4);
    assert_eq!(l.mask, vec![0b111, u64::MAX, u64::MAX, 1]);
}
