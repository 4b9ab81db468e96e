//! Training of the UAV agent (`alpaca train-agent --app uav`): exploration data,
//! the GRU world model (tch), its export to the plain-Rust [`WorldModel`], DAgger
//! rounds with the planner, and the distilled batch policy ([`DistilledPolicy`]).
//!
//! Pipeline (defaults in brackets; `TrainOptions` overrides them):
//! 1. collect `episodes` [240] exploration episodes: the proportional pilot with
//!    Ornstein–Uhlenbeck noise of σ ∈ {0.15, 0.35, 0.6, 1.0} (scaled per
//!    actuator) on fresh deterministic scenarios;
//! 2. train the GRU (hidden 32) on one-step state changes in the heading frame,
//!    full episodes with teacher forcing, Adam 3e-3, `epochs` [25];
//! 3. for each further `iterations` round [2 rounds in all]: fly the planner with
//!    the current model (ε = 0.2 random candidates) to collect on-policy data, add
//!    it, retrain (DAgger-style data aggregation);
//! 4. distil the planner into a small MLP over `[N, 18]` states and `[N, 6]` tasks
//!    (the batch policy for world-model forecasting) from the planner's own
//!    decisions on fresh episodes.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::json;
use tch::{Device, Kind, Tensor, nn, nn::OptimizerConfig};

use super::agent::{PlannerAgent, PlannerConfig};
use super::pilot::PilotAgent;
use super::world_model::{IN_DIM, OUT_DIM, WorldModel, delta, features};
use super::{ACTION_DIM, RandomAgent, STATE_DIM, TASK_DIM, UavSimulator, idx, scenario};
use crate::app::{Agent, AppError, BatchPolicy, Expectations, Simulator, TrainOptions};
use crate::traj::ScenarioRange;

/// One recorded episode: states (T+1), actions (T), tasks.
#[derive(Clone, Debug)]
pub struct Episode {
    /// States, T+1 rows.
    pub states: Vec<Vec<f32>>,
    /// Actions, T rows.
    pub actions: Vec<Vec<f32>>,
    /// Task (constant).
    pub task: Vec<f32>,
    /// Success.
    pub success: bool,
}

/// Which policy flies a data-collection episode.
#[derive(Clone, Copy, Debug)]
enum DataPolicy {
    Pilot(f32),
    Planner,
}

/// ε-greedy wrapper of the planner for on-policy data.
struct EpsPlanner {
    inner: PlannerAgent,
    rng: ChaCha8Rng,
    eps: f32,
    last: Vec<f32>,
}

impl Agent for EpsPlanner {
    fn reset(&mut self, s: &crate::traj::Scenario, o: &crate::app::Observation) {
        self.inner.reset(s, o);
        self.rng = ChaCha8Rng::seed_from_u64(s.seed ^ 0xe95);
    }
    fn act(&mut self, o: &crate::app::Observation, e: &Expectations) -> Vec<f32> {
        let a = self.inner.act(o, e);
        if self.rng.random::<f32>() < self.eps
            || (!self.last.is_empty() && self.rng.random::<f32>() < 0.5 * self.eps)
        {
            if self.rng.random::<f32>() < 0.5 || self.last.is_empty() {
                self.last = vec![
                    self.rng.random_range(-1.0..1.0),
                    self.rng.random_range(-0.2..0.35),
                    self.rng.random_range(-0.5..0.5),
                    self.rng.random_range(0.0..1.0),
                ];
            }
            // The agent's hidden state advanced with its own choice; the executed
            // action differs, which is the point of exploration data.
            return self.last.clone();
        }
        self.last.clear();
        a
    }
}

fn fly(agent: &mut dyn Agent, sc: &crate::traj::Scenario) -> Result<Episode, AppError> {
    let mut sim = UavSimulator::new();
    let mut obs = sim.reset(sc)?;
    agent.reset(sc, &obs);
    let task = obs.task.clone();
    let mut states = vec![obs.state.clone()];
    let mut actions = Vec::new();
    let e = Expectations::default();
    loop {
        let a = agent.act(&obs, &e);
        let r = sim.step(&a);
        actions.push(a);
        states.push(r.obs.state.clone());
        obs = r.obs;
        if let Some(d) = r.done {
            return Ok(Episode {
                states,
                actions,
                task,
                success: d.success,
            });
        }
    }
}

