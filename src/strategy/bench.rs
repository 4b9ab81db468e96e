//! `alpaca bench strategies`: the issue-16 speed figures, printed as JSON lines.
//!
//! 1. **abstraction** — feature levels of every trajectory (`feature_values` →
//!    levels → collapsed abstract trajectory) on one thread, median of `reps`;
//! 2. **dtw** — the pairwise DTW matrix (Hamming step cost, warping penalty; the
//!    pipeline's exact pass, no cut-off) over `n_dtw` distinct abstract
//!    trajectories of at most 64 steps, on one thread, median of `reps`, both
//!    the scalar pass (one pair at a time) and the pipeline's vectorised one
//!    ([`super::dtw_lanes`]; their checksums must be equal bit for bit); the same
//!    sequences are written for `scripts/bench_dtw.py`, which times
//!    `dtaidistance`'s C `distance_matrix_fast` (single thread, same penalty) in
//!    the same run when `--python` exists. Its step cost is the squared
//!    difference of the symbol ids, not Hamming — the dynamic programme, which
//!    is what is timed, is the same size;
//! 3. **pipeline** (`--pipeline`) — the whole [`super::build`] on the
//!    trajectories with the default configuration (symmetry detection and all
//!    scores included), on the process's thread pool.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use serde_json::{Value, json};

use super::abstraction::{collapse, levels_of, symbolise};
use super::{BuildConfig, Distance, build, model::app_features};
use crate::contract::{Application, Trajectory};

/// Options of [`run`].
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// Abstract trajectories in the DTW matrix (≥ 2).
    pub n_dtw: usize,
    /// Repetitions (≥ 1; medians are reported).
    pub reps: usize,
    /// Also time the whole pipeline.
    pub pipeline: bool,
    /// Python with `dtaidistance`, when it exists.
    pub python: Option<PathBuf>,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Runs the benchmark on `ts` (see the module docs) and returns the JSON rows.
