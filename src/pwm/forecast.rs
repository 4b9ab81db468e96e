//! Closed-loop Monte-Carlo forecasting with a trained [`WorldModel`]: the agent acts
//! on predicted states, each sample is tied to one ensemble member (epistemic) and
//! draws fresh latents/noise every step (aleatoric). All `N` samples advance with
//! one tensor op per layer and step (members stacked, see `nn.rs`).
//!
//! Per step and sample `i` (member `m = i mod M`, a stratified draw of members):
//! `a_t = π(ŝ_t, task)`, `Δ̂ = f_m(ŝ_0:t, a_0:t)` (ensemble member), and for the
//! `vae` kind `r ~ p_θ(r | ŝ_0:t, a_0:t, z_t)`, `z_t ~ N(0, I)` (generative model
//! only), `ŝ_{t+1} = ŝ_t + Δ̂ + r` (de-normalised). The `ensemble` kind drops `r`
//! (epistemic only); the `baseline` kind replaces both by the Markovian Gaussian
//! `ŝ_{t+1} ~ N(ŝ_t + μ(ŝ_t, a_t), σ²(ŝ_t, a_t))`.
//!
//! Inputs are what is observable at mission start: the initial observation (or an
//! observed history of states and actions) and the task. The scenario's seed and its
//! hidden parameters are never read; randomness comes from the forecast's own seed
//! (a ChaCha8 stream, so results are bit-identical for a seed and thread-safe).
//!
//! To do less per step, the input standardisation is folded into the first layer's
//! weights, the constant task's contribution into its bias, and the output
//! de-normalisation into the heads' weights, so a member step is: one `baddbmm` for
//! the input projection (into a buffer allocated once), one fused GRU cell
//! ([`super::fused`]: the recurrent multiply in libtorch — bfloat16 on CPUs with
//! native bfloat16 matrix instructions, see [`Precision`] — and all gate arithmetic in
//! one in-place pass of Rust), one `baddbmm` that adds Δ̂ to ŝ.

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;
use std::sync::{Arc, Mutex};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use super::PwmError;
use super::data::Normalizer;
use super::fused::{FusedGru, FusedWeights, VaeHead};
use super::model::{Nets, WorldModel};
use super::nn::{StackedGru, StackedLinear};
use crate::app::{Agent, Application, BatchPolicy, Expectations, Observation};
use crate::traj::{Outcome, Scenario, Spec};

/// An observed history: `(states, actions)`, states one row longer than actions.
pub type HistoryRef<'a> = (&'a [Vec<f32>], &'a [Vec<f32>]);

/// Which model family generates the samples.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// GRU ensemble (epistemic) + recurrent conditional VAE residual (aleatoric).
    #[default]
    Vae,
    /// GRU ensemble alone (epistemic only, deterministic members).
    Ensemble,
    /// Markovian Gaussian baseline (the report's Table 1 baseline).
    Baseline,
}

impl FromStr for ModelKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "vae" => Ok(Self::Vae),
            "ensemble" => Ok(Self::Ensemble),
            "baseline" => Ok(Self::Baseline),
            _ => Err(format!(
                "unknown model kind `{s}` (vae, ensemble, baseline)"
            )),
        }
    }
}

/// Arithmetic of the ensemble's GRU in the rollout.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// float32 everywhere.
    F32,
    /// bfloat16 matmuls and gates in the ensemble GRU (states, heads and the VAE stay
    /// float32): several times cheaper on CPUs with AMX/AVX512-BF16, slightly
    /// different numbers (still deterministic for a seed).
    Bf16,
    /// bf16 when the CPU has native bf16 (AMX or AVX512-BF16) and the batch has at
    /// least 256 samples, else f32.
    #[default]
    Auto,
}

/// Whether the CPU has native bfloat16 matrix instructions (Linux `/proc/cpuinfo`).
pub fn cpu_has_bf16() -> bool {
    static HAS: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *HAS.get_or_init(|| {
        std::fs::read_to_string("/proc/cpuinfo")
            .map(|c| c.contains(" amx_bf16") || c.contains(" avx512_bf16"))
            .unwrap_or(false)
    })
}

/// Caps on request sizes (the API and CLI reject larger values, naming the field).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ForecastLimits {
    /// Most samples per forecast.
    pub max_samples: usize,
    /// Most forecast steps, as a multiple of the application's horizon.
    pub max_horizon_factor: usize,
}

impl Default for ForecastLimits {
    fn default() -> Self {
        Self {
            max_samples: 5000,
            max_horizon_factor: 4,
        }
    }
}

/// Comparison of a threshold.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum CmpOp {
    /// `<=`
    Le,
    /// `<`
    Lt,
    /// `>=`
    Ge,
    /// `>`
    Gt,
}

/// An outcome threshold such as `time_to_goal<=15`: its probability is the
/// fraction of samples whose outcome has the metric and satisfies the comparison
/// (a sample without the metric — e.g. the goal was never reached — counts as not).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Threshold {
    /// Metric name (`success` or a key of `Outcome::metrics`).
    pub metric: String,
    /// Comparison.
    pub op: CmpOp,
    /// Threshold value.
    pub value: f64,
}

impl fmt::Display for Threshold {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let op = match self.op {
            CmpOp::Le => "<=",
            CmpOp::Lt => "<",
            CmpOp::Ge => ">=",
            CmpOp::Gt => ">",
        };
        write!(f, "{}{}{}", self.metric, op, self.value)
    }
}

