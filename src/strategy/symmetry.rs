//! Symmetry detection and the *relevant* feature score (report §4.4.2,
//! property 3, Figure 9).
//!
//! For every transformation an application offers
//! (`Application::symmetry_candidates`), plus a generic control that is never a
//! symmetry of a physical system (`time_reversed`: the same states played
//! backwards), the trajectories are split in two disjoint halves; windows of
//! the first half are kept as they are (class 0), windows of the second half are
//! taken from the *transformed* trajectories (class 1). A small discriminator
//! network (an MLP, two hidden layers, trained with Adam on the standardised
//! windows; early stopping on a validation split) tries to tell the classes
//! apart; its accuracy on held-out trajectories is reported with a 95% Wilson
//! interval. A candidate counts as a symmetry when that accuracy is at most
//! [`SymmetryConfig::max_accuracy`] (the discriminator cannot tell; "approximate"
//! symmetries, as in the report, pass too).
//!
//! **Relevance** of an abstract feature is its invariance under the detected
//! symmetries: the share of control steps at which the feature's level on the
//! transformed trajectory equals its level on the original, averaged over the
//! symmetries and a sample of trajectories (1 = fully invariant, the report's
//! "contains no information that is insignificant to the behaviour"). With no
//! detected symmetry the score is undefined (null).
//!
//! Simplifications, stated: the discriminator reads fixed-length windows
//! (`window` states at a stride — a few local windows per trajectory at random
//! start times plus one overview window of `window` states evenly spaced from
//! the first state to the last, so that how a trajectory ends, e.g. on the
//! ground, is seen — with tasks and actions; periodic dimensions as
//! sine and cosine; along the axes the application names in
//! `Application::symmetry_relative_dims` — the UAV's x and y — positions are
//! read relative to the trajectory's start, so that a translation along an
//! axis where the world has no structure is judged by the behaviour, not by
//! where the recorded episodes happened to start), not whole variable-length
//! trajectories through a recurrent
//! network as in the report's Ref. [9]; candidates are proposed by the
//! application (the report's "given candidate transformations"), not searched.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module, OptimizerConfig};
use tch::{Kind, Tensor};

use super::abstraction::levels_of;
use crate::contract::{AbstractFeature, Application, Spec, Trajectory};

/// The generic control candidate (time reversal), never a physical symmetry.
pub const CONTROL: &str = "time_reversed";

/// Options of symmetry detection.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SymmetryConfig {
    /// Run it at all (default true when the application offers candidates).
    pub enabled: bool,
    /// States per discriminator window.
    pub window: usize,
    /// Control steps between window states.
    pub stride: usize,
    /// Local windows drawn per trajectory (at random start times; one
    /// overview window over the whole trajectory is added to them).
    pub windows_per_trajectory: usize,
    /// Largest held-out discriminator accuracy of a symmetry.
    pub max_accuracy: f64,
    /// Training epochs (at most; early stopping on validation accuracy).
    pub epochs: usize,
    /// Trajectories whose feature levels are compared for relevance.
    pub relevance_trajectories: usize,
    /// At most this many trajectories (evenly spaced) take part in detection.
    pub max_trajectories: usize,
    /// Fewer trajectories than this: detection does not run (its held-out
    /// accuracy would be too noisy to decide anything), and `build` says so.
    pub min_trajectories: usize,
    /// Seed of the split, windows, amounts and network initialisation.
    pub seed: u64,
}

impl Default for SymmetryConfig {
    fn default() -> Self {
        SymmetryConfig {
            enabled: true,
            window: 8,
            stride: 4,
            windows_per_trajectory: 3,
            max_accuracy: 0.6,
            epochs: 80,
            relevance_trajectories: 200,
            max_trajectories: 2000,
            min_trajectories: 100,
            seed: 17,
        }
    }
}