fn collect(
    n: usize,
    seed: u64,
    policy: impl Fn(usize) -> DataPolicy + Sync,
    model: Option<&std::sync::Arc<WorldModel>>,
) -> Result<Vec<Episode>, AppError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let scenarios: Vec<_> = (0..n)
        .map(|_| scenario::sample(&mut rng, &ScenarioRange::default(), false))
        .collect::<Result<_, _>>()?;
    scenarios
        .par_iter()
        .enumerate()
        .map(|(i, sc)| {
            let mut agent: Box<dyn Agent> = match (policy(i), model) {
                (DataPolicy::Pilot(s), _) => Box::new(PilotAgent::new(s)),
                (DataPolicy::Planner, None) => Box::new(RandomAgent {
                    rng: ChaCha8Rng::seed_from_u64(0),
                    last: vec![],
                }),
                (DataPolicy::Planner, Some(m)) => Box::new(EpsPlanner {
                    inner: PlannerAgent::new(m.clone(), PlannerConfig::default()),
                    rng: ChaCha8Rng::seed_from_u64(0),
                    eps: 0.2,
                    last: vec![],
                }),
            };
            fly(agent.as_mut(), sc)
        })
        .collect()
}

/// Per-dimension mean and standard deviation (floored) of rows.
fn moments<const D: usize>(rows: &[[f32; D]]) -> (Vec<f32>, Vec<f32>) {
    let n = rows.len().max(1) as f64;
    let mut mean = vec![0.0f64; D];
    for r in rows {
        for k in 0..D {
            mean[k] += r[k] as f64 / n;
        }
    }
    let mut var = vec![0.0f64; D];
    for r in rows {
        for k in 0..D {
            var[k] += (r[k] as f64 - mean[k]).powi(2) / n;
        }
    }
    (
        mean.iter().map(|m| *m as f32).collect(),
        var.iter().map(|v| (v.sqrt() as f32).max(1e-3)).collect(),
    )
}

struct Gru {
    w_ih: Tensor,
    w_hh: Tensor,
    b_ih: Tensor,
    b_hh: Tensor,
    w_out: Tensor,
    b_out: Tensor,
    hidden: i64,
}

impl Gru {
    fn new(p: &nn::Path, hidden: i64) -> Self {
        let k = 1.0 / (hidden as f64).sqrt();
        let u = nn::Init::Uniform { lo: -k, up: k };
        Self {
            w_ih: p.var("w_ih", &[3 * hidden, IN_DIM as i64], u),
            w_hh: p.var("w_hh", &[3 * hidden, hidden], u),
            b_ih: p.var("b_ih", &[3 * hidden], u),
            b_hh: p.var("b_hh", &[3 * hidden], u),
            w_out: p.var("w_out", &[OUT_DIM as i64, hidden], u),
            b_out: p.var("b_out", &[OUT_DIM as i64], nn::Init::Const(0.0)),
            hidden,
        }
    }

    /// x: [B, L, IN] normalised → predictions [B, L, OUT] normalised.
    fn forward(&self, x: &Tensor) -> Tensor {
        let (b, l) = (x.size()[0], x.size()[1]);
        let mut h = Tensor::zeros([b, self.hidden], (Kind::Float, Device::Cpu));
        // Input projections for all steps at once.
        let gi_all = x.matmul(&self.w_ih.tr()) + &self.b_ih;
        let mut outs = Vec::with_capacity(l as usize);
        let hs = self.hidden;
        for t in 0..l {
            let gi = gi_all.select(1, t);
            let gh = h.matmul(&self.w_hh.tr()) + &self.b_hh;
            let r = (gi.narrow(1, 0, hs) + gh.narrow(1, 0, hs)).sigmoid();
            let z = (gi.narrow(1, hs, hs) + gh.narrow(1, hs, hs)).sigmoid();
            let n = (gi.narrow(1, 2 * hs, hs) + &r * gh.narrow(1, 2 * hs, hs)).tanh();
            h = (1.0 - &z) * n + &z * &h;
            outs.push(h.shallow_clone());
        }
        Tensor::stack(&outs, 1).matmul(&self.w_out.tr()) + &self.b_out
    }
}

fn to_vec(t: &Tensor) -> Vec<f32> {
    let t = t.to_kind(Kind::Float).contiguous().view([-1]);
    Vec::<f32>::try_from(&t).unwrap_or_default()
}