impl FromStr for Threshold {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        for (tok, op) in [
            ("<=", CmpOp::Le),
            (">=", CmpOp::Ge),
            ("<", CmpOp::Lt),
            (">", CmpOp::Gt),
        ] {
            if let Some((m, v)) = s.split_once(tok) {
                let metric = m.trim();
                let value: f64 = v
                    .trim()
                    .parse()
                    .map_err(|_| format!("threshold `{s}`: `{}` is not a number", v.trim()))?;
                if metric.is_empty() || !value.is_finite() {
                    return Err(format!("threshold `{s}`: expected e.g. `time_to_goal<=15`"));
                }
                return Ok(Self {
                    metric: metric.to_string(),
                    op,
                    value,
                });
            }
        }
        Err(format!("threshold `{s}`: expected e.g. `time_to_goal<=15`"))
    }
}

impl Threshold {
    /// Whether an outcome satisfies it.
    pub fn holds(&self, o: &Outcome) -> bool {
        let v = if self.metric == "success" {
            Some(if o.success { 1.0 } else { 0.0 })
        } else {
            o.metrics.get(&self.metric).copied()
        };
        match v {
            Some(v) if v.is_finite() => match self.op {
                CmpOp::Le => v <= self.value,
                CmpOp::Lt => v < self.value,
                CmpOp::Ge => v >= self.value,
                CmpOp::Gt => v > self.value,
            },
            _ => false,
        }
    }
}

/// Options of one forecast.
#[derive(Clone, Debug)]
pub struct ForecastOptions {
    /// Number of sampled trajectories.
    pub samples: usize,
    /// Steps to forecast (default: what is left of the application's horizon).
    pub horizon: Option<usize>,
    /// Seed of the forecast's random stream.
    pub seed: u64,
    /// Model family.
    pub kind: ModelKind,
    /// Outcome thresholds whose probabilities to report.
    pub thresholds: Vec<Threshold>,
    /// Arithmetic of the ensemble GRU.
    pub precision: Precision,
    /// The agent in the loop: `None` for the application's trained agent (its
    /// `BatchPolicy` when it has one), or a named policy of the application
    /// (`random`, `pilot` …) run as one `Agent` per sample.
    pub policy: Option<String>,
}

impl Default for ForecastOptions {
    fn default() -> Self {
        Self {
            samples: 100,
            horizon: None,
            seed: 0,
            kind: ModelKind::Vae,
            thresholds: Vec::new(),
            precision: Precision::Auto,
            policy: None,
        }
    }
}

/// Per-step statistics over samples; every field is `[T+1][S]`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StepSummary {
    /// Mean.
    pub mean: Vec<Vec<f32>>,
    /// Standard deviation (population).
    pub std: Vec<Vec<f32>>,
    /// 5% quantile.
    pub q05: Vec<Vec<f32>>,
    /// 25% quantile.
    pub q25: Vec<Vec<f32>>,
    /// Median.
    pub q50: Vec<Vec<f32>>,
    /// 75% quantile.
    pub q75: Vec<Vec<f32>>,
    /// 95% quantile.
    pub q95: Vec<Vec<f32>>,
    /// Aleatoric variance: mean over members of the within-member variance.
    pub aleatoric_var: Vec<Vec<f32>>,
    /// Epistemic variance: variance of the member means (sums with aleatoric to std²).
    pub epistemic_var: Vec<Vec<f32>>,
}

/// Distribution of one outcome metric over the samples that have it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct MetricSummary {
    /// Fraction of samples whose outcome has the metric.
    pub present: f64,
    /// Mean over those samples.
    pub mean: Option<f64>,
    /// 5% quantile.
    pub q05: Option<f64>,
    /// Median.
    pub q50: Option<f64>,
    /// 95% quantile.
    pub q95: Option<f64>,
}

/// Result of a forecast.
///
/// `samples[i]` is sample `i`'s predicted states from the forecast's start state
/// (the last observed state: `s_0` without history) — `[N][T+1][S]`; `tasks` and
/// `actions` likewise (`[N][T+1][K]`, `[N][T][A]`). `outcomes[i]` is
/// `Application::evaluate` on the whole mission: the observed history (if any)
/// followed by the sample.
#[derive(Clone, Debug, Serialize)]
pub struct Forecast {
    /// Application id.
    pub app: String,
    /// Version of the world model that produced it.
    pub model_version: String,
    /// Model family.
    pub kind: ModelKind,
    /// Control step of the forecast's first state (history length; 0 without history).
    pub start_step: usize,
    /// Steps forecast.
    pub horizon: usize,
    /// Predicted states `[N][T+1][S]`.
    pub samples: Vec<Vec<Vec<f32>>>,
    /// Task vectors `[N][T+1][K]` (held constant at the observed task).
    pub tasks: Vec<Vec<Vec<f32>>>,
    /// The agent's actions on the predicted states `[N][T][A]`.
    pub actions: Vec<Vec<Vec<f32>>>,
    /// Ensemble member of each sample.
    pub members: Vec<usize>,
    /// Outcome of each sample (history + sample).
    pub outcomes: Vec<Outcome>,
    /// Per-step statistics and the aleatoric/epistemic split.
    pub summary: StepSummary,
    /// Probability of success.
    pub p_success: f64,
    /// Probabilities of binary metrics and of the requested thresholds (by label).
    pub probabilities: BTreeMap<String, f64>,
    /// Distribution of each outcome metric.
    pub metrics: BTreeMap<String, MetricSummary>,
}

