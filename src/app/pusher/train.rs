//! `alpaca train-agent --app pusher`: distils the MPC expert ([`super::expert`])
//! into the MLP policy ([`super::agent::MlpWeights`]) by DAgger with cost-sensitive
//! labels, at the *decision points* of the agent's commitment rule
//! ([`super::options::Commitment`], stored with the weights).
//!
//! Round 0 rolls out the expert picking an option at each decision point (and
//! holding it in between) on fresh scenarios and records, at every decision
//! point, the policy features and the MPC rollout cost of *every* controller
//! primitive (not only the expert's pick). Each later round rolls out a β-mixture
//! (at each decision the expert's pick with probability β, else the current MLP's;
//! β halves every round, 0 in the last), relabels every decision state with the
//! costs planned from that exact simulator state, aggregates the data and
//! continues training. With the shipped rule ([`SHIPPED_COMMITMENT`]: decide every
//! step) every visited state is a decision point, and this is exactly the earlier
//! memoryless distillation. The loss is the expected regret under the network's
//! softmax (cost of a primitive minus the best, over τ = 0.03) plus 0.2 × the
//! cross-entropy to the soft targets `softmax(−(cost − min cost)/τ)`: near-equal
//! primitives share the probability, states where a wrong pick is costly weigh
//! most. After each round the MLP (with its commitment) is scored on 300 held-out
//! scenarios; the best round's weights are written (JSON, after every round that
//! improves on the best, so an interrupted run leaves its best policy so far) with
//! the training record in `meta`. Labels and features are in the policy's
//! canonical frame ([`super::agent::Symmetry`]). Rollouts and relabelling run on
//! rayon (`--threads`; the result does not depend on the thread count) with the
//! pure-Rust MLP; only the gradient steps use libtorch (one thread). The settings
//! that were `$ALPACA_PUSHER_*` environment variables are the typed
//! [`TrainConfig`] (hidden width, cross-entropy weight, commitment rule, held-out
//! size, where to dump each round's labelled states); `alpaca train-agent` uses
//! its defaults. Defaults (10 rounds × 300 episodes, 60 epochs, 256 hidden units,
//! decide every step) are what produced the shipped `models/pusher/policy.json`:
//! `alpaca train-agent --app pusher --threads 2` (seed 0) took 1556 s on the
//! shared 2-core machine, 270 k labelled states; held-out success per round 49,
//! 47, 58, 64, 64, 66, 68, 70, 72, 70% (round 8 is shipped). That run predates the
//! commitment code. With the shipped rule the data are reproduced exactly
//! (`alpaca train-agent --app pusher --iterations 1 --threads 1` on 2026-12-18:
//! round 0 has the record's 12,083 labels and 97.33% expert rollouts) but the
//! fit is not: held-out 42.7% (loss 1.797) against the record's 48.7% (1.782), so
//! the shipped weights are not re-created bit for bit on today's machine (cause
//! not found; the gradient code is unchanged) and a full rerun (≈ 26 min on a quiet
//! 2-core machine) was not done.
//!
//! **Committed options (issue 20; measured, not shipped).** The MPC expert
//! picking only at decision points of a commitment rule stays strong —
//! `cargo run --release --example pusher_options -- expert 100 2026 RULE`: hold 4
//! steps 93%; 8 steps 88%, ending also on release 92%, and on a 0.3 m/s velocity
//! jump 95%, and on touch 97% (about 11 decisions per episode); 12 steps with
//! release 93%, with release and jump 94%; 20 steps with release 79%; 10 steps with
//! jump 96%. But the distilled network does not gain from it: the shipped
//! (memoryless) weights held by a rule (`pusher_options -- agent
//! models/pusher/policy.json 300 2026 RULE`) give 73.7% deciding every step, 69.0 /
//! 66.0 / 61.0% holding 2 / 3 / 4 steps, 70.0% / 66.7% with 3 / 6 steps and all
//! three events; and DAgger at decision points (`pusher_options -- train OUT 5 600
//! 30 hold=8,release=1,touch=1,impact=0.3`) scored 52.7, 59.0, 58.3, 61.7% held out
//! in rounds 0–3 (6.5 k, 9.3 k, 10.9 k, 10.5 k new labels; stopped), about where
//! the memoryless run was after as many rounds with three times the labels; with
//! 4-step holds (500 episodes a round) 52.0, 51.3% in rounds 0–1 (stopped when the
//! shared machine's load reached 19). So a committed agent is supported end to end
//! (the rule travels in the weights; [`super::agent::TchPolicy`] carries each
//! forecast sample's option) but the shipped rule stays "decide every step" until
//! a committed network is trained that beats the memoryless one.
//!
//! Findings (recorded so they are not re-tried blindly): the expert's horizon is
//! what mattered most. With 10-step (0.5 s) rollouts the expert reached 77–85% and
//! the distilled agent 45.7% at best; with 20 steps the expert reaches 96% and the
//! same distillation 67.2% (1000 episodes of seed 2026; 66.3% of seed 7); adding the
//! three Cartesian pushes: expert 98.5%, agent 70.1% (69.3%; the same run stopped
//! after 7 rounds: 71.6% / 68.1%). Other
//! helps: the symmetry canonicalisation, 256 hidden units and more rounds (best
//! held-out 69% with 10 × 300 episodes; 128 units with 6 × 200: 61%, 58.5% on the
//! 1000 episodes). What did not (held-out success on 300 scenarios within noise of,
//! or below, the same run without it): with the 20-step expert — a 1 s preview with
//! an impact estimate of where the ball comes to rest (64% after 5 rounds, stopped),
//! with it labelling every fourth state of four times the episodes (best 68%, 63.3%
//! on the 1000 episodes), only the three strike primitives and the sweeps (expert
//! 95.5%, agent 56% after 4 rounds); with the 10-step expert — loss/width/epoch/feature
//! variants; a hand-speed cap on pushes; a rigid-body preview with an impact model
//! and the expert's end cost as a feature; hard tie-broken labels; no step bonus for
//! entering the target; a tighter lined-up window before driving through the ball.
//! Typical miss: the expert strikes the ball straight into the 5 cm target; the
//! network picks nearly the same primitives a step early or late and the ball
//! passes the target by a centimetre, so the agent times out more often (26.5% vs
//! the expert's 4%).
//!
//! Where the gap is (fifth stop; `examples/pusher_diag.rs`, and
//! `scripts/pusher_offline_fit.py` on the states a 7-round run wrote with what is
//! now [`TrainConfig::dump_dir`] — its rounds 0–5 reproduce the shipped run's
//! record exactly). (1) The agent's failures are mostly recoverable
//! states it mishandles, not traps: `pusher_diag rescue 300 4242` — the agent alone
//! succeeds in 203/300 episodes; the expert taking over at step 40, 80 or 120 succeeds
//! in 271, 247, 243 (75, 48, 41 of the agent's 97 failures turned round). Traced
//! failures show dithering: a Cartesian push and a sweep picked on alternate steps,
//! each within 0.1 of the best rollout cost, so the hand circles without reaching the
//! ball. (2) The labels are smooth at small scale: `pusher_diag stability 100 4242
//! 0.005` — after a 0.5 % torque change on one step, the expert's pick is still
//! acceptable in 98.8% of 10,771 states (near-optimal 95.1%). (3) What the network
//! picks on the next round's states hardly depends on how it is built: fitting rounds
//! 0–4 and scoring round 5 (`--eval 5`, 40 epochs) gives 84.0% acceptable with
//! standardised inputs (83.7% raw); 512 wide 84.0%, three layers 84.4%, weight decay
//! 0.01 84.0%, dropout 0.2 83.8%, an ensemble of three 84.5%; a split within the rounds
//! (same distribution) 83.0%; only data helps, slowly: 10 k / 30 k / 117 k training
//! states give 79.8 / 82.0 / 84.0%. Richer previews recomputed on the same states
//! (experiment code, not kept: an impact model with the roll's miss distance and
//! overshoot, 10 × 0.05 s, 10 × 0.1 s, a first-order joint lag) stayed within 0.5
//! points. The costly errors (regret > 0.5: 7.6% of the states, 65% of the total
//! regret) sit where some primitive scores within the horizon (17% of states, 68%
//! acceptable there): which angle and depth of push sends the ball in. Tried in
//! training and dropped (experiment code, not kept; held-out success in rounds 0–4
//! against the shipped run's 49/47/58/64/64%): the previous pick as an input with a
//! 0.05 switching cost in the labels (29/38/44/45/53%: the network copies its last
//! pick), no sweeps (51/51/54/60/54%; expert without them 95.7%), the end cost on where
//! the ball would roll to rest (48/57/58/63/63%). A pick with hysteresis (keep the last
//! primitive unless another beats it by 1–3 logits) on the shipped weights:
//! 71.0/69.7/68.3% (seed 2026) and 68.4/69.7/71.6% (seed 7) on 1000 episodes against
//! 70.1/69.3% — no gain, not kept.
//!
//! Labels under the policy's own continuation (AggreVaTe-style; the rescue figures
//! above say the agent's trouble is how it goes on, so score each primitive by a
//! rollout that holds it for 5 steps and then follows the previous round's MLP for
//! the other 15; experiment code since removed, it was `$ALPACA_PUSHER_LEAD_STEPS=5`)
//! gave held-out success 49, 64, 64, 61, 62, 64, 62, 63% in rounds 0–7
//! (stopped; ≈ 170 s of labelling per round against ≈ 60 s) against the shipped
//! run's 49, 47, 58, 64, 64, 66, 68, 70%: much faster at first, a lower plateau.
//! So the labels hold each primitive for the whole horizon.
//!
//! Setting [`TrainConfig::dump_dir`] writes each round's labelled states to
//! `DIR/round{k}.bin` (see `dump_round`) for such offline studies.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde_json::json;
use tch::nn::{self, Module, OptimizerConfig};

