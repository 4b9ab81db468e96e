//! `alpaca train-agent --app pusher`: distils the MPC expert ([`super::expert`])
//! into the MLP policy ([`super::agent::MlpWeights`]) by behaviour cloning with
//! DAgger relabelling.
//!
//! Round 0 rolls the expert out on fresh scenarios and records (features, expert
//! action) at every visited state. Each later round rolls out a β-mixture of the
//! expert and the current MLP (β halves every round, 0 in the last), relabels every
//! visited state with the expert's action planned from that exact simulator state,
//! aggregates the data and continues training. After each round the MLP is scored
//! on held-out scenarios; the best round's weights are written (JSON) with the
//! training record in `meta`. Rollouts run on rayon with the pure-Rust MLP; only
//! the gradient steps use libtorch (its thread count is set explicitly).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde_json::json;
use tch::nn::{self, Module, OptimizerConfig};

use super::agent::{Layer, MlpWeights, N_FEATURES, features};
use super::expert::{CANDIDATES, Planner, control};
use super::*;
use crate::app::{Simulator, TrainOptions};

const HIDDEN: i64 = 256;

/// Number of controller primitives (network outputs).
const N_PRIMITIVES: usize = 12;
/// Rollout costs above this are clipped in the labels (all equally bad).
const COST_CLIP: f32 = 2.0;

/// One labelled sample: policy features, minus every primitive's rollout cost (the
/// regression target), and the index the expert chose.
type Sample = ([f32; N_FEATURES], [f32; N_PRIMITIVES], i64);

/// Rolls one episode out, labelling every visited state with the expert's action.
/// `policy`: `None` = expert only; `Some((w, beta))` = take the expert's action with
/// probability β, else the MLP's.
fn rollout(
    scenario: &Scenario,
    policy: Option<(&MlpWeights, f32)>,
    seed: u64,
) -> (Vec<Sample>, bool) {
    let mut sim = PusherSim::new();
    let mut planner = Planner::default();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut buf = (Vec::new(), Vec::new());
    let mut out = Vec::with_capacity(HORIZON);
    let Ok(obs) = sim.reset(scenario) else {
        return (out, false);
    };
    let task = obs.task;
    let mut ev = Vec::new();
    let mut costs = Vec::new();
    loop {
        let s = *sim.state();
        let k = planner.plan_costs(&sim, &mut costs);
        let expert = control(&s, [task[0], task[1]], &CANDIDATES[k]);
        let mut label = [0.0f32; N_PRIMITIVES];
        for (l, c) in label.iter_mut().zip(&costs) {
            *l = -c.clamp(-1.0, COST_CLIP);
        }
        out.push((features(&s, &task), label, k as i64));
        let a = match policy {
            Some((w, beta)) if rng.random::<f32>() >= beta => w.act(&s, &task, &mut buf),
            _ => expert,
        };
        ev.clear();
        let (_, done) = sim.step_into(&a, &mut ev);
        if let Some(o) = done {
            return (out, o.success);
        }
    }
}

/// Success rate of the MLP on scenarios (pure-Rust forward, rayon).
fn score(w: &MlpWeights, scenarios: &[Scenario]) -> f64 {
    let ok: usize = scenarios
        .par_iter()
        .map(|s| {
            let mut sim = PusherSim::new();
            let mut buf = (Vec::new(), Vec::new());
            let Ok(obs) = sim.reset(s) else { return 0 };
            let mut ev = Vec::new();
            loop {
                let a = w.act(sim.state(), &obs.task, &mut buf);
                ev.clear();
                if let (_, Some(o)) = sim.step_into(&a, &mut ev) {
                    return o.success as usize;
                }
            }
        })
        .sum();
    ok as f64 / scenarios.len().max(1) as f64
}

fn net(root: &nn::Path) -> nn::Sequential {
    nn::seq()
        .add(nn::linear(
            root / "l0",
            N_FEATURES as i64,
            HIDDEN,
            Default::default(),
        ))
        .add_fn(|x| x.relu())
        .add(nn::linear(root / "l1", HIDDEN, HIDDEN, Default::default()))
        .add_fn(|x| x.relu())
        .add(nn::linear(
            root / "l2",
            HIDDEN,
            CANDIDATES.len() as i64,
            Default::default(),
        ))
}

fn export(vs: &nn::VarStore, meta: serde_json::Value) -> Result<MlpWeights, AppError> {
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
    Ok(MlpWeights {
        inputs: N_FEATURES,
        layers,
        meta,
    })
}

fn sample_n(n: usize, seed: u64) -> Result<Vec<Scenario>, AppError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| scenario::sample(&mut rng, &ScenarioRange::default(), false))
        .collect()
}