/// Trains a world model on `episodes`; returns it and (train, validation) losses.
fn train_world_model(
    episodes: &[Episode],
    hidden: i64,
    epochs: usize,
    seed: u64,
) -> Result<(WorldModel, f64, f64), AppError> {
    tch::manual_seed(seed as i64);
    let mut xs_all = Vec::new();
    let mut ys_all = Vec::new();
    for e in episodes {
        for t in 0..e.actions.len() {
            xs_all.push(features(&e.states[t], &e.actions[t]));
            ys_all.push(delta(&e.states[t], &e.states[t + 1]));
        }
    }
    if xs_all.is_empty() {
        return Err(AppError::Internal("no training data".into()));
    }
    let (in_mean, in_std) = moments(&xs_all);
    let (out_mean, out_std) = moments(&ys_all);
    // Training windows of at most WINDOW steps (the GRU starts from a zero hidden
    // state at each window start, as the agent does at reset); far less padding
    // than whole episodes of very different lengths.
    const WINDOW: usize = 50;
    let mut windows: Vec<(usize, usize, usize)> = Vec::new();
    for (i, e) in episodes.iter().enumerate() {
        let mut t = 0;
        while t < e.actions.len() {
            let len = WINDOW.min(e.actions.len() - t);
            windows.push((i, t, len));
            t += WINDOW;
        }
    }
    let max_len = WINDOW;
    let n_val_eps = (episodes.len() / 10)
        .max(1)
        .min(episodes.len().saturating_sub(1));
    let (val, train): (Vec<_>, Vec<_>) = windows.iter().partition(|w| w.0 < n_val_eps);
    let pack = |ws: &[&(usize, usize, usize)]| -> (Tensor, Tensor, Tensor) {
        let b = ws.len();
        let mut x = vec![0.0f32; b * max_len * IN_DIM];
        let mut y = vec![0.0f32; b * max_len * OUT_DIM];
        let mut m = vec![0.0f32; b * max_len];
        for (i, &&(ei, start, len)) in ws.iter().enumerate() {
            let e = &episodes[ei];
            for k in 0..len {
                let t = start + k;
                let f = features(&e.states[t], &e.actions[t]);
                let d = delta(&e.states[t], &e.states[t + 1]);
                for j in 0..IN_DIM {
                    x[(i * max_len + k) * IN_DIM + j] = (f[j] - in_mean[j]) / in_std[j];
                }
                for j in 0..OUT_DIM {
                    y[(i * max_len + k) * OUT_DIM + j] = (d[j] - out_mean[j]) / out_std[j];
                }
                m[i * max_len + k] = 1.0;
            }
        }
        let (bl, ml) = (b as i64, max_len as i64);
        (
            Tensor::from_slice(&x).view([bl, ml, IN_DIM as i64]),
            Tensor::from_slice(&y).view([bl, ml, OUT_DIM as i64]),
            Tensor::from_slice(&m).view([bl, ml, 1]),
        )
    };
    let vs = nn::VarStore::new(Device::Cpu);
    let gru = Gru::new(&vs.root(), hidden);
    let mut opt = nn::Adam::default()
        .build(&vs, 3e-3)
        .map_err(|e| AppError::Internal(format!("optimizer: {e}")))?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7a1);
    let batch = 64usize;
    let loss_of = |pred: &Tensor, y: &Tensor, m: &Tensor| -> Tensor {
        ((pred - y).square() * m).sum(Kind::Float) / (m.sum(Kind::Float) * OUT_DIM as f64)
    };
    let mut last_train = f64::NAN;
    for epoch in 0..epochs {
        let mut order: Vec<usize> = (0..train.len()).collect();
        for i in (1..order.len()).rev() {
            let j = rng.random_range(0..=i);
            order.swap(i, j);
        }
        let lr = 3e-3 * (1.0 - 0.8 * epoch as f64 / epochs.max(1) as f64);
        opt.set_lr(lr);
        let mut sum = 0.0;
        let mut cnt = 0.0;
        for chunk in order.chunks(batch) {
            let ws: Vec<&(usize, usize, usize)> = chunk.iter().map(|&i| train[i]).collect();
            let (x, y, m) = pack(&ws);
            let loss = loss_of(&gru.forward(&x), &y, &m);
            opt.zero_grad();
            loss.backward();
            opt.clip_grad_norm(1.0);
            opt.step();
            sum += loss.double_value(&[]);
            cnt += 1.0;
        }
        last_train = sum / cnt;
    }
    let val_loss = tch::no_grad(|| {
        let (x, y, m) = pack(&val);
        loss_of(&gru.forward(&x), &y, &m).double_value(&[])
    });
    let model = WorldModel {
        hidden: hidden as usize,
        in_mean,
        in_std,
        out_mean,
        out_std,
        w_ih: to_vec(&gru.w_ih),
        w_hh: to_vec(&gru.w_hh),
        b_ih: to_vec(&gru.b_ih),
        b_hh: to_vec(&gru.b_hh),
        w_out: to_vec(&gru.w_out),
        b_out: to_vec(&gru.b_out),
        notes: String::new(),
    };
    Ok((model, last_train, val_loss))
}

