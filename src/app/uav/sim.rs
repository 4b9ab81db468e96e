//! The UAV simulator ([`UavSimulator`]): one rapier3d dynamic rigid body (the
//! airframe, mass and inertia including the payload) over a fixed ground slab and
//! optional box buildings, driven by the aerodynamic wrench of [`super::aero`] and
//! the wind of [`super::weather`].
//!
//! Pause-simulate-pause stepping, as the report's Gazebo plugin: `step(action)`
//! applies the action, runs [`SUBSTEPS`] physics steps of [`SUB_DT`] s (the
//! aerodynamic forces are recomputed before every sub-step), then stops and returns
//! the resulting state — every control step is exactly `SUBSTEPS · SUB_DT` = 0.2 s.
//!
//! The deterministic variant is reproducible from the scenario (gust phases and
//! building placement come from its seed). The stochastic variant adds turbulence
//! (intensity `turbulence`, hidden), actuator noise and sensor noise on the
//! returned observation.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rapier3d::glamx::{EulerRot, Quat, Vec3};
use rapier3d::prelude::*;

use super::aero::{Airframe, Controls, propulsion_power};
use super::eval::{self, ground_speed};
use super::scenario::{Mission, NEAR_GROUND_ALT};
use super::weather::{BATTERY_ENERGY_J, WindField, air_density, battery_capacity_factor};
use super::{HORIZON, STATE_DIM, idx};
use crate::app::{AppError, Observation, Simulator, StepResult};
use crate::traj::{Event, Outcome, Phase, Scenario};

/// Physics sub-steps per control step (the report's k).
pub const SUBSTEPS: usize = 10;
/// Physics time step (s).
pub const SUB_DT: f32 = 0.02;

/// Actuator noise σ (normalised units) of the stochastic variant.
const ACTUATOR_NOISE: f32 = 0.05;
/// Sensor noise σ per state dimension of the stochastic variant.
const SENSOR_NOISE: [f32; STATE_DIM] = [
    0.3, 0.3, 0.3, 0.005, 0.005, 0.005, 0.1, 0.1, 0.1, 0.01, 0.01, 0.01, 0.2, 0.2, 0.1, 0.0, 0.0,
    0.0,
];

/// Principal inertia added by a payload of mass `m` (kg), modelled as a uniform
/// 0.6 × 0.2 × 0.1 m box at the centre of mass.
pub fn payload_inertia(m: f32) -> [f32; 3] {
    [
        m / 12.0 * (0.2 * 0.2 + 0.1 * 0.1),
        m / 12.0 * (0.6 * 0.6 + 0.1 * 0.1),
        m / 12.0 * (0.6 * 0.6 + 0.2 * 0.2),
    ]
}

/// Orientation from the state's Euler angles (roll right-wing-down positive,
/// pitch nose-up positive, yaw counter-clockwise from +x).
pub fn orientation(roll: f32, pitch: f32, yaw: f32) -> Quat {
    Quat::from_euler(EulerRot::ZYX, yaw, -pitch, roll)
}

/// The fixed-wing simulator.
pub struct UavSimulator {
    airframe: Airframe,
    world: PhysicsWorld,
    body: RigidBodyHandle,
    collider: ColliderHandle,
    obstacles: Vec<(ColliderHandle, String)>,
    mission: Option<Mission>,
    wind: WindField,
    energy: f32,
    time: f32,
    step: usize,
    near_ground: bool,
    battery_empty: bool,
    done: Option<Outcome>,
    states: Vec<Vec<f32>>,
    last_obs: Option<Observation>,
    noise_rng: ChaCha8Rng,
}

impl Default for UavSimulator {
    fn default() -> Self {
        Self::new()
    }
}

