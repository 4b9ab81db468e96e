//! Episode status from states alone: success (the ball centre inside the target),
//! ball lost out of reach for good, timeout; plus the running outcome metrics.
//!
//! The simulator and [`crate::app::Application::evaluate`] share this tracker, so a
//! recorded trajectory and a world model's predicted one are judged the same way.

use std::collections::BTreeMap;

use super::geometry::*;
use super::{S_BALL_R, S_BALL_VX, S_BALL_VY, S_BALL_X, S_BALL_Y, S_HAND_X, S_HAND_Y};
use crate::traj::Outcome;

/// Where an episode stands after a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    /// Still going.
    Running,
    /// The ball centre entered the target.
    Success,
    /// The ball rests outside the arm's reach (lost for good).
    OutOfReach,
    /// The horizon passed.
    Timeout,
}

/// Incremental status and metric tracker over a state sequence.
#[derive(Clone, Copy, Debug, Default)]
pub struct StatusTracker {
    lost: usize,
    prev: Option<[f32; 4]>,
    ball_travel: f32,
    hand_travel: f32,
    min_distance: f32,
    final_distance: f32,
}

/// True when the ball cannot be touched by the arm from where it is.
pub fn out_of_reach(state: &[f32]) -> bool {
    let (x, y, r) = (state[S_BALL_X], state[S_BALL_Y], state[S_BALL_R]);
    (x * x + y * y).sqrt() - r > REACH
}

impl StatusTracker {
    /// Feeds the state after control step `t` (t = 0: the reset state).
    pub fn update(&mut self, state: &[f32], target: [f32; 2], t: usize) -> Status {
        let b = [state[S_BALL_X], state[S_BALL_Y]];
        let hnd = [state[S_HAND_X], state[S_HAND_Y]];
        let d = ((b[0] - target[0]).powi(2) + (b[1] - target[1]).powi(2)).sqrt();
        match self.prev {
            Some(p) => {
                self.ball_travel += ((b[0] - p[0]).powi(2) + (b[1] - p[1]).powi(2)).sqrt();
                self.hand_travel += ((hnd[0] - p[2]).powi(2) + (hnd[1] - p[3]).powi(2)).sqrt();
                self.min_distance = self.min_distance.min(d);
            }
            None => self.min_distance = d,
        }
        self.prev = Some([b[0], b[1], hnd[0], hnd[1]]);
        self.final_distance = d;
        if t == 0 {
            return Status::Running;
        }
        if d < TARGET_RADIUS {
            return Status::Success;
        }
        let speed = (state[S_BALL_VX].powi(2) + state[S_BALL_VY].powi(2)).sqrt();
        if out_of_reach(state) && speed < LOST_SPEED {
            self.lost += 1;
        } else {
            self.lost = 0;
        }
        if self.lost >= LOST_STEPS {
            return Status::OutOfReach;
        }
        if t >= HORIZON {
            return Status::Timeout;
        }
        Status::Running
    }

    /// Metrics so far (see `Pusher::outcome_metrics`).
    pub fn metrics(&self, status: Status, steps: usize) -> BTreeMap<String, f64> {
        let ttg = if status == Status::Success {
            steps
        } else {
            HORIZON
        } as f64
            * DT as f64;
        [
            ("time_to_goal", ttg),
            ("final_distance", self.final_distance as f64),
            ("min_distance", self.min_distance as f64),
            ("ball_travel", self.ball_travel as f64),
            ("hand_travel", self.hand_travel as f64),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), (v * 1e6).round() / 1e6))
        .collect()
    }

    /// The outcome for an episode that ended with `status` after `steps` control steps.
    pub fn outcome(&self, status: Status, steps: usize) -> Outcome {
        let (success, terminated, truncated, reason) = match status {
            Status::Success => (true, true, false, "success"),
            Status::OutOfReach => (false, true, false, "out_of_reach"),
            Status::Timeout => (false, false, true, "timeout"),
            Status::Running => (false, false, false, "running"),
        };
        Outcome {
            success,
            steps,
            terminated,
            truncated,
            reason: reason.into(),
            metrics: self.metrics(status, steps),
        }
    }
}
