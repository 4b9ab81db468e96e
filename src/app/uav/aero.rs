//! Aerodynamics and propulsion of the Techpod-like fixed wing ([`Airframe`],
//! [`Airframe::forces`]).
//!
//! The model is the usual component build-up of small-UAV flight dynamics
//! (Beard & McLain, *Small Unmanned Aircraft*, ch. 4): lift, drag and side force
//! from the angle of attack α and sideslip β, rolling/pitching/yawing moments from
//! the control-surface deflections with rate-damping terms in the non-dimensional
//! body rates p̂ = p·b/2V, q̂ = q·c/2V, r̂ = r·b/2V, and a propeller thrust along the
//! body x axis.
//!
//! # Coefficients and their source
//! Geometry, mass, inertia and coefficients are those of the Techpod model of the
//! ETH-ASL RotorS simulator (the platform the report's Gazebo plugin used):
//! `rotors_gazebo/resource/fixed_wing/techpod.yaml` (span 2.59 m, wing area
//! 0.47 m², chord 0.18 m, ±20° surface deflections),
//! `rotors_gazebo/resource/fixed_wing/aero_params_techpod.yaml` (coefficients) and
//! `rotors_description/urdf/techpod.xacro` (mass 2.65 kg, body inertia
//! Ixx 0.16632, Iyy 0.3899, Izz 0.5243 kg·m²; the product Ixz = 0.0755 is dropped).
//!
//! Simplifications, all deliberate:
//! * Lift: RotorS fits C_L(α) with a cubic that is only valid on about
//!   α ∈ [0, 0.2] rad (it diverges outside). We use its constant term
//!   C_L0 = 0.2127 and the secant slope of that cubic over 0–0.15 rad,
//!   C_Lα = 5.1 /rad, and blend to flat-plate lift 2·sin²α·cosα beyond the stall
//!   angle α₀ = 0.22 rad with the sigmoid of Beard & McLain (M = 50).
//! * Drag: RotorS's C_D(α) = 0.136 − 0.6737α + 5.4546α², evaluated with α clamped
//!   to ±0.5 rad; the sideslip term is used with a positive sign (0.3842·β²) — the
//!   published value is negative, which would make sideslip reduce drag.
//! * Constant terms listed in several RotorS coefficient vectors (0.0195 in the
//!   drag vectors, −0.1173 in the pitch vectors) are counted once (from the α
//!   vector) so the trim is near zero elevator; the small drag increments of the
//!   aileron/flap deflections are dropped.
//! * Moments are applied in body axes; the thrust is
//!   T = 14.7217 N · throttle (RotorS `c_T`), through the centre of mass.
//!
//! Frames: the world is ENU (x east, y north, z up), the body frame is FLU
//! (x forward, y left, z up). The coefficients are written in the aerodynamic FRD
//! convention (x forward, y right, z down) and converted at the boundary.

use rapier3d::glamx::Vec3;

/// Maximum control-surface deflection (rad), ±20° as in RotorS.
pub const MAX_DEFLECTION: f32 = 0.349_066;
/// Maximum propeller thrust (N) at full throttle (RotorS `c_T`).
pub const MAX_THRUST: f32 = 14.7217;
/// Propeller radius (m), used for the induced velocity of the power model.
pub const PROP_RADIUS: f32 = 0.1;

/// Geometry and aerodynamic coefficients of the airframe.
#[derive(Clone, Debug)]
pub struct Airframe {
    /// Empty mass (kg).
    pub mass: f32,
    /// Principal inertia of the empty airframe about body x, y, z (kg·m²).
    pub inertia: [f32; 3],
    /// Wing span b (m).
    pub span: f32,
    /// Wing area S (m²).
    pub area: f32,
    /// Mean chord c (m).
    pub chord: f32,
    /// Lift at zero α.
    pub cl0: f32,
    /// Lift slope (1/rad).
    pub cl_alpha: f32,
    /// Stall angle of the lift blend (rad).
    pub alpha_stall: f32,
    /// Sharpness of the stall blend.
    pub stall_m: f32,
    /// Drag polynomial in α: c0 + c1·α + c2·α².
    pub cd_alpha: [f32; 3],
    /// Drag increment per β² (1/rad²).
    pub cd_beta2: f32,
    /// Side force per β (1/rad).
    pub cy_beta: f32,
    /// Rolling moment per β.
    pub cl_beta: f32,
    /// Roll damping per p̂.
    pub cl_p: f32,
    /// Rolling moment per r̂.
    pub cl_r: f32,
    /// Rolling moment per aileron deflection (1/rad).
    pub cl_da: f32,
    /// Pitching moment at zero α.
    pub cm0: f32,
    /// Pitching moment per α.
    pub cm_alpha: f32,
    /// Pitch damping per q̂.
    pub cm_q: f32,
    /// Pitching moment per elevator deflection (1/rad; positive = trailing edge down).
    pub cm_de: f32,
    /// Yawing moment per β.
    pub cn_beta: f32,
    /// Yaw damping per r̂.
    pub cn_r: f32,
    /// Yawing moment per rudder deflection (1/rad).
    pub cn_dr: f32,
}

