-- Scale-out (issue 23): the work queue shared by worker nodes, and the event log
-- that carries a run's / job's stream events across nodes.
--
-- cluster_tasks: one chunk of a job (slots lo..hi of a V&V run). A worker claims a
-- queued task (or one whose lease expired: its worker died) by setting owner and
-- lease_until, renews the lease while it works (heartbeat), and marks it done.
-- attempts counts claims. UNIQUE (job_id, lo): a job's chunks are enqueued once.
CREATE TABLE cluster_tasks (
    id           TEXT PRIMARY KEY,
    job_id       TEXT NOT NULL,
    kind         TEXT NOT NULL,
    run_id       TEXT REFERENCES runs (id) ON DELETE CASCADE,
    lo           BIGINT NOT NULL,
    hi           BIGINT NOT NULL,
    status       TEXT NOT NULL,
    owner        TEXT,
    lease_until  BIGINT,
    attempts     BIGINT NOT NULL,
    error        TEXT,
    created_at   BIGINT NOT NULL,
    updated_at   BIGINT NOT NULL,
    UNIQUE (job_id, lo)
);
CREATE INDEX cluster_tasks_status ON cluster_tasks (status, created_at);
CREATE INDEX cluster_tasks_job ON cluster_tasks (job_id);

-- Stream events written by any node; seq orders them (a client resumes after a seq).
CREATE TABLE cluster_events (
    seq         INTEGER PRIMARY KEY AUTOINCREMENT,
    topic       TEXT NOT NULL,
    kind        TEXT NOT NULL,
    data        TEXT NOT NULL,
    node        TEXT NOT NULL,
    created_at  BIGINT NOT NULL
);
CREATE INDEX cluster_events_topic ON cluster_events (topic, seq);
