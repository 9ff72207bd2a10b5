-- A failed plan may carry a structured hint beside its code and message (JSON, or NULL):
-- no_path's slope limit that would connect start and goal, so a client can offer it.
ALTER TABLE plans ADD COLUMN error_hint TEXT;
