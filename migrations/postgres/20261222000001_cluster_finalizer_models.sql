-- Postgres copy (same SQL). Scale-out (issue 23), second step.
--
-- jobs.finalizer / finalize_until: the lease on a queued job's finalization (its
-- report and final status). The worker that finishes a job's last chunk claims it;
-- another worker (or an idle one finding an orphan) finalizes only once that lease
-- expired, so a run is finalized once, not once per worker that saw it complete.
ALTER TABLE jobs ADD COLUMN finalizer TEXT;
ALTER TABLE jobs ADD COLUMN finalize_until BIGINT;

-- The served world-model version of each application and artefact
-- (`pwm` / `pwm-stochastic`), written by the node that installed it. Every node
-- serves this version (its files under `<models>/<app>/versions/<version>/` of the
-- shared models directory), whatever the node installed or loaded before.
CREATE TABLE served_models (
    app           TEXT NOT NULL,
    artefact      TEXT NOT NULL,
    version       TEXT NOT NULL,
    node          TEXT NOT NULL,
    installed_at  BIGINT NOT NULL,
    PRIMARY KEY (app, artefact)
);

CREATE INDEX cluster_events_created ON cluster_events (created_at);