/// Inference-time weights with standardisation folded in (see the module docs).
struct Folded {
    /// Ensemble input projection: state, action, task parts `[M, ·, 3H]` and bias `[M, 1, 3H]`.
    ens_in: FoldedInput,
    ens_gru: StackedGru,
    dec_in: FoldedInput,
    dec_gru: StackedGru,
    /// VAE generative head (mean part scaled to state units, log-variance part
    /// unchanged), evaluated by the fused residual pass.
    dec_head: VaeHead,
    base_in: FoldedInput,
    base_l2: StackedLinear,
    /// Baseline head: mean part de-normalised (Δ mean added), log-variance unchanged.
    base_l3: StackedLinear,
    /// The ensemble's and the decoder's recurrent weights for the fused cell.
    ens_fw: FusedWeights,
    dec_fw: FusedWeights,
    d_std: Tensor,
    s: i64,
    a: i64,
    latent: i64,
    members: i64,
}

struct FoldedInput {
    /// State and action rows `[M, S+A, O]` (one matmul on `[ŝ, a]`).
    w_sa: Tensor,
    w_k: Tensor,
    b0: Tensor,
}

impl FoldedInput {
    /// `x_n W + b` with `x_n = (x − μ) ∘ ι` equals `s W̃_s + a W̃_a + k W̃_k + (b − (μ∘ι) W)`.
    fn new(w: &Tensor, b: &Tensor, norm: &Normalizer, s: i64, a: i64) -> Self {
        let (mu, sd) = norm.in_tensors(); // [1,1,I]
        let inv = sd.reciprocal();
        let wt = w * inv.view([1, -1, 1]);
        let b0 = b - (mu * &inv).matmul(w); // [M,1,O]
        let i = w.size()[1];
        Self {
            w_sa: wt.narrow(1, 0, s + a).contiguous(),
            w_k: wt.narrow(1, s + a, i - s - a).contiguous(),
            b0,
        }
    }

    /// Bias with a constant task `[1, K]` folded in: `[M, 1, O]`.
    fn bias_for_task(&self, task: &Tensor) -> Tensor {
        let m = self.w_k.size()[0];
        let k = task.view([1, 1, -1]).expand([m, 1, -1], false);
        if self.w_k.size()[1] == 0 {
            return self.b0.shallow_clone();
        }
        self.b0.baddbmm(&k.contiguous(), &self.w_k, 1.0, 1.0)
    }

    /// `[M, B, S]`, `[M, B, A]`, bias → `[M, B, O]`: one `baddbmm` on `[ŝ, a]`
    /// (concatenating the two narrow inputs is far cheaper than a second pass over
    /// the `[M, B, O]` output).
    fn project(&self, bias: &Tensor, s: &Tensor, a: &Tensor) -> Tensor {
        if a.size().last().copied().unwrap_or(0) == 0 {
            return bias.baddbmm(s, &self.w_sa, 1.0, 1.0);
        }
        bias.baddbmm(&Tensor::cat(&[s, a], 2), &self.w_sa, 1.0, 1.0)
    }
}

fn copy_gru(g: &StackedGru) -> StackedGru {
    StackedGru {
        w_ih: g.w_ih.detach().copy(),
        w_hh: g.w_hh.detach().copy(),
        b_ih: g.b_ih.detach().copy(),
        b_hh: g.b_hh.detach().copy(),
        hidden: g.hidden,
    }
}

fn lin(w: Tensor, b: Tensor) -> StackedLinear {
    StackedLinear { w, b }
}

impl Folded {
    fn new(nets: &Nets, norm: &Normalizer, spec: &Spec, latent: i64) -> Self {
        tch::no_grad(|| {
            let s = spec.state.len() as i64;
            let a = spec.action.len() as i64;
            let (dmu, dsd) = norm.d_tensors(); // [1,1,S]
            let ens_in = FoldedInput::new(&nets.ens.gru.w_ih, &nets.ens.gru.b_ih, norm, s, a);
            let ens_out = lin(&nets.ens.head.w * &dsd, &nets.ens.head.b * &dsd + &dmu);
            let dec_in = FoldedInput::new(&nets.vae.dec.w_ih, &nets.vae.dec.b_ih, norm, s, a);
            let ones = Tensor::ones([1, 1, s], (Kind::Float, tch::Device::Cpu));
            let scale2 = Tensor::cat(&[&dsd, &ones], -1);
            let dec_h2 = lin(&nets.vae.dec_h2.w * &scale2, &nets.vae.dec_h2.b * &scale2);
            let zeros = Tensor::zeros([1, 1, s], (Kind::Float, tch::Device::Cpu));
            let shift3 = Tensor::cat(&[&dmu, &zeros], -1);
            let base_in = FoldedInput::new(&nets.base.l1.w, &nets.base.l1.b, norm, s, a);
            let base_l3 = lin(
                &nets.base.l3.w * &scale2,
                &nets.base.l3.b * &scale2 + shift3,
            );
            Self {
                ens_fw: FusedWeights::new(&ens_in.w_sa, &nets.ens.gru, true)
                    .with_head(&ens_out.w, &ens_out.b),
                dec_fw: FusedWeights::new(&dec_in.w_sa, &nets.vae.dec, false),
                ens_in,
                ens_gru: copy_gru(&nets.ens.gru),
                dec_in,
                dec_gru: copy_gru(&nets.vae.dec),
                dec_head: VaeHead::new(
                    &nets.vae.dec_h1.w,
                    &nets.vae.dec_h1.b,
                    &dec_h2.w,
                    &dec_h2.b,
                    (super::model::LOGVAR_MIN, super::model::LOGVAR_MAX),
                ),
                base_in,
                base_l2: lin(
                    nets.base.l2.w.detach().copy(),
                    nets.base.l2.b.detach().copy(),
                ),
                base_l3,
                d_std: dsd.view([1, 1, s]),
                s,
                a,
                latent,
                members: nets.ens.gru.w_ih.size()[0],
            }
        })
    }
}