impl Default for Airframe {
    fn default() -> Self {
        Self::techpod()
    }
}

/// Normalised actuator commands of one control step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Controls {
    /// Aileron in [−1, 1]; +1 rolls right (right wing down).
    pub aileron: f32,
    /// Elevator in [−1, 1]; +1 pitches the nose up.
    pub elevator: f32,
    /// Rudder in [−1, 1]; +1 yaws the nose right.
    pub rudder: f32,
    /// Throttle in [0, 1].
    pub throttle: f32,
}

impl Controls {
    /// Builds controls from an action vector, clamping every entry to its bound
    /// (non-finite entries become 0).
    pub fn from_action(a: &[f32]) -> Self {
        let g = |i: usize, lo: f32, hi: f32| {
            let v = a.get(i).copied().unwrap_or(0.0);
            if v.is_finite() { v.clamp(lo, hi) } else { 0.0 }
        };
        Self {
            aileron: g(0, -1.0, 1.0),
            elevator: g(1, -1.0, 1.0),
            rudder: g(2, -1.0, 1.0),
            throttle: g(3, 0.0, 1.0),
        }
    }
}

/// Aerodynamic and propulsive force and moment in the body (FLU) frame.
#[derive(Clone, Copy, Debug, Default)]
pub struct Wrench {
    /// Force (N), body frame.
    pub force: Vec3,
    /// Moment (N·m), body frame.
    pub moment: Vec3,
    /// Thrust (N) actually produced.
    pub thrust: f32,
    /// Airspeed (m/s).
    pub airspeed: f32,
    /// Angle of attack (rad).
    pub alpha: f32,
}

impl Airframe {
    /// The Techpod as modelled in RotorS (see the module docs for the source).
    pub fn techpod() -> Self {
        Self {
            mass: 2.65,
            inertia: [0.16632, 0.3899, 0.5243],
            span: 2.59,
            area: 0.47,
            chord: 0.18,
            cl0: 0.2127,
            cl_alpha: 5.1,
            alpha_stall: 0.22,
            stall_m: 50.0,
            cd_alpha: [0.136, -0.6737, 5.4546],
            cd_beta2: 0.3842,
            cy_beta: -0.3073,
            cl_beta: -0.0154,
            cl_p: -0.1647,
            cl_r: 0.0117,
            cl_da: 0.0117,
            cm0: 0.0435,
            cm_alpha: -2.969,
            cm_q: -106.1541,
            cm_de: -6.1308,
            cn_beta: 0.043,
            cn_r: -0.0827,
            cn_dr: 0.06,
        }
    }

    /// Lift coefficient at α (linear below stall, flat plate beyond).
    pub fn lift_coefficient(&self, alpha: f32) -> f32 {
        let m = self.stall_m;
        let a0 = self.alpha_stall;
        let e1 = (-m * (alpha - a0)).clamp(-30.0, 30.0).exp();
        let e2 = (m * (alpha + a0)).clamp(-30.0, 30.0).exp();
        let sigma = (1.0 + e1 + e2) / ((1.0 + e1) * (1.0 + e2));
        let linear = self.cl0 + self.cl_alpha * alpha;
        let plate = 2.0 * alpha.signum() * alpha.sin().powi(2) * alpha.cos();
        (1.0 - sigma) * linear + sigma * plate
    }

    /// Drag coefficient at α, β.
    pub fn drag_coefficient(&self, alpha: f32, beta: f32) -> f32 {
        let a = alpha.clamp(-0.5, 0.5);
        let [c0, c1, c2] = self.cd_alpha;
        c0 + c1 * a + c2 * a * a + self.cd_beta2 * beta * beta
    }