/// One candidate's result.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct SymmetryResult {
    /// Candidate name.
    pub transform: String,
    /// What it does.
    pub description: String,
    /// Held-out accuracy of the discriminator.
    pub discriminator_accuracy: f64,
    /// 95% Wilson interval of that accuracy.
    pub accuracy_interval: [f64; 2],
    /// Held-out windows it was measured on.
    pub n_test: usize,
    /// Whether it counts as a symmetry (accuracy ≤ the configured maximum).
    pub symmetric: bool,
}

/// The 95% Wilson interval (the conditions trees' one), `[0, 1]` with no data.
fn wilson(p: f64, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let (lo, hi) = crate::conditions::wilson(p, n);
    [lo, hi]
}

/// Which states of a trajectory a discriminator window reads.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Window {
    /// `window` states `stride` control steps apart from this one.
    Local(usize),
    /// `window` states evenly spaced from the first to the last: the whole
    /// flight or push at a glance, its end (landing, ground contact, the ball
    /// at rest) included.
    Overview,
}

impl Window {
    /// The state index of the window's `j`-th state (`last` = the last index).
    fn index(self, j: usize, cfg: &SymmetryConfig, last: usize) -> usize {
        match self {
            Window::Local(start) => (start + j * cfg.stride).min(last),
            Window::Overview => {
                let w = cfg.window.max(2) - 1;
                (j * last).div_ceil(w).min(last)
            }
        }
    }
}

/// A window's input vector: `window` states (periodic dimensions as sin, cos),
/// their tasks and actions (the last action repeated past the end).
fn window_vector(
    spec: &Spec,
    t: &Trajectory,
    window: &Window,
    cfg: &SymmetryConfig,
    relative: &[(usize, Vec<usize>)],
) -> Vec<f32> {
    let mut v = Vec::new();
    let last = t.states.len().saturating_sub(1);
    // the trajectory's own origin along the application's free axes
    let origin = |d: usize| -> Option<f32> { t.states.first().and_then(|s| s.get(d)).copied() };
    let state_origin: Vec<Option<f32>> = (0..spec.state.len())
        .map(|d| relative.iter().find(|r| r.0 == d).and_then(|r| origin(r.0)))
        .collect();
    let task_origin = |k: usize| -> Option<f32> {
        relative
            .iter()
            .find(|r| r.1.contains(&k))
            .and_then(|r| origin(r.0))
    };
    for j in 0..cfg.window {
        let i = window.index(j, cfg, last);
        if let Some(s) = t.states.get(i) {
            for (k, (d, x)) in spec.state.iter().zip(s).enumerate() {
                if d.is_periodic() {
                    v.push(x.sin());
                    v.push(x.cos());
                } else {
                    v.push(*x - state_origin.get(k).copied().flatten().unwrap_or(0.0));
                }
            }
        }
        if let Some(task) = t.tasks.get(i) {
            for (k, x) in task.iter().enumerate() {
                v.push(*x - task_origin(k).unwrap_or(0.0));
            }
        }
        let a = t.actions.get(i.min(t.actions.len().saturating_sub(1)));
        if let Some(a) = a {
            v.extend_from_slice(a);
        }
    }
    v
}

fn reversed(t: &Trajectory) -> Trajectory {
    let mut o = t.clone();
    o.states.reverse();
    o.tasks.reverse();
    o.actions.reverse();
    o
}

/// Splits trajectory indices into (train, validation, test) by 60/20/20.
fn split3(idx: &[usize]) -> [Vec<usize>; 3] {
    let n = idx.len();
    let a = n * 3 / 5;
    let b = n * 4 / 5;
    [idx[..a].to_vec(), idx[a..b].to_vec(), idx[b..].to_vec()]
}

