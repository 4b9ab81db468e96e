//! Commitment to controller primitives ("options"): the Pusher agent's only state.
//!
//! The agent's network picks one of the expert's controller primitives
//! ([`super::expert::CANDIDATES`]) at a *decision point* and the agent then holds
//! that primitive, applying its feedback law every step, until the option ends:
//! after [`Commitment::hold`] control steps, or earlier at the primitive's own
//! termination events — the hand lets go of the ball after touching it (a push or
//! strike is over: [`Commitment::end_on_release`]), the hand first touches it
//! ([`Commitment::end_on_touch`]), or the ball's velocity jumps by more than
//! [`Commitment::impact_speed`] in one step (something hit it: the hand, a wall).
//! Then the network chooses again. The state ([`OptionState`]) is the current
//! option, its timer and what the termination tests remember from the previous
//! step (contact, ball velocity): a few bytes, copied per sample in the batched
//! policy. Everything is a deterministic function of the observed states, so the
//! same observations always give the same decisions.
//!
//! Why: a memoryless arg-max over near-equal primitives dithered between them
//! (see `train.rs`), while the expert's rollout costs — what the network learns —
//! score *holding* each primitive over the planning horizon, which is exactly what
//! a committed option does.

use serde::{Deserialize, Serialize};

use super::geometry::HAND_RADIUS;
use super::*;

/// When an option ends (the termination rule shared by the agent, its batched copy
/// and the trainer; stored with the weights in `policy.json`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Commitment {
    /// Longest an option is held, in control steps (1 = decide every step, the
    /// memoryless policy).
    pub hold: u16,
    /// End the option when the hand loses touch with the ball after touching it.
    pub end_on_release: bool,
    /// End the option when the hand first touches the ball.
    pub end_on_touch: bool,
    /// End the option when the ball's velocity changes by more than this (m/s) in
    /// one control step (a hit or a wall bounce); 0 = never.
    pub impact_speed: f32,
}

impl Default for Commitment {
    fn default() -> Self {
        Commitment {
            hold: 1,
            end_on_release: false,
            end_on_touch: false,
            impact_speed: 0.0,
        }
    }
}

impl Commitment {
    /// Checks the values (from a weights file or training options).
    pub fn check(&self) -> Result<(), String> {
        if self.hold == 0 {
            return Err("commitment.hold must be ≥ 1".into());
        }
        if !self.impact_speed.is_finite() || self.impact_speed < 0.0 {
            return Err("commitment.impact_speed must be finite and ≥ 0".into());
        }
        Ok(())
    }
}

/// Margin (m) within which the hand counts as touching the ball.
pub const TOUCH_MARGIN: f32 = 0.004;

/// Whether the hand touches the ball in state `s` (gap below [`TOUCH_MARGIN`]).
pub fn hand_touches(s: &[f32]) -> bool {
    let d = (s[S_HAND_X] - s[S_BALL_X]).hypot(s[S_HAND_Y] - s[S_BALL_Y]);
    d < s[S_BALL_R] + HAND_RADIUS + TOUCH_MARGIN
}

/// The agent's memory: the option it holds, for how long, and the previous step's
/// contact and ball velocity (for the termination tests). `Copy`, no heap.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OptionState {
    /// The primitive held (index into [`super::expert::CANDIDATES`]); `None` before
    /// the first decision.
    pub option: Option<u8>,
    /// Control steps the option has been applied.
    pub timer: u16,
    touching: bool,
    ball_v: [f32; 2],
}

impl OptionState {
    /// Updates the termination memory with state `s` and says whether a decision is
    /// due now (no option yet, or the held one ended). Call once per control step,
    /// then [`OptionState::hold`].
    pub fn due(&mut self, rule: &Commitment, s: &[f32]) -> bool {
        let touching = hand_touches(s);
        let v = [s[S_BALL_VX], s[S_BALL_VY]];
        let jump = (v[0] - self.ball_v[0]).hypot(v[1] - self.ball_v[1]);
        let ends = self.option.is_none()
            || self.timer >= rule.hold
            || (rule.end_on_release && self.touching && !touching)
            || (rule.end_on_touch && !self.touching && touching)
            || (rule.impact_speed > 0.0 && self.timer > 0 && jump > rule.impact_speed);
        self.touching = touching;
        self.ball_v = v;
        ends
    }

    /// Holds the option one more step, after switching to `choice` when a decision
    /// was taken; returns the primitive to apply.
    pub fn hold(&mut self, choice: Option<usize>) -> usize {
        if let Some(k) = choice {
            self.option = Some(k.min(u8::MAX as usize) as u8);
            self.timer = 0;
        }
        self.timer = self.timer.saturating_add(1);
        self.option.map_or(0, usize::from)
    }

    /// [`OptionState::due`] then [`OptionState::hold`], calling `choose` only at a
    /// decision point.
    pub fn step(&mut self, rule: &Commitment, s: &[f32], choose: impl FnOnce() -> usize) -> usize {
        let choice = self.due(rule, s).then(choose);
        self.hold(choice)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(hand: [f32; 2], ball: [f32; 2], v: [f32; 2]) -> [f32; STATE_DIM] {
        let mut s = [0.0; STATE_DIM];
        s[S_HAND_X] = hand[0];
        s[S_HAND_Y] = hand[1];
        s[S_BALL_X] = ball[0];
        s[S_BALL_Y] = ball[1];
        s[S_BALL_VX] = v[0];
        s[S_BALL_VY] = v[1];
        s[S_BALL_R] = 0.02;
        s
    }

    #[test]
    fn an_option_is_held_for_its_steps_then_chosen_again() {
        let rule = Commitment {
            hold: 3,
            ..Default::default()
        };
        let s = state([0.3, 0.0], [0.0, 0.3], [0.0, 0.0]);
        let mut st = OptionState::default();
        let mut calls = 0;
        let picks: Vec<usize> = (0..7)
            .map(|t| {
                st.step(&rule, &s, || {
                    calls += 1;
                    t
                })
            })
            .collect();
        assert_eq!(picks, vec![0, 0, 0, 3, 3, 3, 6]);
        assert_eq!(calls, 3);
    }

    #[test]
    fn release_and_impact_end_an_option_early() {
        let rule = Commitment {
            hold: 100,
            end_on_release: true,
            end_on_touch: false,
            impact_speed: 0.3,
        };
        let touching = state([0.0, 0.0], [0.046, 0.0], [0.0, 0.0]);
        let apart = state([0.0, 0.0], [0.2, 0.0], [0.0, 0.0]);
        let mut st = OptionState::default();
        assert!(st.due(&rule, &apart));
        st.hold(Some(4));
        assert!(!st.due(&rule, &touching));
        st.hold(None);
        assert!(!st.due(&rule, &touching));
        st.hold(None);
        // The hand let go: the push is over.
        assert!(st.due(&rule, &apart));
        assert_eq!(st.hold(Some(2)), 2);
        // The ball was hit (velocity jump of 0.5 m/s).
        let hit = state([0.0, 0.0], [0.2, 0.0], [0.5, 0.0]);
        assert!(st.due(&rule, &hit));
        // Without the rules the same sequence holds the option.
        let plain = Commitment {
            hold: 100,
            ..Default::default()
        };
        let mut st = OptionState::default();
        assert!(st.due(&plain, &apart));
        st.hold(Some(4));
        for s in [&touching, &touching, &apart, &hit] {
            assert!(!st.due(&plain, s));
            assert_eq!(st.hold(None), 4);
        }
    }
}
