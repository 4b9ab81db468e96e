//! Training: data generation (random-action episodes, optionally mixed with agent
//! episodes) and the four training phases, resumable from a checkpoint.
//!
//! 1. **Ensemble** (epistemic): all `M` GRU members are fitted in one pass, each on
//!    its own shuffled mini-batches (its own batch order) from its own random
//!    initialisation; loss: masked MSE of the normalised state change Δ, teacher
//!    forced.
//! 2. **Residuals** (ref. [1] of the report, disentangling): the trained ensemble
//!    predicts every training transition; the target of the aleatoric model is the
//!    residual `r = Δ − mean_m Δ̂_m`, and the ensemble's spread `σ²_e = var_m Δ̂_m`
//!    is the part of that residual explained by epistemic uncertainty.
//! 3. **Recurrent conditional VAE** (aleatoric): inference GRU q(z_t | s_0:t+1, a_0:t)
//!    (fed `[x_t, r_t]`), generative GRU over `x_0:t` plus a head on `[h_t, z_t]`
//!    giving a Gaussian over `r_t`. Loss: the report's β-weighted ELBO,
//!    `−log N(r; μ, σ²_dec + σ²_e) + β·KL(q ‖ N(0, I))`: adding σ²_e to the
//!    likelihood variance subtracts the epistemic part of the observed errors, so
//!    the VAE only learns what the ensemble's spread does not explain (no double
//!    counting). Anti-collapse: β is warmed up linearly from 0 over the first
//!    `warmup` fraction of epochs, and *free bits* (Kingma et al. 2016): the KL of
//!    each latent dimension (averaged over the batch and steps) is only penalised
//!    above `free_bits` nats.
//! 4. **Gaussian baseline**: Markovian MLP → mean and log-variance of Δ, Gaussian NLL,
//!    on mini-batches of single transitions (`baseline_batch`; it has no memory, so
//!    it needs no sequences).
//!
//! **Training windows** (truncated backpropagation through time with burn-in, a
//! simplification of whole-sequence training made for speed): the recurrent models
//! (phases 1 and 3) train on windows of `window` steps cut from the trajectories,
//! whose scored steps tile every trajectory exactly once. A trajectory's first
//! window starts at its first step from a zero state, exactly as a forecast from
//! `s_0` does; every later window starts `burn_in` (or more) steps before its first
//! scored step, and those leading steps only warm the recurrent state up on true
//! data (no loss), so the model still learns to use its memory of the past. Windows
//! are grouped by length (buckets of 8 steps) so that a mini-batch pads little:
//! whole-trajectory batches padded every episode to the longest in the batch (UAV:
//! 300 steps for a mean of ~62, ≈5× wasted compute), and gave only
//! `trajectories / batch` gradient steps per epoch. Gradients do not flow into the
//! burn-in, so dependencies longer than a window are learned only through the
//! burn-in's warm state. Phase 2 (the residuals) runs over whole trajectories.
//!
//! Simplification: the optimiser (Adam) state is not checkpointed; a resumed run
//! restarts Adam's moments at the next epoch.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor, nn, nn::OptimizerConfig};

use super::PwmError;
use super::data::{Dataset, Normalizer, check_trajectory};
use super::model::{
    LOGVAR_MAX, LOGVAR_MIN, ModelConfig, ModelMeta, Nets, TrainSummary, WorldModel,
};
use crate::app::{Application, EpisodeRequest, Expectations, run_episodes_parallel};
use crate::traj::{ScenarioRange, Trajectory};

/// Training settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Architecture.
    pub model: ModelConfig,
    /// Epochs of each phase (ensemble, VAE, baseline).
    pub epochs: usize,
    /// Mini-batch size of the recurrent phases (training windows, see `window`).
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Fraction of the VAE epochs over which β warms up from 0.
    pub warmup: f64,
    /// Seed of initialisation and batch order.
    pub seed: u64,
    /// Length (steps) of the training windows of the recurrent models, burn-in
    /// included; 0 trains on whole trajectories (truncated backpropagation
    /// through time, see the module docs).
    #[serde(default = "default_window")]
    pub window: usize,
    /// Leading steps of a window that only warm up the recurrent state (no loss),
    /// for windows that do not start at the trajectory's first step.
    #[serde(default = "default_burn_in")]
    pub burn_in: usize,
    /// Mini-batch size (transitions) of the Markovian baseline.
    #[serde(default = "default_baseline_batch")]
    pub baseline_batch: usize,
}