/// Raw rollout result: `states` `[T+1, M·G, S]`, `actions` `[T, M·G, A]`, slot `m·G+g`
/// holds sample `g·M+m`.
pub(crate) struct Rollout {
    pub states: Tensor,
    pub actions: Tensor,
    pub members: i64,
    pub groups: i64,
}

/// Standard-normal noise `[T, N, D]` from a ChaCha8 stream, scaled per dim by `scale`.
fn noise(rng: &mut ChaCha8Rng, t: usize, n: i64, d: i64, scale: Option<&Tensor>) -> Tensor {
    let len = t * (n * d) as usize;
    let v: Vec<f32> = (0..len).map(|_| StandardNormal.sample(rng)).collect();
    let e = Tensor::from_slice(&v).view([t as i64, n, d]);
    match scale {
        Some(s) => e * s.view([1, 1, d]),
        None => e,
    }
}

/// The closed-loop rollout shared by forecasting and the benchmark.
pub(crate) struct Rollouter {
    f: Folded,
    act_lo: Tensor,
    act_hi: Tensor,
    /// State dims that are angles over the whole circle ([`crate::traj::Dim::is_periodic`]):
    /// wrapped back into `[−π, π)` after every predicted step, as the simulator
    /// reports them and as the models saw them in training.
    periodic: Vec<i64>,
}

/// Starting point of a rollout.
pub(crate) struct Start<'a> {
    /// Observed states up to and including the start state (≥ 1 row).
    pub states: &'a [Vec<f32>],
    /// Observed actions (one fewer than states).
    pub actions: &'a [Vec<f32>],
    /// Task (held constant).
    pub task: &'a [f32],
}

impl Rollouter {
    pub fn new(model: &WorldModel, spec: &Spec) -> Self {
        let f = Folded::new(
            &model.nets,
            &model.meta.norm,
            spec,
            model.meta.config.latent,
        );
        let lo: Vec<f32> = spec.action.iter().map(|d| d.low.min(d.high)).collect();
        let hi: Vec<f32> = spec.action.iter().map(|d| d.high.max(d.low)).collect();
        Self {
            f,
            act_lo: Tensor::from_slice(&lo).view([1, -1]),
            act_hi: Tensor::from_slice(&hi).view([1, -1]),
            periodic: (0..spec.state.len() as i64)
                .filter(|&d| spec.state[d as usize].is_periodic())
                .collect(),
        }
    }

