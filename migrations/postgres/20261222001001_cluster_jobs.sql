-- Postgres copy. Scale-out (issue 23): every background job kind can be queued for worker nodes.
--
-- jobs.cancel_requested_at: a `POST /jobs/{id}/cancel` on an API node for a job a
-- worker runs is recorded here (µs since the epoch); the worker polls it.
-- cluster_tasks.result: what one finished chunk produced (an episodes chunk's
-- counts, a build's result document); the job's result is made from them.
ALTER TABLE jobs ADD COLUMN cancel_requested_at BIGINT;
ALTER TABLE cluster_tasks ADD COLUMN result TEXT;
