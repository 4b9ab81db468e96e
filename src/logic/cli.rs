//! Command-line entry points of `logic`: `alpaca logic learn|check` and
//! `alpaca bench logic`.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use serde_json::json;

use super::{Descriptions, Op, OpSet};
use super::{
    Formula, HammingDistance, LassoPolicy, LearnConfig, Learned, OneClassConfig, Pattern, Sample,
    Syntax, UnsupervisedConfig, check, english, generate_sample, learn_binary, learn_one_class,
    learn_signal, learn_unsupervised, parse_formula, parse_formula_auto,
};

/// `alpaca logic …`
#[derive(Debug, clap::Args)]
pub struct LogicArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: LogicCmd,
}

/// Subcommands of `alpaca logic`.
#[derive(Debug, clap::Subcommand)]
pub enum LogicCmd {
    /// Learn a formula (or clusters, or a chain) from a sample; prints JSON.
    Learn(LearnArgs),
    /// Print the truth value of a formula on every trace of a sample (JSON).
    Check(CheckArgs),
}

/// Learner to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// LTLf, Boolean features, positives vs negatives.
    Binary,
    /// SLTL, Boolean and numeric features, positives vs negatives.
    Signal,
    /// Cluster all traces into k groups with one formula each.
    Unsupervised,
    /// Positives only: a chain from simple to specific.
    OneClass,
}

/// Arguments of `alpaca logic learn`.
#[derive(Debug, clap::Args)]
pub struct LearnArgs {
    /// Sample file: benchmark `.trace` format or JSON.
    #[arg(long, value_name = "FILE")]
    pub input: PathBuf,
    /// Learner.
    #[arg(long, value_enum, default_value = "binary")]
    pub mode: Mode,
    /// Number of clusters (unsupervised).
    #[arg(long, default_value_t = 2)]
    pub k: usize,
    /// Largest misclassified fraction accepted (noise tolerance).
    #[arg(long, default_value_t = 0.0)]
    pub max_error: f64,
    /// Largest formula size (default: 10; one-class 7; unsupervised 5).
    #[arg(long)]
    pub max_size: Option<usize>,
    /// Time limit in seconds; the best formula found so far is printed when it passes.
    #[arg(long, default_value_t = 60.0)]
    pub timeout: f64,
    /// Syntax of printed formulas.
    #[arg(long, value_enum, default_value = "infix")]
    pub syntax: Syntax,
    /// What to do with `::k` lasso suffixes of `.trace` files.
    #[arg(long, value_enum, default_value = "reject")]
    pub lasso: LassoPolicy,
    /// Description of a variable for the English rendering, `NAME=noun phrase` (repeatable).
    #[arg(long = "describe", value_name = "NAME=TEXT")]
    pub describe: Vec<String>,
    /// Operators the learner may use, comma-separated (default: the file's list, else all).
    #[arg(long)]
    pub operators: Option<String>,
    /// Seed (unsupervised initialisation, one-class probes).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// Arguments of `alpaca logic check`.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// The formula (infix or prefix; detected unless --syntax is given).
    #[arg(long)]
    pub formula: String,
    /// Sample file: benchmark `.trace` format or JSON.
    #[arg(long, value_name = "FILE")]
    pub input: PathBuf,
    /// Syntax of the formula (default: detect).
    #[arg(long, value_enum)]
    pub syntax: Option<Syntax>,
    /// What to do with `::k` lasso suffixes of `.trace` files.
    #[arg(long, value_enum, default_value = "reject")]
    pub lasso: LassoPolicy,
}

/// Runs `alpaca logic …`.
pub fn run_logic(args: LogicArgs) -> anyhow::Result<()> {
    match args.command {
        LogicCmd::Learn(a) => {
            let out = learn_json(&a)?;
            println!("{}", serde_json::to_string_pretty(&out)?);
            Ok(())
        }
        LogicCmd::Check(a) => {
            let out = check_json(&a)?;
            println!("{}", serde_json::to_string_pretty(&out)?);
            Ok(())
        }
    }
}

fn parse_ops(s: &str) -> anyhow::Result<OpSet> {
    let mut v = Vec::new();
    for t in s
        .split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty() && *t != "prop")
    {
        let op = Op::from_token(t).with_context(|| {
            format!("--operators: unknown operator '{t}' (known: !, &, |, ->, X, F, G, U)")
        })?;
        if !v.contains(&op) {
            v.push(op);
        }
    }
    Ok(OpSet(v))
}

