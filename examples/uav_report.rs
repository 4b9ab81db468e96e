//! Evaluation report of the UAV agent: success on fresh scenarios, per named
//! condition, and the minimum-speed expectation (reliability mechanism).
//!
//! ```text
//! cargo run --release --example uav_report -- [EPISODES [PER_CONDITION [SEED [THREADS]]]]
//! ```
//! Defaults: 1000 episodes, 200 per condition, seed 2026, all cores. Prints one JSON
//! object per line.

use std::sync::Arc;

use alpaca::app::{
    EpisodeRequest, Expectations, ScenarioRange, Trajectory, get, run_episodes_parallel,
};
use rand::SeedableRng;

fn run(
    app: &Arc<dyn alpaca::app::Application>,
    n: usize,
    seed: u64,
    range: &ScenarioRange,
    expectations: &Expectations,
) -> anyhow::Result<Vec<Trajectory>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let reqs: Vec<EpisodeRequest> = (0..n)
        .map(|_| {
            Ok(EpisodeRequest {
                scenario: app.sample_scenario(&mut rng, range, false)?,
                policy: "agent".into(),
                expectations: expectations.clone(),
            })
        })
        .collect::<Result<_, alpaca::app::AppError>>()?;
    run_episodes_parallel(app.as_ref(), &reqs)
        .into_iter()
        .map(|r| r.map_err(anyhow::Error::from))
        .collect()
}

fn stats(label: &str, t: &[Trajectory], vmin: f64) -> serde_json::Value {
    let n = t.len().max(1) as f64;
    let succ = t.iter().filter(|t| t.outcome.success).count() as f64 / n;
    let kept = t
        .iter()
        .filter(|t| t.outcome.metrics.get("min_speed").copied().unwrap_or(0.0) >= vmin)
        .count() as f64
        / n;
    let crash = t.iter().filter(|t| t.outcome.reason == "crash").count() as f64 / n;
    let glide = t
        .iter()
        .filter(|t| t.events.iter().any(|e| e.kind == "battery_empty"))
        .count() as f64
        / n;
    let mean = |k: &str| {
        t.iter()
            .map(|t| t.outcome.metrics.get(k).copied().unwrap_or(0.0))
            .sum::<f64>()
            / n
    };
    serde_json::json!({
        "run": label,
        "episodes": t.len(),
        "success_rate": (succ * 1e4).round() / 1e4,
        "crash_rate": (crash * 1e4).round() / 1e4,
        "battery_emptied_rate": (glide * 1e4).round() / 1e4,
        "fraction_min_speed_ge_7": (kept * 1e4).round() / 1e4,
        "mean_time_to_goal_s": (mean("time_to_goal") * 100.0).round() / 100.0,
        "mean_battery_left": (mean("battery_left") * 1e4).round() / 1e4,
    })
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let num = |i: usize, d: u64| -> anyhow::Result<u64> {
        args.get(i).map_or(Ok(d), |s| {
            s.parse()
                .map_err(|e| anyhow::anyhow!("argument {}: {e}", i + 1))
        })
    };
    let episodes = num(0, 1000)? as usize;
    let per_cond = num(1, 200)? as usize;
    let seed = num(2, 2026)?;
    let threads = num(3, 0)? as usize;
    if threads > 0 {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build_global()?;
    }
    let app = get("uav")?;
    let none = Expectations::default();
    let t = run(&app, episodes, seed, &ScenarioRange::default(), &none)?;
    println!("{}", stats("fresh scenarios, no expectation", &t, 7.0));
    let speed = Expectations {
        min_speed: Some(7.0),
        ..Default::default()
    };
    let t = run(&app, episodes, seed, &ScenarioRange::default(), &speed)?;
    println!(
        "{}",
        stats("same scenarios, expectation min_speed = 7 m/s", &t, 7.0)
    );
    for (k, c) in app.conditions().iter().enumerate() {
        let t = run(&app, per_cond, seed + 1 + k as u64, &c.range, &none)?;
        println!("{}", stats(&format!("condition {}", c.name), &t, 7.0));
    }
    Ok(())
}