impl UavSimulator {
    /// An empty simulator (call `reset`).
    pub fn new() -> Self {
        let mut world = PhysicsWorld::default();
        let body = world.insert_body(RigidBodyBuilder::fixed());
        let collider = world.insert_collider(ColliderBuilder::ball(0.1), Some(body));
        Self {
            airframe: Airframe::techpod(),
            world,
            body,
            collider,
            obstacles: Vec::new(),
            mission: None,
            wind: WindField::new(0.0, 0.0, 0.0, 0.0, 0.0, 0),
            energy: 0.0,
            time: 0.0,
            step: 0,
            near_ground: false,
            battery_empty: false,
            done: None,
            states: Vec::new(),
            last_obs: None,
            noise_rng: ChaCha8Rng::seed_from_u64(0),
        }
    }

    /// The true (noise-free) state vector.
    pub fn true_state(&self) -> Vec<f32> {
        let Some(m) = &self.mission else {
            return vec![0.0; STATE_DIM];
        };
        let b = &self.world.bodies[self.body];
        let p = b.translation();
        let rot = *b.rotation();
        let (yaw, neg_pitch, roll) = rot.to_euler(EulerRot::ZYX);
        let v = b.linvel();
        let w_body = rot.inverse() * b.angvel();
        let wind = self.wind.at(p.z, self.time);
        let mut s = vec![0.0; STATE_DIM];
        s[idx::X] = p.x;
        s[idx::Y] = p.y;
        s[idx::Z] = p.z;
        s[idx::ROLL] = roll;
        s[idx::PITCH] = -neg_pitch;
        s[idx::YAW] = yaw;
        s[idx::VX] = v.x;
        s[idx::VY] = v.y;
        s[idx::VZ] = v.z;
        s[idx::ROLL_RATE] = w_body.x;
        s[idx::PITCH_RATE] = -w_body.y;
        s[idx::YAW_RATE] = w_body.z;
        s[idx::WIND_X] = wind.x;
        s[idx::WIND_Y] = wind.y;
        s[idx::WIND_Z] = wind.z;
        s[idx::BATTERY] = self.energy / BATTERY_ENERGY_J;
        s[idx::TEMPERATURE] = m.temperature;
        s[idx::PAYLOAD] = m.payload;
        s
    }

    fn observe(&mut self) -> Observation {
        let mut s = self.true_state();
        if self.mission.as_ref().is_some_and(|m| m.stochastic) {
            for (x, sd) in s.iter_mut().zip(SENSOR_NOISE) {
                if sd > 0.0 {
                    // σ > 0 always: infallible.
                    if let Ok(n) = Normal::new(0.0, sd) {
                        *x += n.sample(&mut self.noise_rng);
                    }
                }
            }
        }
        let task = self.mission.as_ref().map(Mission::task).unwrap_or_default();
        Observation {
            t: self.step,
            state: s,
            task,
        }
    }

    fn contact_with(&self) -> Option<String> {
        for pair in self.world.contact_pairs_with(self.collider) {
            if pair.has_any_active_contact() {
                let other = if pair.collider1 == self.collider {
                    pair.collider2
                } else {
                    pair.collider1
                };
                let name = self
                    .obstacles
                    .iter()
                    .find(|(h, _)| *h == other)
                    .map_or("ground".to_string(), |(_, n)| n.clone());
                return Some(name);
            }
        }
        None
    }

    fn finish(&self, reason: &str) -> Outcome {
        let Some(m) = &self.mission else {
            return eval::empty_outcome(reason);
        };
        let mut o = eval::outcome_from_states(m, &self.states);
        // The simulator knows why it stopped; the state-based evaluation agrees
        // except for contacts it cannot see (kept as the simulator says).
        o.reason = reason.to_string();
        o.success = reason == "success";
        o.terminated = reason != "timeout";
        o.truncated = reason == "timeout";
        o.steps = self.step;
        o
    }
}