/// Mean position error (m) of `steps`-step open-loop predictions on `episodes`
/// (hidden state warmed up on the true past), a planner-relevant accuracy figure.
fn rollout_error(model: &WorldModel, episodes: &[Episode], steps: usize) -> f64 {
    let mut sum = 0.0;
    let mut n = 0.0;
    for e in episodes {
        let mut h = model.initial_hidden();
        for t in 0..e.actions.len() {
            if t % 10 == 0 && t + steps < e.actions.len() {
                let mut hh = h.clone();
                let mut s = e.states[t].clone();
                for k in 0..steps {
                    s = model.predict(&s, &e.actions[t + k], &mut hh);
                }
                let truth = &e.states[t + steps];
                let d = ((s[idx::X] - truth[idx::X]).powi(2)
                    + (s[idx::Y] - truth[idx::Y]).powi(2)
                    + (s[idx::Z] - truth[idx::Z]).powi(2))
                .sqrt();
                sum += d as f64;
                n += 1.0;
            }
            model.step_hidden(&features(&e.states[t], &e.actions[t]), &mut h);
        }
    }
    if n > 0.0 { sum / n } else { f64::NAN }
}

/// A small MLP distilled from the planner: the UAV's batch policy for world-model
/// forecasting. Inputs are computed from the raw `[N, 18]` states and `[N, 6]`
/// tasks with tensor operations ([`policy_features_t`]); outputs are squashed into
/// the action bounds.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct DistilledPolicy {
    /// Layer weights, row-major `[out, in]`, and biases.
    pub layers: Vec<(Vec<f32>, Vec<f32>, usize, usize)>,
    /// Input mean and std.
    pub in_mean: Vec<f32>,
    /// Input std.
    pub in_std: Vec<f32>,
    /// Fraction of planner actions reproduced within ±0.25 on held-out data.
    #[serde(default)]
    pub agreement: f64,
}

/// Number of policy features.
pub const POLICY_IN: usize = 20;

/// Policy features from raw states/tasks (tensor form, batched).
pub fn policy_features_t(states: &Tensor, tasks: &Tensor) -> Tensor {
    let col = |t: &Tensor, i: usize| t.narrow(1, i as i64, 1);
    let yaw = col(states, idx::YAW);
    let (c, s) = (yaw.cos(), yaw.sin());
    let rot = |x: Tensor, y: Tensor| (&c * &x + &s * &y, -(&s * &x) + &c * &y);
    let px = col(states, idx::X);
    let py = col(states, idx::Y);
    let pz = col(states, idx::Z);
    let mut feats = Vec::new();
    for g in 0..2 {
        let dx = col(tasks, 3 * g) - &px;
        let dy = col(tasks, 3 * g + 1) - &py;
        let dz = col(tasks, 3 * g + 2) - &pz;
        let (f, l) = rot(dx, dy);
        feats.push(f / 100.0);
        feats.push(l / 100.0);
        feats.push(dz / 50.0);
    }
    let (vf, vl) = rot(col(states, idx::VX), col(states, idx::VY));
    let (wf, wl) = rot(col(states, idx::WIND_X), col(states, idx::WIND_Y));
    feats.extend([
        vf,
        vl,
        col(states, idx::VZ),
        col(states, idx::ROLL),
        col(states, idx::PITCH),
        col(states, idx::ROLL_RATE),
        col(states, idx::PITCH_RATE),
        col(states, idx::YAW_RATE),
        wf,
        wl,
        col(states, idx::BATTERY),
        col(states, idx::TEMPERATURE) / 20.0,
        col(states, idx::PAYLOAD),
        pz / 50.0,
    ]);
    Tensor::cat(&feats, 1)
}

impl DistilledPolicy {
    /// Loads the policy from JSON.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)?;
        let p: DistilledPolicy = serde_json::from_str(&text)?;
        anyhow::ensure!(
            p.in_mean.len() == POLICY_IN && p.in_std.len() == POLICY_IN,
            "bad policy input size"
        );
        for (w, b, o, i) in &p.layers {
            anyhow::ensure!(w.len() == o * i && b.len() == *o, "bad policy layer shape");
        }
        Ok(p)
    }

    fn forward_t(&self, x: &Tensor) -> Tensor {
        let dev = x.device();
        let mean = Tensor::from_slice(&self.in_mean).to_device(dev);
        let std = Tensor::from_slice(&self.in_std).to_device(dev);
        let mut h = (x - mean) / std;
        let n = self.layers.len();
        for (k, (w, b, o, i)) in self.layers.iter().enumerate() {
            let w = Tensor::from_slice(w)
                .view([*o as i64, *i as i64])
                .to_device(dev);
            let b = Tensor::from_slice(b).to_device(dev);
            h = h.matmul(&w.tr()) + b;
            if k + 1 < n {
                h = h.tanh();
            }
        }
        // Squash into the action bounds.
        let surf = h.narrow(1, 0, 3).tanh();
        let thr = h.narrow(1, 3, 1).sigmoid();
        Tensor::cat(&[surf, thr], 1)
    }
}

