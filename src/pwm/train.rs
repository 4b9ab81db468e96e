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
//! 4. **Gaussian baseline**: Markovian MLP → mean and log-variance of Δ, Gaussian NLL.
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
use crate::traj::Trajectory;

/// Training settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Architecture.
    pub model: ModelConfig,
    /// Epochs of each phase (ensemble, VAE, baseline).
    pub epochs: usize,
    /// Mini-batch size (trajectories).
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Fraction of the VAE epochs over which β warms up from 0.
    pub warmup: f64,
    /// Seed of initialisation and batch order.
    pub seed: u64,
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
    let mut reqs = Vec::with_capacity(episodes);
    for i in 0..episodes {
        let scenario = app
            .sample_scenario(&mut rng, &range, stochastic)
            .map_err(|e| PwmError::App(e.to_string()))?;
        reqs.push(EpisodeRequest {
            scenario,
            policy: if i < n_agent { agent_policy } else { "random" }.into(),
            expectations: Expectations::default(),
        });
    }
    run_episodes_parallel(app, &reqs)
        .into_iter()
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| PwmError::App(e.to_string()))
}

/// The training data of a run, cached as JSON lines in `dir` (the checkpoint
/// directory) under a name made of the generation settings, so that a resumed run
/// trains on exactly the same trajectories; generated with [`generate_data`] when
/// absent. Returns the trajectories and whether they were freshly simulated.
pub fn load_or_generate_data(
    app: &dyn Application,
    dir: &Path,
    episodes: usize,
    agent_fraction: f64,
    agent_policy: &str,
    stochastic: bool,
    seed: u64,
) -> Result<(Vec<Trajectory>, bool), PwmError> {
    use std::io::Write;
    let file = dir.join(format!(
        "trajectories-{episodes}-{seed}-{agent_policy}-{agent_fraction}.jsonl"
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
    let data = generate_data(
        app,
        episodes,
        agent_fraction,
        agent_policy,
        stochastic,
        seed,
    )?;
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
    let nb = n.div_ceil(b);
    let m = cfg.model.members as usize;
    let batch_len = |idx: &[i64]| idx.iter().map(|&i| lengths[i as usize]).max().unwrap_or(1);

    // Phase 1: ensemble.
    if done < cfg.epochs {
        let mut opt = nn::Adam::default()
            .build(&nets.vs, cfg.lr)
            .map_err(|e| PwmError::Internal(e.to_string()))?;
        let first = done;
        for epoch in first..cfg.epochs {
            let perms: Vec<Vec<i64>> = (0..m)
                .map(|k| {
                    let mut r = ChaCha8Rng::seed_from_u64(
                        cfg.seed ^ ((k as u64 + 1) << 32) ^ (epoch as u64 + 1),
                    );
                    let mut p: Vec<i64> = (0..n as i64).collect();
                    p.shuffle(&mut r);
                    p
                })
                .collect();
            let mut tot = 0.0;
            for bi in 0..nb {
                if stop() {
                    return Err(PwmError::Cancelled);
                }
                let lo = bi * b;
                let hi = ((bi + 1) * b).min(n);
                let idx: Vec<Vec<i64>> = perms.iter().map(|p| p[lo..hi].to_vec()).collect();
                let tb = idx.iter().map(|i| batch_len(i)).max().unwrap_or(1);
                let x = Dataset::member_rows(&ds.x, &idx).narrow(2, 0, tb);
                let y = Dataset::member_rows(&ds.y, &idx).narrow(2, 0, tb);
                let mk = Dataset::member_rows(&ds.mask, &idx).narrow(2, 0, tb);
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

    // Phase 2: residuals and epistemic spread on the training data.
    let (resid, evar) = tch::no_grad(|| {
        let mut rs = Vec::new();
        let mut vs = Vec::new();
        for bi in 0..nb {
            let lo = (bi * b) as i64;
            let hi = (((bi + 1) * b).min(n)) as i64;
            let x =
                ds.x.narrow(0, lo, hi - lo)
                    .unsqueeze(0)
                    .expand([m as i64, -1, -1, -1], false);
            let pred = nets
                .ens
                .head
                .forward_seq(&nets.ens.gru.seq(&x.contiguous()));
            let mean = pred.mean_dim(0, false, Kind::Float);
            let var = pred.var_dim(0, false, false);
            rs.push(ds.y.narrow(0, lo, hi - lo) - mean);
            vs.push(var);
        }
        (Tensor::cat(&rs, 0), Tensor::cat(&vs, 0))
    });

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
            let mut r = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xa11ce ^ (epoch as u64 + 1));
            let mut p: Vec<i64> = (0..n as i64).collect();
            p.shuffle(&mut r);
            let (mut tot, mut tot_kl) = (0.0, 0.0);
            for bi in 0..nb {
                if stop() {
                    return Err(PwmError::Cancelled);
                }
                let idx = &p[bi * b..((bi + 1) * b).min(n)];
                let tb = batch_len(idx);
                let x = Dataset::rows(&ds.x, idx).narrow(2, 0, tb);
                let rr = Dataset::rows(&resid, idx).narrow(2, 0, tb);
                let ev = Dataset::rows(&evar, idx).narrow(2, 0, tb);
                let mk = Dataset::rows(&ds.mask, idx).narrow(2, 0, tb);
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
        for epoch in first..e {
            let mut r = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xba5e ^ (epoch as u64 + 1));
            let mut p: Vec<i64> = (0..n as i64).collect();
            p.shuffle(&mut r);
            let mut tot = 0.0;
            for bi in 0..nb {
                if stop() {
                    return Err(PwmError::Cancelled);
                }
                let idx = &p[bi * b..((bi + 1) * b).min(n)];
                let tb = batch_len(idx);
                let x = Dataset::rows(&ds.x, idx).narrow(2, 0, tb);
                let y = Dataset::rows(&ds.y, idx).narrow(2, 0, tb);
                let mk = Dataset::rows(&ds.mask, idx).narrow(2, 0, tb);
                let sz = x.size();
                let (mu, lv) = nets.baseline(&x.reshape([1, sz[1] * sz[2], sz[3]]));
                let mu = mu.view([1, sz[1], sz[2], -1]);
                let lv = lv.view([1, sz[1], sz[2], -1]);
                let nll =
                    (((y - mu).square() / lv.exp()) + &lv + (2.0 * std::f64::consts::PI).ln())
                        .sum_dim_intlist(-1, true, Kind::Float)
                        * 0.5;
                let loss = masked_mean(&nll, &mk);
                opt.backward_step_clip_norm(&loss, 1.0);
                tot += loss.double_value(&[]);
            }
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