fn learned_json(l: &Learned, syntax: Syntax, mode: &str) -> serde_json::Value {
    json!({
        "mode": mode,
        "formula": l.formula.to_syntax(syntax),
        "size": l.size,
        "accuracy": l.accuracy,
        "errors": l.errors,
        "english": l.english,
        "seconds": l.seconds,
        "optimal": l.optimal,
        "within_max_error": l.within_budget,
        "timed_out": l.timed_out,
    })
}

/// `alpaca logic learn` as a JSON value.
pub fn learn_json(a: &LearnArgs) -> anyhow::Result<serde_json::Value> {
    if !a.timeout.is_finite() || a.timeout <= 0.0 {
        bail!(
            "--timeout must be a positive number of seconds, got {}",
            a.timeout
        );
    }
    let mut sample = Sample::from_path(&a.input, a.lasso)?;
    if sample.lassos_dropped > 0 {
        eprintln!(
            "note: dropped {} lasso suffix(es); traces read as finite prefixes",
            sample.lassos_dropped
        );
    }
    for d in &a.describe {
        let (k, v) = d
            .split_once('=')
            .with_context(|| format!("--describe '{d}': expected NAME=TEXT"))?;
        if sample.var_index(k).is_none() {
            bail!("--describe '{d}': the input has no variable '{k}'");
        }
        sample.descriptions.insert(k.to_string(), v.to_string());
    }
    let ops = a.operators.as_deref().map(parse_ops).transpose()?;
    let timeout = Duration::from_secs_f64(a.timeout);
    let dist = HammingDistance;
    match a.mode {
        Mode::Binary | Mode::Signal => {
            let cfg = LearnConfig {
                max_size: a.max_size.unwrap_or(10),
                max_error: a.max_error,
                timeout,
                ops,
                ..LearnConfig::default()
            };
            let l = if a.mode == Mode::Binary {
                learn_binary(&sample, &cfg)?
            } else {
                learn_signal(&sample, &cfg)?
            };
            Ok(learned_json(
                &l,
                a.syntax,
                if a.mode == Mode::Binary {
                    "binary"
                } else {
                    "signal"
                },
            ))
        }
        Mode::Unsupervised => {
            let cfg = UnsupervisedConfig {
                k: a.k,
                max_size: a.max_size.unwrap_or(5),
                max_error: if a.max_error > 0.0 { a.max_error } else { 0.1 },
                timeout,
                seed: a.seed,
                ops,
                ..UnsupervisedConfig::default()
            };
            let r = learn_unsupervised(&sample, &cfg, &dist)?;
            let clusters: Vec<serde_json::Value> = r
                .clusters
                .iter()
                .map(|c| {
                    json!({
                        "formula": c.formula.to_syntax(a.syntax),
                        "size": c.size,
                        "accuracy": c.accuracy,
                        "english": c.english,
                        "homogeneity_gain": c.homogeneity_gain,
                        "members": c.members,
                    })
                })
                .collect();
            let n = r.labels.len().max(1) as f64;
            let acc = r.clusters.iter().map(|c| c.accuracy * n).sum::<f64>()
                / (n * r.clusters.len().max(1) as f64);
            Ok(json!({
                "mode": "unsupervised",
                "formula": r.clusters.iter().map(|c| c.formula.to_syntax(a.syntax)).collect::<Vec<_>>(),
                "size": r.clusters.iter().map(|c| c.size).sum::<usize>(),
                "accuracy": acc,
                "english": r.clusters.iter().map(|c| c.english.clone()).collect::<Vec<_>>(),
                "seconds": r.seconds,
                "homogeneity_gain": r.score,
                "rounds": r.rounds,
                "labels": r.labels,
                "clusters": clusters,
            }))
        }
        Mode::OneClass => {
            let cfg = OneClassConfig {
                max_size: a.max_size.unwrap_or(7),
                max_error: a.max_error,
                timeout,
                seed: a.seed,
                ops,
                ..OneClassConfig::default()
            };
            let r = learn_one_class(&sample, &cfg, &dist)?;
            let chain: Vec<serde_json::Value> = r
                .chain
                .iter()
                .map(|c| {
                    json!({
                        "formula": c.formula.to_syntax(a.syntax),
                        "size": c.size,
                        "accuracy": c.accuracy,
                        "english": c.english,
                        "probe_acceptance": c.probe_acceptance,
                        "looseness": c.looseness,
                    })
                })
                .collect();
            let last = r.chain.last();
            Ok(json!({
                "mode": "one-class",
                "formula": last.map(|c| c.formula.to_syntax(a.syntax)),
                "size": last.map(|c| c.size),
                "accuracy": last.map(|c| c.accuracy),
                "english": last.map(|c| c.english.clone()),
                "seconds": r.seconds,
                "chain": chain,
                "universe": r.universe,
                "probes": r.probes,
                "complete_size": r.complete_size,
                "timed_out": r.timed_out,
            }))
        }
    }
}

