//! [`AgentPool`]: a batched policy made of one [`Agent`] per sample, for
//! applications (or named policies) without a native [`BatchPolicy`].

use std::sync::Mutex;

use tch::Tensor;

use super::super::PwmError;
use crate::app::{Agent, Application, BatchPolicy, Expectations, Observation};
use crate::traj::Scenario;

/// A batched policy made of one [`Agent`] per sample, for applications without a
/// native [`BatchPolicy`] (slower: one `act` call per sample and step).
pub struct AgentPool {
    agents: Mutex<(usize, Vec<Box<dyn Agent>>)>,
    expect: Expectations,
    s: usize,
    k: usize,
}

impl AgentPool {
    /// `n` fresh agents of `app` (`policy` = `agent`, `random` …), reset on the
    /// scenario with the scenario's seed replaced by one derived from `seed` and the
    /// agent's index (so stochastic policies differ between samples, and the
    /// scenario's own noise seed is not used).
    pub fn new(
        app: &dyn Application,
        policy: &str,
        scenario: &Scenario,
        obs: &Observation,
        n: usize,
        seed: u64,
    ) -> Result<Self, PwmError> {
        let mut agents = Vec::with_capacity(n);
        let mut sc = scenario.clone();
        for i in 0..n {
            let mut a = app.agent(policy).map_err(PwmError::from)?;
            sc.seed = seed
                .wrapping_mul(0x9e37_79b9_7f4a_7c15)
                .wrapping_add(i as u64)
                .rotate_left(17);
            a.reset(&sc, obs);
            agents.push(a);
        }
        Ok(Self {
            agents: Mutex::new((obs.t, agents)),
            expect: Expectations::default(),
            s: app.spec().state.len(),
            k: app.spec().task.len(),
        })
    }
}

impl AgentPool {
    /// The same pool with the operator's expectations passed to every agent.
    pub fn with_expectations(mut self, expect: Expectations) -> Self {
        self.expect = expect;
        self
    }
}

impl BatchPolicy for AgentPool {
    fn act_batch(&self, states: &Tensor, tasks: &Tensor) -> Tensor {
        let sv: Vec<f32> = Vec::try_from(&states.contiguous().view([-1])).unwrap_or_default();
        let kv: Vec<f32> = Vec::try_from(&tasks.contiguous().view([-1])).unwrap_or_default();
        let n = states.size()[0] as usize;
        let mut guard = match self.agents.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        let (t, agents) = &mut *guard;
        let expect = &self.expect;
        let mut out = Vec::new();
        let mut a_dim = 0;
        for i in 0..n {
            let obs = Observation {
                t: *t,
                state: sv.get(i * self.s..(i + 1) * self.s).unwrap_or(&[]).to_vec(),
                task: kv.get(i * self.k..(i + 1) * self.k).unwrap_or(&[]).to_vec(),
            };
            let na = agents.len().max(1);
            let a = match agents.get_mut(i % na) {
                Some(ag) => ag.act(&obs, expect),
                None => Vec::new(),
            };
            a_dim = a.len();
            out.extend(a);
        }
        *t += 1;
        Tensor::from_slice(&out).view([n as i64, a_dim as i64])
    }
}