fn default_window() -> usize {
    64
}

fn default_burn_in() -> usize {
    16
}

fn default_baseline_batch() -> usize {
    256
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            model: ModelConfig::default(),
            epochs: 30,
            batch: 32,
            lr: 2e-3,
            warmup: 0.3,
            seed: 1,
            window: default_window(),
            burn_in: default_burn_in(),
            baseline_batch: default_baseline_batch(),
        }
    }
}

/// A progress report after each epoch.
#[derive(Clone, Debug, Serialize)]
pub struct TrainProgress {
    /// `ensemble`, `vae` or `baseline`.
    pub phase: &'static str,
    /// Epoch within the phase (1-based).
    pub epoch: usize,
    /// Epochs of the phase.
    pub epochs: usize,
    /// Epochs done over all phases.
    pub done: usize,
    /// Epochs over all phases.
    pub total: usize,
    /// Mean loss of the epoch.
    pub loss: f64,
}

/// One training episode's request: a scenario sampled from `range` (in the rng's
/// order) driven by `policy` without expectations.
fn episode_request(
    app: &dyn Application,
    rng: &mut ChaCha8Rng,
    range: &ScenarioRange,
    stochastic: bool,
    policy: &str,
) -> Result<EpisodeRequest, PwmError> {
    let scenario = app
        .sample_scenario(rng, range, stochastic)
        .map_err(|e| PwmError::App(e.to_string()))?;
    Ok(EpisodeRequest {
        scenario,
        policy: policy.into(),
        expectations: Expectations::default(),
    })
}

/// Generates training episodes: `episodes` scenarios from the default range, a
/// fraction `agent_fraction` driven by the policy `agent_policy` (`agent` = the
/// trained agent; skipped when the application cannot provide it), the rest random.
pub fn generate_data(
    app: &dyn Application,
    episodes: usize,
    agent_fraction: f64,
    agent_policy: &str,
    stochastic: bool,
    seed: u64,
) -> Result<Vec<Trajectory>, PwmError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let range = app.default_range();
    let has_agent = app.agent(agent_policy).is_ok();
    let n_agent = if has_agent {
        ((episodes as f64) * agent_fraction.clamp(0.0, 1.0)).round() as usize
    } else {
        0
    };
    let reqs = (0..episodes)
        .map(|i| {
            let policy = if i < n_agent { agent_policy } else { "random" };
            episode_request(app, &mut rng, &range, stochastic, policy)
        })
        .collect::<Result<Vec<_>, _>>()?;
    run_episodes_parallel(app, &reqs)
        .into_iter()
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| PwmError::App(e.to_string()))
}

/// Cap on the episodes [`load_or_generate_data`] simulates for a transition budget.
const MAX_EPISODES_UNTIL: usize = 5000;

/// Default transition budget of the training data (see [`generate_data_until`]).
/// The defaults below are those of `alpaca pwm train` and of the training job,
/// sized so that training (data simulation included) takes well under 20 minutes
/// per application on the 2-core machine.
pub const DEFAULT_TRANSITIONS: usize = 40_000;
/// Default fraction of the training episodes driven by the agent (the forecasts run
/// the agent in the loop, so its state distribution must be in the data).
pub const DEFAULT_AGENT_FRACTION: f64 = 0.5;
/// Default epochs per phase.
pub const DEFAULT_EPOCHS: usize = 30;
/// Default mini-batch size (training windows) of the recurrent phases.
pub const DEFAULT_BATCH: usize = 32;
/// Default GRU hidden size of the ensemble members.
pub const DEFAULT_HIDDEN: i64 = 64;

