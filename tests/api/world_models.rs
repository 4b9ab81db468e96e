//! `POST /api/v1/apps/{app}/world-models` (training as a job) and `GET` of the
//! served models, on the linear-Gaussian toy with a tiny configuration: validation
//! naming the field, progress events on `jobs/{id}`, the new version installed and
//! served by the forecasts endpoint, 409 for a second concurrent job.

use serde_json::json;

use crate::helpers::spawn_app_with;

#[tokio::test]
async fn training_validation_names_the_field() {
    let app = spawn_app_with(|_| {}).await;
    let url = "/api/v1/apps/lingauss/world-models";
    for (body, field) in [
        (json!({"episodes": 0}), "episodes"),
        (json!({"episodes": 1_000_000}), "episodes"),
        (json!({"epochs": 0}), "epochs"),
        (json!({"hidden": 1}), "hidden"),
        (json!({"members": 0}), "members"),
        (json!({"agent_fraction": 1.5}), "agent_fraction"),
        (json!({"agent_policy": "nonsense"}), "agent_policy"),
        (json!({"lr": -1.0}), "lr"),
        (json!({"batch": 0}), "batch"),
    ] {
        let e = app
            .client
            .post(url, &body)
            .await
            .assert_error(422, "invalid_field");
        assert_eq!(e["details"]["field"], field, "{body}");
    }
    app.client
        .post("/api/v1/apps/no-such-app/world-models", &json!({}))
        .await
        .assert_error(404, "not_found");
    app.stop().await;
}