/// Runs the training; see the module docs. Returns the training record.
pub fn train(opts: &TrainOptions) -> Result<serde_json::Value, AppError> {
    let iterations = if opts.iterations == 0 {
        5
    } else {
        opts.iterations
    };
    let episodes = if opts.episodes == 0 {
        160
    } else {
        opts.episodes
    };
    let epochs = if opts.epochs == 0 { 60 } else { opts.epochs };
    if N_PRIMITIVES != CANDIDATES.len() {
        return Err(AppError::Internal(format!(
            "{N_PRIMITIVES} outputs for {} primitives",
            CANDIDATES.len()
        )));
    }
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
    let held_out = sample_n(150, opts.seed ^ 0xdead_beef)?;
    let vs = nn::VarStore::new(tch::Device::Cpu);
    let model = net(&vs.root());
    let mut opt = nn::Adam::default()
        .build(&vs, 1e-3)
        .map_err(|e| AppError::Internal(e.to_string()))?;
    let mut data: Vec<Sample> = Vec::new();
    let mut rounds = Vec::new();
    let mut best: Option<(f64, MlpWeights)> = None;
    let mut current: Option<Arc<MlpWeights>> = None;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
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
        let results: Vec<(Vec<Sample>, bool)> = pool.install(|| {
            scenarios
                .par_iter()
                .zip(&seeds)
                .map(|(s, &seed)| {
                    rollout(
                        s,
                        if it == 0 {
                            None
                        } else {
                            w.as_deref().map(|w| (w, beta))
                        },
                        seed,
                    )
                })
                .collect()
        });
        let rollout_success =
            results.iter().filter(|r| r.1).count() as f64 / results.len().max(1) as f64;
        let new: usize = results.iter().map(|r| r.0.len()).sum();
        data.extend(results.into_iter().flat_map(|r| r.0));
        let roll_s = t_roll.elapsed().as_secs_f64();

        // Gradient steps on the aggregate.
        let t_fit = Instant::now();
        let n = data.len() as i64;
        let x: Vec<f32> = data.iter().flat_map(|d| d.0).collect();
        let y: Vec<f32> = data.iter().flat_map(|d| d.1).collect();
        let labels: Vec<i64> = data.iter().map(|d| d.2).collect();
        let xs = tch::Tensor::from_slice(&x).reshape([n, N_FEATURES as i64]);
        let ys = tch::Tensor::from_slice(&y).reshape([n, N_PRIMITIVES as i64]);
        let ks = tch::Tensor::from_slice(&labels);
        let mut last_loss = 0.0;
        for _ in 0..epochs {
            let perm = tch::Tensor::randperm(n, (tch::Kind::Int64, tch::Device::Cpu));
            let mut total = 0.0;
            let mut batches = 0;
            for start in (0..n).step_by(256) {
                let len = (n - start).min(256);
                let idx = perm.narrow(0, start, len);
                let pred = model.forward(&xs.index_select(0, &idx));
                let loss = (pred - ys.index_select(0, &idx))
                    .square()
                    .mean(tch::Kind::Float);
                opt.backward_step(&loss);
                total += loss.double_value(&[]);
                batches += 1;
            }
            last_loss = total / batches.max(1) as f64;
        }
        let fit_s = t_fit.elapsed().as_secs_f64();
        let accuracy = tch::no_grad(|| {
            model
                .forward(&xs)
                .argmax(1, false)
                .eq_tensor(&ks)
                .to_kind(tch::Kind::Float)
                .mean(tch::Kind::Float)
                .double_value(&[])
        });
        let weights = export(&vs, json!({}))?;
        // The exported (pure-Rust) network must agree with the trained one.
        let mut buf = (Vec::new(), Vec::new());
        let probe = data.len().min(2000);
        let rust_acc = data[..probe]
            .iter()
            .filter(|d| weights.choose_features(&d.0, &mut buf) as i64 == d.2)
            .count() as f64
            / probe.max(1) as f64;
        let held = pool.install(|| score(&weights, &held_out));
        let round = json!({
            "round": it, "beta": beta, "episodes": scenarios.len(), "new_samples": new,
            "samples": data.len(), "rollout_success": rollout_success, "loss": last_loss, "train_agreement_with_expert": accuracy, "rust_accuracy_first_2000": rust_acc,
            "held_out_success": held, "rollout_s": roll_s, "fit_s": fit_s,
        });
        eprintln!("{round}");
        rounds.push(round);
        if best.as_ref().is_none_or(|b| held > b.0) {
            best = Some((held, weights.clone()));
        }
        current = Some(Arc::new(weights));
    }
    let Some((held, mut weights)) = best else {
        return Err(AppError::Internal("no training round ran".into()));
    };
    let record = json!({
        "command": format!("alpaca train-agent --app pusher --seed {} --iterations {iterations} --episodes {episodes} --epochs {epochs}", opts.seed),
        "method": "distillation of a cloned-simulator MPC expert (regression of every primitive's rollout cost, arg-max of minus cost) with DAgger relabelling",
        "hidden": [HIDDEN, HIDDEN],
        "best_held_out_success": held,
        "held_out_scenarios": held_out.len(),
        "rounds": rounds,
        "seconds": t0.elapsed().as_secs_f64().round(),
    });
    weights.meta = record.clone();
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| AppError::Internal(format!("{}: {e}", dir.display())))?;
    }
    let text = serde_json::to_string(&weights).map_err(|e| AppError::Internal(e.to_string()))?;
    std::fs::write(&out, text)
        .map_err(|e| AppError::Internal(format!("{}: {e}", out.display())))?;
    Ok(json!({ "written": out.display().to_string(), "record": record }))
}
