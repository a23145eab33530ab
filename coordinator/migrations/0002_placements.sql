-- Scene bundles that placement problems name, as their files' bytes (gzip JSON), by the
-- digest of the uncompressed JSON; workers fetch them.
CREATE TABLE scenes (
    digest      TEXT PRIMARY KEY,
    bundle      BLOB NOT NULL,
    created_at  TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);

-- What an evaluator reports beside the objectives (JSON), e.g. a placement's status,
-- Dice, RMS distances and timings.
ALTER TABLE evaluations ADD COLUMN details TEXT;
