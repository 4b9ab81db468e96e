//! The drill-down of a competency statement: `…/statements/{sid}/trajectories`
//! pages exactly the stored trajectories in the statement's leaf (as many as the
//! statement's support when the model was built on them), and
//! `…/statements/{sid}/tree.svg` highlights the path to the leaf.

use std::collections::{BTreeMap, HashSet};

use alpaca::app::{Outcome, ScenarioRange, Trajectory};
use rand::SeedableRng;
use serde_json::{Value, json};

use crate::helpers::spawn_app;

/// Pusher scenarios with a planted outcome: success when the ball is small.
fn planted(n: u64) -> Vec<Trajectory> {
    let app = alpaca::app::get("pusher").expect("pusher is registered");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(19);
    (0..n)
        .map(|_| {
            let scenario = app
                .sample_scenario(&mut rng, &ScenarioRange::default(), false)
                .expect("scenario");
            let success = scenario.params["ball_radius"] < 0.025;
            Trajectory {
                id: None,
                app: "pusher".into(),
                scenario,
                policy: "test".into(),
                states: vec![],
                tasks: vec![],
                actions: vec![],
                rewards: vec![],
                events: vec![],
                outcome: Outcome {
                    success,
                    steps: 10,
                    terminated: success,
                    truncated: !success,
                    reason: if success { "success" } else { "timeout" }.into(),
                    metrics: BTreeMap::from([(
                        "time_to_goal".to_string(),
                        if success { 2.0 } else { 10.0 },
                    )]),
                },
            }
        })
        .collect()
}

const BASE: &str = "/api/v1/apps/pusher/competency-models";

#[tokio::test]
async fn a_statement_lists_its_leaf_trajectories_and_highlights_its_path() {
    let app = spawn_app().await;
    let planted = planted(150);
    app.state
        .store
        .insert_trajectories(&planted, None)
        .await
        .expect("stored");
    let started = app
        .client
        .post(
            BASE,
            // Not honest: the statements' support is then every trajectory of the leaf
            // (an honest model counts only its estimation half; the route lists both).
            &json!({"strategies": false, "honest": false, "max_depth": 2, "min_leaf": 10, "min_n": 10}),
        )
        .await
        .assert_status(202)
        .json();
    let id = started["id"].as_str().unwrap().to_string();
    let job = app.wait_job(&id).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    let page = app
        .client
        .get(&format!("{BASE}/{id}/statements?limit=1000"))
        .await
        .assert_status(200)
        .json();
    let statements = page["items"].as_array().unwrap().clone();
    assert!(statements.len() >= 3, "{page}");

    // Every statement: its leaf holds as many stored trajectories as its support
    // (the model was built on exactly these, none imagined), each satisfying every
    // clause on the ball radius.
    let mut checked_a_leaf = false;
    for s in &statements {
        let sid = s["id"].as_str().unwrap();
        let mut seen = Vec::new();
        let mut url = format!("{BASE}/{id}/statements/{sid}/trajectories?limit=7");
        let mut matched = None;
        loop {
            let p = app.client.get(&url).await.assert_status(200).json();
            assert_eq!(p["statement"], sid);
            assert_eq!(p["scanned"], 150, "{p}");
            assert_eq!(p["by_strategy"], false);
            matched = matched.or(p["matched"].as_u64());
            assert!(p["items"].as_array().unwrap().len() <= 7);
            seen.extend(p["items"].as_array().unwrap().iter().cloned());
            match p["next_cursor"].as_str() {
                Some(c) => {
                    url = format!("{BASE}/{id}/statements/{sid}/trajectories?limit=7&cursor={c}")
                }
                None => break,
            }
        }
        let ids: HashSet<&str> = seen.iter().map(|t| t["id"].as_str().unwrap()).collect();
        assert_eq!(ids.len(), seen.len(), "no repeats");
        assert_eq!(seen.len() as u64, matched.unwrap());
        assert_eq!(
            seen.len() as u64,
            s["n"].as_u64().unwrap(),
            "leaf of {sid} ({}): {} trajectories, support {}",
            s["text"],
            seen.len(),
            s["n"]
        );
        if s["condition"].as_array().unwrap().is_empty() {
            assert_eq!(seen.len(), 150, "the root holds every trajectory");
        }
        for c in s["condition"].as_array().unwrap() {
            if !c["feature"]
                .as_str()
                .unwrap()
                .to_lowercase()
                .contains("radius")
            {
                continue;
            }
            checked_a_leaf = true;
            let v = c["value"].as_f64().unwrap();
            for t in &seen {
                let full = app
                    .state
                    .store
                    .get_trajectory(t["id"].as_str().unwrap())
                    .await
                    .unwrap();
                let r = full.scenario.params["ball_radius"];
                match c["op"].as_str().unwrap() {
                    "<" => assert!(r < v + 1e-6, "{r} !< {v}"),
                    _ => assert!(r >= v - 1e-6, "{r} !>= {v}"),
                }
            }
        }
    }
    assert!(checked_a_leaf, "no statement with a radius clause: {page}");

    // The tree with the path highlighted.
    let deep: &Value = statements
        .iter()
        .find(|s| !s["condition"].as_array().unwrap().is_empty())
        .unwrap();
    let sid = deep["id"].as_str().unwrap();
    let svg = app
        .client
        .get(&format!("{BASE}/{id}/statements/{sid}/tree.svg"))
        .await
        .assert_status(200);
    assert!(svg.text.contains("<svg"));
    assert!(svg.text.contains("class=\"path\""), "{}", svg.text);
    assert!(
        svg.text
            .contains(&format!("the path from the root to node {}", deep["leaf"]))
    );
    let plain = app
        .client
        .get(&format!("{BASE}/{id}/trees/0/image.svg"))
        .await
        .assert_status(200);
    assert!(!plain.text.contains("class=\"path\""));

    // Errors.
    let c = &app.client;
    c.get(&format!("{BASE}/{id}/statements/nope/trajectories"))
        .await
        .assert_error(404, "not_found");
    c.get(&format!("{BASE}/{id}/statements/nope/tree.svg"))
        .await
        .assert_error(404, "not_found");
    c.get(&format!("{BASE}/nope/statements/0/trajectories"))
        .await
        .assert_error(404, "not_found");
    let e = c
        .get(&format!("{BASE}/{id}/statements/0/trajectories?limit=0"))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "limit", "{e}");
    let e = c
        .get(&format!("{BASE}/{id}/statements/0/trajectories?cursor=x"))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "cursor", "{e}");
    app.stop().await;
}
