//! Forecasting throughput benchmark (`alpaca bench forecast`): the closed-loop
//! rollout of [`super::forecast`] with randomly initialised weights of the standard
//! size (5 GRU-128 members) and an MLP agent (state+task → 64 → 64 → action, tanh)
//! in the loop, on a synthetic spec (`S = 10`, `A = 3`, `K = 3`). The same sizes are
//! used by `scripts/bench_forecast.py`, the PyTorch-Python reference.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tch::{Kind, Tensor};

use super::data::Normalizer;
use super::forecast::{ModelKind, Precision, Rollouter, Start};
use super::model::{FORMAT_VERSION, ModelConfig, ModelMeta, Nets, TrainSummary, WorldModel};
use crate::app::BatchPolicy;
use crate::traj::{Dim, Spec};

/// Sizes of the benchmark's synthetic system.
pub const BENCH_S: usize = 10;
/// Action dimension.
pub const BENCH_A: usize = 3;
/// Task dimension.
pub const BENCH_K: usize = 3;

/// An MLP agent in tch: `[s, task] → 64 → 64 → a`, tanh activations.
pub struct MlpAgent {
    w: Vec<(Tensor, Tensor)>,
}

impl MlpAgent {
    /// Random weights (seeded).
    pub fn new(s: usize, k: usize, a: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let dims = [(s + k, 64), (64, 64), (64, a)];
        let w = dims
            .iter()
            .map(|&(i, o)| {
                let b = 1.0 / (i as f32).sqrt();
                let wv: Vec<f32> = (0..i * o).map(|_| rng.random_range(-b..b)).collect();
                let bv: Vec<f32> = (0..o).map(|_| rng.random_range(-b..b)).collect();
                (
                    Tensor::from_slice(&wv).view([i as i64, o as i64]),
                    Tensor::from_slice(&bv).view([1, o as i64]),
                )
            })
            .collect();
        Self { w }
    }
}

impl BatchPolicy for MlpAgent {
    fn act_batch(&self, states: &Tensor, tasks: &Tensor) -> Tensor {
        let mut x = Tensor::cat(&[states, tasks], 1);
        for (w, b) in &self.w {
            let mut y = b.addmm(&x, w);
            let _ = y.tanh_();
            x = y;
        }
        x
    }
}

fn bench_spec() -> Spec {
    let d = |n: String| Dim::new(&n, "", -1.0, 1.0, "");
    Spec {
        app: "bench".into(),
        state: (0..BENCH_S).map(|i| d(format!("s{i}"))).collect(),
        action: (0..BENCH_A).map(|i| d(format!("a{i}"))).collect(),
        task: (0..BENCH_K).map(|i| d(format!("k{i}"))).collect(),
        dt: 0.1,
        horizon: 200,
    }
}

/// A randomly initialised world model of the standard size for the bench spec.
pub fn bench_model() -> (WorldModel, Spec) {
    let spec = bench_spec();
    let cfg = ModelConfig::default();
    let nets = Nets::new(&spec, &cfg, 3);
    let i = BENCH_S + BENCH_A + BENCH_K;
    let meta = ModelMeta {
        format_version: FORMAT_VERSION,
        version: "bench-random".into(),
        spec: spec.clone(),
        stochastic: true,
        config: cfg,
        norm: Normalizer {
            in_mean: vec![0.0; i],
            in_std: vec![1.0; i],
            d_mean: vec![0.0; BENCH_S],
            d_std: vec![0.05; BENCH_S],
        },
        training: TrainSummary::default(),
        created_unix: 0,
        calibration: Vec::new(),
    };
    (WorldModel { meta, nets }, spec)
}

/// CPU time consumed so far by the calling thread, ns (Linux
/// `/proc/thread-self/schedstat`, first field). With one libtorch thread all the
/// forecast's work runs on the calling thread.
pub fn thread_cpu_ns() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// One measured configuration.
#[derive(Clone, Debug, Serialize)]
pub struct BenchRow {
    /// `rust` (this crate).
    pub implementation: String,
    /// Model kind.
    pub kind: ModelKind,
    /// Ensemble GRU arithmetic.
    pub precision: Precision,
    /// Samples.
    pub samples: usize,
    /// Steps.
    pub steps: usize,
    /// Median wall time of one forecast, ms.
    pub median_ms: f64,
    /// Fastest, ms.
    pub min_ms: f64,
    /// Samples·steps per second (from the median).
    pub samples_steps_per_s: f64,
    /// Median CPU time of the calling thread per forecast, ms (less sensitive than
    /// wall time to other processes competing for the cores; `None` where
    /// `/proc/thread-self/schedstat` is unavailable).
    pub median_cpu_ms: Option<f64>,
    /// libtorch intra-op threads.
    pub threads: i32,
    /// Device.
    pub device: String,
}

/// Times the closed-loop rollout (`reps` repetitions after one warm-up).
pub fn run(
    kind: ModelKind,
    precision: Precision,
    samples: usize,
    steps: usize,
    reps: usize,
) -> BenchRow {
    let (model, spec) = bench_model();
    let ro = Rollouter::new(&model, &spec);
    let agent = MlpAgent::new(BENCH_S, BENCH_K, BENCH_A, 5);
    let s0 = vec![vec![0.1f32; BENCH_S]];
    let task = vec![0.2f32; BENCH_K];
    let start = Start {
        states: &s0,
        actions: &[],
        task: &task,
    };
    let _ = ro.run(&agent, kind, precision, &start, samples, steps.min(5), 0);
    let mut times = Vec::with_capacity(reps);
    let mut cpu = Vec::with_capacity(reps);
    for r in 0..reps.max(1) {
        let c0 = thread_cpu_ns();
        let t0 = Instant::now();
        let out = ro.run(&agent, kind, precision, &start, samples, steps, r as u64);
        // Touch the result so the work cannot be skipped.
        let _ = out.states.sum(Kind::Float).double_value(&[]);
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        if let (Some(a), Some(b)) = (c0, thread_cpu_ns()) {
            cpu.push(b.saturating_sub(a) as f64 / 1e6);
        }
    }
    times.sort_by(f64::total_cmp);
    cpu.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let median_cpu_ms = (!cpu.is_empty()).then(|| cpu[cpu.len() / 2]);
    BenchRow {
        implementation: "rust".into(),
        kind,
        precision,
        samples,
        steps,
        median_ms: median,
        min_ms: times[0],
        samples_steps_per_s: (samples * steps) as f64 / (median / 1e3),
        median_cpu_ms,
        threads: tch::get_num_threads(),
        device: "cpu".into(),
    }
}
