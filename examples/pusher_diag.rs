//! Diagnostics of the Pusher agent against its MPC expert (what limits the
//! distilled policy; the findings are in `src/app/pusher/train.rs`).
//!
//! ```text
//! cargo run --release --example pusher_diag -- rescue    [EPISODES [SEED]]
//! cargo run --release --example pusher_diag -- stability [EPISODES [SEED [EPS]]]
//! ```
//! `rescue`: the shipped agent drives each episode and the expert takes over at
//! step 0, 20, 40, 80, 120 or 160 (or never); prints successes and how many of the
//! agent's failures each take-over turns into successes (are the agent's failures
//! traps, or recoverable states it mishandles?). `stability`: along the agent's
//! episodes, perturbs one step's torques by `EPS` (default 0.005) of their bounds
//! and re-plans: how often is the expert's pick in the perturbed state still
//! acceptable (regret ≤ 0.15) / near-optimal (≤ 0.02) in the unperturbed one (how
//! smooth are the labels the network learns?). Defaults: 300 / 100 episodes,
//! seed 4242. Prints one JSON object per line; runs on all cores.

use alpaca::app::Simulator;
use alpaca::app::pusher::expert::{CANDIDATES, Planner, control};
use alpaca::app::pusher::geometry::TORQUE_MAX;
use alpaca::app::pusher::{MlpWeights, PusherSim, scenario};
use alpaca::app::{Scenario, ScenarioRange};
use rand::SeedableRng;
use rayon::prelude::*;

fn scenarios(n: usize, seed: u64) -> anyhow::Result<Vec<Scenario>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            Ok(scenario::sample(
                &mut rng,
                &ScenarioRange::default(),
                false,
            )?)
        })
        .collect()
}

/// The agent until step `t0`, then the expert; whether the episode succeeds.
fn take_over(w: &MlpWeights, sc: &Scenario, t0: usize) -> bool {
    let mut sim = PusherSim::new();
    let Ok(obs) = sim.reset(sc) else { return false };
    let task = [obs.task[0], obs.task[1]];
    let mut planner = Planner::default();
    let (mut costs, mut ev) = (Vec::new(), Vec::new());
    for t in 0.. {
        let s = *sim.state();
        let a = if t < t0 {
            w.act(&s, &task)
        } else {
            control(&s, task, &CANDIDATES[planner.plan_costs(&sim, &mut costs)])
        };
        ev.clear();
        if let (_, Some(o)) = sim.step_into(&a, &mut ev) {
            return o.success;
        }
    }
    false
}

fn rescue(w: &MlpWeights, n: usize, seed: u64) -> anyhow::Result<()> {
    const AT: [usize; 7] = [0, 20, 40, 80, 120, 160, usize::MAX];
    let sc = scenarios(n, seed)?;
    let res: Vec<Vec<bool>> = sc
        .par_iter()
        .map(|s| AT.iter().map(|&t| take_over(w, s, t)).collect())
        .collect();
    let agent_failed: Vec<bool> = res.iter().map(|r| !r[AT.len() - 1]).collect();
    for (i, t) in AT.iter().enumerate() {
        let ok = res.iter().filter(|r| r[i]).count();
        let rescued = res
            .iter()
            .zip(&agent_failed)
            .filter(|(r, f)| **f && r[i])
            .count();
        let at = if *t == usize::MAX { None } else { Some(*t) };
        println!(
            "{}",
            serde_json::json!({ "expert_from_step": at, "episodes": n, "success": ok,
                "agent_failures": agent_failed.iter().filter(|f| **f).count(),
                "agent_failures_rescued": rescued })
        );
    }
    Ok(())
}

fn stability(w: &MlpWeights, n: usize, seed: u64, eps: f32) -> anyhow::Result<()> {
    let sc = scenarios(n, seed)?;
    let res: Vec<[usize; 4]> = sc
        .par_iter()
        .map(|sc| {
            let mut out = [0usize; 4];
            let (mut sim, mut alt) = (PusherSim::new(), PusherSim::new());
            let Ok(obs) = sim.reset(sc) else { return out };
            let task = [obs.task[0], obs.task[1]];
            let (mut p1, mut p2) = (Planner::default(), Planner::default());
            let (mut c1, mut c2, mut ev) = (Vec::new(), Vec::new(), Vec::new());
            loop {
                let a = w.act(sim.state(), &task);
                alt.copy_from(&sim);
                let b = [a[0] + eps * TORQUE_MAX[0], a[1] - eps * TORQUE_MAX[1]];
                ev.clear();
                alt.step_into(&b, &mut ev);
                ev.clear();
                if sim.step_into(&a, &mut ev).1.is_some() || alt.is_done() {
                    return out;
                }
                let k1 = p1.plan_costs(&sim, &mut c1);
                let k2 = p2.plan_costs(&alt, &mut c2);
                let regret = c1[k2] - c1[k1];
                out[0] += 1;
                out[1] += usize::from(regret <= 0.15);
                out[2] += usize::from(regret <= 0.02);
                out[3] += usize::from(k1 == k2);
            }
        })
        .collect();
    let t = res.iter().fold([0usize; 4], |a, b| {
        [a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3]]
    });
    let share = |k: usize| t[k] as f64 / t[0].max(1) as f64;
    println!(
        "{}",
        serde_json::json!({ "episodes": n, "eps": eps, "states": t[0],
            "perturbed_pick_acceptable": share(1), "perturbed_pick_near_optimal": share(2),
            "same_pick": share(3) })
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let num = |i: usize, d: f64| -> anyhow::Result<f64> {
        match args.get(i) {
            Some(v) => v
                .parse()
                .map_err(|_| anyhow::anyhow!("argument {i} ({v:?}) is not a number")),
            None => Ok(d),
        }
    };
    let w = MlpWeights::load_default()?;
    match args.first().map(String::as_str) {
        Some("rescue") => rescue(&w, num(1, 300.0)? as usize, num(2, 4242.0)? as u64),
        Some("stability") => stability(
            &w,
            num(1, 100.0)? as usize,
            num(2, 4242.0)? as u64,
            num(3, 0.005)? as f32,
        ),
        _ => anyhow::bail!("usage: pusher_diag rescue|stability [EPISODES [SEED [EPS]]]"),
    }
}