impl BatchPolicy for DistilledPolicy {
    fn act_batch(&self, states: &Tensor, tasks: &Tensor) -> Tensor {
        let s = states.to_kind(Kind::Float);
        let t = tasks.to_kind(Kind::Float);
        tch::no_grad(|| self.forward_t(&policy_features_t(&s, &t)))
    }
}

fn distil(samples: &[Decision], epochs: usize, seed: u64) -> Result<DistilledPolicy, AppError> {
    let width = 64;
    tch::manual_seed(seed as i64);
    let n = samples.len() as i64;
    if n < 10 {
        return Err(AppError::Internal("too few distillation samples".into()));
    }
    let st: Vec<f32> = samples.iter().flat_map(|s| s.0.clone()).collect();
    let tk: Vec<f32> = samples.iter().flat_map(|s| s.1.clone()).collect();
    let ac: Vec<f32> = samples.iter().flat_map(|s| s.2.clone()).collect();
    let states = Tensor::from_slice(&st).view([n, STATE_DIM as i64]);
    let tasks = Tensor::from_slice(&tk).view([n, TASK_DIM as i64]);
    let actions = Tensor::from_slice(&ac).view([n, ACTION_DIM as i64]);
    let x = policy_features_t(&states, &tasks);
    let mean = x.mean_dim(0, false, Kind::Float);
    let std = x.std_dim(0, true, false).clamp_min(1e-3);
    let in_mean = to_vec(&mean);
    let in_std = to_vec(&std);
    let vs = nn::VarStore::new(Device::Cpu);
    let p = vs.root();
    let l1 = nn::linear(&p / "l1", POLICY_IN as i64, width, Default::default());
    let l2 = nn::linear(&p / "l2", width, width, Default::default());
    let l3 = nn::linear(&p / "l3", width, ACTION_DIM as i64, Default::default());
    let mut opt = nn::Adam::default()
        .build(&vs, 2e-3)
        .map_err(|e| AppError::Internal(format!("optimizer: {e}")))?;
    let n_val = (n / 10).max(1);
    let xn = (&x - &mean) / &std;
    let (xv, xt) = (xn.narrow(0, 0, n_val), xn.narrow(0, n_val, n - n_val));
    let (av, at) = (
        actions.narrow(0, 0, n_val),
        actions.narrow(0, n_val, n - n_val),
    );
    let fwd = |x: &Tensor| -> Tensor {
        use nn::Module;
        let h = l3.forward(&l2.forward(&l1.forward(x).tanh()).tanh());
        Tensor::cat(&[h.narrow(1, 0, 3).tanh(), h.narrow(1, 3, 1).sigmoid()], 1)
    };
    let nt = n - n_val;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for _ in 0..epochs {
        let perm: Vec<i64> = {
            let mut v: Vec<i64> = (0..nt).collect();
            for i in (1..v.len()).rev() {
                let j = rng.random_range(0..=i);
                v.swap(i, j);
            }
            v
        };
        let perm = Tensor::from_slice(&perm);
        for k in (0..nt).step_by(256) {
            let idxs = perm.narrow(0, k, 256.min(nt - k));
            let loss = (fwd(&xt.index_select(0, &idxs)) - at.index_select(0, &idxs))
                .square()
                .mean(Kind::Float);
            opt.backward_step(&loss);
        }
    }
    let agreement = tch::no_grad(|| {
        let d = (fwd(&xv) - &av).abs().le(0.25).to_kind(Kind::Float);
        d.mean(Kind::Float).double_value(&[])
    });
    let layer = |l: &nn::Linear| -> (Vec<f32>, Vec<f32>, usize, usize) {
        let s = l.ws.size();
        (
            to_vec(&l.ws),
            l.bs.as_ref()
                .map(to_vec)
                .unwrap_or_else(|| vec![0.0; s[0] as usize]),
            s[0] as usize,
            s[1] as usize,
        )
    };
    Ok(DistilledPolicy {
        layers: vec![layer(&l1), layer(&l2), layer(&l3)],
        in_mean,
        in_std,
        agreement,
    })
}

/// One (state, task, action) decision of the planner.
type Decision = (Vec<f32>, Vec<f32>, Vec<f32>);

/// Records (state, task, action) of the planner on fresh episodes.
struct Recorder {
    inner: PlannerAgent,
    out: Vec<Decision>,
}

impl Agent for Recorder {
    fn reset(&mut self, s: &crate::traj::Scenario, o: &crate::app::Observation) {
        self.inner.reset(s, o);
    }
    fn act(&mut self, o: &crate::app::Observation, e: &Expectations) -> Vec<f32> {
        let a = self.inner.act(o, e);
        self.out.push((o.state.clone(), o.task.clone(), a.clone()));
        a
    }
}