use super::agent::{Layer, MlpWeights, N_FEATURES, N_PRIMITIVES, Symmetry, features};
use super::expert::{CANDIDATES, Planner, control};
use super::options::{Commitment, OptionState};
use super::*;
use crate::app::{Simulator, TrainOptions};

/// Rollout costs above this are clipped in the labels (all equally bad).
const COST_CLIP: f32 = 2.0;
/// Temperature of the soft targets: `p_k ∝ exp(−(c_k − min c)/TAU)`.
const TAU: f32 = 0.03;
/// A choice whose rollout cost is within this of the best counts as near-optimal.
const NEAR_OPTIMAL: f32 = 0.02;

/// The commitment the shipped agent is trained with (see [`super::options`]).
pub const SHIPPED_COMMITMENT: Commitment = Commitment {
    hold: 1,
    end_on_release: false,
    end_on_touch: false,
    impact_speed: 0.0,
};

/// The commitment rule of the experiments with a committed agent (see the module
/// docs): hold a pick for at most 4 steps, end it when the hand touches or lets go
/// of the ball or the ball's velocity jumps by 0.3 m/s.
pub const COMMITTED: Commitment = Commitment {
    hold: 4,
    end_on_release: true,
    end_on_touch: true,
    impact_speed: 0.3,
};

