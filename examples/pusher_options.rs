//! Experiments with the Pusher agent's commitment rule (see `src/app/pusher/options.rs`).
//!
//! ```text
//! cargo run --release --example pusher_options -- expert EPISODES SEED RULE...
//! cargo run --release --example pusher_options -- agent  POLICY.json EPISODES SEED [RULE...]
//! cargo run --release --example pusher_options -- train  OUT.json ITER EPISODES EPOCHS RULE [HIDDEN]
//! ```
//! RULE: `hold=8,release=1,touch=0,impact=0` (omitted keys: the defaults of
//! `Commitment`). `expert`: the MPC expert picking at the rule's decision points
//! (an upper bound for the distilled agent); `agent`: a weights file with its own
//! rule or the ones given; `train`: `train::train_with` with that rule. One JSON
//! line per rule; all cores.

use alpaca::app::TrainOptions;
use alpaca::app::pusher::options::Commitment;
use alpaca::app::pusher::train::{self, Picker, TrainConfig};
use alpaca::app::pusher::{MlpWeights, agent::N_PRIMITIVES};
use rayon::prelude::*;

fn rule(s: &str) -> anyhow::Result<Commitment> {
    let mut c = Commitment::default();
    for kv in s.split(',').filter(|x| !x.is_empty()) {
        let (k, v) = kv
            .split_once('=')
            .ok_or_else(|| anyhow::anyhow!("bad rule part {kv}"))?;
        match k {
            "hold" => c.hold = v.parse()?,
            "release" => c.end_on_release = v == "1",
            "touch" => c.end_on_touch = v == "1",
            "impact" => c.impact_speed = v.parse()?,
            _ => anyhow::bail!("unknown rule key {k}"),
        }
    }
    Ok(c)
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let t0 = std::time::Instant::now();
    match a.first().map(String::as_str) {
        Some("expert") => {
            let n: usize = a[1].parse()?;
            let seed: u64 = a[2].parse()?;
            let sc = train::sample_n(n, seed)?;
            for r in &a[3..] {
                let c = rule(r)?;
                let res: Vec<(bool, usize, usize)> = sc
                    .par_iter()
                    .map(|s| {
                        let (d, ok, steps) = train::rollout(s, Picker::Expert, &c, 1);
                        (ok, d.len(), steps)
                    })
                    .collect();
                let ok = res.iter().filter(|r| r.0).count();
                let dec: usize = res.iter().map(|r| r.1).sum();
                let steps: usize = res.iter().map(|r| r.2).sum();
                println!(
                    "{}",
                    serde_json::json!({"who": "expert", "rule": c, "episodes": n, "seed": seed,
                        "success": ok as f64 / n as f64, "decisions_per_episode": dec as f64 / n as f64,
                        "steps_per_episode": steps as f64 / n as f64, "s": t0.elapsed().as_secs()})
                );
            }
        }
        Some("agent") => {
            let mut w = MlpWeights::load(std::path::Path::new(&a[1]))?;
            let n: usize = a[2].parse()?;
            let seed: u64 = a[3].parse()?;
            let sc = train::sample_n(n, seed)?;
            let rules: Vec<Commitment> = if a.len() > 4 {
                a[4..].iter().map(|r| rule(r)).collect::<Result<_, _>>()?
            } else {
                vec![w.commitment]
            };
            let _ = N_PRIMITIVES;
            for c in rules {
                w.commitment = c;
                let s = train::score(&w, &sc);
                println!(
                    "{}",
                    serde_json::json!({"who": a[1], "rule": c, "episodes": n, "seed": seed,
                        "success": s, "s": t0.elapsed().as_secs()})
                );
            }
        }
        Some("train") => {
            let opts = TrainOptions {
                out: Some(a[1].clone().into()),
                seed: 0,
                iterations: a[2].parse()?,
                episodes: a[3].parse()?,
                epochs: a[4].parse()?,
                threads: 0,
                batch_policy_only: false,
            };
            let cfg = TrainConfig {
                commitment: rule(&a[5])?,
                hidden: a.get(6).map(|h| h.parse()).transpose()?.unwrap_or(256),
                ..Default::default()
            };
            let r = train::train_with(&opts, &cfg)?;
            println!(
                "{}",
                serde_json::to_string(&r["record"]["best_held_out_success"])?
            );
        }
        _ => anyhow::bail!("usage: see the file's docs"),
    }
    Ok(())
}
