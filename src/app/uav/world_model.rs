//! The agent's recurrent world model ([`WorldModel`]): a one-layer GRU that
//! predicts the *change* of the vehicle state over one control step, expressed in
//! a frame centred on the UAV and aligned with its heading (report §4.1.2).
//!
//! Inputs per step ([`IN_DIM`] = 18, see [`features`]): the velocity and the local
//! wind rotated into the heading frame (forward, left, up), roll, pitch, the three
//! body rates, battery, temperature/20, payload, and the 4-D action. Position and
//! heading are not inputs: the dynamics are invariant to them, which is what the
//! heading-aligned frame buys.
//!
//! Outputs ([`OUT_DIM`] = 13, see [`apply`]): position change (forward, left, up),
//! change of roll, pitch and yaw, velocity change in the heading frame of the
//! current step, change of the three body rates, battery change. Wind, temperature
//! and payload are held constant over a prediction (gusts are not forecast).
//!
//! The network is trained with tch (`train`), and its weights are exported to a
//! small JSON file that this module evaluates in plain Rust: a GRU step for one
//! candidate costs ~5 k multiply-adds, so the planner's thousands of rollout steps
//! per control step stay well inside the 1-s-per-episode budget on one core,
//! without libtorch's per-call overhead.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::idx;
use super::pilot::wrap;

/// Input dimension of the GRU.
pub const IN_DIM: usize = 18;
/// Output dimension (state change).
pub const OUT_DIM: usize = 13;
/// Largest supported hidden size (stack buffers of the plain-Rust forward pass).
pub const MAX_HIDDEN: usize = 128;

/// Network inputs for a state and an action.
pub fn features(s: &[f32], a: &[f32]) -> [f32; IN_DIM] {
    let (sn, cs) = s[idx::YAW].sin_cos();
    let rot = |x: f32, y: f32| (cs * x + sn * y, -sn * x + cs * y);
    let (vf, vl) = rot(s[idx::VX], s[idx::VY]);
    let (wf, wl) = rot(s[idx::WIND_X], s[idx::WIND_Y]);
    [
        vf,
        vl,
        s[idx::VZ],
        s[idx::ROLL],
        s[idx::PITCH],
        s[idx::ROLL_RATE],
        s[idx::PITCH_RATE],
        s[idx::YAW_RATE],
        wf,
        wl,
        s[idx::WIND_Z],
        s[idx::BATTERY],
        s[idx::TEMPERATURE] / 20.0,
        s[idx::PAYLOAD],
        a[0],
        a[1],
        a[2],
        a[3],
    ]
}

/// The training target: the change from `s` to `next` in the heading frame of `s`.
pub fn delta(s: &[f32], next: &[f32]) -> [f32; OUT_DIM] {
    let (sn, cs) = s[idx::YAW].sin_cos();
    let rot = |x: f32, y: f32| (cs * x + sn * y, -sn * x + cs * y);
    let (pf, pl) = rot(next[idx::X] - s[idx::X], next[idx::Y] - s[idx::Y]);
    let (v0f, v0l) = rot(s[idx::VX], s[idx::VY]);
    let (v1f, v1l) = rot(next[idx::VX], next[idx::VY]);
    [
        pf,
        pl,
        next[idx::Z] - s[idx::Z],
        wrap(next[idx::ROLL] - s[idx::ROLL]),
        next[idx::PITCH] - s[idx::PITCH],
        wrap(next[idx::YAW] - s[idx::YAW]),
        v1f - v0f,
        v1l - v0l,
        next[idx::VZ] - s[idx::VZ],
        next[idx::ROLL_RATE] - s[idx::ROLL_RATE],
        next[idx::PITCH_RATE] - s[idx::PITCH_RATE],
        next[idx::YAW_RATE] - s[idx::YAW_RATE],
        next[idx::BATTERY] - s[idx::BATTERY],
    ]
}