/// Typed training settings beyond [`TrainOptions`] (the former `$ALPACA_PUSHER_*`
/// experiment knobs); [`TrainConfig::default`] is what `alpaca train-agent --app
/// pusher` uses.
#[derive(Clone, Debug)]
pub struct TrainConfig {
    /// Width of the two hidden layers.
    pub hidden: i64,
    /// Weight of the cross-entropy term next to the expected regret.
    pub ce_weight: f64,
    /// When the agent's options end (written into the weights).
    pub commitment: Commitment,
    /// Held-out scenarios scored after every round (at most ten per training episode).
    pub held_out: usize,
    /// Where each round's labelled states are written (`round{k}.bin`, see
    /// [`dump_round`]), for offline studies; `None` = nowhere.
    pub dump_dir: Option<PathBuf>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            hidden: 256,
            ce_weight: 0.2,
            commitment: SHIPPED_COMMITMENT,
            held_out: 300,
            dump_dir: None,
        }
    }
}

/// One labelled sample: policy features, every primitive's rollout cost (clipped),
/// and the index the expert chose.
pub type Sample = ([f32; N_FEATURES], [f32; N_PRIMITIVES], i64);

/// Soft target of one sample: the softmax of minus the rollout costs over [`TAU`]
/// (near-equal primitives share the probability; a clearly better one takes it).
fn soft_target(costs: &[f32; N_PRIMITIVES]) -> [f32; N_PRIMITIVES] {
    let m = costs.iter().copied().fold(f32::INFINITY, f32::min);
    let mut p = [0.0f32; N_PRIMITIVES];
    let mut z = 0.0;
    for (p, c) in p.iter_mut().zip(costs) {
        *p = (-(c - m) / TAU).exp();
        z += *p;
    }
    for p in &mut p {
        *p /= z.max(1e-12);
    }
    p
}