/// Trains the world model and the batch policy and writes both; returns a report.
pub fn train(opts: &TrainOptions, default_out: &Path) -> Result<serde_json::Value, AppError> {
    let t0 = Instant::now();
    let threads = if opts.threads == 0 {
        rayon::current_num_threads()
    } else {
        opts.threads
    };
    tch::set_num_threads(threads as i32);
    tch::set_num_interop_threads(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| AppError::Internal(e.to_string()))?;
    let episodes = if opts.episodes == 0 {
        240
    } else {
        opts.episodes
    };
    let epochs = if opts.epochs == 0 { 25 } else { opts.epochs };
    let rounds = if opts.iterations == 0 {
        2
    } else {
        opts.iterations
    };
    let out: PathBuf = opts
        .out
        .clone()
        .unwrap_or_else(|| default_out.to_path_buf());
    let seed = opts.seed;
    let mut data = pool.install(|| {
        collect(
            episodes,
            seed,
            |i| match i % 4 {
                0 => DataPolicy::Pilot(0.15),
                1 => DataPolicy::Pilot(0.35),
                2 => DataPolicy::Pilot(0.6),
                _ => DataPolicy::Pilot(1.0),
            },
            None,
        )
    })?;
    let mut report_rounds = Vec::new();
    let mut model = None;
    for round in 0..rounds {
        if round > 0 {
            let m = std::sync::Arc::new(
                model
                    .take()
                    .ok_or_else(|| AppError::Internal("no model".into()))?,
            );
            let more = pool.install(|| {
                collect(
                    episodes / 2,
                    seed + 1000 * round as u64,
                    |_| DataPolicy::Planner,
                    Some(&m),
                )
            })?;
            data.extend(more);
        }
        let (mut m, tr, va) = train_world_model(&data, 32, epochs, seed + round as u64)?;
        let err10 = rollout_error(&m, &data[..data.len().min(24)], 10);
        m.notes = format!(
            "GRU-32 world model, round {}/{}: {} episodes ({} steps), {} epochs, train loss {:.4}, val loss {:.4}, 10-step position error {:.2} m",
            round + 1,
            rounds,
            data.len(),
            data.iter().map(|e| e.actions.len()).sum::<usize>(),
            epochs,
            tr,
            va,
            err10
        );
        report_rounds.push(json!({
            "round": round + 1, "episodes": data.len(), "train_loss": tr, "val_loss": va,
            "rollout10_position_error_m": err10,
            "data_success_rate": data.iter().filter(|e| e.success).count() as f64 / data.len() as f64,
        }));
        model = Some(m);
    }
    let model = model.ok_or_else(|| AppError::Internal("no model".into()))?;
    model
        .save(&out)
        .map_err(|e| AppError::Internal(format!("cannot write {}: {e}", out.display())))?;
    // Distil the planner into the batch policy.
    let shared = std::sync::Arc::new(model);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xd157);
    let scen: Vec<_> = (0..(episodes / 3).max(8))
        .map(|_| scenario::sample(&mut rng, &ScenarioRange::default(), false))
        .collect::<Result<_, _>>()?;
    let recs: Vec<(Vec<Decision>, bool)> = pool.install(|| {
        scen.par_iter()
            .map(|sc| {
                let mut r = Recorder {
                    inner: PlannerAgent::new(shared.clone(), PlannerConfig::default()),
                    out: Vec::new(),
                };
                let ep = fly(&mut r, sc)?;
                Ok((r.out, ep.success))
            })
            .collect::<Result<_, AppError>>()
    })?;
    let planner_success = recs.iter().filter(|r| r.1).count() as f64 / recs.len().max(1) as f64;
    let samples: Vec<_> = recs.into_iter().flat_map(|r| r.0).collect();
    let policy = distil(&samples, 40, seed)?;
    let policy_path = out.with_file_name("batch_policy.json");
    std::fs::write(
        &policy_path,
        serde_json::to_string(&policy).map_err(|e| AppError::Internal(e.to_string()))?,
    )
    .map_err(|e| AppError::Internal(format!("cannot write {}: {e}", policy_path.display())))?;
    Ok(json!({
        "app": "uav",
        "world_model": out.display().to_string(),
        "batch_policy": policy_path.display().to_string(),
        "rounds": report_rounds,
        "planner_success_on_distillation_episodes": planner_success,
        "distillation_samples": samples.len(),
        "batch_policy_agreement_within_0.25": policy.agreement,
        "threads": threads,
        "seconds": t0.elapsed().as_secs_f64(),
    }))
}

