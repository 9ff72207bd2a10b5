-- A re-plan run that reaches its time limit with plans still pending ends 'incomplete'
-- (exit status 4); 0003's CHECK did not allow it, so finishing such a run failed and left
-- the run 'running' and the lock held. SQLite cannot alter a CHECK: rebuild the table.
CREATE TABLE replan_runs_new (
    id          TEXT PRIMARY KEY,
    started_at  REAL NOT NULL,
    finished_at REAL,
    status      TEXT NOT NULL
                CHECK (status IN ('running', 'done', 'incomplete', 'failed', 'interrupted')),
    report      TEXT NOT NULL DEFAULT '{}'
);
INSERT INTO replan_runs_new (id, started_at, finished_at, status, report)
    SELECT id, started_at, finished_at, status, report FROM replan_runs;
DROP TABLE replan_runs;
ALTER TABLE replan_runs_new RENAME TO replan_runs;
CREATE INDEX replan_runs_started ON replan_runs (started_at);
