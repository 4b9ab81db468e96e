//! Stacked ("member-batched") layers: `M` independent networks whose weights are
//! stored as `[M, …]` tensors so that one `bmm` evaluates all of them at once.
//!
//! Every layer takes inputs laid out `[M, B, in]` (member, batch, features). This is
//! what lets the forecaster run all ensemble members for all samples with one tensor
//! op per layer and step, and lets training fit all members in one pass (each member
//! sees its own mini-batch, i.e. its own batch order).
//!
//! Weights are initialised from a seeded Rust RNG (not libtorch's global generator)
//! so that initialisation is deterministic and thread-safe.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor, nn};

/// Uniform(-bound, bound) tensor of the given shape from a Rust RNG.
fn uniform(rng: &mut ChaCha8Rng, dims: &[i64], bound: f64) -> Tensor {
    let n: i64 = dims.iter().product();
    let b = bound as f32;
    let v: Vec<f32> = (0..n).map(|_| rng.random_range(-b..=b)).collect();
    Tensor::from_slice(&v).view(dims)
}

/// `M` linear layers `y = x W + b`, W `[M, in, out]`, b `[M, 1, out]`.
#[derive(Debug)]
pub(crate) struct StackedLinear {
    pub w: Tensor,
    pub b: Tensor,
}

impl StackedLinear {
    /// PyTorch-style init: U(-1/sqrt(in), 1/sqrt(in)).
    pub fn new(p: nn::Path, rng: &mut ChaCha8Rng, m: i64, i: i64, o: i64) -> Self {
        let bound = 1.0 / (i as f64).sqrt();
        let w = p.var_copy("w", &uniform(rng, &[m, i, o], bound));
        let b = p.var_copy("b", &uniform(rng, &[m, 1, o], bound));
        Self { w, b }
    }

    /// `[M, B, in] -> [M, B, out]`.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.b.baddbmm(x, &self.w, 1.0, 1.0)
    }

    /// `[M, B, T, in] -> [M, B, T, out]`.
    pub fn forward_seq(&self, x: &Tensor) -> Tensor {
        let s = x.size();
        let y = self.forward(&x.reshape([s[0], s[1] * s[2], s[3]]));
        y.view([s[0], s[1], s[2], -1])
    }
}

/// `M` GRU cells (PyTorch gate layout r, z, n), weights `[M, in, 3H]`, `[M, H, 3H]`.
#[derive(Debug)]
pub(crate) struct StackedGru {
    pub w_ih: Tensor,
    pub w_hh: Tensor,
    pub b_ih: Tensor,
    pub b_hh: Tensor,
    pub hidden: i64,
}

impl StackedGru {
    /// PyTorch-style init: U(-1/sqrt(H), 1/sqrt(H)).
    pub fn new(p: nn::Path, rng: &mut ChaCha8Rng, m: i64, i: i64, h: i64) -> Self {
        let bound = 1.0 / (h as f64).sqrt();
        let w_ih = p.var_copy("w_ih", &uniform(rng, &[m, i, 3 * h], bound));
        let w_hh = p.var_copy("w_hh", &uniform(rng, &[m, h, 3 * h], bound));
        let b_ih = p.var_copy("b_ih", &uniform(rng, &[m, 1, 3 * h], bound));
        let b_hh = p.var_copy("b_hh", &uniform(rng, &[m, 1, 3 * h], bound));
        Self {
            w_ih,
            w_hh,
            b_ih,
            b_hh,
            hidden: h,
        }
    }

    /// Input projection `[M, B, in] -> [M, B, 3H]` (can be precomputed for a sequence).
    pub fn input_proj(&self, x: &Tensor) -> Tensor {
        self.b_ih.baddbmm(x, &self.w_ih, 1.0, 1.0)
    }

    /// One step from a precomputed input projection `gi` `[M, B, 3H]` and state `h` `[M, B, H]`.
    pub fn cell(&self, gi: &Tensor, h: &Tensor) -> Tensor {
        let hh = self.hidden;
        let gh = self.b_hh.baddbmm(h, &self.w_hh, 1.0, 1.0);
        let gi = gi.split_with_sizes([2 * hh, hh], 2);
        let gh = gh.split_with_sizes([2 * hh, hh], 2);
        let rz = (&gi[0] + &gh[0]).sigmoid().chunk(2, 2);
        let n = (&gi[1] + &rz[0] * &gh[1]).tanh();
        // (1 - z) * n + z * h
        &n + &rz[1] * (h - &n)
    }

    /// Runs a whole teacher-forced sequence `[M, B, T, in]` from a zero state and
    /// returns all hidden states `[M, B, T, H]`.
    pub fn seq(&self, x: &Tensor) -> Tensor {
        let s = x.size();
        let (m, b, t) = (s[0], s[1], s[2]);
        let gi = self
            .input_proj(&x.reshape([m, b * t, s[3]]))
            .view([m, b, t, 3 * self.hidden]);
        let mut h = Tensor::zeros([m, b, self.hidden], (Kind::Float, x.device()));
        let mut out = Vec::with_capacity(t as usize);
        for step in 0..t {
            h = self.cell(&gi.select(2, step), &h);
            out.push(h.shallow_clone());
        }
        Tensor::stack(&out, 2)
    }
}