/// `alpaca logic check` as a JSON value.
pub fn check_json(a: &CheckArgs) -> anyhow::Result<serde_json::Value> {
    let sample = Sample::from_path(&a.input, a.lasso)?;
    let f: Formula = match a.syntax {
        Some(s) => parse_formula(&a.formula, s),
        None => parse_formula_auto(&a.formula),
    }
    .with_context(|| format!("--formula '{}'", a.formula))?;
    let values = check(&sample, &f).with_context(|| format!("--formula '{}'", a.formula))?;
    let np = sample.positives.len();
    let traces: Vec<serde_json::Value> = values
        .iter()
        .enumerate()
        .map(|(i, &v)| {
            let (label, idx) = if i < np {
                ("positive", i)
            } else {
                ("negative", i - np)
            };
            json!({"label": label, "index": idx, "holds": v})
        })
        .collect();
    let correct = values
        .iter()
        .enumerate()
        .filter(|(i, v)| **v == (*i < np))
        .count();
    Ok(json!({
        "formula": f.to_infix(),
        "size": f.size(),
        "english": english(&f, &Descriptions::from_map(&sample.descriptions)),
        "positives_satisfied": values[..np].iter().filter(|v| **v).count(),
        "negatives_satisfied": values[np..].iter().filter(|v| **v).count(),
        "accuracy": correct as f64 / values.len().max(1) as f64,
        "traces": traces,
    }))
}

/// Arguments of `alpaca bench logic`.
#[derive(Debug, clap::Args)]
pub struct BenchLogicArgs {
    /// Only the small and medium samples (skip 1000+1000 traces of length 64).
    #[arg(long)]
    pub quick: bool,
    /// Seed of the sample generator.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Time limit per case in seconds.
    #[arg(long, default_value_t = 30.0)]
    pub timeout: f64,
    /// Numbers of propositions, comma-separated.
    #[arg(long, default_value = "2,3,5")]
    pub props: String,
}

/// Ratio scalar / bit-parallel time of the `U` kernel (the learner's inner
/// operation) on 2000 traces of length 64 with precomputed operands.
fn kernel_speedup(seed: u64) -> f64 {
    use rand::{Rng, SeedableRng, rngs::StdRng};
    let mut rng = StdRng::seed_from_u64(seed);
    let (n_traces, len, reps) = (2000usize, 64usize, 200usize);
    let lens = vec![len; n_traces];
    let layout = super::eval::Layout::new(&lens);
    let a: Vec<u64> = (0..n_traces).map(|_| rng.random::<u64>()).collect();
    let b: Vec<u64> = (0..n_traces)
        .map(|_| rng.random::<u64>() & rng.random::<u64>())
        .collect();
    let sa: Vec<Vec<bool>> = a
        .iter()
        .map(|w| (0..len).map(|i| w >> i & 1 == 1).collect())
        .collect();
    let sb: Vec<Vec<bool>> = b
        .iter()
        .map(|w| (0..len).map(|i| w >> i & 1 == 1).collect())
        .collect();
    let mut out = layout.zeros();
    let t0 = Instant::now();
    for _ in 0..reps {
        super::eval::until(&layout, std::hint::black_box(&a), &b, &mut out);
    }
    let t_bits = t0.elapsed().as_secs_f64();
    let mut sout = vec![vec![false; len]; n_traces];
    let t0 = Instant::now();
    for _ in 0..reps {
        for ((x, y), o) in std::hint::black_box(&sa)
            .iter()
            .zip(&sb)
            .zip(sout.iter_mut())
        {
            let mut next = false;
            for i in (0..len).rev() {
                next = y[i] || (x[i] && next);
                o[i] = next;
            }
        }
    }
    let t_scalar = t0.elapsed().as_secs_f64();
    // Same answer.
    let agree = (0..n_traces).all(|t| (0..len).all(|i| (out[t] >> i & 1 == 1) == sout[t][i]));
    if !agree || t_bits <= 0.0 {
        0.0
    } else {
        t_scalar / t_bits
    }
}