/// Generates training episodes until they hold at least `min_transitions`
/// transitions (at most `max_episodes` episodes), in chunks of 32 scenarios from
/// the default range; episode `i` is driven by `agent_policy` when
/// `⌊(i+1)·f⌋ > ⌊i·f⌋` for `f = agent_fraction` (evenly interleaved), else by random
/// actions. A budget in transitions rather than episodes makes the training cost
/// the same for applications whose episodes differ in length (UAV flights end
/// after ~60 steps on average, Pusher episodes after ~180).
pub fn generate_data_until(
    app: &dyn Application,
    min_transitions: usize,
    max_episodes: usize,
    agent_fraction: f64,
    agent_policy: &str,
    stochastic: bool,
    seed: u64,
) -> Result<Vec<Trajectory>, PwmError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let range = app.default_range();
    let f = if app.agent(agent_policy).is_ok() {
        agent_fraction.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let mut out: Vec<Trajectory> = Vec::new();
    let mut total = 0usize;
    while total < min_transitions.max(1) && out.len() < max_episodes {
        let lo = out.len();
        let hi = (lo + 32).min(max_episodes);
        let reqs = (lo..hi)
            .map(|i| {
                let agent = ((i + 1) as f64 * f).floor() > (i as f64 * f).floor();
                let policy = if agent { agent_policy } else { "random" };
                episode_request(app, &mut rng, &range, stochastic, policy)
            })
            .collect::<Result<Vec<_>, _>>()?;
        for r in run_episodes_parallel(app, &reqs) {
            let t = r.map_err(|e| PwmError::App(e.to_string()))?;
            total += t.len();
            out.push(t);
        }
    }
    Ok(out)
}

/// The training data of a run, cached as JSON lines in `dir` (the checkpoint
/// directory) under a name made of the generation settings, so that a resumed run
/// trains on exactly the same trajectories; generated when absent: `episodes`
/// episodes with [`generate_data`], or, when `episodes` is 0, episodes until
/// `min_transitions` transitions with [`generate_data_until`]. Returns the
/// trajectories and whether they were freshly simulated.
#[allow(clippy::too_many_arguments)]
pub fn load_or_generate_data(
    app: &dyn Application,
    dir: &Path,
    episodes: usize,
    min_transitions: usize,
    agent_fraction: f64,
    agent_policy: &str,
    stochastic: bool,
    seed: u64,
) -> Result<(Vec<Trajectory>, bool), PwmError> {
    use std::io::Write;
    let size = if episodes > 0 {
        episodes.to_string()
    } else {
        format!("t{min_transitions}")
    };
    let file = dir.join(format!(
        "trajectories-{size}-{seed}-{agent_policy}-{agent_fraction}.jsonl"
    ));
    if let Ok(text) = std::fs::read_to_string(&file) {
        let data = text
            .lines()
            .filter(|l| !l.trim().is_empty())
            .map(serde_json::from_str)
            .collect::<Result<Vec<Trajectory>, _>>()
            .map_err(|e| PwmError::Io(format!("cached data {}: {e}", file.display())))?;
        return Ok((data, false));
    }
    let data = if episodes > 0 {
        generate_data(
            app,
            episodes,
            agent_fraction,
            agent_policy,
            stochastic,
            seed,
        )?
    } else {
        generate_data_until(
            app,
            min_transitions,
            MAX_EPISODES_UNTIL,
            agent_fraction,
            agent_policy,
            stochastic,
            seed,
        )?
    };
    let io = |e: std::io::Error| PwmError::Io(format!("{}: {e}", file.display()));
    std::fs::create_dir_all(dir).map_err(io)?;
    let tmp = file.with_extension("jsonl.tmp");
    {
        let mut f = std::io::BufWriter::new(std::fs::File::create(&tmp).map_err(io)?);
        for t in &data {
            serde_json::to_writer(&mut f, t).map_err(|e| PwmError::Io(e.to_string()))?;
            writeln!(f).map_err(io)?;
        }
        f.flush().map_err(io)?;
    }
    std::fs::rename(&tmp, &file).map_err(io)?;
    Ok((data, true))
}

#[derive(Debug, Serialize, Deserialize)]
struct Checkpoint {
    fingerprint: String,
    /// Epochs completed over all phases.
    done: usize,
    summary: TrainSummary,
}

fn fingerprint(cfg: &TrainConfig, trajs: &[Trajectory]) -> String {
    let steps: usize = trajs.iter().map(Trajectory::len).sum();
    format!(
        "{}|{}|{}",
        serde_json::to_string(cfg).unwrap_or_default(),
        trajs.len(),
        steps
    )
}

/// Masked mean over all but the last dim: `v` `[.., T, F]` summed over F, mask `[.., T, 1]`.
fn masked_mean(v: &Tensor, mask: &Tensor) -> Tensor {
    (v * mask).sum(Kind::Float) / mask.sum(Kind::Float).clamp_min(1.0)
}