impl Simulator for UavSimulator {
    fn reset(&mut self, scenario: &Scenario) -> Result<Observation, AppError> {
        let m = Mission::from_scenario(scenario)?;
        let mut world = PhysicsWorld {
            gravity: Vec3::new(0.0, 0.0, -9.81),
            ..Default::default()
        };
        world.integration_parameters.dt = SUB_DT;
        // Ground: a 10 km slab whose top face is z = 0.
        let ground = world.insert_body(RigidBodyBuilder::fixed());
        world.insert_collider(
            ColliderBuilder::cuboid(5_000.0, 5_000.0, 1.0).translation(Vec3::new(0.0, 0.0, -1.0)),
            Some(ground),
        );
        let mut obstacles = Vec::new();
        for (i, b) in m.buildings.iter().enumerate() {
            let h = world.insert_collider(
                ColliderBuilder::cuboid(b.half[0], b.half[1], b.height / 2.0)
                    .translation(Vec3::new(b.center[0], b.center[1], b.height / 2.0)),
                Some(ground),
            );
            obstacles.push((h, format!("building_{i}")));
        }
        let mass = self.airframe.mass + m.payload;
        let pi = payload_inertia(m.payload);
        let inertia = Vec3::new(
            self.airframe.inertia[0] + pi[0],
            self.airframe.inertia[1] + pi[1],
            self.airframe.inertia[2] + pi[2],
        );
        let rho = air_density(m.temperature, m.start[2]);
        let (alpha, _, _) = self.airframe.trim(mass, rho, m.start_speed);
        let rot = orientation(0.0, alpha, m.start_yaw);
        let wind = WindField::new(
            m.wind[0],
            m.wind[1],
            m.wind[2],
            m.gust_amplitude,
            m.turbulence,
            m.seed,
        );
        let start = Vec3::from(m.start);
        let heading = Vec3::new(m.start_yaw.cos(), m.start_yaw.sin(), 0.0);
        let v0 = heading * m.start_speed + wind.at(start.z, 0.0);
        let body = world.insert_body(
            RigidBodyBuilder::dynamic()
                .pose(Pose::from_parts(start, rot))
                .linvel(v0)
                .additional_mass_properties(MassProperties::new(Vec3::ZERO, mass, inertia))
                .can_sleep(false),
        );
        // Fuselage + wing as one thin box (1.0 m long, 2.6 m span, 0.16 m high).
        let collider = world.insert_collider(
            ColliderBuilder::cuboid(
                eval::AIRFRAME_HALF[0],
                eval::AIRFRAME_HALF[1],
                eval::AIRFRAME_HALF[2],
            )
            .density(0.0),
            Some(body),
        );
        self.world = world;
        self.body = body;
        self.collider = collider;
        self.obstacles = obstacles;
        self.wind = wind;
        self.energy = m.battery_init * battery_capacity_factor(m.temperature) * BATTERY_ENERGY_J;
        self.time = 0.0;
        self.step = 0;
        self.near_ground = m.start[2] < NEAR_GROUND_ALT;
        self.battery_empty = self.energy <= 0.0;
        self.done = None;
        self.noise_rng = ChaCha8Rng::seed_from_u64(m.seed ^ 0x0b5e_12e5);
        self.mission = Some(m);
        self.states.clear();
        self.states.push(self.true_state());
        let obs = self.observe();
        self.last_obs = Some(obs.clone());
        Ok(obs)
    }

