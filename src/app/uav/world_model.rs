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
}
