-- V&V harness (issue 18): one row per trajectory slot of a run. The prediction is
-- written (with made_at) before the episode is simulated; the trajectory link and
-- the actual outcome are filled in afterwards, so a run interrupted between the two
-- resumes with the stored prediction and never re-predicts after seeing anything.
-- runs.job_id names the job that last worked on the run (cancel, interrupted state).

ALTER TABLE runs ADD COLUMN job_id TEXT;

CREATE TABLE run_items (
    run_id         TEXT NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
    idx            BIGINT NOT NULL,
    condition      TEXT,
    scenario       TEXT NOT NULL,
    prediction     TEXT NOT NULL,
    made_at        BIGINT NOT NULL,
    trajectory_id  TEXT REFERENCES trajectories (id) ON DELETE SET NULL,
    actual         TEXT,
    completed_at   BIGINT,
    PRIMARY KEY (run_id, idx)
);