/// Trains all models on `trajs` (checked against the spec). With `checkpoint`, the
/// state is saved there after every epoch and a matching checkpoint is resumed.
pub fn train(
    app: &dyn Application,
    trajs: &[Trajectory],
    cfg: &TrainConfig,
    stochastic: bool,
    checkpoint: Option<&Path>,
    progress: &mut dyn FnMut(&TrainProgress),
) -> Result<WorldModel, PwmError> {
    train_with(app, trajs, cfg, stochastic, checkpoint, progress, &|| false)
}

/// [`train`] that also polls `stop` after every mini-batch and returns
/// [`PwmError::Cancelled`] once it answers true (the last completed epoch stays in
/// the checkpoint, so a later run with the same data and settings resumes there).
pub fn train_with(
    app: &dyn Application,
    trajs: &[Trajectory],
    cfg: &TrainConfig,
    stochastic: bool,
    checkpoint: Option<&Path>,
    progress: &mut dyn FnMut(&TrainProgress),
    stop: &dyn Fn() -> bool,
) -> Result<WorldModel, PwmError> {
    let spec = app.spec();
    for (i, t) in trajs.iter().enumerate() {
        check_trajectory(spec, t)
            .map_err(|m| PwmError::Invalid(format!("trajectories[{i}]"), m))?;
    }
    if trajs.iter().all(Trajectory::is_empty) {
        return Err(PwmError::Invalid(
            "trajectories".into(),
            "no transitions".into(),
        ));
    }
    let started = Instant::now();
    let norm = Normalizer::fit(spec, trajs);
    let ds = Dataset::build(spec, &norm, trajs);
    let lengths: Vec<i64> = trajs
        .iter()
        .filter(|t| !t.is_empty())
        .map(|t| t.len() as i64)
        .collect();
    let mut nets = Nets::new(spec, &cfg.model, cfg.seed);
    let fp = fingerprint(cfg, trajs);
    let mut summary = TrainSummary {
        trajectories: trajs.len(),
        transitions: trajs.iter().map(Trajectory::len).sum(),
        agent_trajectories: trajs.iter().filter(|t| t.policy != "random").count(),
        epochs: cfg.epochs,
        seed: cfg.seed,
        ..Default::default()
    };
    let mut done = 0usize;
    let ckpt_paths =
        checkpoint.map(|d| (d.join("checkpoint.safetensors"), d.join("checkpoint.json")));
    if let Some((w, j)) = &ckpt_paths
        && let Ok(text) = std::fs::read_to_string(j)
        && let Ok(c) = serde_json::from_str::<Checkpoint>(&text)
        && c.fingerprint == fp
        && nets.vs.load(w).is_ok()
    {
        done = c.done;
        summary = c.summary;
        tracing::info!(done, "resuming world-model training from checkpoint");
    }
    let total = 3 * cfg.epochs;
    let save_ckpt = |nets: &Nets, done: usize, summary: &TrainSummary| -> Result<(), PwmError> {
        if let Some((w, j)) = &ckpt_paths {
            if let Some(dir) = w.parent() {
                std::fs::create_dir_all(dir).map_err(|e| PwmError::Io(e.to_string()))?;
            }
            nets.vs.save(w).map_err(|e| PwmError::Io(e.to_string()))?;
            let c = Checkpoint {
                fingerprint: fp.clone(),
                done,
                summary: summary.clone(),
            };
            let text = serde_json::to_string(&c).map_err(|e| PwmError::Io(e.to_string()))?;
            std::fs::write(j, text).map_err(|e| PwmError::Io(e.to_string()))?;
        }
        Ok(())
    };
    let b = cfg.batch.max(1);
    let n = ds.n as usize;
    let m = cfg.model.members as usize;
    let tmax = ds.x.size()[1];
    let spans = make_spans(&lengths, cfg.window, cfg.burn_in);
    let buckets = bucket_spans(&spans);
    let flat_x = flat_rows(&ds.x);
    let flat_y = flat_rows(&ds.y);

    // Phase 1: ensemble.
    if done < cfg.epochs {
        let mut opt = nn::Adam::default()
            .build(&nets.vs, cfg.lr)
            .map_err(|e| PwmError::Internal(e.to_string()))?;
        let first = done;
        for epoch in first..cfg.epochs {
            let mut shared = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xe75e ^ (epoch as u64 + 1));
            let mut own: Vec<ChaCha8Rng> = (0..m)
                .map(|k| {
                    ChaCha8Rng::seed_from_u64(
                        cfg.seed ^ ((k as u64 + 1) << 32) ^ (epoch as u64 + 1),
                    )
                })
                .collect();
            let batches = epoch_batches(&buckets, b, &mut shared, &mut own);
            let nb = batches.len().max(1);
            let mut tot = 0.0;
            for per_member in &batches {
                if stop() {
                    return Err(PwmError::Cancelled);
                }
                let tb = per_member
                    .iter()
                    .flat_map(|ix| ix.iter().map(|&i| spans[i].len))
                    .max()
                    .unwrap_or(1);
                let gather_m = |flat: &Tensor| {
                    let parts: Vec<Tensor> = per_member
                        .iter()
                        .map(|ix| gather(flat, &spans, ix, tb, tmax))
                        .collect();
                    Tensor::stack(&parts, 0)
                };
                let x = gather_m(&flat_x);
                let y = gather_m(&flat_y);
                let masks: Vec<Tensor> = per_member
                    .iter()
                    .map(|ix| loss_mask(&spans, ix, tb))
                    .collect();
                let mk = Tensor::stack(&masks, 0);
                let h = nets.ens.gru.seq(&x);
                let pred = nets.ens.head.forward_seq(&h);
                let se = (pred - y).square().sum_dim_intlist(-1, true, Kind::Float);
                let per_member =
                    (se * &mk).sum_dim_intlist([1i64, 2, 3].as_slice(), false, Kind::Float)
                        / mk.sum_dim_intlist([1i64, 2, 3].as_slice(), false, Kind::Float)
                            .clamp_min(1.0);
                let loss = per_member.mean(Kind::Float);
                opt.backward_step_clip_norm(&loss, 1.0);
                tot += loss.double_value(&[]);
            }
            let loss = tot / nb as f64;
            summary.ensemble_loss.push(loss);
            done = epoch + 1;
            save_ckpt(&nets, done, &summary)?;
            progress(&TrainProgress {
                phase: "ensemble",
                epoch: epoch + 1,
                epochs: cfg.epochs,
                done,
                total,
                loss,
            });
        }
    }

    // Phase 2: residuals and epistemic spread on the training data, over whole
    // trajectories (the recurrent state starts at each trajectory's first step, as in
    // a forecast), in batches of similar length.
    let (resid, evar) = tch::no_grad(|| {
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by_key(|&i| lengths[i]);
        let s_dim = ds.y.size()[2];
        let resid = Tensor::zeros([ds.n, tmax, s_dim], (Kind::Float, tch::Device::Cpu));
        let evar = Tensor::zeros([ds.n, tmax, s_dim], (Kind::Float, tch::Device::Cpu));
        for chunk in order.chunks(b.max(16)) {
            let tb = chunk.iter().map(|&i| lengths[i]).max().unwrap_or(1);
            let idx = Tensor::from_slice(&chunk.iter().map(|&i| i as i64).collect::<Vec<_>>());
            let x =
                ds.x.index_select(0, &idx)
                    .narrow(1, 0, tb)
                    .unsqueeze(0)
                    .expand([m as i64, -1, -1, -1], false)
                    .contiguous();
            let pred = nets.ens.head.forward_seq(&nets.ens.gru.seq(&x));
            let mean = pred.mean_dim(0, false, Kind::Float);
            let var = pred.var_dim(0, false, false);
            let r = ds.y.index_select(0, &idx).narrow(1, 0, tb) - mean;
            let _ = resid.narrow(1, 0, tb).index_copy_(0, &idx, &r);
            let _ = evar.narrow(1, 0, tb).index_copy_(0, &idx, &var);
        }
        (resid, evar)
    });
    let flat_r = flat_rows(&resid);
    let flat_v = flat_rows(&evar);

    // Phase 3: recurrent conditional VAE on the residuals.
    let e = cfg.epochs;
    if done < 2 * e {
        let mut opt = nn::Adam::default()
            .build(&nets.vs, cfg.lr)
            .map_err(|e| PwmError::Internal(e.to_string()))?;
        let fb = cfg.model.free_bits;
        let first = done - e;
        for epoch in first..e {
            let warm = (cfg.warmup * e as f64).max(1.0);
            let beta = cfg.model.beta * ((epoch as f64 + 1.0) / warm).min(1.0);
            let mut shared = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xa11ce ^ (epoch as u64 + 1));
            let mut own = vec![ChaCha8Rng::seed_from_u64(
                cfg.seed ^ 0xa11cf ^ (epoch as u64 + 1),
            )];
            let batches = epoch_batches(&buckets, b, &mut shared, &mut own);
            let nb = batches.len().max(1);
            let (mut tot, mut tot_kl) = (0.0, 0.0);
            for per_member in &batches {
                if stop() {
                    return Err(PwmError::Cancelled);
                }
                let ix = &per_member[0];
                let tb = ix.iter().map(|&i| spans[i].len).max().unwrap_or(1);
                let x = gather(&flat_x, &spans, ix, tb, tmax).unsqueeze(0);
                let rr = gather(&flat_r, &spans, ix, tb, tmax).unsqueeze(0);
                let ev = gather(&flat_v, &spans, ix, tb, tmax).unsqueeze(0);
                let mk = loss_mask(&spans, ix, tb).unsqueeze(0);
                let q = nets
                    .vae
                    .enc_head
                    .forward_seq(&nets.vae.enc.seq(&Tensor::cat(&[&x, &rr], -1)));
                let qc = q.chunk(2, -1);
                let (mu_q, lv_q) = (&qc[0], qc[1].clamp(LOGVAR_MIN, LOGVAR_MAX));
                let z = mu_q + (&lv_q * 0.5).exp() * mu_q.randn_like();
                let hd = nets.vae.dec.seq(&x);
                let (mu, lv) = vae_head_seq(&nets, &hd, &z);
                let var = lv.exp() + ev;
                let nll =
                    (((rr - mu).square() / &var) + var.log() + (2.0 * std::f64::consts::PI).ln())
                        .sum_dim_intlist(-1, true, Kind::Float)
                        * 0.5;
                let nll = masked_mean(&nll, &mk);
                let kl = (mu_q.square() + lv_q.exp() - 1.0 - &lv_q) * 0.5;
                let kl_d = (&kl * &mk).sum_dim_intlist([0i64, 1, 2].as_slice(), false, Kind::Float)
                    / mk.sum(Kind::Float).clamp_min(1.0);
                let kl_fb = kl_d.clamp_min(fb).sum(Kind::Float);
                let loss = &nll + &kl_fb * beta;
                opt.backward_step_clip_norm(&loss, 1.0);
                tot += loss.double_value(&[]);
                tot_kl += kl_d.sum(Kind::Float).double_value(&[]);
            }
            let loss = tot / nb as f64;
            summary.vae_loss.push(loss);
            summary.vae_kl.push(tot_kl / nb as f64);
            done = e + epoch + 1;
            save_ckpt(&nets, done, &summary)?;
            progress(&TrainProgress {
                phase: "vae",
                epoch: epoch + 1,
                epochs: e,
                done,
                total,
                loss,
            });
        }
    }

    // Phase 4: Gaussian (Markovian) baseline.
    if done < 3 * e {
        let mut opt = nn::Adam::default()
            .build(&nets.vs, cfg.lr)
            .map_err(|e| PwmError::Internal(e.to_string()))?;
        let first = done - 2 * e;
        // The Gaussian NLL can diverge late (a variance collapsing on a few large
        // transitions): keep the weights of the epoch with the lowest mean loss.
        let base_params = |nets: &Nets| -> Vec<Tensor> {
            let b = &nets.base;
            [&b.l1.w, &b.l1.b, &b.l2.w, &b.l2.b, &b.l3.w, &b.l3.b]
                .iter()
                .map(|t| t.shallow_clone())
                .collect()
        };
        let mut best: Option<(f64, Vec<Tensor>)> = None;
        // The baseline is Markovian: mini-batches of single transitions.
        let valid: Vec<i64> = spans_rows(&lengths, tmax);
        let bb = cfg.baseline_batch.max(1);
        let nbb = valid.len().div_ceil(bb).max(1);
        for epoch in first..e {
            let mut r = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xba5e ^ (epoch as u64 + 1));
            let mut p = valid.clone();
            p.shuffle(&mut r);
            let mut tot = 0.0;
            for chunk in p.chunks(bb) {
                if stop() {
                    return Err(PwmError::Cancelled);
                }
                let idx = Tensor::from_slice(chunk);
                let x = flat_x.index_select(0, &idx).unsqueeze(0);
                let y = flat_y.index_select(0, &idx).unsqueeze(0);
                let (mu, lv) = nets.baseline(&x);
                let nll =
                    (((y - mu).square() / lv.exp()) + &lv + (2.0 * std::f64::consts::PI).ln())
                        .sum_dim_intlist(-1, false, Kind::Float)
                        * 0.5;
                let loss = nll.mean(Kind::Float);
                opt.backward_step_clip_norm(&loss, 1.0);
                tot += loss.double_value(&[]);
            }
            let nb = nbb;
            let loss = tot / nb as f64;
            summary.baseline_loss.push(loss);
            if loss.is_finite() && best.as_ref().is_none_or(|(l, _)| loss < *l) {
                let copies = tch::no_grad(|| {
                    base_params(&nets)
                        .iter()
                        .map(|t| t.detach().copy())
                        .collect()
                });
                best = Some((loss, copies));
            }
            let last = epoch + 1 == e;
            if last
                && let Some((bl, w)) = &best
                && *bl < loss
            {
                tch::no_grad(|| {
                    for (mut dst, src) in base_params(&nets).into_iter().zip(w) {
                        dst.copy_(src);
                    }
                });
                summary.baseline_best_epoch = summary
                    .baseline_loss
                    .iter()
                    .position(|l| l == bl)
                    .map(|i| i + 1);
            }
            done = 2 * e + epoch + 1;
            save_ckpt(&nets, done, &summary)?;
            progress(&TrainProgress {
                phase: "baseline",
                epoch: epoch + 1,
                epochs: e,
                done,
                total,
                loss,
            });
        }
    }
    summary.wall_s += started.elapsed().as_secs_f64();
    let created_unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let meta = ModelMeta {
        format_version: super::model::FORMAT_VERSION,
        version: format!(
            "{}-{}-{created_unix}",
            spec.app,
            if stochastic {
                "stochastic"
            } else {
                "deterministic"
            }
        ),
        spec: spec.clone(),
        stochastic,
        config: cfg.model.clone(),
        norm,
        training: summary,
        created_unix,
        calibration: Vec::new(),
    };
    Ok(WorldModel { meta, nets })
}