/// Regret of each primitive: its rollout cost minus the best one's.
fn regrets(costs: &[f32; N_PRIMITIVES]) -> [f32; N_PRIMITIVES] {
    let m = costs.iter().copied().fold(f32::INFINITY, f32::min);
    costs.map(|c| c - m)
}

/// A choice whose rollout cost is within this of the best is *acceptable*: the
/// expert picking at random among such choices still succeeded in 97.5% of 200
/// episodes (seed 2026), so this share is the one the network has to raise.
const ACCEPTABLE: f32 = 0.15;

/// Imitation quality of `w` on samples: (mean regret = cost of the network's choice
/// minus the best cost, share of near-optimal choices, agreement with the expert,
/// share of acceptable choices).
fn imitation(w: &MlpWeights, data: &[Sample]) -> (f64, f64, f64, f64) {
    let (mut regret, mut near, mut agree, mut ok) = (0.0f64, 0usize, 0usize, 0usize);
    for (f, c, k) in data {
        let j = w.choose_features(f);
        let m = c.iter().copied().fold(f32::INFINITY, f32::min);
        regret += (c[j] - m) as f64;
        near += usize::from(c[j] - m <= NEAR_OPTIMAL);
        ok += usize::from(c[j] - m <= ACCEPTABLE);
        agree += usize::from(j as i64 == *k);
    }
    let n = data.len().max(1) as f64;
    (regret / n, near as f64 / n, agree as f64 / n, ok as f64 / n)
}

/// Who picks the option at a decision point of a training rollout.
#[derive(Clone, Copy)]
pub enum Picker<'a> {
    /// The MPC expert (its plan from the simulator state).
    Expert,
    /// The expert with probability β, else the MLP.
    Mixture(&'a MlpWeights, f32),
}

/// Rolls one episode out with the committed agent (options ending by `rule`),
/// the options picked by `picker`; at every decision point (only there) labels the
/// state with every primitive's rollout cost from that exact simulator state
/// (the expert holds each for its horizon). Returns the samples, whether the
/// episode succeeded and its number of control steps.
pub fn rollout(
    scenario: &Scenario,
    picker: Picker<'_>,
    rule: &Commitment,
    seed: u64,
) -> (Vec<Sample>, bool, usize) {
    let mut sim = PusherSim::new();
    let mut planner = Planner::default();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    let Ok(obs) = sim.reset(scenario) else {
        return (out, false, 0);
    };
    let task = obs.task;
    let target = [task[0], task[1]];
    let mut ev = Vec::new();
    let mut costs = Vec::new();
    let mut st = OptionState::default();
    for t in 0.. {
        let s = *sim.state();
        let choice = st.due(rule, &s).then(|| {
            let k = planner.plan_costs(&sim, &mut costs);
            // Labels in the network's canonical frame (see `Symmetry`).
            let sym = Symmetry::canonical_for(&s);
            let mut label = [0.0f32; N_PRIMITIVES];
            for (j, l) in label.iter_mut().enumerate() {
                *l = costs
                    .get(sym.primitive(j))
                    .copied()
                    .unwrap_or(COST_CLIP)
                    .clamp(-1.0, COST_CLIP);
            }
            out.push((features(&s, &task), label, sym.primitive(k) as i64));
            match picker {
                Picker::Mixture(w, beta) if rng.random::<f32>() >= beta => w.choose(&s, &task),
                _ => k,
            }
        });
        let k = st.hold(choice);
        let a = control(&s, target, &CANDIDATES[k]);
        ev.clear();
        if let (_, Some(o)) = sim.step_into(&a, &mut ev) {
            return (out, o.success, t + 1);
        }
    }
    (out, false, HORIZON)
}