/// Held-out accuracy of a discriminator between `x0` (label 0) and `x1`
/// (label 1); each is `[train, validation, test]` lists of equal-length rows.
fn discriminate(
    x0: &[Vec<Vec<f32>>; 3],
    x1: &[Vec<Vec<f32>>; 3],
    cfg: &SymmetryConfig,
) -> (f64, usize) {
    let dim = x0[0].first().or(x1[0].first()).map_or(0, Vec::len);
    if dim == 0 || x0.iter().chain(x1).any(|p| p.is_empty()) {
        return (0.5, 0);
    }
    // standardise on the training windows of both classes
    let train: Vec<&Vec<f32>> = x0[0].iter().chain(&x1[0]).collect();
    let mut mean = vec![0f64; dim];
    let mut sq = vec![0f64; dim];
    for r in &train {
        for (k, v) in r.iter().enumerate() {
            mean[k] += f64::from(*v);
            sq[k] += f64::from(*v) * f64::from(*v);
        }
    }
    let n = train.len() as f64;
    let std: Vec<f64> = (0..dim)
        .map(|k| {
            let m = mean[k] / n;
            ((sq[k] / n - m * m).max(0.0)).sqrt().max(1e-6)
        })
        .collect();
    let mean: Vec<f64> = mean.iter().map(|m| m / n).collect();
    let tensor = |rows0: &[Vec<f32>], rows1: &[Vec<f32>]| {
        let mut flat = Vec::with_capacity((rows0.len() + rows1.len()) * dim);
        for r in rows0.iter().chain(rows1) {
            for (k, v) in r.iter().enumerate() {
                flat.push(((f64::from(*v) - mean[k]) / std[k]) as f32);
            }
        }
        let y: Vec<f32> = std::iter::repeat_n(0.0, rows0.len())
            .chain(std::iter::repeat_n(1.0, rows1.len()))
            .collect();
        (
            Tensor::from_slice(&flat).view([(rows0.len() + rows1.len()) as i64, dim as i64]),
            Tensor::from_slice(&y),
        )
    };
    let (xt, yt) = tensor(&x0[0], &x1[0]);
    let (xv, yv) = tensor(&x0[1], &x1[1]);
    let (xs, ys) = tensor(&x0[2], &x1[2]);
    tch::manual_seed(cfg.seed as i64);
    let vs = nn::VarStore::new(tch::Device::Cpu);
    let root = vs.root();
    let h = 64;
    let net = nn::seq()
        .add(nn::linear(&root / "l1", dim as i64, h, Default::default()))
        .add_fn(|x| x.relu())
        .add(nn::linear(&root / "l2", h, h, Default::default()))
        .add_fn(|x| x.relu())
        .add(nn::linear(&root / "l3", h, 1, Default::default()));
    let Ok(mut opt) = nn::Adam::default().wd(1e-4).build(&vs, 1e-3) else {
        return (0.5, 0);
    };
    let accuracy = |x: &Tensor, y: &Tensor| -> f64 {
        tch::no_grad(|| {
            let p = net.forward(x).squeeze_dim(1).ge(0.0).to_kind(Kind::Float);
            p.eq_tensor(y)
                .to_kind(Kind::Float)
                .mean(Kind::Float)
                .double_value(&[])
        })
    };
    let rows = xt.size()[0];
    let batch = 256.min(rows);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5eed);
    let mut best = (f64::NEG_INFINITY, 0.5);
    let mut since_best = 0;
    for _ in 0..cfg.epochs {
        let mut order: Vec<i64> = (0..rows).collect();
        order.shuffle(&mut rng);
        for chunk in order.chunks(batch as usize) {
            let ix = Tensor::from_slice(chunk);
            let logits = net.forward(&xt.index_select(0, &ix)).squeeze_dim(1);
            let loss = logits.binary_cross_entropy_with_logits::<Tensor>(
                &yt.index_select(0, &ix),
                None,
                None,
                tch::Reduction::Mean,
            );
            opt.backward_step(&loss);
        }
        let va = accuracy(&xv, &yv);
        if va > best.0 {
            best = (va, accuracy(&xs, &ys));
            since_best = 0;
        } else {
            since_best += 1;
            if since_best >= 10 {
                break;
            }
        }
    }
    (best.1, xs.size()[0] as usize)
}