    /// Runs `n` samples for `horizon` steps.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &self,
        policy: &dyn BatchPolicy,
        kind: ModelKind,
        precision: Precision,
        start: &Start<'_>,
        n: usize,
        horizon: usize,
        seed: u64,
    ) -> Rollout {
        tch::no_grad(|| self.run_inner(policy, kind, precision, start, n, horizon, seed))
    }

    #[allow(clippy::too_many_arguments)]
    fn run_inner(
        &self,
        policy: &dyn BatchPolicy,
        kind: ModelKind,
        precision: Precision,
        start: &Start<'_>,
        n: usize,
        horizon: usize,
        seed: u64,
    ) -> Rollout {
        let f = &self.f;
        let m = f.members;
        let g = (n as i64 + m - 1) / m;
        let nn = m * g;
        let bf16 = match precision {
            Precision::F32 => false,
            Precision::Bf16 => true,
            Precision::Auto => nn >= 256 && cpu_has_bf16(),
        };
        let (s_dim, a_dim) = (f.s, f.a);
        let fl = (Kind::Float, tch::Device::Cpu);
        let task = Tensor::from_slice(start.task).view([1, -1]);
        let tasks2 = task.expand([nn, -1], false).contiguous();
        let ens_b = f.ens_in.bias_for_task(&task);
        let dec_b = f.dec_in.bias_for_task(&task);
        let base_b = f.base_in.bias_for_task(&task);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (eps_s, eps_z) = match kind {
            ModelKind::Vae => (
                Some(noise(&mut rng, horizon, nn, s_dim, Some(&f.d_std))),
                Some(noise(&mut rng, horizon, nn, f.latent, None)),
            ),
            ModelKind::Baseline => (
                Some(noise(&mut rng, horizon, nn, s_dim, Some(&f.d_std))),
                None,
            ),
            ModelKind::Ensemble => (None, None),
        };
        // Warm up the recurrences on the observed history (same for every slot).
        let hh = f.ens_gru.hidden;
        let hv = f.dec_gru.hidden;
        let mut h = Tensor::zeros([m, 1, hh], fl);
        let mut hd = Tensor::zeros([1, 1, hv], fl);
        let k = start.states.len().saturating_sub(1);
        for t in 0..k {
            let s = Tensor::from_slice(&start.states[t]).view([1, 1, -1]);
            let a = Tensor::from_slice(&start.actions[t]).view([1, -1]);
            let a = a
                .clamp_tensor(Some(&self.act_lo), Some(&self.act_hi))
                .view([1, 1, -1]);
            let se = s.expand([m, 1, -1], false).contiguous();
            let ae = a.expand([m, 1, -1], false).contiguous();
            h = f.ens_gru.cell(&f.ens_in.project(&ens_b, &se, &ae), &h);
            if kind == ModelKind::Vae {
                hd = f.dec_gru.cell(&f.dec_in.project(&dec_b, &s, &a), &hd);
            }
        }
        let mut ens = FusedGru::new(&f.ens_fw, &ens_b, &h.expand([m, g, hh], false), a_dim, bf16);
        let mut dec = FusedGru::new(
            &f.dec_fw,
            &dec_b,
            &hd.expand([1, nn, hv], false),
            a_dim,
            false,
        );
        let s0 = start.states.last().map(Vec::as_slice).unwrap_or(&[]);
        // The whole trajectory is allocated once; each step writes its slice.
        let states = Tensor::empty([horizon as i64 + 1, nn, s_dim], fl);
        let actions = Tensor::empty([horizon as i64, nn, a_dim], fl);
        states.get(0).copy_(&Tensor::from_slice(s0).view([1, -1]));
        for t in 0..horizon {
            let ti = t as i64;
            let s = states.get(ti).view([m, g, s_dim]);
            let a2 = policy
                .act_batch(&states.get(ti), &tasks2)
                .to_kind(Kind::Float)
                .clamp_tensor(Some(&self.act_lo), Some(&self.act_hi));
            actions.get(ti).copy_(&a2);
            let a3 = actions.get(ti).view([m, g, a_dim]);
            let mut next = states.get(ti + 1).view([m, g, s_dim]);
            match kind {
                ModelKind::Ensemble | ModelKind::Vae => {
                    // ŝ + Δ̂_m (de-normalised), written into the next step's slice.
                    ens.step_with_head(&f.ens_fw, &s, &a3, &mut next);
                    if let (Some(es), Some(ez)) = (&eps_s, &eps_z) {
                        dec.step(&f.dec_fw, &s.view([1, nn, s_dim]), &a3.view([1, nn, a_dim]));
                        // r ~ p(r | ŝ_0:t, a_0:t, z_t), added to the slice in place.
                        f.dec_head
                            .add_residual(&dec.h, &ez.get(ti), &es.get(ti), &mut next);
                    }
                }
                ModelKind::Baseline => {
                    let s1 = s.view([1, nn, s_dim]);
                    let a1 = a3.view([1, nn, a_dim]);
                    let o = f.base_l3.forward(
                        &f.base_l2
                            .forward(&f.base_in.project(&base_b, &s1, &a1).relu())
                            .relu(),
                    );
                    let o = o.split_with_sizes([s_dim, s_dim], 2);
                    let lv = o[1].clamp(super::model::LOGVAR_MIN, super::model::LOGVAR_MAX);
                    let mut d = o[0].shallow_clone();
                    if let Some(es) = &eps_s {
                        d += (lv * 0.5).exp() * es.get(ti).unsqueeze(0);
                    }
                    next.copy_(&(s1 + d).view([m, g, s_dim]));
                }
            }
            for &d in &self.periodic {
                let pi = std::f64::consts::PI;
                let mut col = next.narrow(2, d, 1);
                let _ = col.g_add_scalar_(pi);
                let _ = col.remainder_(2.0 * pi);
                let _ = col.g_sub_scalar_(pi);
            }
        }
        Rollout {
            states,
            actions,
            members: m,
            groups: g,
        }
    }
}

/// A batched policy made of one [`Agent`] per sample, for applications without a
/// native [`BatchPolicy`] (slower: one `act` call per sample and step).
pub struct AgentPool {
    agents: Mutex<(usize, Vec<Box<dyn Agent>>)>,
    s: usize,
    k: usize,
}

impl AgentPool {
    /// `n` fresh agents of `app` (`policy` = `agent`, `random` …), reset on the
    /// scenario with the scenario's seed replaced by one derived from `seed` and the
    /// agent's index (so stochastic policies differ between samples, and the
    /// scenario's own noise seed is not used).
    pub fn new(
        app: &dyn Application,
        policy: &str,
        scenario: &Scenario,
        obs: &Observation,
        n: usize,
        seed: u64,
    ) -> Result<Self, PwmError> {
        let mut agents = Vec::with_capacity(n);
        let mut sc = scenario.clone();
        for i in 0..n {
            let mut a = app.agent(policy).map_err(PwmError::from)?;
            sc.seed = seed
                .wrapping_mul(0x9e37_79b9_7f4a_7c15)
                .wrapping_add(i as u64)
                .rotate_left(17);
            a.reset(&sc, obs);
            agents.push(a);
        }
        Ok(Self {
            agents: Mutex::new((obs.t, agents)),
            s: app.spec().state.len(),
            k: app.spec().task.len(),
        })
    }
}