/// Success rate of the committed MLP agent on scenarios (pure-Rust forward, rayon).
pub fn score(w: &MlpWeights, scenarios: &[Scenario]) -> f64 {
    let ok: usize = scenarios
        .par_iter()
        .map(|s| {
            let mut sim = PusherSim::new();
            let Ok(obs) = sim.reset(s) else { return 0 };
            let mut ev = Vec::new();
            let mut st = OptionState::default();
            loop {
                let a = w.act_committed(&mut st, sim.state(), &obs.task, &[0.0; N_PRIMITIVES]);
                ev.clear();
                if let (_, Some(o)) = sim.step_into(&a, &mut ev) {
                    return o.success as usize;
                }
            }
        })
        .sum();
    ok as f64 / scenarios.len().max(1) as f64
}

fn net(root: &nn::Path, hidden: i64) -> nn::Sequential {
    nn::seq()
        .add(nn::linear(
            root / "l0",
            N_FEATURES as i64,
            hidden,
            Default::default(),
        ))
        .add_fn(|x| x.relu())
        .add(nn::linear(root / "l1", hidden, hidden, Default::default()))
        .add_fn(|x| x.relu())
        .add(nn::linear(
            root / "l2",
            hidden,
            CANDIDATES.len() as i64,
            Default::default(),
        ))
}

fn export(vs: &nn::VarStore, rule: Commitment) -> Result<MlpWeights, AppError> {
    let vars = vs.variables();
    let mut layers = Vec::new();
    for i in 0..3 {
        let w = vars
            .get(&format!("l{i}.weight"))
            .ok_or_else(|| AppError::Internal(format!("missing l{i}.weight")))?;
        let b = vars
            .get(&format!("l{i}.bias"))
            .ok_or_else(|| AppError::Internal(format!("missing l{i}.bias")))?;
        let rows = w.size()[0] as usize;
        let flat: Vec<f32> = Vec::<f32>::try_from(w.flatten(0, -1))
            .map_err(|e| AppError::Internal(e.to_string()))?;
        let bias: Vec<f32> =
            Vec::<f32>::try_from(b).map_err(|e| AppError::Internal(e.to_string()))?;
        let cols = flat.len() / rows.max(1);
        layers.push(Layer {
            w: flat.chunks(cols).map(<[f32]>::to_vec).collect(),
            b: bias,
        });
    }
    let mut w = MlpWeights::new(N_FEATURES, layers, json!({}));
    w.commitment = rule;
    Ok(w)
}

/// `n` scenarios of the default range from `seed`.
pub fn sample_n(n: usize, seed: u64) -> Result<Vec<Scenario>, AppError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| scenario::sample(&mut rng, &ScenarioRange::default(), false))
        .collect()
}

/// Writes `round{it}.bin`: one row per labelled state, little-endian float32:
/// the [`N_FEATURES`] features, the [`N_PRIMITIVES`] clipped rollout costs and the
/// expert's pick (all in the canonical frame of [`Symmetry`]).
fn dump_round(dir: &std::path::Path, it: usize, samples: &[Sample]) -> Result<(), AppError> {
    std::fs::create_dir_all(dir)
        .map_err(|e| AppError::Internal(format!("{}: {e}", dir.display())))?;
    let mut buf = Vec::with_capacity(samples.len() * (N_FEATURES + N_PRIMITIVES + 1) * 4);
    for (f, c, k) in samples {
        for x in f.iter().chain(c).copied().chain([*k as f32]) {
            buf.extend_from_slice(&x.to_le_bytes());
        }
    }
    let path = dir.join(format!("round{it}.bin"));
    std::fs::write(&path, buf).map_err(|e| AppError::Internal(format!("{}: {e}", path.display())))
}

