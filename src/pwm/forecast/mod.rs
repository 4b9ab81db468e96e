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
//!
//! The parts: `options` (what a forecast is asked: [`ForecastOptions`], model
//! kind, precision, thresholds, limits), `rollout` (the folded weights and the
//! batched closed-loop rollout, shared with the benchmark), `pool` (an
//! [`AgentPool`] for applications without a batched policy), `forecaster` (the
//! [`Forecaster`]: request checks, rollout, assembly) and `summary` (the
//! [`Forecast`] and its statistics).

mod forecaster;
mod options;
mod pool;
mod rollout;
mod summary;

pub use forecaster::Forecaster;
pub use options::{
    CmpOp, ForecastLimits, ForecastOptions, HistoryRef, ModelKind, Precision, Threshold,
    cpu_has_bf16,
};
pub use pool::AgentPool;
pub(crate) use rollout::{Rollouter, Start};
pub use summary::{Forecast, MetricSummary, StepSummary};

#[cfg(test)]
mod tests;