/// Applies a predicted change to a state (in place), the inverse of [`delta`].
pub fn apply(s: &mut [f32], d: &[f32; OUT_DIM]) {
    let (sn, cs) = s[idx::YAW].sin_cos();
    let unrot = |f: f32, l: f32| (cs * f - sn * l, sn * f + cs * l);
    let (dx, dy) = unrot(d[0], d[1]);
    let (v0f, v0l) = (
        cs * s[idx::VX] + sn * s[idx::VY],
        -sn * s[idx::VX] + cs * s[idx::VY],
    );
    let (vx, vy) = unrot(v0f + d[6], v0l + d[7]);
    s[idx::X] += dx;
    s[idx::Y] += dy;
    s[idx::Z] += d[2];
    s[idx::ROLL] = wrap(s[idx::ROLL] + d[3]);
    s[idx::PITCH] += d[4];
    s[idx::YAW] = wrap(s[idx::YAW] + d[5]);
    s[idx::VX] = vx;
    s[idx::VY] = vy;
    s[idx::VZ] += d[8];
    s[idx::ROLL_RATE] += d[9];
    s[idx::PITCH_RATE] += d[10];
    s[idx::YAW_RATE] += d[11];
    s[idx::BATTERY] = (s[idx::BATTERY] + d[12].min(0.0)).max(0.0);
}

/// Weights of the GRU world model (PyTorch gate order r, z, n), plus input and
/// output normalisation.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct WorldModel {
    /// Hidden size.
    pub hidden: usize,
    /// Input mean.
    pub in_mean: Vec<f32>,
    /// Input standard deviation.
    pub in_std: Vec<f32>,
    /// Output mean.
    pub out_mean: Vec<f32>,
    /// Output standard deviation.
    pub out_std: Vec<f32>,
    /// Input weights, row-major `[3H, IN]`.
    pub w_ih: Vec<f32>,
    /// Recurrent weights, row-major `[3H, H]`.
    pub w_hh: Vec<f32>,
    /// Input bias `[3H]`.
    pub b_ih: Vec<f32>,
    /// Recurrent bias `[3H]`.
    pub b_hh: Vec<f32>,
    /// Output weights `[OUT, H]`.
    pub w_out: Vec<f32>,
    /// Output bias `[OUT]`.
    pub b_out: Vec<f32>,
    /// Free-form training notes (data, epochs, losses).
    #[serde(default)]
    pub notes: String,
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

