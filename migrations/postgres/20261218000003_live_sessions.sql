-- Postgres copy of migrations/20261218000003_live_sessions.sql (every column type is portable here: TEXT, BIGINT).
-- Durable live sessions (issue 21, item 5): one row per ET-GOA live session and one
-- per event it published on `live/{id}` (pre-mission and re-assessments, observations,
-- Surprise Index, triggers, errors, end), written before the event is published, so
-- a client that subscribes and then reads the history misses nothing. `summary` is
-- the session's last status document; a row left `starting`/`running` by a process
-- that is gone is marked `interrupted` when the next server starts.

CREATE TABLE live_sessions (
    id             TEXT PRIMARY KEY,
    app            TEXT NOT NULL,
    mode           TEXT NOT NULL,
    status         TEXT NOT NULL,
    scenario       TEXT NOT NULL,
    monitor        TEXT NOT NULL,
    summary        TEXT NOT NULL,
    trajectory_id  TEXT REFERENCES trajectories (id) ON DELETE SET NULL,
    created_at     BIGINT NOT NULL,
    updated_at     BIGINT NOT NULL
);

CREATE INDEX live_sessions_app_created ON live_sessions (app, created_at);
CREATE INDEX live_sessions_status ON live_sessions (status);

CREATE TABLE live_events (
    session_id  TEXT NOT NULL REFERENCES live_sessions (id) ON DELETE CASCADE,
    seq         BIGINT NOT NULL,
    t           BIGINT NOT NULL,
    kind        TEXT NOT NULL,
    data        TEXT NOT NULL,
    created_at  BIGINT NOT NULL,
    PRIMARY KEY (session_id, seq)
);
