//! The batched closed-loop rollout shared by forecasting and the benchmark: the
//! networks' weights with the standardisation folded in (`Folded`, see the
//! parent module's docs), and [`Rollouter::run`], which advances all samples one
//! tensor op per layer and step.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tch::{Kind, Tensor};

use super::super::data::Normalizer;
use super::super::fused::{FusedGru, FusedWeights, VaeHead};
use super::super::model::{LOGVAR_MAX, LOGVAR_MIN, Nets, WorldModel};
use super::super::nn::{StackedGru, StackedLinear};
use super::options::{ModelKind, Precision, cpu_has_bf16};
use crate::app::BatchPolicy;
use crate::traj::Spec;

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
                    (LOGVAR_MIN, LOGVAR_MAX),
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
        // A stateful agent rebuilds its memory from the observed history.
        policy.begin(nn as usize, &start.states[..k], start.task);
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
                    let lv = o[1].clamp(LOGVAR_MIN, LOGVAR_MAX);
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