    /// Force and moment on the airframe.
    ///
    /// `air_vel_body` is the velocity of the airframe relative to the air, in the
    /// body (FLU) frame; `omega_body` the body angular velocity (FLU); `rho` the air
    /// density; `thrust_available` false once the battery is empty.
    pub fn forces(
        &self,
        air_vel_body: Vec3,
        omega_body: Vec3,
        rho: f32,
        c: &Controls,
        thrust_available: bool,
    ) -> Wrench {
        // FRD components.
        let u = air_vel_body.x;
        let v = -air_vel_body.y;
        let w = -air_vel_body.z;
        let p = omega_body.x;
        let q = -omega_body.y;
        let r = -omega_body.z;
        let airspeed = (u * u + v * v + w * w).sqrt();
        let thrust = if thrust_available {
            MAX_THRUST * c.throttle
        } else {
            0.0
        };
        if airspeed < 1e-3 {
            return Wrench {
                force: Vec3::new(thrust, 0.0, 0.0),
                moment: Vec3::ZERO,
                thrust,
                airspeed,
                alpha: 0.0,
            };
        }
        let alpha = w.atan2(u);
        let beta = (v / airspeed).clamp(-1.0, 1.0).asin();
        let qbar = 0.5 * rho * airspeed * airspeed;
        let v_ref = airspeed.max(3.0);
        let p_hat = p * self.span / (2.0 * v_ref);
        let q_hat = q * self.chord / (2.0 * v_ref);
        let r_hat = r * self.span / (2.0 * v_ref);
        let da = c.aileron * MAX_DEFLECTION;
        // +1 elevator = nose up = trailing edge up = negative deflection.
        let de = -c.elevator * MAX_DEFLECTION;
        let dr = c.rudder * MAX_DEFLECTION;

        let lift = qbar * self.area * self.lift_coefficient(alpha);
        let drag = qbar * self.area * self.drag_coefficient(alpha, beta);
        let side = qbar * self.area * self.cy_beta * beta;
        let (sa, ca) = alpha.sin_cos();
        let (sb, cb) = beta.sin_cos();
        // Wind frame (−D, Y, −L) rotated into the body frame (FRD).
        let fx = -drag * ca * cb - side * ca * sb + lift * sa + thrust;
        let fy = -drag * sb + side * cb;
        let fz = -drag * sa * cb - side * sa * sb - lift * ca;

        let a_m = alpha.clamp(-0.6, 0.6);
        let roll = qbar
            * self.area
            * self.span
            * (self.cl_beta * beta + self.cl_p * p_hat + self.cl_r * r_hat + self.cl_da * da);
        let pitch = qbar
            * self.area
            * self.chord
            * (self.cm0 + self.cm_alpha * a_m + self.cm_q * q_hat + self.cm_de * de);
        let yaw = qbar
            * self.area
            * self.span
            * (self.cn_beta * beta + self.cn_r * r_hat + self.cn_dr * dr);
        Wrench {
            force: Vec3::new(fx, -fy, -fz),
            moment: Vec3::new(roll, -pitch, -yaw),
            thrust,
            airspeed,
            alpha,
        }
    }

    /// Level-flight trim at airspeed `v` for total mass `mass` and density `rho`:
    /// (α, elevator command, throttle). Solves L = W, D = T and M = 0 for the
    /// small-angle model (used by tests and the exploration pilot).
    pub fn trim(&self, mass: f32, rho: f32, v: f32) -> (f32, f32, f32) {
        let weight = mass * 9.81;
        let qs = 0.5 * rho * v * v * self.area;
        let cl = weight / qs;
        // Invert the linear lift (below stall).
        let alpha = ((cl - self.cl0) / self.cl_alpha).clamp(-0.2, self.alpha_stall);
        let cm = self.cm0 + self.cm_alpha * alpha;
        let de = -cm / self.cm_de;
        let elevator = (-de / MAX_DEFLECTION).clamp(-1.0, 1.0);
        let drag = qs * self.drag_coefficient(alpha, 0.0);
        let throttle = (drag / MAX_THRUST).clamp(0.0, 1.0);
        (alpha, elevator, throttle)
    }
}

