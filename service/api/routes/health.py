"""``/v1/health``: liveness and what the service runs with (no authentication needed)."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from fastapi import APIRouter

from planner import ALGORITHM_VERSION
from service.api.deps import JobsDep, SettingsDep, StoreDep
from service.schemas import ExecutorPublic, HealthPublic

router = APIRouter(tags=["health"])


def _version() -> str:
    try:
        return version("ridgevalley")
    except PackageNotFoundError:
        return "unknown"


@router.get("/health")
def health(settings: SettingsDep, store: StoreDep, jobs: JobsDep) -> HealthPublic:
    """Report liveness, auth mode, schema version, workers, executor, plans and cache size."""
    return HealthPublic(
        status="ok",
        version=_version(),
        algorithm_version=ALGORITHM_VERSION,
        auth=settings.auth_mode,
        schema_version=store.schema_version(),
        workers=jobs.workers,
        busy_workers=jobs.busy,
        executor=ExecutorPublic(**jobs.executor_info()),
        plans=store.count_by_status(),
        cache=store.cache_stats(),
    )