impl WorldModel {
    /// Loads a model from JSON, checking every shape.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
        let m: WorldModel = serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("cannot parse {}: {e}", path.display()))?;
        m.check()?;
        Ok(m)
    }

    /// Saves the model as JSON.
    pub fn save(&self, path: &Path) -> anyhow::Result<()> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        std::fs::write(path, serde_json::to_string(self)?)?;
        Ok(())
    }

    fn check(&self) -> anyhow::Result<()> {
        let h = self.hidden;
        anyhow::ensure!(
            (1..=MAX_HIDDEN).contains(&h),
            "world model hidden size {h} outside 1..={MAX_HIDDEN}"
        );
        let shapes = [
            ("in_mean", self.in_mean.len(), IN_DIM),
            ("in_std", self.in_std.len(), IN_DIM),
            ("out_mean", self.out_mean.len(), OUT_DIM),
            ("out_std", self.out_std.len(), OUT_DIM),
            ("w_ih", self.w_ih.len(), 3 * h * IN_DIM),
            ("w_hh", self.w_hh.len(), 3 * h * h),
            ("b_ih", self.b_ih.len(), 3 * h),
            ("b_hh", self.b_hh.len(), 3 * h),
            ("w_out", self.w_out.len(), OUT_DIM * h),
            ("b_out", self.b_out.len(), OUT_DIM),
        ];
        for (name, got, want) in shapes {
            anyhow::ensure!(
                got == want,
                "world model field {name}: {got} values, expected {want}"
            );
        }
        anyhow::ensure!(
            self.w_ih
                .iter()
                .chain(&self.w_hh)
                .chain(&self.w_out)
                .all(|x| x.is_finite()),
            "world model has non-finite weights"
        );
        Ok(())
    }

    /// A zero hidden state.
    pub fn initial_hidden(&self) -> Vec<f32> {
        vec![0.0; self.hidden]
    }

    /// One GRU step on raw (unnormalised) inputs: updates `h` in place.
    pub fn step_hidden(&self, x_raw: &[f32; IN_DIM], h: &mut [f32]) {
        let hs = self.hidden;
        let mut x = [0.0f32; IN_DIM];
        for k in 0..IN_DIM {
            x[k] = (x_raw[k] - self.in_mean[k]) / self.in_std[k];
        }
        let mut gi = [0.0f32; 3 * MAX_HIDDEN];
        let mut gh = [0.0f32; 3 * MAX_HIDDEN];
        for j in 0..3 * hs {
            gi[j] = dot(&self.w_ih[j * IN_DIM..(j + 1) * IN_DIM], &x) + self.b_ih[j];
            gh[j] = dot(&self.w_hh[j * hs..(j + 1) * hs], h) + self.b_hh[j];
        }
        for j in 0..hs {
            let r = sigmoid(gi[j] + gh[j]);
            let z = sigmoid(gi[hs + j] + gh[hs + j]);
            let n = (gi[2 * hs + j] + r * gh[2 * hs + j]).tanh();
            h[j] = (1.0 - z) * n + z * h[j];
        }
    }

    /// The predicted state change read out of a hidden state.
    pub fn readout(&self, h: &[f32]) -> [f32; OUT_DIM] {
        let hs = self.hidden;
        let mut d = [0.0f32; OUT_DIM];
        for (k, dk) in d.iter_mut().enumerate() {
            let y = dot(&self.w_out[k * hs..(k + 1) * hs], h) + self.b_out[k];
            *dk = y * self.out_std[k] + self.out_mean[k];
        }
        d
    }

    /// One prediction step: advances `h` with (state, action) and returns the
    /// predicted next state.
    pub fn predict(&self, s: &[f32], a: &[f32], h: &mut [f32]) -> Vec<f32> {
        self.step_hidden(&features(s, a), h);
        let d = self.readout(h);
        let mut next = s.to_vec();
        apply(&mut next, &d);
        next
    }
}

/// The [`WorldModel`] prepared for the planner's inner loop: weights transposed
/// (column `k` of a weight matrix is contiguous, so every gate update is an
/// `axpy` over the 3·H gate rows that the compiler vectorises), the input
/// normalisation folded into the input weights and bias, and the output
/// de-normalisation folded into the readout. All buffers are allocated once in
/// [`FastGru::new`]; a step allocates nothing. Numerically it equals
/// [`WorldModel::step_hidden`]/[`WorldModel::readout`] up to float rounding
/// (checked by a test).
#[derive(Clone, Debug)]
pub struct FastGru {
    h: usize,
    /// `[IN][3H]`: `w_ih[j][k] / in_std[k]` at `k·3H + j`.
    w_ih_t: Vec<f32>,
    /// `b_ih[j] − Σ_k w_ih[j][k]·in_mean[k]/in_std[k]`.
    b_i: Vec<f32>,
    /// `[H][3H]`.
    w_hh_t: Vec<f32>,
    b_hh: Vec<f32>,
    /// `[H][OUT]`: `w_out[o][k]·out_std[o]`.
    w_out_t: Vec<f32>,
    /// `b_out[o]·out_std[o] + out_mean[o]`.
    b_o: [f32; OUT_DIM],
}

/// Gate pre-activations of one GRU step (`3·MAX_HIDDEN` values, `3·H` used).
pub type Gates = [f32; 3 * MAX_HIDDEN];

