//! `lingauss`: a tiny linear-Gaussian [`Application`] with known noise, used to
//! test and demonstrate the world models without a physics simulator.
//!
//! State `[p, v]`, action `u ∈ [−1, 1]`, task `[goal]`, `dt = 0.1`, horizon 40:
//! `p' = p + dt·v + σ ε₁`, `v' = 0.9 v + 0.2 u + σ ε₂` with `σ = noise_std` when the
//! scenario is stochastic (0 otherwise). Success: `|p − goal| < 0.1` at some step
//! (metric `time_to_goal`, seconds). `noise_std` is a hidden parameter. The agent
//! is a proportional-derivative controller (also available as a [`BatchPolicy`]).
//! Unlisted: `app::registry()` (and `GET /apps`) leave it out, `app::get("lingauss")`
//! resolves it for every command and route.

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::app::{
    Agent, AppError, Application, BatchPolicy, Expectations, Observation, OutcomeMetric, Scene,
    Simulator, StepResult,
};
use crate::traj::{
    Dim, Interval, NamedCondition, Outcome, Scenario, ScenarioRange, Spec, Trajectory,
};

/// Id of the toy application.
pub const TOY_APP: &str = "lingauss";
const DT: f32 = 0.1;
const HORIZON: usize = 40;

/// The linear-Gaussian toy application.
#[derive(Debug, Clone)]
pub struct LinearGaussian {
    spec: Spec,
}

impl Default for LinearGaussian {
    fn default() -> Self {
        Self::new()
    }
}

impl LinearGaussian {
    /// The toy application.
    pub fn new() -> Self {
        Self {
            spec: Spec {
                app: TOY_APP.into(),
                state: vec![
                    Dim::new("p", "m", -2.0, 2.0, "position"),
                    Dim::new("v", "m/s", -1.0, 1.0, "velocity"),
                ],
                action: vec![Dim::new("u", "", -1.0, 1.0, "push")],
                task: vec![Dim::new("goal", "m", -1.0, 1.0, "goal position")],
                dt: DT,
                horizon: HORIZON,
            },
        }
    }

    /// One noiseless step.
    pub fn mean_step(s: &[f32], u: f32) -> [f32; 2] {
        let u = u.clamp(-1.0, 1.0);
        [s[0] + DT * s[1], 0.9 * s[1] + 0.2 * u]
    }
}

fn reached(s: &[f32], goal: f32) -> bool {
    (s[0] - goal).abs() < 0.1
}

fn pd(s: &[f32], goal: f32) -> f32 {
    (2.0 * (goal - s[0]) - 1.0 * s[1]).clamp(-1.0, 1.0)
}

struct ToySim {
    s: [f32; 2],
    goal: f32,
    sigma: f32,
    t: usize,
    rng: ChaCha8Rng,
}

impl Simulator for ToySim {
    fn reset(&mut self, sc: &Scenario) -> Result<Observation, AppError> {
        self.s = [sc.param("p0")? as f32, sc.param("v0")? as f32];
        self.goal = sc.param("goal")? as f32;
        self.sigma = if sc.stochastic {
            sc.param("noise_std")? as f32
        } else {
            0.0
        };
        self.t = 0;
        self.rng = ChaCha8Rng::seed_from_u64(sc.seed);
        Ok(Observation {
            t: 0,
            state: self.s.to_vec(),
            task: vec![self.goal],
        })
    }

    fn step(&mut self, action: &[f32]) -> StepResult {
        let u = action.first().copied().unwrap_or(0.0);
        let m = LinearGaussian::mean_step(&self.s, u);
        let (e1, e2) = match Normal::new(0.0f32, self.sigma.max(0.0)) {
            Ok(n) if self.sigma > 0.0 => (n.sample(&mut self.rng), n.sample(&mut self.rng)),
            _ => (0.0, 0.0),
        };
        self.s = [m[0] + e1, m[1] + e2];
        self.t += 1;
        let obs = Observation {
            t: self.t,
            state: self.s.to_vec(),
            task: vec![self.goal],
        };
        let done = if reached(&self.s, self.goal) {
            Some(outcome(true, self.t))
        } else if self.t >= HORIZON {
            Some(outcome(false, self.t))
        } else {
            None
        };
        StepResult {
            obs,
            reward: -(self.s[0] - self.goal).abs(),
            events: Vec::new(),
            done,
        }
    }
}

fn outcome(success: bool, steps: usize) -> Outcome {
    let mut metrics = BTreeMap::new();
    if success {
        metrics.insert("time_to_goal".to_string(), steps as f64 * DT as f64);
    }
    Outcome {
        success,
        steps,
        terminated: success,
        truncated: !success,
        reason: if success { "success" } else { "timeout" }.into(),
        metrics,
    }
}

struct PdAgent;
impl Agent for PdAgent {
    fn act(&mut self, obs: &Observation, _e: &Expectations) -> Vec<f32> {
        vec![pd(&obs.state, obs.task.first().copied().unwrap_or(0.0))]
    }
}