impl BatchPolicy for AgentPool {
    fn act_batch(&self, states: &Tensor, tasks: &Tensor) -> Tensor {
        let sv: Vec<f32> = Vec::try_from(&states.contiguous().view([-1])).unwrap_or_default();
        let kv: Vec<f32> = Vec::try_from(&tasks.contiguous().view([-1])).unwrap_or_default();
        let n = states.size()[0] as usize;
        let mut guard = match self.agents.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        let (t, agents) = &mut *guard;
        let expect = Expectations::default();
        let mut out = Vec::new();
        let mut a_dim = 0;
        for i in 0..n {
            let obs = Observation {
                t: *t,
                state: sv.get(i * self.s..(i + 1) * self.s).unwrap_or(&[]).to_vec(),
                task: kv.get(i * self.k..(i + 1) * self.k).unwrap_or(&[]).to_vec(),
            };
            let na = agents.len().max(1);
            let a = match agents.get_mut(i % na) {
                Some(ag) => ag.act(&obs, &expect),
                None => Vec::new(),
            };
            a_dim = a.len();
            out.extend(a);
        }
        *t += 1;
        Tensor::from_slice(&out).view([n as i64, a_dim as i64])
    }
}

/// A world model bound to its application, ready to forecast. `Send`, not `Sync`
/// (it owns tensors): keep it on one worker thread or behind a `Mutex`.
pub struct Forecaster {
    app: Arc<dyn Application>,
    model: WorldModel,
    rollouter: Rollouter,
    policy: Option<Box<dyn BatchPolicy>>,
    limits: ForecastLimits,
}

impl fmt::Debug for Forecaster {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Forecaster")
            .field("app", &self.app.spec().app)
            .field("model", &self.model.meta.version)
            .finish_non_exhaustive()
    }
}

fn to_rows(t: &Tensor) -> Vec<Vec<f32>> {
    Vec::<Vec<f32>>::try_from(&t.contiguous()).unwrap_or_default()
}

fn check_rows(rows: &[Vec<f32>], dim: usize, field: &str) -> Result<(), PwmError> {
    for (i, r) in rows.iter().enumerate() {
        if r.len() != dim {
            return Err(PwmError::Invalid(
                format!("{field}[{i}]"),
                format!("has {} values, expected {dim}", r.len()),
            ));
        }
        if let Some(j) = r.iter().position(|v| !v.is_finite()) {
            return Err(PwmError::Invalid(
                format!("{field}[{i}][{j}]"),
                "must be finite".into(),
            ));
        }
    }
    Ok(())
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    let idx = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[idx.min(sorted.len() - 1)]
}

impl Forecaster {
    /// Binds a model to its application; the agent is the application's
    /// [`BatchPolicy`] when it has one, else one [`Agent`] per sample.
    pub fn new(app: Arc<dyn Application>, model: WorldModel) -> Result<Self, PwmError> {
        let spec = app.spec();
        let dims = |s: &Spec| (s.state.len(), s.action.len(), s.task.len());
        if dims(&model.meta.spec) != dims(spec) {
            return Err(PwmError::Model(format!(
                "model for {:?} does not fit application `{}` {:?}",
                dims(&model.meta.spec),
                spec.app,
                dims(spec)
            )));
        }
        let rollouter = Rollouter::new(&model, spec);
        let policy = app.batch_policy();
        Ok(Self {
            app,
            model,
            rollouter,
            policy,
            limits: ForecastLimits::default(),
        })
    }

    /// Loads `dir/<name>.{safetensors,json}` for `app` (see [`super::artefact_name`]).
    pub fn load(
        app: Arc<dyn Application>,
        dir: &std::path::Path,
        name: &str,
    ) -> Result<Self, PwmError> {
        let model = WorldModel::load(dir, name, app.spec())?;
        Self::new(app, model)
    }

    /// Loads the default artefact of an application from `models_dir/<app>/`: the
    /// stochastic variant when `stochastic` (falling back to the other one).
    pub fn load_default(
        app: Arc<dyn Application>,
        models_dir: &std::path::Path,
        stochastic: bool,
    ) -> Result<Self, PwmError> {
        let dir = models_dir.join(&app.spec().app);
        let first = super::artefact_name(stochastic);
        let second = super::artefact_name(!stochastic);
        match WorldModel::load(&dir, first, app.spec()) {
            Ok(m) => Self::new(app, m),
            Err(e1) => match WorldModel::load(&dir, second, app.spec()) {
                Ok(m) => Self::new(app, m),
                Err(_) => Err(e1),
            },
        }
    }

    /// Replaces the agent in the loop (e.g. a policy under test).
    pub fn with_policy(mut self, policy: Box<dyn BatchPolicy>) -> Self {
        self.policy = Some(policy);
        self
    }

    /// Replaces the request caps.
    pub fn with_limits(mut self, limits: ForecastLimits) -> Self {
        self.limits = limits;
        self
    }

    /// The request caps.
    pub fn limits(&self) -> ForecastLimits {
        self.limits
    }

    /// The model's metadata.
    pub fn meta(&self) -> &super::ModelMeta {
        &self.model.meta
    }

    /// The application.
    pub fn app(&self) -> &Arc<dyn Application> {
        &self.app
    }

