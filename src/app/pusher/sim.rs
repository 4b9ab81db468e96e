//! The rapier2d Pusher simulator: a torque-driven two-link arm fixed at the centre
//! of a walled pen, a ball and a circular target (a region, not a body).
//!
//! One control step applies the two (clamped) joint torques for [`DT`] = 50 ms in
//! [`SUBSTEPS`] physics steps; after every physics step the ball's active contacts
//! are read from the narrow phase, so even a one-sub-step tap is recorded. The
//! world is rebuilt on `reset`, sleeping is off, CCD is on for the ball only, and
//! nothing is allocated per step (the state is written into reused buffers).
//!
//! Torques: the shoulder motor applies τ1 to the upper arm (its reaction goes to
//! the fixed base), the elbow motor applies τ2 to the forearm and −τ2 to the upper arm.
//! The arm only collides with the ball (it sweeps above the walls); the ball
//! collides with the arm and the walls.
//!
//! Stochastic variant: the scenario's hidden friction/restitution/rolling damping,
//! Gaussian action noise ([`ACTION_NOISE`] of the bound) and ball-velocity process
//! noise ([`BALL_VEL_NOISE`]) each step, from a ChaCha8 stream seeded by the scenario
//! seed. The deterministic variant draws nothing and is bit-for-bit reproducible.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rapier2d::prelude::*;

use super::geometry::*;
use super::scenario::Params;
use super::status::{Status, StatusTracker};
use super::{STATE_DIM, state_vector};
use crate::app::{AppError, Observation, Simulator, StepResult};
use crate::traj::{Event, Outcome, Phase, Scenario};

/// Contact parts of the scene, in the order of their indices.
pub const PARTS: [&str; 7] = [
    "link1",
    "link2",
    "hand",
    "wall_east",
    "wall_west",
    "wall_north",
    "wall_south",
];
/// Number of contact parts.
pub const N_PARTS: usize = PARTS.len();

const ARM_GROUP: Group = Group::GROUP_1;
const BALL_GROUP: Group = Group::GROUP_2;
const WALL_GROUP: Group = Group::GROUP_3;

/// The rapier sets of one world (everything the pipeline mutates), cloneable so a
/// planner can branch from the current state.
#[derive(Clone, Default)]
struct World {
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    ccd: CCDSolver,
}

/// Handles of the bodies and colliders the simulator reads and drives.
#[derive(Clone, Copy)]
struct Handles {
    link1: RigidBodyHandle,
    link2: RigidBodyHandle,
    ball: RigidBodyHandle,
    ball_collider: ColliderHandle,
    /// Collider handle (index part) → part index, for the contact lookup.
    parts: [(ColliderHandle, usize); N_PARTS],
}

/// The Pusher simulator. Build with [`PusherSim::new`], then `reset` from a scenario.
pub struct PusherSim {
    world: World,
    pipeline: PhysicsPipeline,
    params: IntegrationParameters,
    h: Option<Handles>,
    p: Option<Params>,
    stochastic: bool,
    rng: ChaCha8Rng,
    t: usize,
    touching: [bool; N_PARTS],
    since: [usize; N_PARTS],
    tracker: StatusTracker,
    done: bool,
    state: [f32; STATE_DIM],
}

impl Clone for PusherSim {
    fn clone(&self) -> Self {
        PusherSim {
            world: self.world.clone(),
            pipeline: PhysicsPipeline::new(),
            params: self.params,
            h: self.h,
            p: self.p,
            stochastic: self.stochastic,
            rng: self.rng.clone(),
            t: self.t,
            touching: self.touching,
            since: self.since,
            tracker: self.tracker,
            done: self.done,
            state: self.state,
        }
    }
}

impl Default for PusherSim {
    fn default() -> Self {
        Self::new()
    }
}

impl PusherSim {
    /// A simulator with no world yet (call `reset`).
    pub fn new() -> Self {
        let params = IntegrationParameters {
            dt: DT / SUBSTEPS as f32,
            num_solver_iterations: 4,
            ..Default::default()
        };
        PusherSim {
            world: World::default(),
            pipeline: PhysicsPipeline::new(),
            params,
            h: None,
            p: None,
            stochastic: false,
            rng: ChaCha8Rng::seed_from_u64(0),
            t: 0,
            touching: [false; N_PARTS],
            since: [0; N_PARTS],
            tracker: StatusTracker::default(),
            done: true,
            state: [0.0; STATE_DIM],
        }
    }

