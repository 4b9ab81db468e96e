//! Scale-out on a real Postgres (issue 23): V&V runs split over `alpaca worker`
//! processes. Needs `ALPACA_TEST_POSTGRES_URL` (set by `scripts/pg-test.sh`, which
//! `make test` runs); without it each test says so and passes vacuously.
//!
//! Each test makes its own database, plans a Pusher range run, queues it in
//! chunks of 10 and starts worker processes of the built binary against it.

use std::process::{Child, Command, Stdio};
use std::str::FromStr;
use std::time::{Duration, Instant};

use alpaca::service::ModelRegistry;
use alpaca::service::cluster::submit_run;
use alpaca::service::runs::RunRequest;
use alpaca::store::Store;
use serde_json::json;
use sqlx::postgres::PgConnectOptions;

fn pg_url() -> Option<String> {
    let u = std::env::var("ALPACA_TEST_POSTGRES_URL").ok()?;
    (!u.trim().is_empty()).then_some(u)
}

/// A fresh database on the test server; its URL.
async fn fresh_database(admin_url: &str) -> String {
    let name = format!("c_{}", uuid::Uuid::new_v4().simple());
    let admin = Store::connect_url(admin_url, 1, Duration::from_secs(10))
        .await
        .unwrap();
    let alpaca::store::Pool::Postgres(p) = admin.backend_pool() else {
        panic!("ALPACA_TEST_POSTGRES_URL is not a Postgres URL");
    };
    sqlx::query(&format!("CREATE DATABASE {name}"))
        .execute(p)
        .await
        .unwrap();
    admin.close().await;
    let opts = PgConnectOptions::from_str(admin_url)
        .unwrap()
        .database(&name);
    format!(
        "postgres://{}@{}:{}/{name}",
        opts.get_username(),
        opts.get_host(),
        opts.get_port()
    )
}

fn worker(url: &str, lease_secs: u64) -> Child {
    worker_claiming(url, lease_secs, None)
}

