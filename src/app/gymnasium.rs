//! Gymnasium/Minari-like views of a stored trajectory, shared by `alpaca export`
//! (a folder of episodes) and `GET /api/v1/trajectories/{id}?format=gymnasium` /
//! `Accept: application/x-ndjson` (one episode).
//!
//! Layout (as Minari's episode buffers): `observations` are the state with the task
//! appended, N+1 rows; `actions`, `rewards`, `terminations`, `truncations` and
//! `infos` (the events of each step) N rows. The NDJSON form is the same episode as
//! one header line and one line per transition.

use serde_json::{Value, json};

use crate::traj::Trajectory;

/// One episode in the Minari-like layout: observations (state ++ task, N+1 rows),
/// actions, rewards, terminations, truncations (N rows each) and per-step infos
/// (the events of that step).
pub fn minari_episode(id: usize, t: &Trajectory) -> Value {
    let n = t.len();
    let observations: Vec<Vec<f32>> = t
        .states
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let mut o = s.clone();
            if let Some(task) = t.tasks.get(i) {
                o.extend_from_slice(task);
            }
            o
        })
        .collect();
    let mut terminations = vec![false; n];
    let mut truncations = vec![false; n];
    if n > 0 {
        terminations[n - 1] = t.outcome.terminated;
        truncations[n - 1] = t.outcome.truncated;
    }
    let mut infos: Vec<Vec<&crate::traj::Event>> = vec![Vec::new(); n];
    for e in &t.events {
        let i = e.step.saturating_sub(1).min(n.saturating_sub(1));
        if n > 0 {
            infos[i].push(e);
        }
    }
    json!({
        "id": id,
        "total_steps": n,
        "seed": t.scenario.seed,
        "scenario": t.scenario,
        "observations": observations.iter().map(|r| f32s(r)).collect::<Vec<_>>(),
        "actions": t.actions.iter().map(|r| f32s(r)).collect::<Vec<_>>(),
        "rewards": f32s(&t.rewards),
        "terminations": terminations,
        "truncations": truncations,
        "infos": infos.iter().map(|ev| json!({"events": ev})).collect::<Vec<_>>(),
        "outcome": t.outcome,
    })
}

/// The numbers of an f32 row as JSON numbers with the f32's shortest decimal form
/// (what the stored trajectory's JSON shows: `1.154548`, not the widened f64
/// `1.1545480489730835` a plain `f32 → f64` conversion would print).
fn f32s(row: &[f32]) -> Value {
    Value::Array(
        row.iter()
            .map(|&x| {
                let shortest = x.to_string().parse::<f64>().unwrap_or(f64::from(x));
                serde_json::Number::from_f64(shortest).map_or(Value::Null, Value::Number)
            })
            .collect(),
    )
}

/// The episode as JSON lines: a header (`kind: "episode"`, `id`, `app`, `policy`,
/// `seed`, `scenario`, `total_steps`, `outcome`), then one line per transition `i`
/// (`kind: "step"`, `step`, `observation`, `action`, `reward`, `next_observation`,
/// `terminated`, `truncated`, `info`) with the same values as [`minari_episode`].
pub fn ndjson_lines(t: &Trajectory) -> Vec<Value> {
    let e = minari_episode(0, t);
    let n = t.len();
    let mut out = Vec::with_capacity(n + 1);
    out.push(json!({
        "kind": "episode",
        "id": t.id,
        "app": t.app,
        "policy": t.policy,
        "seed": t.scenario.seed,
        "scenario": t.scenario,
        "total_steps": n,
        "outcome": t.outcome,
    }));
    for i in 0..n {
        out.push(json!({
            "kind": "step",
            "step": i,
            "observation": e["observations"][i],
            "action": e["actions"][i],
            "reward": e["rewards"][i],
            "next_observation": e["observations"][i + 1],
            "terminated": e["terminations"][i],
            "truncated": e["truncations"][i],
            "info": e["infos"][i],
        }));
    }
    out
}