    /// Forecasts `n` trajectories of `horizon` steps (default: the rest of the
    /// application's horizon) with the default (`vae`) model; `history` is an
    /// observed `(states, actions)` prefix (states one longer than actions).
    pub fn forecast(
        &self,
        scenario: &Scenario,
        history: Option<HistoryRef<'_>>,
        n: usize,
        horizon: Option<usize>,
        seed: u64,
    ) -> Result<Forecast, PwmError> {
        let opts = ForecastOptions {
            samples: n,
            horizon,
            seed,
            ..Default::default()
        };
        self.forecast_with(scenario, history, &opts)
    }

    /// Forecast with explicit options (model kind, thresholds).
    pub fn forecast_with(
        &self,
        scenario: &Scenario,
        history: Option<HistoryRef<'_>>,
        opts: &ForecastOptions,
    ) -> Result<Forecast, PwmError> {
        let spec = self.app.spec();
        let (sd, ad, kd) = (spec.state.len(), spec.action.len(), spec.task.len());
        if scenario.app != spec.app {
            return Err(PwmError::Invalid(
                "scenario.app".into(),
                format!("is `{}`, expected `{}`", scenario.app, spec.app),
            ));
        }
        for (k, v) in &scenario.params {
            if !v.is_finite() {
                return Err(PwmError::Invalid(
                    format!("scenario.params.{k}"),
                    "must be finite".into(),
                ));
            }
        }
        self.app
            .validate_scenario(scenario)
            .map_err(PwmError::from)?;
        if opts.samples == 0 || opts.samples > self.limits.max_samples {
            return Err(PwmError::Invalid(
                "samples".into(),
                format!("must be in 1..={}", self.limits.max_samples),
            ));
        }
        let obs0 = self
            .app
            .initial_observation(scenario)
            .map_err(PwmError::from)?;
        check_rows(
            std::slice::from_ref(&obs0.state),
            sd,
            "initial_observation.state",
        )?;
        check_rows(
            std::slice::from_ref(&obs0.task),
            kd,
            "initial_observation.task",
        )?;
        let (hs, ha): (Vec<Vec<f32>>, Vec<Vec<f32>>) = match history {
            Some((s, a)) => {
                if s.is_empty() {
                    return Err(PwmError::Invalid(
                        "history.states".into(),
                        "must not be empty".into(),
                    ));
                }
                if a.len() + 1 != s.len() {
                    return Err(PwmError::Invalid(
                        "history.actions".into(),
                        format!(
                            "has {} rows, expected {} (one fewer than states)",
                            a.len(),
                            s.len() - 1
                        ),
                    ));
                }
                check_rows(s, sd, "history.states")?;
                check_rows(a, ad, "history.actions")?;
                (s.to_vec(), a.to_vec())
            }
            None => (vec![obs0.state.clone()], Vec::new()),
        };
        let k = ha.len();
        let max_h = self.limits.max_horizon_factor.max(1) * spec.horizon.max(1);
        let horizon = opts
            .horizon
            .unwrap_or_else(|| spec.horizon.saturating_sub(k).max(1));
        if horizon == 0 || horizon > max_h {
            return Err(PwmError::Invalid(
                "horizon".into(),
                format!("must be in 1..={max_h}"),
            ));
        }
        let n = opts.samples;
        let start_obs = Observation {
            t: k,
            state: hs[k].clone(),
            task: obs0.task.clone(),
        };
        let pool;
        let m = self.model.meta.config.members.max(1) as usize;
        let policy: &dyn BatchPolicy = match (&opts.policy, &self.policy) {
            (None, Some(p)) => p.as_ref(),
            (name, _) => {
                let name = name.as_deref().unwrap_or("agent");
                pool = AgentPool::new(
                    self.app.as_ref(),
                    name,
                    scenario,
                    &start_obs,
                    n.div_ceil(m) * m,
                    opts.seed,
                )
                .map_err(|e| match e {
                    PwmError::Invalid(f, msg) if f == "policy" => PwmError::Invalid(f, msg),
                    other => other,
                })?;
                &pool
            }
        };
        let start = Start {
            states: &hs,
            actions: &ha,
            task: &obs0.task,
        };
        let ro = self.rollouter.run(
            policy,
            opts.kind,
            opts.precision,
            &start,
            n,
            horizon,
            opts.seed,
        );
        self.assemble(scenario, &hs, &obs0.task, opts, ro, n, horizon)
    }

