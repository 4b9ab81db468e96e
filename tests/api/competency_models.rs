//! General competency models over HTTP: a build job over stored trajectories
//! streams its statements, stores the model and its statements (kept across a
//! restart), pages them, draws trees, exports and imports the model; bad inputs
//! answer 4xx naming the field.

use std::collections::BTreeMap;
use std::sync::Arc;

use alpaca::app::{Outcome, ScenarioRange, Trajectory};
use rand::SeedableRng;
use serde_json::{Value, json};

use crate::helpers::spawn_app_in;

/// Pusher scenarios with a planted outcome: success when the ball is small.
pub(crate) fn planted(n: u64) -> Vec<Trajectory> {
    let app = alpaca::app::get("pusher").expect("pusher is registered");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    (0..n)
        .map(|_| {
            let scenario = app
                .sample_scenario(&mut rng, &ScenarioRange::default(), false)
                .expect("scenario");
            let r = scenario.params["ball_radius"];
            let success = r < 0.025;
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
                    metrics: BTreeMap::from([
                        ("time_to_goal".to_string(), if success { 2.0 } else { 10.0 }),
                        (
                            "final_distance".to_string(),
                            if success { 0.01 } else { 0.3 },
                        ),
                    ]),
                },
            }
        })
        .collect()
}

const BASE: &str = "/api/v1/apps/pusher/competency-models";

fn field(v: &Value) -> &str {
    v["error"]["details"]["field"].as_str().unwrap_or("")
}

