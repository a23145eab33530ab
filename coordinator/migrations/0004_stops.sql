-- Every wall-clock stop of a task (`dispatch::WALL_CLOCK_STOPS`). A stop is not a result,
-- so it is not an evaluation; it is kept so that a restarted coordinator counts a task's
-- stops as the one before it did, and so that status and the report can say how often a
-- run's workers were too slow for its limit. A task's last stop may also be its result:
-- the evaluation then records it as a failure.
CREATE TABLE stops (
    run_id      INTEGER NOT NULL REFERENCES runs(id),
    generation  INTEGER NOT NULL,
    idx         INTEGER NOT NULL,
    stop        INTEGER NOT NULL,
    worker      TEXT NOT NULL,
    seconds     REAL NOT NULL,
    reason      TEXT NOT NULL,
    stopped_at  TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    PRIMARY KEY (run_id, generation, idx, stop)
);

-- A restarted coordinator numbers a task's attempts on from the lease log
-- (`Store::attempts`), which grows with every hand-out of every run.
CREATE INDEX leases_by_task ON leases (run_id, generation, idx);