/// Electrical power (W) drawn to produce `thrust` at airspeed `v`, from momentum
/// theory: P = T·(V + v_i)/η with induced velocity v_i = √(T / 2ρA) and an overall
/// propulsion efficiency η = 0.6 (propeller × motor × controller).
pub fn propulsion_power(thrust: f32, airspeed: f32, rho: f32) -> f32 {
    if thrust <= 0.0 {
        return 0.0;
    }
    let disc = std::f32::consts::PI * PROP_RADIUS * PROP_RADIUS;
    let vi = (thrust / (2.0 * rho * disc)).sqrt();
    thrust * (airspeed.max(0.0) + vi) / 0.6
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trim_is_near_zero_elevator_at_cruise() {
        let a = Airframe::techpod();
        let (mass, rho, v) = (2.65, 1.225, 14.0);
        let (alpha, elev, thr) = a.trim(mass, rho, v);
        assert!(alpha > 0.0 && alpha < 0.15, "alpha {alpha}");
        assert!(elev.abs() < 0.5, "elevator {elev}");
        assert!(thr > 0.1 && thr < 0.8, "throttle {thr}");
        // Fed back into `forces`: level flight at α (body pitched up by α, the air
        // coming from ahead and below), no rotation, the trim's controls.
        let air = Vec3::new(v * alpha.cos(), 0.0, -v * alpha.sin());
        let c = Controls {
            elevator: elev,
            throttle: thr,
            ..Default::default()
        };
        let w = a.forces(air, Vec3::ZERO, rho, &c, true);
        assert!((w.alpha - alpha).abs() < 1e-5, "α {} vs {alpha}", w.alpha);
        // Aerodynamic lift (⊥ airflow) and drag (∥ airflow) in the body x–z plane,
        // from the force without thrust.
        let aero = a.forces(air, Vec3::ZERO, rho, &c, false).force;
        let along = air / air.length();
        let up = Vec3::new(alpha.sin(), 0.0, alpha.cos());
        let (lift, drag) = (aero.dot(up), -aero.dot(along));
        let weight = mass * 9.81;
        assert!(
            (lift - weight).abs() < 2e-3 * weight,
            "lift {lift} N vs weight {weight} N"
        );
        assert!(
            (w.thrust - drag).abs() < 1e-3 * drag,
            "thrust {} N vs drag {drag} N",
            w.thrust
        );
        // No pitching moment (scale: the moment of a 0.01 change of C_m).
        let scale = 0.5 * rho * v * v * a.area * a.chord * 0.01;
        assert!(
            w.moment.y.abs() < 1e-3 * scale,
            "pitch moment {}",
            w.moment.y
        );
        assert!(w.moment.x.abs() < 1e-6 && w.moment.z.abs() < 1e-6);
    }

    #[test]
    fn lift_stalls_and_drag_grows() {
        let a = Airframe::techpod();
        assert!(a.lift_coefficient(0.1) > a.lift_coefficient(0.0));
        assert!(a.lift_coefficient(0.6) < a.lift_coefficient(0.2));
        assert!(a.drag_coefficient(0.3, 0.0) > a.drag_coefficient(0.05, 0.0));
        assert!(a.drag_coefficient(0.05, 0.2) > a.drag_coefficient(0.05, 0.0));
    }

    #[test]
    fn surfaces_produce_the_documented_moments() {
        let a = Airframe::techpod();
        let v = Vec3::new(14.0, 0.0, 0.0);
        let base = a.forces(v, Vec3::ZERO, 1.225, &Controls::default(), true);
        let roll_right = Controls {
            aileron: 1.0,
            ..Default::default()
        };
        let nose_up = Controls {
            elevator: 1.0,
            ..Default::default()
        };
        let nose_right = Controls {
            rudder: 1.0,
            ..Default::default()
        };
        // FLU: roll right = +x moment, nose up = −y moment, nose right = −z moment.
        assert!(a.forces(v, Vec3::ZERO, 1.225, &roll_right, true).moment.x > base.moment.x);
        assert!(a.forces(v, Vec3::ZERO, 1.225, &nose_up, true).moment.y < base.moment.y);
        assert!(a.forces(v, Vec3::ZERO, 1.225, &nose_right, true).moment.z < base.moment.z);
        // Lift points up (FLU +z) at a positive angle of attack (air from below).
        let w = a.forces(
            Vec3::new(14.0, 0.0, -1.0),
            Vec3::ZERO,
            1.225,
            &Controls::default(),
            false,
        );
        assert!(w.force.z > 0.0 && w.alpha > 0.0);
        // Roll damping opposes the roll rate.
        let d = a.forces(
            v,
            Vec3::new(1.0, 0.0, 0.0),
            1.225,
            &Controls::default(),
            false,
        );
        assert!(d.moment.x < 0.0);
    }
}