#[tokio::test]
async fn a_build_streams_stores_pages_exports_and_imports_its_statements() {
    let dir = Arc::new(tempfile::tempdir().expect("temp dir"));
    let app = spawn_app_in(&dir, |_| {}).await;
    // Nothing stored yet: the build is refused naming the data.
    let r = app
        .client
        .post(BASE, &json!({"strategies": false}))
        .await
        .assert_status(422)
        .json();
    assert_eq!(field(&r), "episodes", "{r}");
    let r = app
        .client
        .post(BASE, &json!({"max_depth": 0}))
        .await
        .assert_status(422)
        .json();
    assert_eq!(field(&r), "max_depth", "{r}");
    let r = app
        .client
        .post(BASE, &json!({"world_model_version": "pusher-stochastic-0"}))
        .await
        .assert_status(422)
        .json();
    assert_eq!(field(&r), "world_model_version", "{r}");

    app.state
        .store
        .insert_trajectories(&planted(200), None)
        .await
        .expect("stored");
    let mut ws = app.ws().await;
    ws.send(json!({"op": "subscribe", "topic": "apps/pusher/statements", "id": 1}))
        .await;
    let ack = ws.next().await;
    assert_eq!(ack["message"], "subscribed", "{ack}");
    let started = app
        .client
        .post(
            BASE,
            &json!({"strategies": false, "max_depth": 2, "min_leaf": 10, "min_n": 30}),
        )
        .await
        .assert_status(202)
        .json();
    assert_eq!(started["real"], 200);
    let id = started["id"].as_str().unwrap().to_string();
    let job = app.wait_job(&id).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    let n = job["result"]["statements"].as_u64().unwrap() as usize;
    assert!(n >= 3, "{job}");
    // Every statement was published on the application's topic, then the model.
    let mut streamed = Vec::new();
    loop {
        let ev = ws.next_op("event").await;
        match ev["kind"].as_str() {
            Some("statement") => {
                assert_eq!(ev["data"]["model_id"], id.as_str());
                streamed.push(ev["data"]["statement"]["id"].as_str().unwrap().to_string());
            }
            Some("model_ready") => break,
            other => panic!("unexpected {other:?}: {ev}"),
        }
    }
    assert_eq!(streamed.len(), n);

    // The planted condition is stated: small balls succeed.
    let page = app
        .client
        .get(&format!("{BASE}/{id}/statements?limit=1000"))
        .await
        .assert_status(200)
        .json();
    let items = page["items"].as_array().unwrap();
    assert_eq!(items.len(), n);
    let ids: Vec<&str> = items.iter().map(|s| s["id"].as_str().unwrap()).collect();
    assert_eq!(ids, streamed.iter().map(String::as_str).collect::<Vec<_>>());
    let small = items
        .iter()
        .find(|s| {
            s["tree"] == "success"
                && s["condition"].as_array().unwrap().iter().any(|c| {
                    c["op"] == "<"
                        && (c["value"].as_f64().unwrap() - 0.025).abs() < 0.003
                        && c["feature"]
                            .as_str()
                            .unwrap()
                            .to_lowercase()
                            .contains("radius")
                })
        })
        .unwrap_or_else(|| panic!("no small-ball statement: {page}"));
    assert_eq!(small["performance"]["metric"], "success");
    assert!(
        small["performance"]["mean"].as_f64().unwrap() > 0.95,
        "{small}"
    );
    assert!(small["n"].as_u64().unwrap() >= 30);
    assert_eq!(small["imagined_share"], 0.0);
    assert!(small["strategy"].is_null());
    assert!(
        small["text"].as_str().unwrap().starts_with("If "),
        "{small}"
    );

    // Paging: two at a time until the end, same order; beyond the end is a 422.
    let mut paged = Vec::new();
    let mut cursor: Option<String> = None;
    loop {
        let url = match &cursor {
            Some(c) => format!("{BASE}/{id}/statements?limit=2&cursor={c}"),
            None => format!("{BASE}/{id}/statements?limit=2"),
        };
        let p = app.client.get(&url).await.assert_status(200).json();
        paged.extend(
            p["items"]
                .as_array()
                .unwrap()
                .iter()
                .map(|s| s["id"].as_str().unwrap().to_string()),
        );
        match p["next_cursor"].as_str() {
            Some(c) => cursor = Some(c.to_string()),
            None => break,
        }
    }
    assert_eq!(paged, streamed);
    for (q, f) in [
        (format!("cursor={n}"), "cursor"),
        ("cursor=abc".to_string(), "cursor"),
        ("limit=0".to_string(), "limit"),
        ("strategy=c9".to_string(), "strategy"),
        ("tree=nope".to_string(), "tree"),
    ] {
        let r = app
            .client
            .get(&format!("{BASE}/{id}/statements?{q}"))
            .await
            .assert_status(422)
            .json();
        assert_eq!(field(&r), f, "{q}: {r}");
    }
    let big = app
        .client
        .get(&format!("{BASE}/{id}/statements?min_n=100&strategy=any"))
        .await
        .assert_status(200)
        .json();
    assert!(
        big["items"]
            .as_array()
            .unwrap()
            .iter()
            .all(|s| s["n"].as_u64().unwrap() >= 100)
    );
    assert!(big["total"].as_u64().unwrap() < n as u64, "{big}");

    // Summary, trees, SVG; another application's path does not find it.
    let got = app
        .client
        .get(&format!("{BASE}/{id}"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(got["statements"].as_u64().unwrap() as usize, n);
    let svg = app
        .client
        .get(&format!("{BASE}/{id}/trees/0/image.svg"))
        .await
        .assert_status(200);
    assert!(svg.text.contains("<svg"));
    app.client
        .get(&format!("{BASE}/{id}/trees/99/image.svg"))
        .await
        .assert_status(404);
    app.client
        .get(&format!("/api/v1/apps/uav/competency-models/{id}"))
        .await
        .assert_status(404);
    app.client
        .get(&format!("{BASE}/no-such-model"))
        .await
        .assert_status(404);

    // The statements are rows of the statements table, linked to the model.
    let rows = app
        .state
        .store
        .list_records(
            alpaca::store::RecordKind::Statement,
            &alpaca::store::RecordFilter::app("pusher")
                .model(&id)
                .status("ready"),
            10_000,
        )
        .await
        .unwrap();
    assert_eq!(rows.len(), n);

    // Export → import under a new id round-trips the statements.
    let doc = app
        .client
        .get(&format!("{BASE}/{id}/export"))
        .await
        .assert_status(200)
        .json();
    app.client
        .post(&format!("{BASE}/import"), &doc)
        .await
        .assert_status(409);
    let copy: alpaca::competency::model::CompetencyModel =
        serde_json::from_value(doc.clone()).unwrap();
    let copy = copy.with_id("imported-1");
    let body = serde_json::to_value(&copy).unwrap();
    app.client
        .post(&format!("{BASE}/import"), &body)
        .await
        .assert_status(201);
    let page2 = app
        .client
        .get(&format!("{BASE}/imported-1/statements?limit=1000"))
        .await
        .assert_status(200)
        .json();
    let strip = |v: &Value| -> Vec<Value> {
        v["items"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| {
                let mut s = s.clone();
                s["id"] = Value::Null;
                s
            })
            .collect()
    };
    assert_eq!(strip(&page2), strip(&page));
    // Malformed documents name the field.
    let mut bad = body.clone();
    bad["statements"][0]["tree"] = json!("nope");
    bad["id"] = json!("imported-2");
    let mut bad2 = body.clone();
    bad2["id"] = json!("imported-3");
    bad2.as_object_mut().unwrap().remove("statements");
    let mut bad3 = body.clone();
    bad3["app"] = json!("uav");
    for (b, f) in [
        (bad, "statements[0].id"),
        (bad2, "statements"),
        (bad3, "app"),
    ] {
        let r = app
            .client
            .post(&format!("{BASE}/import"), &b)
            .await
            .assert_status(422)
            .json();
        assert_eq!(field(&r), f, "{r}");
    }
    // A half-built model (its build interrupted) is invisible.
    let stub = json!({"id": "half"});
    app.state
        .store
        .insert_record(
            alpaca::store::RecordKind::Model,
            alpaca::store::NewRecord::new("pusher", &stub)
                .status("building")
                .with_id("half"),
        )
        .await
        .unwrap();
    app.client
        .get(&format!("{BASE}/half"))
        .await
        .assert_status(404);
    app.client
        .get(&format!("{BASE}/half/statements"))
        .await
        .assert_status(404);
    let list = app.client.get(BASE).await.assert_status(200).json();
    assert_eq!(list.as_array().unwrap().len(), 2, "{list}");
    app.stop().await;

    // A restart keeps both models and every statement.
    let again = spawn_app_in(&dir, |_| {}).await;
    let list = again.client.get(BASE).await.assert_status(200).json();
    assert_eq!(list.as_array().unwrap().len(), 2, "{list}");
    let page3 = again
        .client
        .get(&format!("{BASE}/{id}/statements?limit=1000"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(page3["items"], page["items"]);
    again.stop().await;
}