    fn step(&mut self, action: &[f32]) -> StepResult {
        if let (Some(done), Some(obs)) = (&self.done, &self.last_obs) {
            return StepResult {
                obs: obs.clone(),
                reward: 0.0,
                events: Vec::new(),
                done: Some(done.clone()),
            };
        }
        let Some(m) = self.mission.clone() else {
            let obs = self.observe();
            return StepResult {
                obs,
                reward: 0.0,
                events: Vec::new(),
                done: Some(eval::empty_outcome("not_reset")),
            };
        };
        let mut c = Controls::from_action(action);
        if m.stochastic
            && let Ok(n) = Normal::new(0.0f32, ACTUATOR_NOISE)
        {
            c.aileron = (c.aileron + n.sample(&mut self.noise_rng)).clamp(-1.0, 1.0);
            c.elevator = (c.elevator + n.sample(&mut self.noise_rng)).clamp(-1.0, 1.0);
            c.rudder = (c.rudder + n.sample(&mut self.noise_rng)).clamp(-1.0, 1.0);
            c.throttle = (c.throttle + n.sample(&mut self.noise_rng)).clamp(0.0, 1.0);
        }
        let before = self.states.last().cloned().unwrap_or_default();
        let d_before = eval::goal_distance(&m, &before);
        let e_before = self.energy;
        let mut events = Vec::new();
        let mut crash: Option<String> = None;
        self.step += 1;
        for _ in 0..SUBSTEPS {
            let b = &mut self.world.bodies[self.body];
            let p = b.translation();
            let rot = *b.rotation();
            let wind = self.wind.at(p.z, self.time);
            let air_body = rot.inverse() * (b.linvel() - wind);
            let omega_body = rot.inverse() * b.angvel();
            let rho = air_density(m.temperature, p.z);
            let w = self
                .airframe
                .forces(air_body, omega_body, rho, &c, self.energy > 0.0);
            b.reset_forces(true);
            b.reset_torques(true);
            b.add_force(rot * w.force, true);
            b.add_torque(rot * w.moment, true);
            self.world.step();
            self.time += SUB_DT;
            self.wind.advance(SUB_DT);
            if self.energy > 0.0 {
                self.energy -= propulsion_power(w.thrust, w.airspeed, rho) * SUB_DT;
                if self.energy <= 0.0 {
                    self.energy = 0.0;
                    if !self.battery_empty {
                        self.battery_empty = true;
                        events.push(Event {
                            step: self.step,
                            kind: "battery_empty".into(),
                            subject: "uav".into(),
                            object: "battery".into(),
                            phase: Phase::Instant,
                            value: None,
                        });
                    }
                }
            }
            if let Some(what) = self.contact_with() {
                crash = Some(what);
                break;
            }
        }
        let state = self.true_state();
        let non_finite = state.iter().any(|x| !x.is_finite());
        self.states.push(state.clone());
        let z = state[idx::Z];
        if (z < NEAR_GROUND_ALT) != self.near_ground {
            self.near_ground = !self.near_ground;
            events.push(Event {
                step: self.step,
                kind: "near_ground".into(),
                subject: "uav".into(),
                object: "ground".into(),
                phase: if self.near_ground {
                    Phase::Start
                } else {
                    Phase::End
                },
                value: Some(z as f64),
            });
        }
        let mut reward =
            d_before - eval::goal_distance(&m, &state) - 0.002 * (e_before - self.energy) / 100.0;
        if self.near_ground {
            reward -= 1.0;
        }
        let mut done = None;
        if let Some(what) = crash.or_else(|| non_finite.then(|| "numerics".to_string())) {
            events.push(Event {
                step: self.step,
                kind: "crash".into(),
                subject: "uav".into(),
                object: what,
                phase: Phase::Instant,
                value: Some(ground_speed(&state) as f64),
            });
            reward -= 100.0;
            done = Some(self.finish("crash"));
        } else if let Some(g) = eval::reached_goal(&m, &state) {
            events.push(Event {
                step: self.step,
                kind: "goal_reached".into(),
                subject: "uav".into(),
                object: format!("goal_{g}"),
                phase: Phase::Instant,
                value: Some(eval::distance3(&state, &m.goals[g]) as f64),
            });
            reward += 100.0;
            done = Some(self.finish("success"));
        } else if self.step >= HORIZON {
            done = Some(self.finish("timeout"));
        }
        let obs = self.observe();
        self.done = done.clone();
        self.last_obs = Some(obs.clone());
        StepResult {
            obs,
            reward,
            events,
            done,
        }
    }

    /// Adds `delta_v` (3 components, m/s, world axes) to the airframe's velocity —
    /// the effect of a sudden gust. Ignored once the episode has ended.
    fn disturb(&mut self, d: &crate::contract::Disturbance) -> Result<(), AppError> {
        let dv = d.components(3)?;
        if self.mission.is_none() {
            return Err(AppError::InvalidField {
                field: "disturbance".into(),
                message: "the simulator has not been reset".into(),
            });
        }
        if self.done.is_some() {
            return Ok(());
        }
        let b = &mut self.world.bodies[self.body];
        let v = b.linvel();
        b.set_linvel(v + Vec3::new(dv[0], dv[1], dv[2]), true);
        Ok(())
    }
}