/// Tests every candidate (and the control) on `trajectories`.
pub fn detect(
    app: &dyn Application,
    trajectories: &[Trajectory],
    cfg: &SymmetryConfig,
) -> Vec<SymmetryResult> {
    let spec = app.spec();
    let relative = app.symmetry_relative_dims();
    let step = trajectories
        .len()
        .div_ceil(cfg.max_trajectories.max(2))
        .max(1);
    let sampled: Vec<Trajectory> = trajectories.iter().step_by(step).cloned().collect();
    let trajectories = &sampled[..];
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut idx: Vec<usize> = (0..trajectories.len()).collect();
    idx.shuffle(&mut rng);
    let (orig, other) = idx.split_at(idx.len() / 2);
    let [o_tr, o_va, o_te] = split3(orig);
    let [t_tr, t_va, t_te] = split3(other);
    // windows, fixed per trajectory so every candidate sees the same ones: local
    // windows at random start times and one overview of the whole trajectory
    let starts: Vec<Vec<Window>> = trajectories
        .iter()
        .map(|t| {
            let span = (cfg.window.saturating_sub(1)) * cfg.stride;
            let hi = t.states.len().saturating_sub(span).max(1);
            let mut w: Vec<Window> = (0..cfg.windows_per_trajectory)
                .map(|_| Window::Local(rng.random_range(0..hi)))
                .collect();
            w.push(Window::Overview);
            w
        })
        .collect();
    let windows = |ids: &[usize], f: &dyn Fn(&Trajectory) -> Option<Trajectory>| {
        let mut out = Vec::new();
        for &i in ids {
            let Some(t) = f(&trajectories[i]) else {
                continue;
            };
            for s in &starts[i] {
                out.push(window_vector(spec, &t, s, cfg, &relative));
            }
        }
        out
    };
    let keep = |t: &Trajectory| Some(t.clone());
    let x0 = [
        windows(&o_tr, &keep),
        windows(&o_va, &keep),
        windows(&o_te, &keep),
    ];
    let mut candidates: Vec<(String, String)> = app
        .symmetry_candidates()
        .into_iter()
        .map(|c| (c.name, c.description))
        .collect();
    candidates.push((
        CONTROL.into(),
        "play the trajectory backwards (a control: never a symmetry of the dynamics)".into(),
    ));
    candidates
        .into_iter()
        .enumerate()
        .map(|(ci, (name, description))| {
            let amount_seed = cfg.seed.wrapping_add(1 + ci as u64);
            let transform = |t: &Trajectory| -> Option<Trajectory> {
                if name == CONTROL {
                    return Some(reversed(t));
                }
                // the amount of a continuous transformation varies per trajectory
                let mut r = ChaCha8Rng::seed_from_u64(
                    amount_seed ^ (t.states.len() as u64).wrapping_mul(0x9e37_79b9) ^ hash_f32(t),
                );
                app.transform_trajectory(t, &name, r.random::<f64>()).ok()
            };
            let x1 = [
                windows(&t_tr, &transform),
                windows(&t_va, &transform),
                windows(&t_te, &transform),
            ];
            let (acc, n_test) = discriminate(&x0, &x1, cfg);
            SymmetryResult {
                transform: name.clone(),
                description,
                discriminator_accuracy: acc,
                accuracy_interval: wilson(acc, n_test),
                n_test,
                symmetric: n_test > 0 && acc <= cfg.max_accuracy,
            }
        })
        .collect()
}

fn hash_f32(t: &Trajectory) -> u64 {
    t.states.first().map_or(0, |s| {
        s.iter()
            .fold(0u64, |h, v| h.rotate_left(7) ^ u64::from(v.to_bits()))
    })
}