/// Default DAgger rounds.
pub const DEFAULT_ITERATIONS: usize = 10;
/// Default episodes per round.
pub const DEFAULT_EPISODES: usize = 300;
/// Default gradient epochs per round.
pub const DEFAULT_EPOCHS: usize = 60;

/// Runs the training with [`TrainConfig::default`]; see the module docs. Returns
/// the training record.
pub fn train(opts: &TrainOptions) -> Result<serde_json::Value, AppError> {
    train_with(opts, &TrainConfig::default())
}

/// [`train`] with explicit [`TrainConfig`] settings.
pub fn train_with(opts: &TrainOptions, cfg: &TrainConfig) -> Result<serde_json::Value, AppError> {
    let or = |v: usize, d: usize| if v == 0 { d } else { v };
    let iterations = or(opts.iterations, DEFAULT_ITERATIONS);
    let episodes = or(opts.episodes, DEFAULT_EPISODES);
    let epochs = or(opts.epochs, DEFAULT_EPOCHS);
    if N_PRIMITIVES != CANDIDATES.len() {
        return Err(AppError::Internal(format!(
            "{N_PRIMITIVES} outputs for {} primitives",
            CANDIDATES.len()
        )));
    }
    cfg.commitment
        .check()
        .map_err(|m| AppError::field("commitment", m))?;
    if !(8..=super::agent::MAX_WIDTH as i64).contains(&cfg.hidden) {
        return Err(AppError::field("hidden", "must be in 8..=512"));
    }
    let rule = cfg.commitment;
    let out = opts
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(agent::DEFAULT_POLICY_PATH));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.threads)
        .build()
        .map_err(|e| AppError::Internal(e.to_string()))?;
    tch::set_num_threads(1);
    tch::manual_seed(opts.seed as i64);
    let t0 = Instant::now();
    let held_out = sample_n(cfg.held_out.min(10 * episodes), opts.seed ^ 0xdead_beef)?;
    let vs = nn::VarStore::new(tch::Device::Cpu);
    let model = net(&vs.root(), cfg.hidden);
    let mut opt = nn::Adam::default()
        .build(&vs, 1e-3)
        .map_err(|e| AppError::Internal(e.to_string()))?;
    let mut data: Vec<Sample> = Vec::new();
    let mut rounds = Vec::new();
    let mut best: Option<(f64, MlpWeights)> = None;
    let mut current: Option<Arc<MlpWeights>> = None;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let n_held = held_out.len();
    let record = |held: f64, rounds: &[serde_json::Value]| {
        json!({
            "command": format!("alpaca train-agent --app pusher --seed {} --iterations {iterations} --episodes {episodes} --epochs {epochs}", opts.seed),
            "method": "DAgger at the decision points of a committed-option agent: the MLP picks one of the MPC expert's controller primitives, the agent holds it until the commitment rule ends it; labels are every primitive's rollout cost from the exact simulator state (expected regret under the softmax + ce_weight x cross-entropy to softmax(-(cost - min cost)/tau)); arg-max at run time",
            "commitment": rule,
            "tau": TAU,
            "hidden": [cfg.hidden, cfg.hidden],
            "ce_weight": cfg.ce_weight,
            "features": N_FEATURES,
            "best_held_out_success": held,
            "held_out_scenarios": n_held,
            "rounds": rounds,
            "seconds": t0.elapsed().as_secs_f64().round(),
        })
    };
    for it in 0..iterations {
        let scenarios = sample_n(episodes, opts.seed.wrapping_add(1000 * (it as u64 + 1)))?;
        let beta = if it + 1 == iterations {
            0.0
        } else {
            0.5f32.powi(it as i32)
        };
        let w = current.clone();
        let seeds: Vec<u64> = (0..scenarios.len()).map(|_| rng.random()).collect();
        let t_roll = Instant::now();
        let results: Vec<(Vec<Sample>, bool, usize)> = pool.install(|| {
            scenarios
                .par_iter()
                .zip(&seeds)
                .map(|(s, &seed)| {
                    let picker = match (it, w.as_deref()) {
                        (0, _) | (_, None) => Picker::Expert,
                        (_, Some(w)) => Picker::Mixture(w, beta),
                    };
                    rollout(s, picker, &rule, seed)
                })
                .collect()
        });
        let rollout_success =
            results.iter().filter(|r| r.1).count() as f64 / results.len().max(1) as f64;
        let steps: usize = results.iter().map(|r| r.2).sum();
        let fresh: Vec<Sample> = results.into_iter().flat_map(|r| r.0).collect();
        let new = fresh.len();
        // Imitation quality of the current network on the decision states it (with
        // the expert) just visited, before it trains on them: an honest held-out figure.
        let before = current.as_deref().map(|w| imitation(w, &fresh));
        if let Some(dir) = &cfg.dump_dir {
            dump_round(dir, it, &fresh)?;
        }
        data.extend(fresh);
        let roll_s = t_roll.elapsed().as_secs_f64();

        // Gradient steps on the aggregate.
        let t_fit = Instant::now();
        let n = data.len() as i64;
        let x: Vec<f32> = data.iter().flat_map(|d| d.0).collect();
        let y: Vec<f32> = data.iter().flat_map(|d| soft_target(&d.1)).collect();
        let xs = tch::Tensor::from_slice(&x).reshape([n, N_FEATURES as i64]);
        let ys = tch::Tensor::from_slice(&y).reshape([n, N_PRIMITIVES as i64]);
        let r: Vec<f32> = data.iter().flat_map(|d| regrets(&d.1)).collect();
        let rs = tch::Tensor::from_slice(&r).reshape([n, N_PRIMITIVES as i64]);
        let mut last_loss = 0.0;
        for epoch in 0..epochs {
            // Step the learning rate down over the last third of each round.
            opt.set_lr(if 3 * epoch >= 2 * epochs { 3e-4 } else { 1e-3 });
            let perm = tch::Tensor::randperm(n, (tch::Kind::Int64, tch::Device::Cpu));
            let mut total = 0.0;
            let mut batches = 0;
            for start in (0..n).step_by(256) {
                let len = (n - start).min(256);
                let idx = perm.narrow(0, start, len);
                let logp = model
                    .forward(&xs.index_select(0, &idx))
                    .log_softmax(1, tch::Kind::Float);
                // Expected regret under the policy's distribution (cost-sensitive:
                // states where a wrong choice is costly weigh most) plus a small
                // cross-entropy to the soft targets (shapes the near-ties).
                let expected_regret = (logp.exp() * rs.index_select(0, &idx))
                    .sum_dim_intlist(1, false, tch::Kind::Float)
                    .mean(tch::Kind::Float)
                    / f64::from(TAU);
                let ce = -(ys.index_select(0, &idx) * logp)
                    .sum_dim_intlist(1, false, tch::Kind::Float)
                    .mean(tch::Kind::Float);
                let loss = expected_regret + ce * cfg.ce_weight;
                opt.backward_step(&loss);
                total += loss.double_value(&[]);
                batches += 1;
            }
            last_loss = total / batches.max(1) as f64;
        }
        let fit_s = t_fit.elapsed().as_secs_f64();
        let weights = export(&vs, rule)?;
        let train_fit = imitation(&weights, &data);
        let held = pool.install(|| score(&weights, &held_out));
        let round = json!({
            "round": it, "beta": beta, "episodes": scenarios.len(), "new_samples": new,
            "steps": steps, "samples": data.len(), "rollout_success": rollout_success,
            "loss": last_loss,
            "new_states_before_fit": before.map(|(r, near, agree, ok)| json!({
                "regret": r, "near_optimal": near, "agreement_with_expert": agree,
                "acceptable": ok })),
            "train": json!({ "regret": train_fit.0, "near_optimal": train_fit.1,
                "agreement_with_expert": train_fit.2, "acceptable": train_fit.3 }),
            "held_out_success": held, "rollout_s": roll_s, "fit_s": fit_s,
        });
        eprintln!("{round}");
        rounds.push(round);
        if best.as_ref().is_none_or(|b| held > b.0) {
            best = Some((held, weights.clone()));
            // Checkpoint: an interrupted run still leaves its best policy so far.
            let mut w = weights.clone();
            w.meta = record(held, &rounds);
            write_policy(&out, &w)?;
        }
        current = Some(Arc::new(weights));
    }
    let Some((held, mut weights)) = best else {
        return Err(AppError::Internal("no training round ran".into()));
    };
    let record = record(held, &rounds);
    weights.meta = record.clone();
    write_policy(&out, &weights)?;
    Ok(json!({ "written": out.display().to_string(), "record": record }))
}

