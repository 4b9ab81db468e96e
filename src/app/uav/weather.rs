//! Weather and platform models: air density from temperature, battery capacity
//! from temperature, and the 3-D wind field ([`WindField`]: steady wind with a
//! power-law shear, deterministic gusts, and — in the stochastic variant —
//! first-order Gauss–Markov turbulence).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rapier3d::glamx::Vec3;

/// Usable battery energy (J) of a full battery at 20 °C: the mission reserve the
/// episode starts from is `battery_init` times this, derated by temperature.
/// 24 kJ is about 6.7 Wh, roughly 90 s of cruise power: the report's task makes the
/// battery a real constraint within a 60-s mission, so the "battery" is the reserve
/// left for this leg, not the whole pack.
pub const BATTERY_ENERGY_J: f32 = 24_000.0;

/// Air density (kg/m³) at temperature `temp_c` (°C) and altitude `alt` (m):
/// ideal gas at sea-level pressure 101 325 Pa with an isothermal scale height of
/// 8 400 m.
pub fn air_density(temp_c: f32, alt: f32) -> f32 {
    let t_k = temp_c + 273.15;
    let p = 101_325.0 * (-alt.max(0.0) / 8_400.0).exp();
    p / (287.05 * t_k)
}

/// Fraction of the nominal capacity a lithium battery delivers at `temp_c`:
/// 1 at or above 20 °C, falling linearly by 1 %/K to 0.6 at −20 °C (a typical
/// datasheet derating; simplified).
pub fn battery_capacity_factor(temp_c: f32) -> f32 {
    (1.0 - 0.01 * (20.0 - temp_c)).clamp(0.6, 1.0)
}

/// Wind at a position and time.
#[derive(Clone, Debug)]
pub struct WindField {
    /// Steady wind (m/s, world frame) at the 50-m reference height.
    pub steady: Vec3,
    /// Gust amplitude (m/s).
    pub gust_amplitude: f32,
    /// Gust phases, three sinusoids per axis.
    gust_phase: [[f32; 3]; 3],
    /// Turbulence intensity σ (m/s); 0 in the deterministic variant.
    pub turbulence: f32,
    turb_state: Vec3,
    rng: ChaCha8Rng,
}

/// Angular frequencies (rad/s) of the three gust sinusoids.
const GUST_OMEGA: [f32; 3] = [0.21, 0.53, 1.17];
/// Correlation time (s) of the turbulence.
const TURB_TAU: f32 = 1.5;

impl WindField {
    /// A wind field: `speed` from the direction `from` (rad, math angle of the
    /// direction the wind comes from), vertical component `vertical`, gusts of
    /// `gust_amplitude` with phases drawn from `seed`, turbulence σ `turbulence`.
    pub fn new(
        speed: f32,
        from: f32,
        vertical: f32,
        gust_amplitude: f32,
        turbulence: f32,
        seed: u64,
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_0fa1_2b1e);
        let mut gust_phase = [[0.0; 3]; 3];
        for axis in &mut gust_phase {
            for p in axis.iter_mut() {
                *p = rng.random_range(0.0..std::f32::consts::TAU);
            }
        }
        // Blowing toward −(cos from, sin from).
        let steady = Vec3::new(-speed * from.cos(), -speed * from.sin(), vertical);
        Self {
            steady,
            gust_amplitude,
            gust_phase,
            turbulence,
            turb_state: Vec3::ZERO,
            rng,
        }
    }

    /// Deterministic part of the wind at altitude `alt` and time `t`: the steady
    /// wind scaled by the 1/7 power-law shear (clamped to 2–200 m), plus gusts
    /// (sum of three sinusoids per axis; the vertical gusts are a third as strong).
    pub fn deterministic(&self, alt: f32, t: f32) -> Vec3 {
        let shear = (alt.clamp(2.0, 200.0) / 50.0).powf(1.0 / 7.0);
        let mut g = [0.0f32; 3];
        for (axis, gv) in g.iter_mut().enumerate() {
            let s: f32 = (0..3)
                .map(|k| (GUST_OMEGA[k] * t + self.gust_phase[axis][k]).sin())
                .sum();
            *gv = self.gust_amplitude * s / 3.0_f32.sqrt();
        }
        Vec3::new(
            self.steady.x * shear + g[0],
            self.steady.y * shear + g[1],
            self.steady.z + g[2] / 3.0,
        )
    }

    /// Advances the turbulence by `dt` (no-op when its intensity is 0).
    pub fn advance(&mut self, dt: f32) {
        if self.turbulence <= 0.0 {
            return;
        }
        let a = (-dt / TURB_TAU).exp();
        let b = self.turbulence * (1.0 - a * a).sqrt();
        let mut n = || -> f32 { StandardNormal.sample(&mut self.rng) };
        let (nx, ny, nz) = (n(), n(), n());
        self.turb_state = self.turb_state * a + Vec3::new(nx, ny, 0.5 * nz) * b;
    }

    /// The wind at altitude `alt` and time `t` (deterministic part + turbulence).
    pub fn at(&self, alt: f32, t: f32) -> Vec3 {
        self.deterministic(alt, t) + self.turb_state
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cold_air_is_denser_and_cold_batteries_hold_less() {
        assert!(air_density(-20.0, 0.0) > air_density(40.0, 0.0));
        assert!((air_density(15.0, 0.0) - 1.225).abs() < 0.01);
        assert!(battery_capacity_factor(-20.0) < battery_capacity_factor(25.0));
        assert_eq!(battery_capacity_factor(30.0), 1.0);
    }

    #[test]
    fn wind_from_east_blows_west() {
        let w = WindField::new(5.0, 0.0, 0.0, 0.0, 0.0, 1);
        let v = w.at(50.0, 0.0);
        assert!((v.x + 5.0).abs() < 1e-4 && v.y.abs() < 1e-4);
    }
}