#[inline]
fn axpy(y: &mut [f32], a: f32, x: &[f32]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

impl FastGru {
    /// Prepares `m` (which [`WorldModel::load`] has checked).
    pub fn new(m: &WorldModel) -> Self {
        let h = m.hidden;
        let g = 3 * h;
        let mut w_ih_t = vec![0.0; IN_DIM * g];
        let mut b_i = m.b_ih.clone();
        for j in 0..g {
            for k in 0..IN_DIM {
                let w = m.w_ih[j * IN_DIM + k] / m.in_std[k];
                w_ih_t[k * g + j] = w;
                b_i[j] -= w * m.in_mean[k];
            }
        }
        let mut w_hh_t = vec![0.0; h * g];
        for j in 0..g {
            for k in 0..h {
                w_hh_t[k * g + j] = m.w_hh[j * h + k];
            }
        }
        let mut w_out_t = vec![0.0; h * OUT_DIM];
        let mut b_o = [0.0; OUT_DIM];
        for o in 0..OUT_DIM {
            for k in 0..h {
                w_out_t[k * OUT_DIM + o] = m.w_out[o * h + k] * m.out_std[o];
            }
            b_o[o] = m.b_out[o] * m.out_std[o] + m.out_mean[o];
        }
        Self {
            h,
            w_ih_t,
            b_i,
            w_hh_t,
            b_hh: m.b_hh.clone(),
            w_out_t,
            b_o,
        }
    }

    /// Hidden size.
    pub fn hidden(&self) -> usize {
        self.h
    }

    /// Input-gate pre-activations `W_ih·norm(x) + b_ih` for raw inputs `x`.
    pub fn input_gates(&self, x: &[f32; IN_DIM], gi: &mut Gates) {
        let g = 3 * self.h;
        let gi = &mut gi[..g];
        gi.copy_from_slice(&self.b_i);
        for (k, &xk) in x.iter().enumerate() {
            axpy(gi, xk, &self.w_ih_t[k * g..(k + 1) * g]);
        }
    }

    /// Adds `v` × input column `k` to input-gate pre-activations (to vary one
    /// input, e.g. an action component, from a shared base).
    pub fn add_input(&self, k: usize, v: f32, gi: &mut Gates) {
        let g = 3 * self.h;
        axpy(&mut gi[..g], v, &self.w_ih_t[k * g..(k + 1) * g]);
    }

    /// Recurrent-gate pre-activations `W_hh·h + b_hh`.
    pub fn hidden_gates(&self, h: &[f32], gh: &mut Gates) {
        let g = 3 * self.h;
        let gh = &mut gh[..g];
        gh.copy_from_slice(&self.b_hh);
        for (k, &hk) in h[..self.h].iter().enumerate() {
            axpy(gh, hk, &self.w_hh_t[k * g..(k + 1) * g]);
        }
    }

    /// The GRU update of `h` from both gate pre-activations (PyTorch order r, z, n).
    /// `tanh` is evaluated as `2·σ(2x) − 1` (one `exp`; libm's `tanhf` goes
    /// through the much slower `expm1f`), exact to float rounding (~1e-7).
    pub fn update(&self, gi: &Gates, gh: &Gates, h: &mut [f32]) {
        let hs = self.h;
        for j in 0..hs {
            let r = sigmoid(gi[j] + gh[j]);
            let z = sigmoid(gi[hs + j] + gh[hs + j]);
            let n = 2.0 * sigmoid(2.0 * (gi[2 * hs + j] + r * gh[2 * hs + j])) - 1.0;
            h[j] = (1.0 - z) * n + z * h[j];
        }
    }

    /// One GRU step on raw inputs, in place.
    pub fn step(&self, x: &[f32; IN_DIM], h: &mut [f32]) {
        let mut gi = [0.0f32; 3 * MAX_HIDDEN];
        let mut gh = [0.0f32; 3 * MAX_HIDDEN];
        self.input_gates(x, &mut gi);
        self.hidden_gates(h, &mut gh);
        self.update(&gi, &gh, h);
    }

    /// The predicted (de-normalised) state change read out of `h`.
    pub fn readout(&self, h: &[f32]) -> [f32; OUT_DIM] {
        let mut d = self.b_o;
        for (k, &hk) in h[..self.h].iter().enumerate() {
            axpy(&mut d, hk, &self.w_out_t[k * OUT_DIM..(k + 1) * OUT_DIM]);
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delta_and_apply_are_inverse() {
        let mut s = vec![0.0f32; 18];
        s[idx::X] = 10.0;
        s[idx::Z] = 50.0;
        s[idx::YAW] = 2.5;
        s[idx::VX] = -11.0;
        s[idx::VY] = 7.0;
        s[idx::BATTERY] = 0.8;
        let mut n = s.clone();
        n[idx::X] = 8.0;
        n[idx::Y] = 1.5;
        n[idx::Z] = 50.5;
        n[idx::YAW] = -3.0;
        n[idx::VX] = -12.0;
        n[idx::VY] = 5.0;
        n[idx::BATTERY] = 0.79;
        let d = delta(&s, &n);
        let mut back = s.clone();
        apply(&mut back, &d);
        for k in 0..12 {
            assert!(
                (back[k] - n[k]).abs() < 1e-4,
                "dim {k}: {} vs {}",
                back[k],
                n[k]
            );
        }
        assert!((back[idx::BATTERY] - 0.79).abs() < 1e-6);
    }

    #[test]
    fn fast_gru_matches_the_reference_step() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let h = 8;
        let mut v = |n: usize, lo: f32, hi: f32| -> Vec<f32> {
            (0..n).map(|_| rng.random_range(lo..hi)).collect()
        };
        let m = WorldModel {
            hidden: h,
            in_mean: v(IN_DIM, -1.0, 1.0),
            in_std: v(IN_DIM, 0.5, 2.0),
            out_mean: v(OUT_DIM, -1.0, 1.0),
            out_std: v(OUT_DIM, 0.5, 2.0),
            w_ih: v(3 * h * IN_DIM, -0.5, 0.5),
            w_hh: v(3 * h * h, -0.5, 0.5),
            b_ih: v(3 * h, -0.5, 0.5),
            b_hh: v(3 * h, -0.5, 0.5),
            w_out: v(OUT_DIM * h, -0.5, 0.5),
            b_out: v(OUT_DIM, -0.5, 0.5),
            notes: String::new(),
        };
        m.check().unwrap();
        let fast = FastGru::new(&m);
        let mut h_ref = vec![0.0f32; h];
        let mut h_fast = vec![0.0f32; h];
        for t in 0..20 {
            let mut x = [0.0f32; IN_DIM];
            for (k, xk) in x.iter_mut().enumerate() {
                *xk = ((t * 7 + k * 3) % 11) as f32 / 5.0 - 1.0;
            }
            m.step_hidden(&x, &mut h_ref);
            // Via a shared base plus one varied input, as the planner does.
            let mut gi = [0.0f32; 3 * MAX_HIDDEN];
            let mut gh = [0.0f32; 3 * MAX_HIDDEN];
            let last = x[IN_DIM - 1];
            x[IN_DIM - 1] = 0.0;
            fast.input_gates(&x, &mut gi);
            fast.add_input(IN_DIM - 1, last, &mut gi);
            fast.hidden_gates(&h_fast, &mut gh);
            fast.update(&gi, &gh, &mut h_fast);
            let (a, b) = (m.readout(&h_ref), fast.readout(&h_fast));
            for k in 0..h {
                assert!((h_ref[k] - h_fast[k]).abs() < 1e-4, "step {t} h[{k}]");
            }
            for k in 0..OUT_DIM {
                assert!(
                    (a[k] - b[k]).abs() < 1e-3 * (1.0 + a[k].abs()),
                    "step {t} d[{k}]"
                );
            }
        }
    }
}