    /// The target centre of the current scenario.
    pub fn target(&self) -> [f32; 2] {
        self.p.map_or([0.0, 0.0], |p| [p.target_x, p.target_y])
    }

    /// The current state vector.
    pub fn state(&self) -> &[f32; STATE_DIM] {
        &self.state
    }

    /// Control steps taken since reset.
    pub fn t(&self) -> usize {
        self.t
    }

    /// True once the episode has ended.
    pub fn is_done(&self) -> bool {
        self.done
    }

    /// Copies another simulator's dynamic state into `self`, reusing allocations where
    /// rapier allows (used by the planner to branch without rebuilding).
    pub fn copy_from(&mut self, other: &PusherSim) {
        self.world.clone_from(&other.world);
        self.params = other.params;
        self.h = other.h;
        self.p = other.p;
        self.stochastic = other.stochastic;
        self.rng.clone_from(&other.rng);
        self.t = other.t;
        self.touching = other.touching;
        self.since = other.since;
        self.tracker = other.tracker;
        self.done = other.done;
        self.state = other.state;
    }

    fn build(&mut self, p: &Params) {
        let mut w = World::default();
        let arm_groups = InteractionGroups::new(ARM_GROUP, BALL_GROUP, InteractionTestMode::And);
        let wall_groups = InteractionGroups::new(WALL_GROUP, BALL_GROUP, InteractionTestMode::And);
        let ball_groups =
            InteractionGroups::new(BALL_GROUP, ARM_GROUP | WALL_GROUP, InteractionTestMode::And);

        // Walls: four fixed cuboids outside the interior.
        let walls = w.bodies.insert(RigidBodyBuilder::fixed());
        let long = PEN_HALF + 2.0 * WALL_HALF_THICK;
        let off = PEN_HALF + WALL_HALF_THICK;
        let wall_specs = [
            (Vector::new(off, 0.0), WALL_HALF_THICK, long),
            (Vector::new(-off, 0.0), WALL_HALF_THICK, long),
            (Vector::new(0.0, off), long, WALL_HALF_THICK),
            (Vector::new(0.0, -off), long, WALL_HALF_THICK),
        ];
        let mut wall_handles = [ColliderHandle::invalid(); 4];
        for (i, (c, hx, hy)) in wall_specs.into_iter().enumerate() {
            let col = ColliderBuilder::cuboid(hx, hy)
                .translation(c)
                .collision_groups(wall_groups)
                .friction(p.friction)
                .restitution(p.restitution)
                .build();
            wall_handles[i] = w.colliders.insert_with_parent(col, walls, &mut w.bodies);
        }

        // Arm: fixed base, upper arm, forearm with the hand.
        let base = w.bodies.insert(RigidBodyBuilder::fixed());
        let (elbow, _) = forward_kinematics(p.q1, p.q2);
        let link1 = w.bodies.insert(
            RigidBodyBuilder::dynamic()
                .rotation(p.q1)
                .angular_damping(LINK_DAMPING)
                .can_sleep(false),
        );
        let link2 = w.bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(elbow[0], elbow[1]))
                .rotation(p.q1 + p.q2)
                .angular_damping(LINK_DAMPING)
                .can_sleep(false),
        );
        let c1 = ColliderBuilder::capsule_from_endpoints(
            Vector::new(0.0, 0.0),
            Vector::new(L1, 0.0),
            LINK_RADIUS,
        )
        .mass(LINK1_MASS)
        .collision_groups(arm_groups)
        .friction(p.friction)
        .restitution(p.restitution)
        .build();
        let h1 = w.colliders.insert_with_parent(c1, link1, &mut w.bodies);
        let hand_mass = 0.2 * LINK2_MASS;
        let c2 = ColliderBuilder::capsule_from_endpoints(
            Vector::new(0.0, 0.0),
            Vector::new(L2, 0.0),
            LINK_RADIUS,
        )
        .mass(LINK2_MASS - hand_mass)
        .collision_groups(arm_groups)
        .friction(p.friction)
        .restitution(p.restitution)
        .build();
        let h2 = w.colliders.insert_with_parent(c2, link2, &mut w.bodies);
        let ch = ColliderBuilder::ball(HAND_RADIUS)
            .translation(Vector::new(L2, 0.0))
            .mass(hand_mass)
            .collision_groups(arm_groups)
            .friction(p.friction)
            .restitution(p.restitution)
            .build();
        let hh = w.colliders.insert_with_parent(ch, link2, &mut w.bodies);
        let shoulder = RevoluteJointBuilder::new()
            .local_anchor1(Vector::new(0.0, 0.0))
            .local_anchor2(Vector::new(0.0, 0.0))
            .contacts_enabled(false);
        w.impulse_joints.insert(base, link1, shoulder, true);
        let elbow_joint = RevoluteJointBuilder::new()
            .local_anchor1(Vector::new(L1, 0.0))
            .local_anchor2(Vector::new(0.0, 0.0))
            .limits([-ELBOW_LIMIT, ELBOW_LIMIT])
            .contacts_enabled(false);
        w.impulse_joints.insert(link1, link2, elbow_joint, true);

        // Ball.
        let ball = w.bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(p.ball_x, p.ball_y))
                .linear_damping(p.ball_damping)
                .angular_damping(p.ball_damping)
                .ccd_enabled(true)
                .can_sleep(false),
        );
        let cb = ColliderBuilder::ball(p.ball_radius)
            .mass(p.ball_mass())
            .collision_groups(ball_groups)
            .friction(p.friction)
            .restitution(p.restitution)
            .build();
        let bc = w.colliders.insert_with_parent(cb, ball, &mut w.bodies);

        self.world = w;
        self.pipeline = PhysicsPipeline::new();
        self.h = Some(Handles {
            link1,
            link2,
            ball,
            ball_collider: bc,
            parts: [
                (h1, 0),
                (h2, 1),
                (hh, 2),
                (wall_handles[0], 3),
                (wall_handles[1], 4),
                (wall_handles[2], 5),
                (wall_handles[3], 6),
            ],
        });
    }

    fn observe(&mut self) {
        let (Some(h), Some(p)) = (self.h, self.p) else {
            return;
        };
        let b = &self.world.bodies;
        let l1 = &b[h.link1];
        let l2 = &b[h.link2];
        let ball = &b[h.ball];
        let a1 = l1.rotation().angle();
        let a2 = l2.rotation().angle();
        let q1 = wrap_angle(a1);
        let q2 = wrap_angle(a2 - a1);
        let dq1 = l1.angvel();
        let dq2 = l2.angvel() - l1.angvel();
        let bp = ball.translation();
        let bv = ball.linvel();
        self.state = state_vector(
            q1,
            q2,
            dq1,
            dq2,
            [bp.x, bp.y],
            [bv.x, bv.y],
            p.ball_radius,
            p.ball_mass(),
        );
    }

    /// One control step with a torque pair; `events` receives contact and end events.
    /// Returns the reward and, when the episode ended, its outcome.
    pub fn step_into(&mut self, action: &[f32], events: &mut Vec<Event>) -> (f32, Option<Outcome>) {
        let (Some(h), Some(_)) = (self.h, self.p) else {
            return (0.0, None);
        };
        if self.done {
            return (0.0, None);
        }
        let mut tau = [0.0f32; 2];
        for (i, t) in tau.iter_mut().enumerate() {
            let a = action.get(i).copied().unwrap_or(0.0);
            let a = if a.is_finite() { a } else { 0.0 };
            *t = a.clamp(-TORQUE_MAX[i], TORQUE_MAX[i]);
            if self.stochastic {
                let n: f32 = StandardNormal.sample(&mut self.rng);
                *t = (*t + n * ACTION_NOISE * TORQUE_MAX[i]).clamp(-TORQUE_MAX[i], TORQUE_MAX[i]);
            }
        }
        {
            let b = &mut self.world.bodies;
            let l1 = &mut b[h.link1];
            l1.reset_torques(false);
            l1.add_torque(tau[0] - tau[1], true);
            let l2 = &mut b[h.link2];
            l2.reset_torques(false);
            l2.add_torque(tau[1], true);
        }
        let mut touched = [false; N_PARTS];
        let w = &mut self.world;
        for _ in 0..SUBSTEPS {
            self.pipeline.step(
                Vector::new(0.0, 0.0),
                &self.params,
                &mut w.islands,
                &mut w.broad_phase,
                &mut w.narrow_phase,
                &mut w.bodies,
                &mut w.colliders,
                &mut w.impulse_joints,
                &mut w.multibody_joints,
                &mut w.soft_bodies,
                &mut w.ccd,
                &(),
                &(),
            );
            for pair in w.narrow_phase.contact_pairs_with(h.ball_collider) {
                if !pair.has_any_active_contact() {
                    continue;
                }
                let other = if pair.collider1 == h.ball_collider {
                    pair.collider2
                } else {
                    pair.collider1
                };
                if let Some(&(_, i)) = h.parts.iter().find(|(c, _)| *c == other) {
                    touched[i] = true;
                }
            }
        }
        if self.stochastic {
            let nx: f32 = StandardNormal.sample(&mut self.rng);
            let ny: f32 = StandardNormal.sample(&mut self.rng);
            let ball = &mut w.bodies[h.ball];
            let v = ball.linvel();
            ball.set_linvel(
                Vector::new(v.x + nx * BALL_VEL_NOISE, v.y + ny * BALL_VEL_NOISE),
                true,
            );
        }
        self.t += 1;
        self.observe();
        #[allow(clippy::needless_range_loop)]
        for i in 0..N_PARTS {
            if touched[i] && !self.touching[i] {
                self.touching[i] = true;
                self.since[i] = self.t;
                events.push(contact_event(self.t, i, Phase::Start, None));
            } else if !touched[i] && self.touching[i] {
                self.touching[i] = false;
                events.push(contact_event(
                    self.t,
                    i,
                    Phase::End,
                    Some((self.t - self.since[i]) as f64),
                ));
            }
        }
        let target = self.target();
        let status = self.tracker.update(&self.state, target, self.t);
        let reward = super::reward(&self.state, target, status == Status::Success);
        let outcome = match status {
            Status::Running => None,
            s => {
                self.done = true;
                for i in 0..N_PARTS {
                    if self.touching[i] {
                        self.touching[i] = false;
                        events.push(contact_event(
                            self.t,
                            i,
                            Phase::End,
                            Some((self.t - self.since[i]) as f64),
                        ));
                    }
                }
                let kind = match s {
                    Status::Success => Some("goal_reached"),
                    Status::OutOfReach => Some("out_of_reach"),
                    _ => None,
                };
                if let Some(kind) = kind {
                    events.push(Event {
                        step: self.t,
                        kind: kind.into(),
                        subject: "ball".into(),
                        object: if s == Status::Success {
                            "target".into()
                        } else {
                            "arm".into()
                        },
                        phase: Phase::Instant,
                        value: None,
                    });
                }
                Some(self.tracker.outcome(s, self.t))
            }
        };
        (reward, outcome)
    }

    /// Resets from validated parameters.
    pub fn reset_params(&mut self, p: &Params, seed: u64, stochastic: bool) {
        self.p = Some(*p);
        self.stochastic = stochastic;
        self.rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5053_4852_5f4e_4f49);
        self.t = 0;
        self.touching = [false; N_PARTS];
        self.since = [0; N_PARTS];
        self.tracker = StatusTracker::default();
        self.done = false;
        self.build(p);
        self.observe();
        let target = self.target();
        self.tracker.update(&self.state, target, 0);
    }
}