/// `alpaca worker` with a `lease_secs` lease, claiming only `kinds` when given
/// (else `cluster.kinds`, every kind).
fn worker_claiming(url: &str, lease_secs: u64, kinds: Option<&str>) -> Child {
    let lease = lease_secs.to_string();
    let mut args = vec!["worker", "--lease-secs", &lease, "--heartbeat-secs", "1"];
    if let Some(k) = kinds {
        args.extend(["--kinds", k]);
    }
    Command::new(env!("CARGO_BIN_EXE_alpaca"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("ALPACA__DATABASE__URL", url)
        .env("ALPACA__CLUSTER__POLL_MS", "100")
        .env("ALPACA__LOG__LEVEL", "warn")
        .env("RAYON_NUM_THREADS", "1")
        .stdout(Stdio::null())
        .spawn()
        .expect("starting alpaca worker")
}

async fn queued_run(url: &str, episodes: i64) -> (Store, String, String) {
    let store = Store::connect_url(url, 4, Duration::from_secs(10))
        .await
        .unwrap();
    store.migrate().await.unwrap();
    let models = std::sync::Arc::new(ModelRegistry::new(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models"),
    ));
    let req: RunRequest = serde_json::from_value(json!({
        "app": "pusher", "mode": "range", "episodes": episodes, "seed": 23,
        "assess": {"samples": 2, "forecaster": "simulator"}
    }))
    .unwrap();
    let plan = req.plan(&store, &models).await.unwrap();
    let (run, job) = submit_run(&store, &plan, 10).await.unwrap();
    (store, run, job)
}

async fn wait_status(store: &Store, run: &str, limit: Duration) -> String {
    let t0 = Instant::now();
    loop {
        let st = store.get_run(run).await.unwrap().status;
        if (st != "queued" && st != "running") || t0.elapsed() > limit {
            return st;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// Waits (at most `limit`) until `job` has ended — the worker finalizing a run
/// writes the run's status first, then ends its job — so the workers are not
/// stopped between the two.
async fn wait_job_end(store: &Store, job: &str, limit: Duration) {
    let t0 = Instant::now();
    while matches!(
        store.get_job(job).await.unwrap().status,
        alpaca::store::JobStatus::Queued | alpaca::store::JobStatus::Running
    ) && t0.elapsed() < limit
    {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Every slot has an actual outcome and exactly one trajectory, its own.
async fn assert_exactly_once(store: &Store, run: &str, n: usize) {
    let items = store.list_run_items(run).await.unwrap();
    assert_eq!(items.len(), n, "one item per slot");
    assert!(items.iter().all(|i| i.actual.is_some()), "every slot done");
    let trajs = store.list_run_trajectories(run).await.unwrap();
    assert_eq!(trajs.len(), n, "exactly {n} trajectories");
    let mut linked: Vec<String> = items
        .iter()
        .filter_map(|i| i.trajectory_id.clone())
        .collect();
    let mut stored: Vec<String> = trajs.iter().filter_map(|t| t.id.clone()).collect();
    linked.sort();
    stored.sort();
    linked.dedup();
    assert_eq!(linked, stored, "each trajectory belongs to one slot");
}

fn stop(mut kids: Vec<Child>) {
    for k in kids.iter_mut() {
        let _ = k.kill();
        let _ = k.wait();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_worker_processes_share_a_200_episode_run_exactly_once() {
    let Some(admin) = pg_url() else {
        eprintln!("ALPACA_TEST_POSTGRES_URL unset: skipped (scripts/pg-test.sh runs it)");
        return;
    };
    let url = fresh_database(&admin).await;
    let (store, run, job) = queued_run(&url, 200).await;
    let kids = vec![worker(&url, 10), worker(&url, 10)];
    let st = wait_status(&store, &run, Duration::from_secs(300)).await;
    wait_job_end(&store, &job, Duration::from_secs(30)).await;
    stop(kids);
    assert_eq!(st, "succeeded");
    assert_exactly_once(&store, &run, 200).await;
    let tasks = store.list_tasks(&job).await.unwrap();
    assert_eq!(tasks.len(), 20);
    let mut owners: Vec<String> = tasks.iter().filter_map(|t| t.2.clone()).collect();
    owners.sort();
    owners.dedup();
    assert_eq!(owners.len(), 2, "both workers claimed chunks: {owners:?}");
    assert!(tasks.iter().all(|t| t.1 == "done"));
    assert_eq!(
        store.get_job(&job).await.unwrap().status,
        alpaca::store::JobStatus::Succeeded
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_killed_mid_run_loses_its_chunk_to_the_other() {
    let Some(admin) = pg_url() else {
        eprintln!("ALPACA_TEST_POSTGRES_URL unset: skipped (scripts/pg-test.sh runs it)");
        return;
    };
    let url = fresh_database(&admin).await;
    let (store, run, job) = queued_run(&url, 200).await;
    let mut victim = worker(&url, 3);
    let other = worker(&url, 3);
    let pid = victim.id();
    // Wait until the victim is part-way through a chunk (some of its slots
    // written, some not), then kill -9.
    let t0 = Instant::now();
    let (held, written_at_kill) = loop {
        let tasks = store.list_tasks(&job).await.unwrap();
        let mine = tasks.iter().find(|t| {
            t.1 == "claimed"
                && t.2
                    .as_deref()
                    .is_some_and(|o| o.split(':').nth(1) == Some(&pid.to_string()))
        });
        if let Some(t) = mine {
            let items = store.list_run_items(&run).await.unwrap();
            let written = items
                .iter()
                .filter(|i| (t.0.lo..t.0.hi).contains(&i.idx) && i.actual.is_some())
                .count() as i64;
            if written >= 1 && written < t.0.hi - t.0.lo {
                break (t.0.clone(), written);
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "the victim was never part-way through a chunk"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    victim.kill().unwrap(); // SIGKILL
    victim.wait().unwrap();
    let (_, done_at_kill) = store.count_run_items(&run).await.unwrap();
    eprintln!(
        "killed worker pid {pid} holding chunk {}..{} ({written_at_kill} of its slots written) \
         with {done_at_kill}/200 slots done",
        held.lo, held.hi
    );
    let st = wait_status(&store, &run, Duration::from_secs(300)).await;
    wait_job_end(&store, &job, Duration::from_secs(30)).await;
    stop(vec![other]);
    assert_eq!(st, "succeeded");
    assert_exactly_once(&store, &run, 200).await;
    let tasks = store.list_tasks(&job).await.unwrap();
    let again = tasks.iter().find(|t| t.0.id == held.id).unwrap();
    assert_eq!(again.1, "done");
    assert!(
        again.0.attempts >= 2,
        "the killed worker's chunk was claimed again"
    );
    assert_ne!(
        again.2.as_deref().and_then(|o| o.split(':').nth(1)),
        Some(pid.to_string().as_str()),
        "and finished by the other worker"
    );
    assert!(store.task_counts(&job).await.unwrap().reclaims >= 1);
}

/// A free TCP port on 127.0.0.1 (the kernel's choice; released at once).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// `alpaca serve --role api` on `port` (plain HTTP) against database `url`.
fn api_node(url: &str, data_dir: &std::path::Path, port: u16) -> Child {
    // `cluster.chunk`'s default.
    api_node_chunked(url, data_dir, port, 10)
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A websocket client of the API node on `port` (retried while it starts, 60 s
/// at most), its `connected` status read.
async fn connect_ws(port: u16) -> Ws {
    let t0 = Instant::now();
    let mut ws = loop {
        match tokio_tungstenite::connect_async(format!("ws://127.0.0.1:{port}/api/v1/stream")).await
        {
            Ok((ws, _)) => break ws,
            Err(e) => {
                assert!(
                    t0.elapsed() < Duration::from_secs(60),
                    "API node on port {port} not up: {e}"
                );
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    };
    let hello = next_json(&mut ws, Duration::from_secs(10)).await;
    assert_eq!(hello["message"], "connected", "{hello}");
    ws
}

/// The next JSON text message within `limit`.
async fn next_json(ws: &mut Ws, limit: Duration) -> serde_json::Value {
    use futures::StreamExt;
    use tokio_tungstenite::tungstenite::Message;
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        let msg = tokio::time::timeout_at(deadline, ws.next())
            .await
            .expect("a websocket message in time")
            .expect("websocket open")
            .expect("websocket frame");
        match msg {
            Message::Text(t) => return serde_json::from_str(t.as_str()).expect("JSON message"),
            Message::Close(c) => panic!("websocket closed: {c:?}"),
            _ => continue,
        }
    }
}

async fn subscribe(ws: &mut Ws, topic: &str) {
    use futures::SinkExt;
    ws.send(tokio_tungstenite::tungstenite::Message::text(
        json!({"op": "subscribe", "topic": topic, "id": 1}).to_string(),
    ))
    .await
    .unwrap();
    loop {
        let v = next_json(ws, Duration::from_secs(10)).await;
        if v["op"] == "status" && v["message"] == "subscribed" {
            assert_eq!(v["topic"], topic);
            return;
        }
    }
}

/// The next `event` of `kind` on `topic` (other messages skipped), within `limit`.
async fn next_event(ws: &mut Ws, topic: &str, kind: &str, limit: Duration) -> serde_json::Value {
    let deadline = Instant::now() + limit;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        assert!(
            !left.is_zero(),
            "no `{kind}` event on {topic} within {limit:?}"
        );
        let v = next_json(ws, left).await;
        if v["op"] == "event" && v["topic"] == topic && v["kind"] == kind {
            return v;
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn worker_events_reach_an_api_nodes_websocket_and_an_api_restart_leaves_workers_alone() {
    let Some(admin) = pg_url() else {
        eprintln!("ALPACA_TEST_POSTGRES_URL unset: skipped (scripts/pg-test.sh runs it)");
        return;
    };
    let url = fresh_database(&admin).await;
    let data = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut api = api_node(&url, data.path(), port);
    let mut ws = connect_ws(port).await;
    let (store, run, job) = queued_run(&url, 100).await;
    let topic = format!("runs/{run}");
    subscribe(&mut ws, &topic).await;
    let w = worker(&url, 10);

    // A worker's per-trajectory event, relayed by the API node from the event log.
    let ev = next_event(&mut ws, &topic, "trajectory", Duration::from_secs(120)).await;
    let idx = ev["data"]["idx"].as_u64().expect("slot index") as usize;
    assert_eq!(
        ev["data"]["trajectory_id"].as_str(),
        Some(alpaca::service::cluster::slot_trajectory_id(&run, idx, false).as_str()),
        "{ev}"
    );
    assert!(ev["data"]["actual"].is_object(), "{ev}");

    // kill -9 the API node mid-run: the worker carries on without it.
    assert_eq!(store.get_run(&run).await.unwrap().status, "running");
    api.kill().unwrap();
    api.wait().unwrap();
    drop(ws);
    let (_, at_kill) = store.count_run_items(&run).await.unwrap();
    let t0 = Instant::now();
    loop {
        let (_, done) = store.count_run_items(&run).await.unwrap();
        if done > at_kill {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no progress while the API node was down"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    // Restart it: the queued run's job is not marked interrupted, and a new run's
    // events reach a client of the restarted node.
    let port2 = free_port();
    let mut api2 = api_node(&url, data.path(), port2);
    let mut ws2 = connect_ws(port2).await;

    // A client that lost the first node resumes run 1's stream on the new one
    // after the last event it saw (its `log_seq`): the events of the downtime
    // are replayed, live ones follow, and over both it sees every trajectory of
    // the run exactly once.
    {
        use futures::SinkExt;
        let after = ev["log_seq"]
            .as_i64()
            .expect("a relayed event carries its log_seq");
        let mut ws3 = connect_ws(port2).await;
        ws3.send(tokio_tungstenite::tungstenite::Message::text(
            json!({"op": "subscribe", "topic": topic, "after": after}).to_string(),
        ))
        .await
        .unwrap();
        let mut idxs = vec![idx];
        let (mut replayed, mut resumed, mut last_seq) = (0usize, false, after);
        let deadline = Instant::now() + Duration::from_secs(240);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            assert!(
                !left.is_zero(),
                "run 1 did not finish on the resumed stream"
            );
            let v = next_json(&mut ws3, left).await;
            if v["op"] == "status" && v["message"] == "resumed" {
                assert_eq!(v["replayed"].as_u64(), Some(replayed as u64), "{v}");
                resumed = true;
                continue;
            }
            if v["op"] != "event" || v["topic"] != topic.as_str() {
                assert_ne!(v["op"], "lagged", "{v}");
                continue;
            }
            let seq = v["log_seq"].as_i64().expect("log_seq on a worker's event");
            assert!(seq > last_seq, "log_seq {seq} after {last_seq}: {v}");
            last_seq = seq;
            assert_eq!(v["replay"].as_bool().unwrap_or(false), !resumed, "{v}");
            if !resumed {
                replayed += 1;
            }
            match v["kind"].as_str() {
                Some("trajectory") => idxs.push(v["data"]["idx"].as_u64().unwrap() as usize),
                Some("status") if v["data"]["status"] == "succeeded" => break,
                _ => {}
            }
        }
        assert!(replayed > 0, "nothing replayed from the downtime");
        idxs.sort_unstable();
        assert_eq!(idxs, (0..100).collect::<Vec<_>>(), "each trajectory once");
    }
    assert_ne!(
        store.get_job(&job).await.unwrap().status,
        alpaca::store::JobStatus::Interrupted,
        "an API node's start must not interrupt the workers' job"
    );
    let (run2, job2) = {
        let (s, r, j) = queued_run(&url, 10).await;
        s.close().await;
        (r, j)
    };
    let topic2 = format!("runs/{run2}");
    subscribe(&mut ws2, &topic2).await;
    next_event(&mut ws2, &topic2, "trajectory", Duration::from_secs(180)).await;
    let done = next_event(&mut ws2, &topic2, "status", Duration::from_secs(120)).await;
    let done = if done["data"]["status"] == "running" {
        next_event(&mut ws2, &topic2, "status", Duration::from_secs(120)).await
    } else {
        done
    };
    assert_eq!(done["data"]["status"], "succeeded", "{done}");

    assert_eq!(
        wait_status(&store, &run, Duration::from_secs(60)).await,
        "succeeded"
    );
    for j in [&job, &job2] {
        wait_job_end(&store, j, Duration::from_secs(30)).await;
    }
    stop(vec![w]);
    api2.kill().unwrap();
    api2.wait().unwrap();
    assert_exactly_once(&store, &run, 100).await;
    assert_exactly_once(&store, &run2, 10).await;
    for j in [&job, &job2] {
        assert_eq!(
            store.get_job(j).await.unwrap().status,
            alpaca::store::JobStatus::Succeeded
        );
    }
}

// ---------------------------------------------------------------------------
// Jobs other than V&V runs: queued by an API node, run by workers
// ---------------------------------------------------------------------------

const TOKEN: &str = "cluster-test-token";

/// `alpaca worker` claiming only `kinds`.
fn job_worker(url: &str, kinds: &str) -> Child {
    worker_claiming(url, 5, Some(kinds))
}

/// POSTs `body` to the API node on `port`; the status and the JSON answer
/// (retried while the node starts, 60 s at most).
async fn post(port: u16, path: &str, body: &serde_json::Value) -> (u16, serde_json::Value) {
    let t0 = Instant::now();
    loop {
        let r = reqwest::Client::new()
            .post(format!("http://127.0.0.1:{port}/api/v1{path}"))
            .bearer_auth(TOKEN)
            .json(body)
            .send()
            .await;
        match r {
            Ok(r) => {
                let st = r.status().as_u16();
                return (st, r.json().await.unwrap_or(serde_json::Value::Null));
            }
            Err(e) => {
                assert!(
                    t0.elapsed() < Duration::from_secs(60),
                    "API node not up: {e}"
                );
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        }
    }
}

async fn get(port: u16, path: &str) -> (u16, serde_json::Value) {
    let r = reqwest::Client::new()
        .get(format!("http://127.0.0.1:{port}/api/v1{path}"))
        .bearer_auth(TOKEN)
        .send()
        .await
        .unwrap();
    let st = r.status().as_u16();
    (st, r.json().await.unwrap_or(serde_json::Value::Null))
}

/// Polls `GET /jobs/{id}` on the API node until the job is final (`limit`).
async fn api_job_end(port: u16, id: &str, limit: Duration) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        let (_, j) = get(port, &format!("/jobs/{id}")).await;
        if !matches!(j["status"].as_str(), Some("queued" | "running")) || t0.elapsed() > limit {
            return j;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// `alpaca serve --role api` with episodes chunks of `chunk`.
fn api_node_chunked(url: &str, data_dir: &std::path::Path, port: u16, chunk: usize) -> Child {
    Command::new(env!("CARGO_BIN_EXE_alpaca"))
        .args(["serve", "--role", "api", "--port", &port.to_string()])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("ALPACA__DATABASE__URL", url)
        .env("ALPACA__DATA_DIR", data_dir)
        .env("ALPACA__SERVER__TLS", "false")
        .env("ALPACA__AUTH__TOKENS", TOKEN)
        .env("ALPACA__CLUSTER__POLL_MS", "100")
        .env("ALPACA__CLUSTER__CHUNK", chunk.to_string())
        .env("ALPACA__LOG__LEVEL", "warn")
        .stdout(Stdio::null())
        .spawn()
        .expect("starting alpaca serve --role api")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_api_nodes_episodes_job_is_shared_by_two_workers_and_survives_a_kill() {
    let Some(admin) = pg_url() else {
        eprintln!("ALPACA_TEST_POSTGRES_URL unset: skipped (scripts/pg-test.sh runs it)");
        return;
    };
    let url = fresh_database(&admin).await;
    let data = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut api = api_node_chunked(&url, data.path(), port, 5);
    let n = 120;
    let (st, started) = post(
        port,
        "/apps/pusher/episodes",
        &json!({"policy": "random", "episodes": n, "seed": 9}),
    )
    .await;
    assert_eq!(st, 202, "{started}");
    let job = started["id"].as_str().expect("job id").to_string();
    let store = Store::connect_url(&url, 2, Duration::from_secs(10))
        .await
        .unwrap();
    let mut a = job_worker(&url, "episodes");
    let b = job_worker(&url, "episodes");
    // kill -9 worker a once the job is under way (some chunks done, some left).
    let t0 = Instant::now();
    loop {
        let c = store.task_counts(&job).await.unwrap();
        if c.done >= 2 && c.queued > 0 {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(180),
            "no progress: {c:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    a.kill().unwrap();
    a.wait().unwrap();
    let rec = api_job_end(port, &job, Duration::from_secs(240)).await;
    stop(vec![b]);
    api.kill().unwrap();
    api.wait().unwrap();
    assert_eq!(rec["status"], "succeeded", "{rec}");
    assert_eq!(rec["result"]["episodes"], n);
    let ids: Vec<String> = (0..n)
        .map(|i| alpaca::service::episodes::job_trajectory_id(&job, i))
        .collect();
    assert_eq!(rec["result"]["ids"], json!(ids));
    // Exactly n trajectories: each id once, none besides.
    let stored = store.list_trajectories("pusher", 10 * n).await.unwrap();
    assert_eq!(stored.len(), n, "exactly {n} trajectories");
    assert_eq!(store.trajectory_successes(&ids).await.unwrap().len(), n);
    let successes = stored.iter().filter(|t| t.outcome.success).count();
    assert_eq!(rec["result"]["successes"], successes);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_competency_build_queued_on_an_api_node_is_built_by_a_worker() {
    let Some(admin) = pg_url() else {
        eprintln!("ALPACA_TEST_POSTGRES_URL unset: skipped (scripts/pg-test.sh runs it)");
        return;
    };
    let url = fresh_database(&admin).await;
    let data = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut api = api_node_chunked(&url, data.path(), port, 10);
    // 2 × 30 episodes, small enough to be run by the API node directly.
    for seed in [1, 2] {
        let (st, r) = post(
            port,
            "/apps/pusher/episodes",
            &json!({"policy": "random", "episodes": 30, "seed": seed}),
        )
        .await;
        assert_eq!(st, 201, "{r}");
    }
    let (st, started) = post(
        port,
        "/apps/pusher/competency-models",
        &json!({"strategies": false, "max_depth": 2, "min_leaf": 10, "min_n": 30}),
    )
    .await;
    assert_eq!(st, 202, "{started}");
    let id = started["id"].as_str().unwrap().to_string();
    let (_, queued) = get(port, &format!("/jobs/{id}")).await;
    assert_eq!(queued["params"]["cluster"], true, "{queued}");
    let w = job_worker(&url, "competency_model");
    let rec = api_job_end(port, &id, Duration::from_secs(240)).await;
    stop(vec![w]);
    assert_eq!(rec["status"], "succeeded", "{rec}");
    assert_eq!(rec["result"]["model_id"], json!(id));
    let (st, model) = get(port, &format!("/apps/pusher/competency-models/{id}")).await;
    api.kill().unwrap();
    api.wait().unwrap();
    assert_eq!(st, 200, "{model}");
    assert_eq!(model["status"], "ready", "{model}");
}
