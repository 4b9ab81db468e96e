//! `alpaca bench sim --app pusher`: the agent benchmark exists and prints its
//! per-episode figure (not timed here).

use super::*;

#[test]
fn bench_sim_prints_the_pusher_agents_ms_per_horizon_episode() {
    let dir = tempfile::tempdir().unwrap();
    let out = alpaca(
        dir.path(),
        &[
            "bench",
            "sim",
            "--app",
            "pusher",
            "--episodes",
            "2",
            "--policies",
            "agent",
            "--threads",
            "1",
        ],
    );
    let rows = json_lines(&out);
    assert_eq!(rows.len(), 1, "{out}");
    assert_eq!(rows[0]["policy"], "agent");
    assert_eq!(rows[0]["episodes"], 2);
    assert!(rows[0]["one_core_ms_per_horizon_episode"].as_f64().unwrap() > 0.0);
}