/// Writes the weights as JSON to `out` (creating its directory).
fn write_policy(out: &std::path::Path, weights: &MlpWeights) -> Result<(), AppError> {
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| AppError::Internal(format!("{}: {e}", dir.display())))?;
    }
    let text = serde_json::to_string(weights).map_err(|e| AppError::Internal(e.to_string()))?;
    std::fs::write(out, text).map_err(|e| AppError::Internal(format!("{}: {e}", out.display())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tiny_training_run_writes_a_loadable_policy_with_its_record() {
        let dir = std::env::temp_dir().join(format!("alpaca-train-{}", std::process::id()));
        let out = dir.join("policy.json");
        let opts = TrainOptions {
            out: Some(out.clone()),
            seed: 3,
            iterations: 2,
            episodes: 2,
            epochs: 1,
            threads: 2,
            batch_policy_only: false,
        };
        let cfg = TrainConfig {
            hidden: 16,
            commitment: COMMITTED,
            dump_dir: Some(dir.join("dump")),
            ..Default::default()
        };
        let r = train_with(&opts, &cfg).unwrap();
        let w = MlpWeights::load(&out).unwrap();
        assert_eq!(w.commitment, COMMITTED);
        let rounds = w.meta["rounds"].as_array().unwrap();
        assert_eq!(rounds.len(), 2);
        // Round 1 relabels the decision states its β-mixture visits (expert and MLP):
        // fewer labels than control steps (decisions only).
        let new = rounds[1]["new_samples"].as_u64().unwrap();
        assert!(new > 0 && new < rounds[1]["steps"].as_u64().unwrap());
        assert!(rounds[1]["new_states_before_fit"]["acceptable"].is_number());
        assert_eq!(w.meta["held_out_scenarios"], 20);
        assert_eq!(r["record"]["commitment"]["hold"], COMMITTED.hold);
        assert!(dir.join("dump").join("round1.bin").exists());
        let s = sample_n(1, 9).unwrap();
        let mut sim = PusherSim::new();
        let obs = sim.reset(&s[0]).unwrap();
        let a = w.act(&obs.state, &obs.task);
        assert!(a.iter().all(|x| x.is_finite()));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn dumped_rounds_are_rows_of_features_costs_and_pick() {
        let dir = std::env::temp_dir().join(format!("alpaca-dump-{}", std::process::id()));
        let mut f = [0.0f32; N_FEATURES];
        f[0] = 1.5;
        f[N_FEATURES - 1] = -2.0;
        let mut c = [0.25f32; N_PRIMITIVES];
        c[3] = -0.75;
        dump_round(&dir, 4, &[(f, c, 3), (f, c, 7)]).unwrap();
        let bytes = std::fs::read(dir.join("round4.bin")).unwrap();
        let v: Vec<f32> = bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        let row = N_FEATURES + N_PRIMITIVES + 1;
        assert_eq!(v.len(), 2 * row);
        assert_eq!(v[0], 1.5);
        assert_eq!(v[N_FEATURES - 1], -2.0);
        assert_eq!(v[N_FEATURES + 3], -0.75);
        assert_eq!(v[row - 1], 3.0);
        assert_eq!(v[2 * row - 1], 7.0);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