pub fn run(
    app: &dyn Application,
    ts: &[Trajectory],
    a: &BenchOptions,
) -> anyhow::Result<Vec<Value>> {
    if a.reps == 0 {
        bail!("--reps must be at least 1");
    }
    if a.n_dtw < 2 {
        bail!("--n-dtw must be at least 2");
    }
    if ts.is_empty() {
        bail!("--episodes: no trajectories");
    }
    if let Some(t) = ts.iter().find(|t| t.app != app.spec().app) {
        bail!(
            "--episodes: a trajectory of `{}`, not `{}`",
            t.app,
            app.spec().app
        );
    }
    let mut rows = Vec::new();
    let app_id = app.spec().app.clone();
    let features = app_features(app)?;
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_default();

    // 1. abstraction on one thread
    let mut secs = Vec::new();
    let mut abstract_seqs = Vec::new();
    for _ in 0..a.reps {
        let t0 = Instant::now();
        let seqs: Vec<Vec<Vec<u8>>> = one.install(|| {
            ts.iter()
                .map(|t| levels_of(app, &features, t).map(|l| collapse(&l)))
                .collect::<Result<_, _>>()
        })?;
        secs.push(t0.elapsed().as_secs_f64());
        abstract_seqs = seqs;
    }
    rows.push(
        json!({"bench": "strategies.abstraction", "app": app_id, "trajectories": ts.len(),
               "features": features.len(), "threads": 1, "median_s": median(secs), "cpu": cpu}),
    );

    // 2. pairwise DTW over distinct abstract trajectories of ≤ 64 steps
    let mut distinct: Vec<Vec<Vec<u8>>> = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for s in &abstract_seqs {
        let s: Vec<Vec<u8>> = s.iter().take(64).cloned().collect();
        if seen.insert(s.clone()) {
            distinct.push(s);
        }
        if distinct.len() == a.n_dtw {
            break;
        }
    }
    let n = distinct.len();
    if n < 2 {
        bail!("--episodes: fewer than 2 distinct abstract trajectories");
    }
    let sym = symbolise(&distinct);
    let ns = sym.rows.len();
    let dist = Distance::Dtw {
        penalty: super::DEFAULT_WARP_PENALTY,
    };
    let refs: Vec<&[u32]> = sym.seqs.iter().map(Vec::as_slice).collect();
    // the scalar pass (one pair at a time) and the vectorised one (a query
    // against `dtw_lanes::LANES` sequences at once), both on one thread
    let timed = |lanes: bool| {
        let mut secs = Vec::new();
        let mut checksum = 0.0;
        for _ in 0..a.reps {
            let t0 = Instant::now();
            let m = one.install(|| {
                if lanes {
                    super::dtw_lanes::pairwise_rows(&refs, Some(&sym.rows), &sym.table, ns, dist)
                } else {
                    super::cluster::Matrix::build(n, |i, j| {
                        dist.between(refs[i], refs[j], &sym.table, ns)
                    })
                }
            });
            secs.push(t0.elapsed().as_secs_f64());
            checksum = m.d.iter().map(|v| f64::from(*v)).sum::<f64>();
        }
        (median(secs), checksum)
    };
    let (scalar, scalar_sum) = timed(false);
    let (ours, checksum) = timed(true);
    if checksum.to_bits() != scalar_sum.to_bits() {
        bail!("the vectorised DTW matrix differs from the scalar one: {checksum} vs {scalar_sum}");
    }
    let mean_len = sym.seqs.iter().map(Vec::len).sum::<usize>() as f64 / n as f64;
    rows.push(
        json!({"bench": "strategies.dtw", "implementation": "alpaca scalar (one pair at a time)",
               "sequences": n, "symbols": ns, "mean_length": mean_len, "pairs": n * (n - 1) / 2,
               "threads": 1, "median_s": scalar, "checksum": scalar_sum}),
    );
    rows.push(
        json!({"bench": "strategies.dtw", "implementation":
                   format!("alpaca lanes ({} sequences per pass, packed Hamming step costs)", super::dtw_lanes::LANES),
               "sequences": n, "mean_length": mean_len, "pairs": n * (n - 1) / 2, "threads": 1,
               "median_s": ours, "checksum": checksum, "speedup_over_scalar": scalar / ours}),
    );
    if let Some(python) = a.python.as_ref().filter(|p| p.exists()) {
        let file = std::env::temp_dir().join(format!("alpaca-dtw-{}.json", std::process::id()));
        let series: Vec<Vec<f64>> = sym
            .seqs
            .iter()
            .map(|s| s.iter().map(|&v| f64::from(v)).collect())
            .collect();
        std::fs::write(&file, serde_json::to_string(&series)?)?;
        let out = std::process::Command::new(python)
            .arg("scripts/bench_dtw.py")
            .arg(&file)
            .args(["--reps", &a.reps.to_string()])
            .args(["--penalty", &super::DEFAULT_WARP_PENALTY.to_string()])
            .output()
            .with_context(|| format!("running {}", python.display()))?;
        let _ = std::fs::remove_file(&file);
        if !out.status.success() {
            bail!(
                "scripts/bench_dtw.py failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        let text = String::from_utf8_lossy(&out.stdout);
        let Some(row) = text
            .lines()
            .rev()
            .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        else {
            bail!("scripts/bench_dtw.py printed no JSON: {text}");
        };
        let py = row["median_s"].as_f64();
        rows.push(row);
        if let Some(py) = py {
            rows.push(
                json!({"bench": "strategies.dtw.ratio", "dtaidistance_over_alpaca": py / ours,
                       "dtaidistance_over_alpaca_scalar": py / scalar}),
            );
        }
    } else {
        eprintln!(
            "bench: no Python with dtaidistance; run scripts/bench_strategies.sh (skipping the reference)"
        );
    }

    // 3. the whole pipeline
    if a.pipeline {
        let t0 = Instant::now();
        let m = build(app, ts, &BuildConfig::default())?;
        rows.push(
            json!({"bench": "strategies.pipeline", "app": app_id, "trajectories": ts.len(),
                   "threads": rayon::current_num_threads(), "seconds": t0.elapsed().as_secs_f64(),
                   "stages": m.seconds, "categories": m.categories.len(),
                   "strategies": m.categories.iter().map(|c| c.strategies.len()).sum::<usize>()}),
        );
    }
    Ok(rows)
}