/// VAE decoder head over sequences: `h` `[1, B, T, Hv]`, `z` `[1, B, T, Z]`.
fn vae_head_seq(nets: &Nets, h: &Tensor, z: &Tensor) -> (Tensor, Tensor) {
    let s = h.size();
    let zs = z.size();
    let (mu, lv) = nets.vae_head(
        &h.reshape([1, s[1] * s[2], s[3]]),
        &z.reshape([1, zs[1] * zs[2], zs[3]]),
    );
    (mu.view([1, s[1], s[2], -1]), lv.view([1, s[1], s[2], -1]))
}

/// Default directory of training checkpoints and cached data for an app/variant.
pub fn checkpoint_dir(data_dir: &Path, app: &str, stochastic: bool) -> PathBuf {
    data_dir.join("pwm").join(app).join(if stochastic {
        "stochastic"
    } else {
        "deterministic"
    })
}

/// A training window: rows `start .. start + len` of trajectory `traj`; its first
/// `skip` rows only warm up the recurrent state (no loss).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Span {
    pub traj: i64,
    pub start: i64,
    pub len: i64,
    pub skip: i64,
}

/// Cuts trajectories of `lengths` into windows of `window` steps whose losses
/// tile each trajectory exactly once: the first window starts at step 0 (no
/// burn-in, like a forecast from `s_0`); each later one starts `burn_in` steps
/// before its first scored step; the last one is moved back so that it is a full
/// window (its extra leading steps are burn-in). Trajectories no longer than a
/// window, and `window == 0`, give one window each.
pub(crate) fn make_spans(lengths: &[i64], window: usize, burn_in: usize) -> Vec<Span> {
    let w = window as i64;
    let bi = (burn_in as i64).min((w - 1).max(0));
    let mut out = Vec::new();
    for (j, &t) in lengths.iter().enumerate() {
        let j = j as i64;
        if t <= 0 {
            continue;
        }
        if w == 0 || t <= w {
            out.push(Span {
                traj: j,
                start: 0,
                len: t,
                skip: 0,
            });
            continue;
        }
        // First window: loss on [0, w).
        out.push(Span {
            traj: j,
            start: 0,
            len: w,
            skip: 0,
        });
        let mut scored = w;
        while scored < t {
            let start = (scored - bi).min(t - w);
            out.push(Span {
                traj: j,
                start,
                len: w,
                skip: scored - start,
            });
            scored = start + w;
        }
    }
    out
}

