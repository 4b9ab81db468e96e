//! The neural estimator of the *deliberate* score (report §4.4.1, property 4):
//! `I(x; s0) = H(x) − H(x | s0)` in nats, `x` a feature's abstract sequence
//! (its collapsed level sequence truncated to [`super::scores::SEQ_RUNS`] runs,
//! the token of [`super::scores::token`]) and `s0` the standardised initial
//! state.
//!
//! Both entropies come from the same small **autoregressive classifier** in
//! tch, `p(x_t | s0, x_<t)`: an MLP (one hidden layer of [`HIDDEN`] tanh
//! units) whose input is `s0` (zeros for the unconditional model), the
//! previous symbol (one-hot, with a start symbol) and the position (one-hot),
//! and whose softmax ranges over the feature's levels plus an end symbol (a
//! sequence shorter than the truncation ends with it). `−log p(x)` is the sum
//! over positions. Estimates are **held out** (two-fold cross-fitting: each
//! half is scored by models trained on the other half, with early stopping on
//! a tenth of the training half), so neither entropy is a training loss;
//! `H(x)` is the unconditional model's held-out cross-entropy, `H(x | s0)` the
//! conditional one's, and `I` their difference clipped at 0.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use tch::nn::{self, Module, OptimizerConfig};
use tch::{Kind, Tensor};

use super::scores::SEQ_RUNS;

/// Hidden units of the classifier.
pub const HIDDEN: i64 = 32;
/// Largest number of full-batch Adam epochs per model.
pub const EPOCHS: usize = 300;
/// Epochs without a better validation loss before training stops.
pub const PATIENCE: usize = 20;

/// One autoregressive step: the trajectory, its position and the target.
struct Steps {
    /// Trajectory of each step.
    traj: Vec<usize>,
    /// Input rows without s0: previous symbol one-hot, position one-hot.
    ctx: Vec<f32>,
    /// Target symbol (a level, or `vocab − 1` = end).
    target: Vec<i64>,
}

fn steps(tokens: &[Vec<u8>], idx: &[usize], vocab: usize) -> Steps {
    let width = (vocab + 1) + (SEQ_RUNS + 1);
    let mut s = Steps {
        traj: Vec::new(),
        ctx: Vec::new(),
        target: Vec::new(),
    };
    for &i in idx {
        let tok = &tokens[i];
        let n = tok.len().min(SEQ_RUNS);
        let last = if n < SEQ_RUNS { n + 1 } else { n };
        for t in 0..last {
            let mut row = vec![0f32; width];
            // previous symbol: start = vocab, else the level
            let prev = if t == 0 { vocab } else { tok[t - 1] as usize };
            row[prev] = 1.0;
            row[vocab + 1 + t] = 1.0;
            s.ctx.extend_from_slice(&row);
            s.traj.push(i);
            s.target.push(if t < n {
                tok[t] as i64
            } else {
                vocab as i64 - 1
            });
        }
    }
    s
}

/// Inputs of `steps` with (`with_s0`) or without (zeros) the initial state.
fn inputs(st: &Steps, s0: &[Vec<f64>], d: usize, with_s0: bool, vocab: usize) -> Tensor {
    let width = (vocab + 1) + (SEQ_RUNS + 1);
    let rows = st.target.len();
    let mut flat = Vec::with_capacity(rows * (d + width));
    for (k, &i) in st.traj.iter().enumerate() {
        for j in 0..d {
            flat.push(if with_s0 {
                s0[i].get(j).copied().unwrap_or(0.0) as f32
            } else {
                0.0
            });
        }
        flat.extend_from_slice(&st.ctx[k * width..(k + 1) * width]);
    }
    Tensor::from_slice(&flat).view([rows as i64, (d + width) as i64])
}