    #[allow(clippy::too_many_arguments)]
    fn assemble(
        &self,
        scenario: &Scenario,
        hs: &[Vec<f32>],
        task: &[f32],
        opts: &ForecastOptions,
        ro: Rollout,
        n: usize,
        horizon: usize,
    ) -> Result<Forecast, PwmError> {
        let (m, g) = (ro.members, ro.groups);
        // Sample id i lives in slot (i mod M)·G + i div M.
        let slots: Vec<i64> = (0..n as i64).map(|i| (i % m) * g + i / m).collect();
        let members: Vec<usize> = (0..n).map(|i| i % m as usize).collect();
        let idx = Tensor::from_slice(&slots);
        let st = ro.states.index_select(1, &idx); // [T+1, N, S]
        let ac = ro.actions.index_select(1, &idx); // [T, N, A]
        let summary = summarize(&st, &members, m as usize, opts.kind);
        let samples: Vec<Vec<Vec<f32>>> =
            Vec::try_from(&st.permute([1, 0, 2]).contiguous()).unwrap_or_default();
        let actions: Vec<Vec<Vec<f32>>> = if horizon > 0 {
            Vec::try_from(&ac.permute([1, 0, 2]).contiguous()).unwrap_or_default()
        } else {
            vec![Vec::new(); n]
        };
        if samples.len() != n {
            return Err(PwmError::Internal(
                "forecast tensor conversion failed".into(),
            ));
        }
        let task_rows = vec![task.to_vec(); horizon + 1];
        let k = hs.len() - 1;
        let outcomes: Vec<Outcome> = samples
            .iter()
            .map(|smp| {
                let mut states: Vec<Vec<f32>> = hs[..k].to_vec();
                states.extend(smp.iter().cloned());
                let tasks = vec![task.to_vec(); states.len()];
                self.app.evaluate(scenario, &states, &tasks)
            })
            .collect();
        let nf = n as f64;
        let p_success = outcomes.iter().filter(|o| o.success).count() as f64 / nf;
        let mut probabilities = BTreeMap::new();
        let mut metrics = BTreeMap::new();
        for om in self.app.outcome_metrics() {
            let mut vals: Vec<f64> = outcomes
                .iter()
                .filter_map(|o| o.metrics.get(&om.name).copied())
                .filter(|v| v.is_finite())
                .collect();
            if om.binary && om.name != "success" {
                let p = vals.iter().filter(|&&v| v >= 0.5).count() as f64 / nf;
                probabilities.insert(om.name.clone(), p);
            }
            vals.sort_by(f64::total_cmp);
            let present = vals.len() as f64 / nf;
            let summary = if vals.is_empty() {
                MetricSummary {
                    present,
                    mean: None,
                    q05: None,
                    q50: None,
                    q95: None,
                }
            } else {
                MetricSummary {
                    present,
                    mean: Some(vals.iter().sum::<f64>() / vals.len() as f64),
                    q05: Some(quantile(&vals, 0.05)),
                    q50: Some(quantile(&vals, 0.5)),
                    q95: Some(quantile(&vals, 0.95)),
                }
            };
            metrics.insert(om.name.clone(), summary);
        }
        for th in &opts.thresholds {
            let p = outcomes.iter().filter(|o| th.holds(o)).count() as f64 / nf;
            probabilities.insert(th.to_string(), p);
        }
        Ok(Forecast {
            app: self.app.spec().app.clone(),
            model_version: self.model.meta.version.clone(),
            kind: opts.kind,
            start_step: k,
            horizon,
            samples,
            tasks: vec![task_rows; n],
            actions,
            members,
            outcomes,
            summary,
            p_success,
            probabilities,
            metrics,
        })
    }
}

/// Per-step statistics of `[T+1, N, S]` states (sample order), with the variance
/// split by member (law of total variance, population form).
fn summarize(st: &Tensor, members: &[usize], m: usize, kind: ModelKind) -> StepSummary {
    let n = st.size()[1];
    let mean = st.mean_dim(1, false, Kind::Float);
    let var = st.var_dim(1, false, false);
    let (sorted, _) = st.sort(1, false);
    let q = |p: f64| {
        let i = ((n - 1) as f64 * p).round() as i64;
        to_rows(&sorted.select(1, i.clamp(0, n - 1)))
    };
    let (alea, epi) = if kind == ModelKind::Baseline || m <= 1 {
        (var.shallow_clone(), var.zeros_like())
    } else {
        let mut alea = var.zeros_like();
        let mut epi = var.zeros_like();
        for k in 0..m {
            let ids: Vec<i64> = members
                .iter()
                .enumerate()
                .filter(|(_, mm)| **mm == k)
                .map(|(i, _)| i as i64)
                .collect();
            if ids.is_empty() {
                continue;
            }
            let w = ids.len() as f64 / n as f64;
            let sub = st.index_select(1, &Tensor::from_slice(&ids));
            alea += sub.var_dim(1, false, false) * w;
            epi += (sub.mean_dim(1, false, Kind::Float) - &mean).square() * w;
        }
        (alea, epi)
    };
    StepSummary {
        mean: to_rows(&mean),
        std: to_rows(&var.sqrt()),
        q05: q(0.05),
        q25: q(0.25),
        q50: q(0.5),
        q75: q(0.75),
        q95: q(0.95),
        aleatoric_var: to_rows(&alea),
        epistemic_var: to_rows(&epi),
    }
}

impl Forecast {
    /// The JSON view printed by `alpaca forecast` and returned by the API: the
    /// probabilities, metric distributions and per-step summary, plus the samples
    /// (states, actions, members, outcomes) when `trajectories` is set.
    pub fn report(&self, trajectories: bool) -> serde_json::Value {
        let mut v = serde_json::json!({
            "app": self.app,
            "model_version": self.model_version,
            "kind": self.kind,
            "samples": self.samples.len(),
            "start_step": self.start_step,
            "horizon": self.horizon,
            "p_success": self.p_success,
            "probabilities": self.probabilities,
            "metrics": self.metrics,
            "summary": self.summary,
        });
        if trajectories && let Some(o) = v.as_object_mut() {
            o.insert(
                "trajectories".into(),
                serde_json::json!({
                    "states": self.samples,
                    "actions": self.actions,
                    "members": self.members,
                    "outcomes": self.outcomes,
                }),
            );
        }
        v
    }
}