#[tokio::test]
async fn training_job_streams_progress_and_installs_a_version_the_server_serves() {
    let models = tempfile::tempdir().expect("tempdir");
    // One job slot, held by a blocker, so we subscribe before training starts.
    let models_dir = models.path().to_path_buf();
    let app = spawn_app_with(|s| {
        s.jobs.max_concurrent = 1;
        s.models.dir = models_dir;
    })
    .await;
    let blocker = app
        .client
        .post(
            "/api/v1/jobs/self-test",
            &json!({"steps": 10000, "step_ms": 5}),
        )
        .await
        .json();
    let url = "/api/v1/apps/lingauss/world-models";
    let body = json!({"episodes": 24, "epochs": 2, "members": 2, "hidden": 8, "batch": 8,
                      "agent_fraction": 0.5, "stochastic": true, "seed": 3});
    let r = app.client.post(url, &body).await.assert_status(202).json();
    let id = r["id"].as_str().unwrap().to_string();
    assert_eq!(r["topic"], format!("jobs/{id}"));
    // A second job for the same app and variant is refused while the first is pending.
    app.client
        .post(url, &body)
        .await
        .assert_error(409, "conflict");
    let mut ws = app.ws().await;
    ws.send(json!({"op": "subscribe", "topic": format!("jobs/{id}")}))
        .await;
    assert_eq!(ws.next().await["message"], "subscribed");
    app.client
        .post_empty(&format!(
            "/api/v1/jobs/{}/cancel",
            blocker["id"].as_str().unwrap()
        ))
        .await
        .assert_status(202);
    let mut epochs = Vec::new();
    let mut fractions = Vec::new();
    let last = loop {
        let ev = ws.next_op("event").await;
        match (ev["kind"].as_str(), ev["data"]["status"].as_str()) {
            (Some("train_progress"), _) => epochs.push((
                ev["data"]["phase"].as_str().unwrap().to_string(),
                ev["data"]["epoch"].as_u64().unwrap(),
            )),
            (Some("progress"), _) => fractions.push(ev["data"]["fraction"].as_f64().unwrap()),
            (Some("status"), Some("running")) => {}
            (Some("status"), _) => break ev,
            other => panic!("unexpected event {other:?}: {ev}"),
        }
    };
    assert_eq!(last["data"]["status"], "succeeded", "{last}");
    let phases: Vec<(&str, u64)> = epochs.iter().map(|(p, e)| (p.as_str(), *e)).collect();
    assert_eq!(
        phases,
        vec![
            ("ensemble", 1),
            ("ensemble", 2),
            ("vae", 1),
            ("vae", 2),
            ("baseline", 1),
            ("baseline", 2)
        ]
    );
    assert!(fractions.windows(2).all(|w| w[0] <= w[1]), "{fractions:?}");
    assert_eq!(fractions.last().copied(), Some(1.0));
    let result = &last["data"]["result"];
    let version = result["version"].as_str().unwrap().to_string();
    assert!(version.starts_with("lingauss-stochastic-"), "{version}");
    assert_eq!(result["trajectories"], 24);
    assert_eq!(result["agent_trajectories"], 12);
    // The version directory and the installed default both exist.
    let vdir = models.path().join("lingauss/versions").join(&version);
    assert!(vdir.join("pwm-stochastic.safetensors").exists());
    assert!(
        models
            .path()
            .join("lingauss/pwm-stochastic.safetensors")
            .exists()
    );
    // GET shows it, and forecasts now come from it.
    let cur = app.client.get(url).await.assert_status(200).json();
    assert_eq!(cur["stochastic"]["version"], version.as_str());
    assert!(cur["deterministic"].is_null());
    let scenario = json!({"app": "lingauss", "params": {"p0": 0.0, "v0": 0.0, "goal": 0.5,
                          "noise_std": 0.05}, "seed": 1, "stochastic": true});
    let f = app
        .client
        .post(
            "/api/v1/apps/lingauss/forecasts",
            &json!({"scenario": scenario, "samples": 8}),
        )
        .await
        .assert_status(201)
        .json();
    assert_eq!(f["model_version"], version.as_str());
    // The install is recorded as the served version; a single node does not pin.
    assert_eq!(cur["served"]["stochastic"]["version"], version.as_str());
    assert_eq!(cur["served"]["stochastic"]["pinned"], false);
    assert!(cur["served"]["deterministic"].is_null());

    // A cluster node (role api) on the same database and models directory serves
    // the version the database names, and follows it when another node installs
    // a newer one (here: a copy of the artefact under a new version, recorded as
    // another node's install would be).
    let db = app.data_dir.join("alpaca.db");
    let models_dir = models.path().to_path_buf();
    let node = spawn_app_with(|s| {
        s.models.dir = models_dir;
        s.cluster.role = "api".into();
        s.cluster.poll_ms = 50;
        s.database.url = format!("sqlite://{}", db.display());
    })
    .await;
    let on_node = node.client.get(url).await.assert_status(200).json();
    assert_eq!(on_node["stochastic"]["version"], version.as_str());
    let v2 = format!("{version}-elsewhere");
    let v2dir = models.path().join("lingauss/versions").join(&v2);
    std::fs::create_dir_all(&v2dir).unwrap();
    std::fs::copy(
        vdir.join("pwm-stochastic.safetensors"),
        v2dir.join("pwm-stochastic.safetensors"),
    )
    .unwrap();
    let mut meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(vdir.join("pwm-stochastic.json")).unwrap())
            .unwrap();
    meta["version"] = json!(v2);
    std::fs::write(v2dir.join("pwm-stochastic.json"), meta.to_string()).unwrap();
    app.state
        .store
        .set_served_model("lingauss", "pwm-stochastic", &v2, "another-node")
        .await
        .unwrap();
    let mut seen = serde_json::Value::Null;
    for _ in 0..100 {
        seen = node.client.get(url).await.assert_status(200).json();
        if seen["stochastic"]["version"] == v2.as_str() {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
    assert_eq!(seen["stochastic"]["version"], v2.as_str(), "{seen}");
    assert_eq!(seen["served"]["stochastic"]["node"], "another-node");
    assert_eq!(seen["served"]["stochastic"]["pinned"], true);
    let f2 = node
        .client
        .post(
            "/api/v1/apps/lingauss/forecasts",
            &json!({"scenario": scenario, "samples": 8}),
        )
        .await
        .assert_status(201)
        .json();
    assert_eq!(f2["model_version"], v2.as_str());
    // The single node keeps serving its own files.
    let on_single = app.client.get(url).await.assert_status(200).json();
    assert_eq!(on_single["stochastic"]["version"], version.as_str());
    node.stop().await;
    app.stop().await;
}

#[tokio::test]
async fn an_api_node_queues_a_training_for_the_workers_and_refuses_a_second() {
    let app = spawn_app_with(|s| s.cluster.role = "api".into()).await;
    let url = "/api/v1/apps/lingauss/world-models";
    let body = json!({"episodes": 24, "epochs": 2, "stochastic": true});
    let r = app.client.post(url, &body).await.assert_status(202).json();
    let id = r["id"].as_str().unwrap().to_string();
    let job = app
        .client
        .get(&format!("/api/v1/jobs/{id}"))
        .await
        .assert_status(200)
        .json();
    // Queued for a worker node (none runs here), not trained on the API node.
    assert_eq!(
        (job["kind"].as_str(), job["status"].as_str()),
        (Some("train_world_model"), Some("queued")),
        "{job}"
    );
    // One training per application and variant on the whole cluster.
    app.client
        .post(url, &body)
        .await
        .assert_error(409, "conflict");
    app.client
        .post(
            url,
            &json!({"episodes": 24, "epochs": 2, "stochastic": false}),
        )
        .await
        .assert_status(202);
    // Bad input is still refused before anything is queued.
    app.client
        .post(url, &json!({"epochs": 0}))
        .await
        .assert_error(422, "invalid_field");
    app.stop().await;
}