#[cfg(test)]
impl PusherSim {
    /// Sets the ball's velocity (tests only).
    pub fn push_ball_for_test(&mut self, v: [f32; 2]) {
        if let Some(h) = self.h {
            self.world.bodies[h.ball].set_linvel(Vector::new(v[0], v[1]), true);
        }
    }
}

fn contact_event(step: usize, part: usize, phase: Phase, value: Option<f64>) -> Event {
    Event {
        step,
        kind: "contact".into(),
        subject: "ball".into(),
        object: PARTS[part].into(),
        phase,
        value,
    }
}

impl Simulator for PusherSim {
    fn reset(&mut self, scenario: &Scenario) -> Result<Observation, AppError> {
        let p = Params::from_scenario(scenario)?;
        self.reset_params(&p, scenario.seed, scenario.stochastic);
        Ok(Observation {
            t: 0,
            state: self.state.to_vec(),
            task: self.target().to_vec(),
        })
    }

    fn step(&mut self, action: &[f32]) -> StepResult {
        let mut events = Vec::new();
        let (reward, done) = self.step_into(action, &mut events);
        StepResult {
            obs: Observation {
                t: self.t,
                state: self.state.to_vec(),
                task: self.target().to_vec(),
            },
            reward,
            events,
            done,
        }
    }

    /// Adds `delta_v` (2 components, m/s) to the ball's velocity.
    fn disturb(&mut self, d: &crate::contract::Disturbance) -> Result<(), AppError> {
        let dv = d.components(2)?;
        let Some(h) = self.h else {
            return Err(AppError::InvalidField {
                field: "disturbance".into(),
                message: "the simulator has not been reset".into(),
            });
        };
        let ball = &mut self.world.bodies[h.ball];
        let v = ball.linvel();
        ball.set_linvel(Vector::new(v.x + dv[0], v.y + dv[1]), true);
        Ok(())
    }
}