/// Groups window indices by length (rounded up to a multiple of 8), so that a
/// mini-batch pads little.
pub(crate) fn bucket_spans(spans: &[Span]) -> Vec<Vec<usize>> {
    let mut map: std::collections::BTreeMap<i64, Vec<usize>> = std::collections::BTreeMap::new();
    for (i, s) in spans.iter().enumerate() {
        map.entry((s.len + 7) / 8).or_default().push(i);
    }
    map.into_values().collect()
}

/// One epoch's mini-batches: `[batch][member] → window indices`. Every member
/// shuffles each bucket with its own stream (its own batch order and batch
/// composition); the sequence of buckets is shared, so that the members' batches
/// at one step have the same size and similar lengths.
fn epoch_batches(
    buckets: &[Vec<usize>],
    b: usize,
    shared: &mut ChaCha8Rng,
    own: &mut [ChaCha8Rng],
) -> Vec<Vec<Vec<usize>>> {
    let mut slots: Vec<(usize, usize)> = Vec::new();
    for (k, bk) in buckets.iter().enumerate() {
        for i in 0..bk.len().div_ceil(b) {
            slots.push((k, i));
        }
    }
    slots.shuffle(shared);
    let shuffled: Vec<Vec<Vec<usize>>> = own
        .iter_mut()
        .map(|r| {
            buckets
                .iter()
                .map(|bk| {
                    let mut v = bk.clone();
                    v.shuffle(r);
                    v
                })
                .collect()
        })
        .collect();
    slots
        .iter()
        .map(|&(k, i)| {
            shuffled
                .iter()
                .map(|mb| {
                    let v = &mb[k];
                    v[i * b..((i + 1) * b).min(v.len())].to_vec()
                })
                .collect()
        })
        .collect()
}