struct RandomAgent(ChaCha8Rng);
impl Agent for RandomAgent {
    fn reset(&mut self, sc: &Scenario, _obs: &Observation) {
        self.0 = ChaCha8Rng::seed_from_u64(sc.seed ^ 0x5eed);
    }
    fn act(&mut self, _obs: &Observation, _e: &Expectations) -> Vec<f32> {
        vec![self.0.random_range(-1.0..=1.0)]
    }
}

/// The PD controller as a batched tensor policy.
pub struct PdBatch;
impl BatchPolicy for PdBatch {
    fn act_batch(&self, states: &tch::Tensor, tasks: &tch::Tensor) -> tch::Tensor {
        let p = states.narrow(1, 0, 1);
        let v = states.narrow(1, 1, 1);
        ((tasks.narrow(1, 0, 1) - p) * 2.0 - v).clamp(-1.0, 1.0)
    }
}

impl Application for LinearGaussian {
    fn spec(&self) -> &Spec {
        &self.spec
    }

    fn default_range(&self) -> ScenarioRange {
        let iv = |min, max| Interval { min, max };
        ScenarioRange {
            params: [
                ("p0".to_string(), iv(-1.0, 1.0)),
                ("v0".to_string(), iv(-0.5, 0.5)),
                ("goal".to_string(), iv(-1.0, 1.0)),
                ("noise_std".to_string(), iv(0.05, 0.05)),
            ]
            .into_iter()
            .collect(),
        }
    }

    fn conditions(&self) -> Vec<NamedCondition> {
        Vec::new()
    }

    fn sample_scenario(
        &self,
        rng: &mut dyn rand::RngCore,
        range: &ScenarioRange,
        stochastic: bool,
    ) -> Result<Scenario, AppError> {
        let r = self.default_range().overlay(range);
        let mut params = BTreeMap::new();
        for (k, iv) in &r.params {
            if iv.min.partial_cmp(&iv.max).is_none_or(|o| o.is_gt()) {
                return Err(AppError::field(format!("range.{k}"), "min must be <= max"));
            }
            let u: f64 = rng.random();
            params.insert(k.clone(), iv.min + u * (iv.max - iv.min));
        }
        Ok(Scenario {
            app: TOY_APP.into(),
            seed: rng.random(),
            stochastic,
            params,
            hidden: vec!["noise_std".into()],
        })
    }

    fn validate_scenario(&self, s: &Scenario) -> Result<(), AppError> {
        for k in ["p0", "v0", "goal", "noise_std"] {
            let v = s.param(k)?;
            if !v.is_finite() {
                return Err(AppError::field(format!("params.{k}"), "must be finite"));
            }
        }
        if s.param("noise_std")? < 0.0 {
            return Err(AppError::field("params.noise_std", "must be >= 0"));
        }
        Ok(())
    }

    fn initial_observation(&self, s: &Scenario) -> Result<Observation, AppError> {
        Ok(Observation {
            t: 0,
            state: vec![s.param("p0")? as f32, s.param("v0")? as f32],
            task: vec![s.param("goal")? as f32],
        })
    }

    fn simulator(&self) -> Box<dyn Simulator> {
        Box::new(ToySim {
            s: [0.0; 2],
            goal: 0.0,
            sigma: 0.0,
            t: 0,
            rng: ChaCha8Rng::seed_from_u64(0),
        })
    }

    fn agent(&self, policy: &str) -> Result<Box<dyn Agent>, AppError> {
        match policy {
            "agent" => Ok(Box::new(PdAgent)),
            "random" => Ok(Box::new(RandomAgent(ChaCha8Rng::seed_from_u64(0)))),
            _ => Err(AppError::field("policy", "must be `agent` or `random`")),
        }
    }

    fn scene(&self, _s: &Scenario) -> Scene {
        Scene::default()
    }

    fn outcome_metrics(&self) -> Vec<OutcomeMetric> {
        vec![
            OutcomeMetric {
                name: "success".into(),
                unit: String::new(),
                description: "reach the goal".into(),
                higher_is_better: true,
                binary: true,
            },
            OutcomeMetric {
                name: "time_to_goal".into(),
                unit: "s".into(),
                description: "time to reach the goal".into(),
                higher_is_better: false,
                binary: false,
            },
        ]
    }

    fn evaluate(&self, _s: &Scenario, states: &[Vec<f32>], tasks: &[Vec<f32>]) -> Outcome {
        for (t, (s, k)) in states.iter().zip(tasks).enumerate().skip(1) {
            if s.len() >= 2 && reached(s, k.first().copied().unwrap_or(0.0)) {
                return outcome(true, t);
            }
        }
        outcome(false, states.len().saturating_sub(1))
    }

    fn render_svg(&self, t: &Trajectory) -> String {
        let pts: Vec<String> = t
            .states
            .iter()
            .enumerate()
            .map(|(i, s)| {
                format!(
                    "{},{}",
                    i * 5,
                    100.0 - 40.0 * s.first().copied().unwrap_or(0.0)
                )
            })
            .collect();
        format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"220\" height=\"200\"><polyline fill=\"none\" stroke=\"black\" points=\"{}\"/></svg>",
            pts.join(" ")
        )
    }
}

impl crate::contract::Learned for LinearGaussian {
    fn batch_policy(&self) -> Option<Box<dyn BatchPolicy>> {
        Some(Box::new(PdBatch))
    }
}