/// Trains on `train`, stops early on `val`, returns the summed `−log p` of
/// every step of `test` per trajectory (indexed like `test_traj`).
#[allow(clippy::too_many_arguments)]
fn fit_and_score(
    tokens: &[Vec<u8>],
    s0: &[Vec<f64>],
    d: usize,
    vocab: usize,
    with_s0: bool,
    train: &[usize],
    val: &[usize],
    test: &[usize],
    seed: u64,
) -> Vec<(usize, f64)> {
    let (tr, va, te) = (
        steps(tokens, train, vocab),
        steps(tokens, val, vocab),
        steps(tokens, test, vocab),
    );
    let (xt, xv, xs) = (
        inputs(&tr, s0, d, with_s0, vocab),
        inputs(&va, s0, d, with_s0, vocab),
        inputs(&te, s0, d, with_s0, vocab),
    );
    let (yt, yv) = (
        Tensor::from_slice(&tr.target),
        Tensor::from_slice(&va.target),
    );
    tch::manual_seed(seed as i64);
    let vs = nn::VarStore::new(tch::Device::Cpu);
    let root = vs.root();
    let width = (d + vocab + 1 + SEQ_RUNS + 1) as i64;
    let net = nn::seq()
        .add(nn::linear(&root / "l1", width, HIDDEN, Default::default()))
        .add_fn(|x| x.tanh())
        .add(nn::linear(
            &root / "l2",
            HIDDEN,
            vocab as i64,
            Default::default(),
        ));
    let Ok(mut opt) = nn::Adam::default().wd(1e-4).build(&vs, 1e-2) else {
        return Vec::new();
    };
    let mut best = f64::INFINITY;
    let mut best_vars: Option<Vec<Tensor>> = None;
    let mut since = 0;
    for _ in 0..EPOCHS {
        let loss = net.forward(&xt).cross_entropy_for_logits(&yt);
        opt.backward_step(&loss);
        let v = tch::no_grad(|| {
            net.forward(&xv)
                .cross_entropy_for_logits(&yv)
                .double_value(&[])
        });
        if v < best - 1e-6 {
            best = v;
            since = 0;
            best_vars = Some(
                vs.trainable_variables()
                    .iter()
                    .map(|t| t.detach().copy())
                    .collect(),
            );
        } else {
            since += 1;
            if since >= PATIENCE {
                break;
            }
        }
    }
    if let Some(saved) = best_vars {
        tch::no_grad(|| {
            for (mut var, s) in vs.trainable_variables().into_iter().zip(saved) {
                var.copy_(&s);
            }
        });
    }
    let nll: Vec<f64> = tch::no_grad(|| {
        let logp = net.forward(&xs).log_softmax(-1, Kind::Float);
        let y = Tensor::from_slice(&te.target).unsqueeze(1);
        let picked = logp.gather(1, &y, false).squeeze_dim(1).neg();
        Vec::<f64>::try_from(picked.to_kind(Kind::Double)).unwrap_or_default()
    });
    let mut per: Vec<(usize, f64)> = Vec::new();
    for (k, &i) in te.traj.iter().enumerate() {
        match per.last_mut() {
            Some((j, v)) if *j == i => *v += nll.get(k).copied().unwrap_or(0.0),
            _ => per.push((i, nll.get(k).copied().unwrap_or(0.0))),
        }
    }
    per
}

/// `(I, H(x), H(x | s0))` in nats for one feature's tokens (see the module
/// docs); zeros when there are fewer than 10 trajectories or one token only.
pub fn neural_deliberate(tokens: &[Vec<u8>], s0: &[Vec<f64>], seed: u64) -> (f64, f64, f64) {
    let n = tokens.len();
    if n < 10 || tokens.iter().all(|t| t == &tokens[0]) {
        return (0.0, 0.0, 0.0);
    }
    let vocab = tokens
        .iter()
        .flat_map(|t| t.iter())
        .map(|&v| v as usize + 1)
        .max()
        .unwrap_or(1)
        + 1;
    let d = s0.iter().map(Vec::len).min().unwrap_or(0);
    let mut idx: Vec<usize> = (0..n).collect();
    idx.shuffle(&mut ChaCha8Rng::seed_from_u64(seed ^ 0x4d49));
    let half = n / 2;
    let folds = [
        (idx[..half].to_vec(), idx[half..].to_vec()),
        (idx[half..].to_vec(), idx[..half].to_vec()),
    ];
    let (mut h, mut hc) = (0.0, 0.0);
    for (f, (train_all, test)) in folds.iter().enumerate() {
        let nv = (train_all.len() / 10).max(1);
        let (val, train) = train_all.split_at(nv);
        let s = seed.wrapping_add(f as u64 * 7919);
        let run = |with_s0: bool| -> f64 {
            fit_and_score(tokens, s0, d, vocab, with_s0, train, val, test, s)
                .iter()
                .map(|p| p.1)
                .sum()
        };
        h += run(false);
        hc += if d > 0 { run(true) } else { run(false) };
    }
    let (h, hc) = (h / n as f64, hc / n as f64);
    ((h - hc).max(0.0), h, hc)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn the_neural_estimate_sees_a_decided_token_and_not_a_random_one() {
        tch::set_num_threads(1);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let n = 600;
        let s0: Vec<Vec<f64>> = (0..n)
            .map(|_| {
                vec![
                    rng.random::<f64>() * 2.0 - 1.0,
                    rng.random::<f64>() * 2.0 - 1.0,
                ]
            })
            .collect();
        // decided by s0: two equally likely sequences, H = ln 2
        let decided: Vec<Vec<u8>> = s0
            .iter()
            .map(|s| if s[0] > 0.0 { vec![0, 1] } else { vec![1] })
            .collect();
        let random: Vec<Vec<u8>> = (0..n)
            .map(|_| {
                if rng.random::<bool>() {
                    vec![0, 1]
                } else {
                    vec![1]
                }
            })
            .collect();
        let (i_dec, h, hc) = neural_deliberate(&decided, &s0, 1);
        let (i_rand, h_rand, _) = neural_deliberate(&random, &s0, 1);
        assert!((h - std::f64::consts::LN_2).abs() < 0.05, "H = {h}");
        assert!(hc < 0.25, "H(x|s0) = {hc}");
        assert!(i_dec > 0.45, "I = {i_dec}");
        assert!((h_rand - std::f64::consts::LN_2).abs() < 0.05, "{h_rand}");
        assert!(i_rand < 0.05, "I = {i_rand}");
        // a constant token carries no information
        assert_eq!(
            neural_deliberate(&vec![vec![1u8]; n], &s0, 1),
            (0.0, 0.0, 0.0)
        );
    }
}
