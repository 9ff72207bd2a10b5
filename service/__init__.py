"""ridgevalley service: CLI, REST API, jobs and storage around `planner` and `mavlink`."""