/// Relevance of each feature: invariance of its levels under the detected
/// symmetries (see the module docs); `None` for every feature when no candidate
/// is a symmetry (or none of its transformed trajectories could be abstracted).
pub fn relevance(
    app: &dyn Application,
    features: &[AbstractFeature],
    trajectories: &[Trajectory],
    results: &[SymmetryResult],
    cfg: &SymmetryConfig,
) -> Vec<Option<f64>> {
    use rayon::prelude::*;
    let symmetries: Vec<&SymmetryResult> = results
        .iter()
        .filter(|r| r.symmetric && r.transform != CONTROL)
        .collect();
    if symmetries.is_empty() || features.is_empty() {
        return vec![None; features.len()];
    }
    let step = (trajectories.len() / cfg.relevance_trajectories.max(1)).max(1);
    let sample: Vec<&Trajectory> = trajectories
        .iter()
        .step_by(step)
        .take(cfg.relevance_trajectories)
        .collect();
    // per (feature): (equal steps, compared steps)
    let totals = sample
        .par_iter()
        .enumerate()
        .map(|(i, t)| {
            let mut acc = vec![(0usize, 0usize); features.len()];
            let Ok(base) = levels_of(app, features, t) else {
                return acc;
            };
            for (k, s) in symmetries.iter().enumerate() {
                let u = ((i * 7919 + k * 104_729) % 1000) as f64 / 1000.0;
                let Ok(tt) = app.transform_trajectory(t, &s.transform, u) else {
                    continue;
                };
                let Ok(other) = levels_of(app, features, &tt) else {
                    continue;
                };
                for (ra, rb) in base.iter().zip(&other) {
                    for (f, slot) in acc.iter_mut().enumerate() {
                        slot.1 += 1;
                        if ra.get(f) == rb.get(f) {
                            slot.0 += 1;
                        }
                    }
                }
            }
            acc
        })
        .reduce(
            || vec![(0, 0); features.len()],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(b) {
                    x.0 += y.0;
                    x.1 += y.1;
                }
                a
            },
        );
    totals
        .into_iter()
        .map(|(eq, n)| (n > 0).then(|| eq as f64 / n as f64))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::{EpisodeRequest, Expectations, run_episode};

    #[test]
    fn the_overview_window_spans_the_whole_trajectory_and_local_ones_their_stride() {
        let cfg = SymmetryConfig::default();
        let last = 97;
        let ix =
            |w: Window| -> Vec<usize> { (0..cfg.window).map(|j| w.index(j, &cfg, last)).collect() };
        let o = ix(Window::Overview);
        assert_eq!(o.first(), Some(&0));
        assert_eq!(o.last(), Some(&last));
        assert!(o.windows(2).all(|p| p[0] < p[1]), "{o:?}");
        let l = ix(Window::Local(10));
        assert_eq!(l[0], 10);
        assert!(l.windows(2).all(|p| p[1] - p[0] == cfg.stride), "{l:?}");
        // near the end, local windows stop at the last state
        assert_eq!(ix(Window::Local(95)).last(), Some(&last));
    }

    #[test]
    fn the_uav_discriminator_reads_horizontal_position_from_the_start_and_altitude_as_it_is() {
        let app = crate::app::uav::UavApp::new();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let scenario = app
            .sample_scenario(&mut rng, &Default::default(), false)
            .unwrap();
        let t = run_episode(
            &app,
            &EpisodeRequest {
                scenario,
                policy: "random".into(),
                expectations: Expectations::default(),
            },
        )
        .unwrap();
        let cfg = SymmetryConfig::default();
        let rel = app.symmetry_relative_dims();
        assert!(!rel.is_empty());
        let w = |t: &Trajectory, rel: &[(usize, Vec<usize>)]| {
            window_vector(app.spec(), t, &Window::Local(3), &cfg, rel)
        };
        let close = |a: &[f32], b: &[f32]| {
            a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-3)
        };
        let xy = app.transform_trajectory(&t, "translate_xy", 0.3).unwrap();
        let z = app.transform_trajectory(&t, "translate_z", 0.8).unwrap();
        // a horizontal move of the whole flight and its goals is invisible …
        assert!(close(&w(&t, &rel), &w(&xy, &rel)));
        // … which it is not with absolute positions (the old discriminator input)
        assert!(!close(&w(&t, &[]), &w(&xy, &[])));
        // the altitude is read as it is: a vertical move shows
        assert!(!close(&w(&t, &rel), &w(&z, &rel)));
    }
}