/// `[N, T, F]` → `[N·T + 1, F]` with a zero last row (the padding row of [`gather`]).
fn flat_rows(t: &Tensor) -> Tensor {
    let s = t.size();
    let f = s[2];
    Tensor::cat(
        &[
            t.reshape([s[0] * s[1], f]),
            Tensor::zeros([1, f], (Kind::Float, t.device())),
        ],
        0,
    )
}

/// Windows `idx` of a flattened `[N·T + 1, F]` tensor as `[B, tb, F]`, padded with zeros.
fn gather(flat: &Tensor, spans: &[Span], idx: &[usize], tb: i64, tmax: i64) -> Tensor {
    let pad = flat.size()[0] - 1;
    let mut rows = Vec::with_capacity(idx.len() * tb as usize);
    for &i in idx {
        let s = spans[i];
        for p in 0..tb {
            rows.push(if p < s.len {
                s.traj * tmax + s.start + p
            } else {
                pad
            });
        }
    }
    flat.index_select(0, &Tensor::from_slice(&rows))
        .view([idx.len() as i64, tb, -1])
}

/// Loss mask `[B, tb, 1]` of windows `idx`: 1 on scored steps, 0 on burn-in and padding.
fn loss_mask(spans: &[Span], idx: &[usize], tb: i64) -> Tensor {
    let mut m = Vec::with_capacity(idx.len() * tb as usize);
    for &i in idx {
        let s = spans[i];
        for p in 0..tb {
            m.push(if p >= s.skip && p < s.len { 1f32 } else { 0.0 });
        }
    }
    Tensor::from_slice(&m).view([idx.len() as i64, tb, 1])
}

/// Flat row indices (into [`flat_rows`]) of every real transition.
fn spans_rows(lengths: &[i64], tmax: i64) -> Vec<i64> {
    lengths
        .iter()
        .enumerate()
        .flat_map(|(j, &t)| (0..t).map(move |p| j as i64 * tmax + p))
        .collect()
}