/// Flies the batch policy (`learner`) and records the planner's decision on every
/// state it visits (DAgger: the expert labels the learner's own state
/// distribution). The planner observes the same states (its recurrent world-model
/// state advances on them with its own choice, as in [`EpsPlanner`]).
struct LearnerRecorder<'a> {
    planner: PlannerAgent,
    learner: &'a DistilledPolicy,
    out: Vec<Decision>,
}

impl Agent for LearnerRecorder<'_> {
    fn reset(&mut self, s: &crate::traj::Scenario, o: &crate::app::Observation) {
        self.planner.reset(s, o);
    }
    fn act(&mut self, o: &crate::app::Observation, e: &Expectations) -> Vec<f32> {
        let expert = self.planner.act(o, e);
        self.out
            .push((o.state.clone(), o.task.clone(), expert.clone()));
        let s = Tensor::from_slice(&o.state).view([1, -1]);
        let k = Tensor::from_slice(&o.task).view([1, -1]);
        let a = self.learner.act_batch(&s, &k);
        let a = to_vec(&a.view([-1]));
        if a.len() == ACTION_DIM { a } else { expert }
    }
}

/// Re-derives only the batch policy (`models/uav/batch_policy.json`) from the
/// current planner and world model, without retraining the agent
/// (`alpaca train-agent --app uav --batch-policy-only`).
///
/// DAgger distillation: round 0 records the planner's decisions on its own
/// flights; each of the `iterations` [3] further rounds flies the current batch
/// policy and records the planner's decision on the states the batch policy
/// visits; the MLP is refitted on all decisions so far. Scenarios are half
/// stochastic (sensor noise, gusts), half deterministic, `episodes` [60] per
/// round. The report gives, per round, the success rate of the batch policy
/// flown in the simulator next to the planner's on the same scenarios.
pub fn distil_batch_policy(
    opts: &TrainOptions,
    model_path: &Path,
) -> Result<serde_json::Value, AppError> {
    let t0 = Instant::now();
    let threads = if opts.threads == 0 {
        rayon::current_num_threads()
    } else {
        opts.threads
    };
    tch::set_num_threads(1);
    tch::set_num_interop_threads(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| AppError::Internal(e.to_string()))?;
    let episodes = if opts.episodes == 0 {
        60
    } else {
        opts.episodes
    };
    let rounds = if opts.iterations == 0 {
        3
    } else {
        opts.iterations
    };
    let epochs = if opts.epochs == 0 { 40 } else { opts.epochs };
    let model = std::sync::Arc::new(
        WorldModel::load(model_path)
            .map_err(|e| AppError::Model(format!("{}: {e}", model_path.display())))?,
    );
    let out: PathBuf = opts
        .out
        .clone()
        .unwrap_or_else(|| model_path.with_file_name("batch_policy.json"));
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0xd157_da66);
    let mut samples: Vec<Decision> = Vec::new();
    let mut policy: Option<DistilledPolicy> = None;
    let mut report = Vec::new();
    for round in 0..=rounds {
        let scen: Vec<_> = (0..episodes)
            .map(|i| scenario::sample(&mut rng, &ScenarioRange::default(), i % 2 == 0))
            .collect::<Result<_, _>>()?;
        let recs: Vec<(Vec<Decision>, bool)> = pool.install(|| {
            scen.par_iter()
                .map(|sc| match &policy {
                    None => {
                        let mut r = Recorder {
                            inner: PlannerAgent::new(model.clone(), PlannerConfig::default()),
                            out: Vec::new(),
                        };
                        let ep = fly(&mut r, sc)?;
                        Ok((r.out, ep.success))
                    }
                    Some(p) => {
                        let mut r = LearnerRecorder {
                            planner: PlannerAgent::new(model.clone(), PlannerConfig::default()),
                            learner: p,
                            out: Vec::new(),
                        };
                        let ep = fly(&mut r, sc)?;
                        Ok((r.out, ep.success))
                    }
                })
                .collect::<Result<_, AppError>>()
        })?;
        let success = recs.iter().filter(|r| r.1).count() as f64 / recs.len().max(1) as f64;
        let flown_by = if policy.is_none() {
            "planner"
        } else {
            "batch_policy"
        };
        samples.extend(recs.into_iter().flat_map(|r| r.0));
        // Shuffle so that the held-out tenth mixes all rounds.
        let mut shuffled = samples.clone();
        for i in (1..shuffled.len()).rev() {
            let j = rng.random_range(0..=i);
            shuffled.swap(i, j);
        }
        let p = distil(&shuffled, epochs, opts.seed + round as u64)?;
        report.push(json!({
            "round": round,
            "flown_by": flown_by,
            "success_of_the_flights": success,
            "decisions": samples.len(),
            "agreement_within_0.25": p.agreement,
        }));
        policy = Some(p);
    }
    let policy = policy.ok_or_else(|| AppError::Internal("no policy".into()))?;
    // Final check: the distilled policy and the planner on the same fresh scenarios.
    let scen: Vec<_> = (0..episodes)
        .map(|i| scenario::sample(&mut rng, &ScenarioRange::default(), i % 2 == 0))
        .collect::<Result<_, _>>()?;
    let (bp_ok, pl_ok): (usize, usize) = pool.install(|| {
        scen.par_iter()
            .map(|sc| {
                let mut r = LearnerRecorder {
                    planner: PlannerAgent::new(model.clone(), PlannerConfig::default()),
                    learner: &policy,
                    out: Vec::new(),
                };
                let a = fly(&mut r, sc)?.success;
                let mut pl = PlannerAgent::new(model.clone(), PlannerConfig::default());
                let b = fly(&mut pl, sc)?.success;
                Ok((usize::from(a), usize::from(b)))
            })
            .collect::<Result<Vec<_>, AppError>>()
            .map(|v| v.iter().fold((0, 0), |s, x| (s.0 + x.0, s.1 + x.1)))
    })?;
    std::fs::write(
        &out,
        serde_json::to_string(&policy).map_err(|e| AppError::Internal(e.to_string()))?,
    )
    .map_err(|e| AppError::Internal(format!("cannot write {}: {e}", out.display())))?;
    let n = scen.len().max(1) as f64;
    Ok(json!({
        "app": "uav",
        "batch_policy": out.display().to_string(),
        "world_model": model_path.display().to_string(),
        "rounds": report,
        "check_episodes": scen.len(),
        "check_success_batch_policy": bp_ok as f64 / n,
        "check_success_planner": pl_ok as f64 / n,
        "threads": threads,
        "seconds": t0.elapsed().as_secs_f64(),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tiny_training_run_writes_a_loadable_model_and_policy() {
        // One round on 4 exploration episodes, 1 epoch; then the 8 distillation
        // flights of the planner with that model.
        let dir = tempfile::tempdir().expect("temp dir");
        let out = dir.path().join("uav").join("world_model.json");
        let opts = TrainOptions {
            out: Some(out.clone()),
            seed: 5,
            iterations: 1,
            episodes: 4,
            epochs: 1,
            threads: 2,
            batch_policy_only: false,
        };
        let r = train(&opts, Path::new("/nonexistent/default.json")).expect("train");
        assert_eq!(r["app"], "uav");
        assert_eq!(r["world_model"], out.display().to_string());
        let rounds = r["rounds"].as_array().expect("rounds");
        assert_eq!(rounds.len(), 1, "{r}");
        assert_eq!(rounds[0]["episodes"], 4, "{r}");
        for k in ["train_loss", "val_loss", "rollout10_position_error_m"] {
            assert!(
                rounds[0][k].as_f64().is_some_and(f64::is_finite),
                "{k}: {r}"
            );
        }
        // The world model loads (every shape checked) and says what it was trained on.
        let m = WorldModel::load(&out).expect("the written world model loads");
        assert_eq!(m.hidden, 32);
        assert!(m.notes.contains("round 1/1: 4 episodes"), "{}", m.notes);
        // The planner flies with it: finite actions inside the bounds.
        let sc = scenario::sample(
            &mut ChaCha8Rng::seed_from_u64(9),
            &ScenarioRange::default(),
            false,
        )
        .expect("scenario");
        let mut sim = UavSimulator::new();
        let obs = sim.reset(&sc).expect("reset");
        let mut planner = PlannerAgent::new(std::sync::Arc::new(m), PlannerConfig::default());
        planner.reset(&sc, &obs);
        let a = planner.act(&obs, &Expectations::default());
        assert_eq!(a.len(), ACTION_DIM);
        assert!(a[..3].iter().all(|x| (-1.0..=1.0).contains(x)), "{a:?}");
        assert!((0.0..=1.0).contains(&a[3]), "{a:?}");
        // The distilled batch policy is written next to it and loads too.
        let policy_path = out.with_file_name("batch_policy.json");
        assert_eq!(r["batch_policy"], policy_path.display().to_string());
        assert!(
            r["distillation_samples"].as_u64().is_some_and(|n| n > 0),
            "{r}"
        );
        let p = DistilledPolicy::load(&policy_path).expect("the written policy loads");
        let s = Tensor::from_slice(&obs.state).view([1, -1]);
        let k = Tensor::from_slice(&obs.task).view([1, -1]);
        let pa = to_vec(&p.act_batch(&s, &k));
        assert_eq!(pa.len(), ACTION_DIM);
        assert!(pa[..3].iter().all(|x| (-1.0..=1.0).contains(x)), "{pa:?}");
        assert!((0.0..=1.0).contains(&pa[3]), "{pa:?}");
    }
}
