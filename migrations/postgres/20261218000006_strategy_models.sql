-- Postgres copy of migrations/20261218000006_strategy_models.sql (every column type is portable here: TEXT, BIGINT).
-- Strategy builds (`POST /apps/{app}/strategies`, src/service/strategies.rs): one JSON
-- document per build, the record layout of src/store/records.rs (no links used).
CREATE TABLE strategy_models (
    id             TEXT PRIMARY KEY,
    app            TEXT NOT NULL,
    model_id       TEXT REFERENCES competency_models (id) ON DELETE SET NULL,
    run_id         TEXT REFERENCES runs (id) ON DELETE SET NULL,
    trajectory_id  TEXT REFERENCES trajectories (id) ON DELETE SET NULL,
    status         TEXT NOT NULL,
    data           TEXT NOT NULL,
    created_at     BIGINT NOT NULL,
    updated_at     BIGINT NOT NULL
);
CREATE INDEX strategy_models_app_created ON strategy_models (app, created_at);