/// Runs `alpaca bench logic`: generates pattern samples, learns, prints one JSON
/// line per case and a summary line.
pub fn run_bench_logic(args: BenchLogicArgs) -> anyhow::Result<()> {
    let props: Vec<usize> = args
        .props
        .split(',')
        .map(|s| {
            s.trim()
                .parse::<usize>()
                .with_context(|| format!("--props: '{s}' is not a number"))
        })
        .collect::<Result<_, _>>()?;
    if props.iter().any(|&p| !(1..=16).contains(&p)) {
        bail!("--props: each count must be in 1..=16");
    }
    let mut sizes: Vec<(usize, usize, usize, &str)> =
        vec![(10, 5, 16, "small"), (100, 5, 32, "medium")];
    if !args.quick {
        sizes.push((1000, 64, 64, "large"));
    }
    let mut n_cases = 0;
    let mut n_ok = 0;
    let mut n_no_larger = 0;
    let mut worst: [f64; 3] = [0.0; 3];
    // Baseline in the same run: bit-parallel vs scalar evaluation of the generating formulas.
    let (mut t_bits, mut t_scalar) = (0.0f64, 0.0f64);
    let t_all = Instant::now();
    for &(n, lo, hi, class) in &sizes {
        for pat in Pattern::ALL {
            for &p in &props {
                if p < pat.min_props() {
                    continue;
                }
                let f = pat.formula(p);
                let seed = args.seed ^ ((n as u64) << 32) ^ ((p as u64) << 16) ^ (pat as u64);
                let sample = generate_sample(&f, p, n, lo, hi, seed).map_err(anyhow::Error::msg)?;
                let cfg = LearnConfig {
                    timeout: Duration::from_secs_f64(args.timeout),
                    ..LearnConfig::default()
                };
                let l = learn_binary(&sample, &cfg)?;
                n_cases += 1;
                let t0 = Instant::now();
                let fast = check(&sample, &f)?;
                t_bits += t0.elapsed().as_secs_f64();
                let t0 = Instant::now();
                let resolve = |n: &str| sample.var_index(n);
                let slow: Vec<bool> = sample
                    .all_traces()
                    .iter()
                    .map(|t| super::eval::eval_scalar(&f, t, &resolve)[0])
                    .collect();
                t_scalar += t0.elapsed().as_secs_f64();
                if fast != slow {
                    bail!(
                        "bit-parallel and scalar evaluation disagree on {}",
                        f.to_infix()
                    );
                }
                let separates = l.errors == 0;
                let no_larger = l.size <= f.size();
                n_ok += separates as usize;
                n_no_larger += (separates && no_larger) as usize;
                let k = sizes.iter().position(|s| s.3 == class).unwrap_or(0);
                worst[k] = worst[k].max(l.seconds);
                println!(
                    "{}",
                    json!({
                        "case": class, "pattern": pat.name(), "props": p, "traces_per_class": n,
                        "length": format!("{lo}-{hi}"), "generating": f.to_infix(), "generating_size": f.size(),
                        "learned": l.formula.to_infix(), "learned_size": l.size, "separates": separates,
                        "no_larger": no_larger, "optimal": l.optimal, "seconds": (l.seconds * 1e4).round() / 1e4,
                    })
                );
            }
        }
    }
    println!(
        "{}",
        json!({
            "summary": true, "cases": n_cases, "separating": n_ok, "separating_and_no_larger": n_no_larger,
            "worst_seconds_small": worst[0], "worst_seconds_medium": worst[1],
            "worst_seconds_large": if args.quick { serde_json::Value::Null } else { json!(worst[2]) },
            "total_seconds": t_all.elapsed().as_secs_f64(),
            "check_bit_parallel_seconds": t_bits, "check_scalar_seconds": t_scalar,
            "check_speedup": if t_bits > 0.0 { t_scalar / t_bits } else { 0.0 },
            "kernel_until_speedup": kernel_speedup(args.seed),
            "threads": rayon::current_num_threads(),
        })
    );
    Ok(())
}
