//! V&V runs (`/api/v1/runs…`): each mode on small configs, predictions stored
//! before their outcome, the stream events, the report, resume after an interrupted
//! run, bad inputs named by field; and the assessments' strategy outcomes and
//! expectations.

use std::collections::BTreeSet;
use std::sync::Arc;
use std::time::Duration;

use rand::SeedableRng;
use serde_json::{Value, json};

use crate::helpers::{TestApp, spawn_app, spawn_app_in, spawn_app_with};

fn first_condition(app: &str) -> String {
    alpaca::app::get(app).expect("registered").conditions()[0]
        .name
        .clone()
}

/// Polls a run until it is final (120 s at most).
async fn wait_run(app: &TestApp, id: &str) -> Value {
    for _ in 0..1200 {
        let v = app.client.get(&format!("/api/v1/runs/{id}")).await.json();
        if !matches!(v["status"].as_str(), Some("queued" | "running")) {
            return v;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!("run {id} did not finish");
}

async fn items(app: &TestApp, id: &str) -> Vec<Value> {
    let mut out = Vec::new();
    let mut cursor: Option<String> = None;
    loop {
        let q = match &cursor {
            Some(c) => format!("/api/v1/runs/{id}/trajectories?limit=2&cursor={c}"),
            None => format!("/api/v1/runs/{id}/trajectories?limit=2"),
        };
        let v = app.client.get(&q).await.assert_status(200).json();
        out.extend(v["items"].as_array().expect("items").iter().cloned());
        match v["next_cursor"].as_str() {
            Some(c) => cursor = Some(c.to_string()),
            None => break,
        }
    }
    out
}

async fn start(app: &TestApp, body: Value) -> String {
    let r = app
        .client
        .post("/api/v1/runs", &body)
        .await
        .assert_status(202);
    r.json()["id"].as_str().expect("id").to_string()
}

#[tokio::test]
async fn condition_run_predicts_before_it_simulates_and_streams_each_trajectory() {
    let app = spawn_app().await;
    let cond = first_condition("pusher");
    let mut ws = app.ws().await;
    let body = json!({"app": "pusher", "mode": "condition", "conditions": [cond], "episodes": 3,
                      "seed": 5, "assess": {"samples": 4}, "metrics_every": 2});
    let r = app
        .client
        .post("/api/v1/runs", &body)
        .await
        .assert_status(202)
        .json();
    let id = r["id"].as_str().unwrap().to_string();
    assert_eq!(r["total"], 3);
    ws.send(json!({"op": "subscribe", "topic": format!("runs/{id}")}))
        .await;
    let run = wait_run(&app, &id).await;
    assert_eq!(run["status"], "succeeded", "{run}");
    assert_eq!(
        (run["done"].as_i64(), run["predicted"].as_i64()),
        (Some(3), Some(3))
    );
    let list = items(&app, &id).await;
    assert_eq!(list.len(), 3);
    let stored = app
        .state
        .store
        .list_trajectory_summaries(Some("pusher"), Some(&id), 100)
        .await
        .expect("summaries");
    assert_eq!(stored.len(), 3);
    for (i, it) in list.iter().enumerate() {
        assert_eq!(it["idx"], i as i64);
        assert_eq!(it["condition"], cond);
        let p = &it["prediction"];
        let a = &it["actual"];
        // The prediction holds no outcome field.
        for k in ["success", "expectation_met", "reason", "recorded_at"] {
            assert!(p.get(k).is_none(), "prediction has `{k}`: {p}");
        }
        let ps = p["p_success"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&ps));
        // Strategy probabilities per category sum to 1 (the shipped strategy model).
        let cats = p["strategies"].as_object().expect("strategies");
        assert!(!cats.is_empty(), "{p}");
        for (_, m) in cats {
            let s: f64 = m
                .as_object()
                .unwrap()
                .values()
                .map(|v| v.as_f64().unwrap())
                .sum();
            assert!((s - 1.0).abs() < 1e-9, "{m}");
        }
        assert!(a["success"].is_boolean(), "{a}");
        assert!(!a["strategies"].as_object().unwrap().is_empty());
        // made_at precedes the trajectory's storage and the comparison.
        let made = p["made_at"].as_str().unwrap();
        assert!(made < a["recorded_at"].as_str().unwrap());
        let tid = it["trajectory_id"].as_str().unwrap();
        let t = stored
            .iter()
            .find(|s| s.id == tid)
            .expect("stored trajectory");
        assert_eq!(t.run_id.as_deref(), Some(id.as_str()));
        assert!(made < t.created_at.as_str(), "{made} vs {}", t.created_at);
    }
    // One `trajectory` event per slot, `metrics` along the way and at the end.
    let mut seen = BTreeSet::new();
    let mut metrics = 0;
    while seen.len() < 3 || metrics < 2 {
        let ev = ws.next_op("event").await;
        match ev["kind"].as_str() {
            Some("trajectory") => {
                let d = &ev["data"];
                assert!(
                    d["prediction"]["p_success"].is_number() && d["actual"]["success"].is_boolean()
                );
                assert!(d["scenario"]["params"].is_object() && d["trajectory_id"].is_string());
                seen.insert(d["idx"].as_i64().unwrap());
            }
            Some("metrics") => metrics += 1,
            _ => {}
        }
    }
    assert_eq!(seen, (0..3).collect());
    app.stop().await;
}

#[tokio::test]
async fn report_recomputes_from_the_stored_items() {
    let app = spawn_app().await;
    let id = start(
        &app,
        json!({"app": "pusher", "mode": "range", "sampling": "halton", "episodes": 4, "seed": 2,
               "range": {"params": {"ball_radius": {"min": 0.015, "max": 0.03}}},
               "assess": {"samples": 4}}),
    )
    .await;
    assert_eq!(wait_run(&app, &id).await["status"], "succeeded");
    let list = items(&app, &id).await;
    // Halton over one parameter: the radii are the base-2 radical inverses mapped.
    let radii: Vec<f64> = list
        .iter()
        .map(|i| i["scenario"]["params"]["ball_radius"].as_f64().unwrap())
        .collect();
    assert!(
        radii.iter().all(|r| (0.015..=0.03).contains(r)),
        "{radii:?}"
    );
    let r = app
        .client
        .get(&format!("/api/v1/runs/{id}/report"))
        .await
        .assert_status(200)
        .json();
    let m = &r["metrics"];
    assert_eq!(m["n"], 4);
    let brier: f64 = list
        .iter()
        .map(|i| {
            let p = i["prediction"]["p_success"].as_f64().unwrap();
            let y = f64::from(u8::from(i["actual"]["success"].as_bool().unwrap()));
            (p - y).powi(2)
        })
        .sum::<f64>()
        / 4.0;
    let f = m["fidelity"]["overall"]["fidelity"].as_f64().unwrap();
    assert!((f - (1.0 - brier)).abs() < 1e-9, "{f} vs {}", 1.0 - brier);
    for c in m["correctness"].as_array().unwrap() {
        let cat = c["category"].as_str().unwrap();
        let k = list
            .iter()
            .filter(|i| {
                let pred = i["prediction"]["strategies"][cat].as_object().unwrap();
                let top = pred
                    .iter()
                    .max_by(|a, b| {
                        a.1.as_f64()
                            .unwrap()
                            .total_cmp(&b.1.as_f64().unwrap())
                            .then_with(|| b.0.cmp(a.0))
                    })
                    .unwrap()
                    .0;
                i["actual"]["strategies"][cat].as_str() == Some(top.as_str())
            })
            .count();
        assert_eq!(c["overall"]["k"], k as i64, "{c}");
        let total: i64 = c["confusion"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|r| r.as_array().unwrap().iter().map(|v| v.as_i64().unwrap()))
            .sum();
        assert_eq!(total, 4);
    }
    // Without a stored model the run checks the shipped one
    // (models/pusher/competency.json): one coverage row per statement.
    let shipped: Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/models/pusher/competency.json"
        ))
        .unwrap(),
    )
    .unwrap();
    let run_doc = app
        .client
        .get(&format!("/api/v1/runs/{id}"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(
        run_doc["params"]["competency_model"], shipped["id"],
        "{run_doc}"
    );
    assert_eq!(
        r["metrics"]["coverage"].as_array().map(Vec::len),
        shipped["statements"].as_array().map(Vec::len),
        "{}",
        r["metrics"]["coverage"]
    );
    let html = app
        .client
        .get(&format!("/api/v1/runs/{id}/report.html"))
        .await
        .assert_status(200);
    assert!(
        html.headers["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/html")
    );
    assert!(
        html.text.contains("<svg")
            && html.text.contains("Fidelity")
            && !html.text.contains("<script")
    );
    let list_runs = app
        .client
        .get("/api/v1/runs?app=pusher")
        .await
        .assert_status(200)
        .json();
    assert_eq!(list_runs["items"][0]["id"], id);
    app.stop().await;
}

#[tokio::test]
async fn replication_and_boundary_modes() {
    let app = spawn_app().await;
    // Stochastic replication of a partial scenario: the given parameters kept, K seeds.
    let id = start(
        &app,
        json!({"app": "pusher", "mode": "replication", "episodes": 3, "stochastic": true,
               "scenario": {"params": {"ball_radius": 0.02, "ball_density": 600.0}},
               "assess": {"samples": 3}}),
    )
    .await;
    assert_eq!(wait_run(&app, &id).await["status"], "succeeded");
    let list = items(&app, &id).await;
    let seeds: BTreeSet<u64> = list
        .iter()
        .map(|i| i["scenario"]["seed"].as_u64().unwrap())
        .collect();
    assert_eq!(seeds.len(), 3);
    for i in &list {
        assert_eq!(i["scenario"]["params"]["ball_radius"], 0.02);
        assert_eq!(i["scenario"]["stochastic"], true);
    }
    // Replicating a stored trajectory's scenario.
    let tid = list[0]["trajectory_id"].as_str().unwrap();
    let id2 = start(
        &app,
        json!({"app": "pusher", "mode": "replication", "episodes": 2, "trajectory_id": tid,
               "assess": {"samples": 2}}),
    )
    .await;
    assert_eq!(wait_run(&app, &id2).await["status"], "succeeded");
    let l2 = items(&app, &id2).await;
    assert_eq!(l2[0]["scenario"], list[0]["scenario"]);
    // Boundary: two adaptive batches.
    let id3 = start(
        &app,
        json!({"app": "pusher", "mode": "boundary", "episodes": 4, "batch": 2, "seed": 3,
               "range": {"params": {"ball_dist": {"min": 0.2, "max": 0.45}}},
               "assess": {"samples": 3}}),
    )
    .await;
    assert_eq!(wait_run(&app, &id3).await["status"], "succeeded");
    let l3 = items(&app, &id3).await;
    assert_eq!(l3.len(), 4);
    // `GET /runs` is cursor-paged: the three runs in pages of two, newest first.
    let p1 = app
        .client
        .get("/api/v1/runs?app=pusher&limit=2")
        .await
        .assert_status(200)
        .json();
    assert_eq!(p1["items"].as_array().unwrap().len(), 2);
    assert_eq!(p1["items"][0]["id"], id3);
    let cursor = p1["next_cursor"].as_str().expect("a second page");
    let p2 = app
        .client
        .get(&format!("/api/v1/runs?app=pusher&limit=2&cursor={cursor}"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(p2["items"].as_array().unwrap().len(), 1);
    assert!(p2["next_cursor"].is_null());
    let mut seen: Vec<String> = p1["items"]
        .as_array()
        .unwrap()
        .iter()
        .chain(p2["items"].as_array().unwrap())
        .map(|r| r["id"].as_str().unwrap().to_string())
        .collect();
    seen.sort();
    let mut want = vec![id.clone(), id2.clone(), id3.clone()];
    want.sort();
    assert_eq!(seen, want);
    let bad = app
        .client
        .get("/api/v1/runs?cursor=nope")
        .await
        .assert_status(422)
        .json();
    assert!(bad.to_string().contains("cursor"), "{bad}");
    app.stop().await;
}

#[tokio::test]
async fn run_caps_are_settings_keys() {
    let app = spawn_app_with(|s| {
        s.runs.max_per_request = 3;
        s.runs.max_prediction_samples = 4;
    })
    .await;
    for (body, field) in [
        (
            json!({"app": "pusher", "mode": "range", "episodes": 4, "assess": {"samples": 4}}),
            "episodes",
        ),
        (
            json!({"app": "pusher", "mode": "range", "episodes": 2, "assess": {"samples": 5}}),
            "assess.samples",
        ),
    ] {
        let r = app
            .client
            .post("/api/v1/runs", &body)
            .await
            .assert_status(422)
            .json();
        assert!(r.to_string().contains(field), "{r}");
        assert!(r.to_string().contains("runs.max_"), "{r}");
    }
    // Within the caps a run starts.
    let id = start(
        &app,
        json!({"app": "pusher", "mode": "range", "episodes": 3, "assess": {"samples": 4}}),
    )
    .await;
    assert_eq!(wait_run(&app, &id).await["status"], "succeeded");
    app.stop().await;
}

#[tokio::test]
async fn an_interrupted_run_resumes_and_loses_nothing() {
    let dir = Arc::new(tempfile::tempdir().unwrap());
    let mut app = spawn_app_in(&dir, |_| {}).await;
    let id = start(
        &app,
        json!({"app": "pusher", "mode": "range", "episodes": 20, "seed": 9, "assess": {"samples": 3}}),
    )
    .await;
    // Let it store some slots, then stop the server under it.
    for _ in 0..600 {
        let v = app.client.get(&format!("/api/v1/runs/{id}")).await.json();
        if v["done"].as_i64().unwrap_or(0) >= 1 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    app.begin_shutdown();
    app.stop().await;
    let app = spawn_app_in(&dir, |_| {}).await;
    // A crash leaves the row `running`: the run shows `interrupted` all the same.
    sqlx::query("UPDATE runs SET status = 'running' WHERE id = $1")
        .bind(&id)
        .execute(app.state.store.pool())
        .await
        .unwrap();
    let run = app.client.get(&format!("/api/v1/runs/{id}")).await.json();
    assert_eq!(run["status"], "interrupted", "{run}");
    let before = app.state.store.list_run_items(&id).await.unwrap();
    assert!(!before.is_empty() && before.len() < 20, "{}", before.len());
    let r = app
        .client
        .post_empty(&format!("/api/v1/runs/{id}/resume"))
        .await
        .assert_status(202);
    assert!(r.json()["job_id"].is_string());
    assert_eq!(wait_run(&app, &id).await["status"], "succeeded");
    let after = app.state.store.list_run_items(&id).await.unwrap();
    assert_eq!(
        after.iter().map(|i| i.idx).collect::<Vec<_>>(),
        (0..20).collect::<Vec<_>>()
    );
    assert!(after.iter().all(|i| i.actual.is_some()));
    // Slots stored before the interruption kept their predictions and outcomes.
    for b in &before {
        let a = &after[b.idx as usize];
        assert_eq!((a.made_at, &a.prediction), (b.made_at, &b.prediction));
        if b.actual.is_some() {
            assert_eq!(a.actual, b.actual);
            assert_eq!(a.trajectory_id, b.trajectory_id);
        }
    }
    // Each slot's trajectory stored once.
    assert_eq!(
        app.state
            .store
            .list_run_trajectories(&id)
            .await
            .unwrap()
            .len(),
        20
    );
    app.client
        .post_empty(&format!("/api/v1/runs/{id}/resume"))
        .await
        .assert_error(409, "conflict");
    app.stop().await;
}

#[tokio::test]
async fn bad_runs_are_refused_naming_the_field_and_store_nothing() {
    let app = spawn_app().await;
    let cases = [
        (json!({"app": "pusher", "mode": "sideways"}), "mode"),
        (json!({"app": "nope", "mode": "range"}), "app"),
        (
            json!({"app": "pusher", "mode": "condition", "conditions": ["no_such"]}),
            "conditions[0]",
        ),
        (
            json!({"app": "pusher", "mode": "range", "episodes": 0}),
            "episodes",
        ),
        (
            json!({"app": "pusher", "mode": "range", "episodes": 1_000_000}),
            "episodes",
        ),
        (
            json!({"app": "pusher", "mode": "replication", "episodes": -1, "scenario": {"params": {}}}),
            "episodes",
        ),
        (
            json!({"app": "pusher", "mode": "range", "range": {"params": {"ball_radius": {"min": 0.03, "max": 0.02}}}}),
            "range.params.ball_radius",
        ),
        (
            json!({"app": "pusher", "mode": "range", "range": {"params": {"ball_radius": {"min": 0.02, "max": 0.02}}}}),
            "range.params.ball_radius",
        ),
        (
            json!({"app": "pusher", "mode": "range", "range": {"params": {"ball_radius": {"min": 0.0, "max": 9.0}}}}),
            "range.params.ball_radius",
        ),
        (
            json!({"app": "pusher", "mode": "range", "range": {"params": {"wingspan": {"min": 0.0, "max": 1.0}}}}),
            "range.params.wingspan",
        ),
        (
            json!({"app": "pusher", "mode": "replication", "trajectory_id": "missing"}),
            "trajectory_id",
        ),
        (
            json!({"app": "pusher", "mode": "replication", "scenario": {"params": {"ball_radius": 7.0}}}),
            "scenario.params.ball_radius",
        ),
        (
            json!({"app": "pusher", "mode": "range", "expectations": {"maintain_strategy": "c9.s9"}}),
            "expectations.maintain_strategy",
        ),
        (
            json!({"app": "pusher", "mode": "range", "competency_model": "missing"}),
            "competency_model",
        ),
        (
            json!({"app": "pusher", "mode": "range", "assess": {"samples": 0}}),
            "assess.samples",
        ),
        (
            json!({"app": "pusher", "mode": "boundary", "episodes": 4, "batch": 9}),
            "batch",
        ),
        (
            json!({"app": "pusher", "mode": "range", "baseline": true}),
            "baseline",
        ),
        (
            json!({"app": "pusher", "mode": "range", "conditions": ["x"]}),
            "conditions",
        ),
    ];
    for (body, field) in cases {
        let e = app
            .client
            .post("/api/v1/runs", &body)
            .await
            .assert_error(422, "invalid_field");
        assert_eq!(e["details"]["field"], field, "{body}: {e}");
    }
    assert!(
        app.state
            .store
            .list_runs(None, 10)
            .await
            .unwrap()
            .is_empty()
    );
    app.client
        .get("/api/v1/runs/nope")
        .await
        .assert_error(404, "not_found");
    app.client
        .get("/api/v1/runs/nope/trajectories")
        .await
        .assert_error(404, "not_found");
    app.stop().await;
}

fn scenario(app: &str, seed: u64) -> Value {
    let a = alpaca::app::get(app).expect("registered");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let sc = a
        .sample_scenario(&mut rng, &a.default_range(), false)
        .expect("scenario");
    serde_json::to_value(sc).expect("json")
}

#[tokio::test]
async fn assessments_have_strategy_outcomes() {
    let app = spawn_app().await;
    let body = json!({"scenario": scenario("pusher", 4), "outcomes": [{"metric": "success"}], "samples": 20});
    let r = app
        .client
        .post("/api/v1/apps/pusher/assessments", &body)
        .await
        .assert_status(201)
        .json();
    let so = &r["strategy_outcomes"];
    assert_eq!(so["samples"], 20, "{so}");
    let cats = so["categories"].as_array().unwrap();
    assert!(!cats.is_empty());
    for c in cats {
        let rows = c["strategies"].as_array().unwrap();
        let total: f64 = rows.iter().map(|s| s["p"].as_f64().unwrap()).sum();
        assert!((total - 1.0).abs() < 1e-9, "{c}");
        let n_given: i64 = rows
            .iter()
            .filter_map(|s| s["success_given_strategy"]["n"].as_i64())
            .sum();
        assert_eq!(n_given, 20);
        for s in rows {
            assert!(s["lo"].as_f64().unwrap() <= s["p"].as_f64().unwrap());
            assert!(
                s["statement"].as_str().unwrap().contains("% confident"),
                "{s}"
            );
        }
    }
    let mut off = body.clone();
    off["strategies"] = json!(false);
    let r = app
        .client
        .post("/api/v1/apps/pusher/assessments", &off)
        .await
        .assert_status(201)
        .json();
    assert!(r["strategy_outcomes"]["categories"].is_null());
    let mut bad = body.clone();
    bad["expectations"] = json!({"maintain_strategy": "c7.s1"});
    let e = app
        .client
        .post("/api/v1/apps/pusher/assessments", &bad)
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "expectations.maintain_strategy");
    app.stop().await;
}

#[tokio::test]
async fn expectations_change_an_assessment() {
    let app = spawn_app().await;
    let sc = scenario("pusher", 11);
    // The Pusher agent biases its primitive choice towards strikes when a minimum
    // speed is expected (none at 0): the forecast runs the agent under it.
    let ask = |min_speed: f64| {
        json!({"scenario": sc, "outcomes": [{"metric": "success"}, {"metric": "ball_travel", "threshold": 0.3}],
               "samples": 10, "strategies": false,
               "expectations": {"min_speed": min_speed, "weight": 3.0}})
    };
    let slow = app
        .client
        .post("/api/v1/apps/pusher/assessments", &ask(0.0))
        .await
        .assert_status(201)
        .json();
    let fast = app
        .client
        .post("/api/v1/apps/pusher/assessments", &ask(2.0))
        .await
        .assert_status(201)
        .json();
    assert_eq!(fast["expectations"]["min_speed"], 2.0);
    // The same scenario, samples and seed: only the expectation differs.
    let mean = |v: &Value| {
        v["assessment"]["outcomes"][1]["mean"]
            .as_f64()
            .expect("ball_travel mean")
    };
    assert_ne!(mean(&slow), mean(&fast), "{slow}\n{fast}");
    app.stop().await;
}

#[tokio::test]
async fn a_run_checks_the_statements_of_the_stored_competency_model() {
    let app = spawn_app().await;
    app.state
        .store
        .insert_trajectories(&crate::competency_models::planted(200), None)
        .await
        .unwrap();
    let started = app
        .client
        .post(
            "/api/v1/apps/pusher/competency-models",
            &json!({"strategies": false, "max_depth": 2, "min_leaf": 10, "min_n": 30}),
        )
        .await
        .assert_status(202)
        .json();
    let model = started["id"].as_str().unwrap().to_string();
    assert_eq!(app.wait_job(&model).await["status"], "succeeded");
    let statements = app
        .client
        .get(&format!(
            "/api/v1/apps/pusher/competency-models/{model}/statements?limit=500"
        ))
        .await
        .assert_status(200)
        .json();
    let statements = statements["items"].as_array().unwrap().clone();
    assert!(!statements.is_empty());
    // No `competency_model` given: the latest stored model of the app.
    let id = start(
        &app,
        json!({"app": "pusher", "mode": "range", "episodes": 6, "seed": 4,
               "assess": {"samples": 2}}),
    )
    .await;
    assert_eq!(wait_run(&app, &id).await["status"], "succeeded");
    let run_doc = app
        .client
        .get(&format!("/api/v1/runs/{id}"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(run_doc["params"]["competency_model"], model.as_str());
    let r = app
        .client
        .get(&format!("/api/v1/runs/{id}/report"))
        .await
        .assert_status(200)
        .json();
    let cov = r["metrics"]["coverage"].as_array().unwrap();
    assert_eq!(cov.len(), statements.len(), "{cov:?}");
    for row in cov {
        let st = statements
            .iter()
            .find(|s| s["id"] == row["id"])
            .expect("a row per statement");
        assert_eq!(row["claimed"][0], st["performance"]["mean"]);
        assert!(
            ["confirmed", "refuted", "not_enough_data"].contains(&row["verdict"].as_str().unwrap())
        );
        // 6 trajectories can confirm nothing at n_needed >= 6 … but the unconditional
        // statement holds for all of them.
        if st["condition"].as_array().unwrap().is_empty() {
            assert_eq!(row["n"], 6, "{row}");
        }
    }
    // The planted model (small balls always succeed) meets the real agent: at
    // least one row has run trajectories in its region.
    assert!(cov.iter().any(|c| c["n"].as_u64().unwrap() > 0));
    app.stop().await;
}
