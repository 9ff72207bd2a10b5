"""The app factory, its lifespan, and ``python -m service.main --dump-openapi``.

Nothing runs at import: :func:`create_app` builds an app for the settings it is given
(tests pass their own), and the lifespan opens the store, migrates it, prunes the stage
cache and starts the job runner.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import AsyncIterator, Sequence
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import anyio.to_thread
from fastapi import FastAPI
from fastapi_offline import FastAPIOffline

from planner import ALGORITHM_VERSION
from service.api.errors import install_error_handlers
from service.api.gate import GateMiddleware
from service.api.limits import BodyLimitMiddleware
from service.api.router import api_router, operation_id
from service.api.routes import ui
from service.config import Settings, get_settings
from service.replan.loop import replan_loop
from service.schemas import Problem
from service.storage.codec import CODEC_VERSION
from service.storage.store import Store
from service.work.runner import JobRunner

log = logging.getLogger(__name__)

DESCRIPTION = """\
Tactical ridge/valley path planning as a service: upload a terrain tile, queue plans
(covert: keep to the valleys; surveil: keep to the ridges), read their progress and
results, download the missions or upload them to a configured vehicle.

Authentication: `Authorization: Bearer <operator token>` on every route except
`/v1/health` (a service started without tokens is in open development mode, on
127.0.0.1 only). Errors are RFC 9457 `application/problem+json` with a stable `code`.
"""


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the ASGI app for `settings` (default: from the environment)."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        with Store.open(settings.database_path, busy_timeout_s=settings.busy_timeout_s) as store:
            version = await anyio.to_thread.run_sync(store.migrate)
            pruned = await anyio.to_thread.run_sync(
                lambda: store.cache_prune(
                    algorithm_version=ALGORITHM_VERSION,
                    codec_version=CODEC_VERSION,
                    max_bytes=settings.cache_max_bytes,
                )
            )
            log.info(
                "database %s at schema %d; %d stale cache entries pruned",
                settings.database_path,
                version,
                pruned,
            )
            async with JobRunner(settings, store) as jobs, replan_loop(settings, store, jobs):
                app.state.store, app.state.jobs = store, jobs
                yield

    # fastapi-offline: /docs (Swagger UI) and /redoc from assets in the package, not a CDN,
    # so the page that may hold an operator's token runs no third-party script, and the
    # docs work air-gapped.
    app = FastAPIOffline(
        title="ridgevalley",
        version="1",
        description=DESCRIPTION,
        lifespan=lifespan,
        generate_unique_id_function=operation_id,
    )
    app.state.settings = settings
    app.include_router(api_router, prefix="/v1")
    app.include_router(ui.router)  # the operator page: /, /static/..., /ui/config.json
    install_error_handlers(app)
    app.add_middleware(BodyLimitMiddleware, max_body_bytes=settings.max_body_bytes)
    # added last, so it runs first: refusals cost nothing, not even reading the body
    app.add_middleware(GateMiddleware, settings=settings)
    _add_problem_schema(app)
    return app


def _add_problem_schema(app: FastAPI) -> None:
    """Put the Problem schema into the OpenAPI components (routes reference it)."""
    original = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = original()
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            problem = Problem.model_json_schema(ref_template="#/components/schemas/{model}")
            components.update(problem.pop("$defs", {}))
            components["Problem"] = problem
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def openapi_document() -> dict[str, Any]:
    """Return the OpenAPI document of the app (independent of any settings' values)."""
    return create_app(Settings(database_path=Path("unused.sqlite3"))).openapi()


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m service.main --dump-openapi [-o FILE]``."""
    parser = argparse.ArgumentParser(prog="python -m service.main")
    parser.add_argument("--dump-openapi", action="store_true", help="print the OpenAPI JSON")
    parser.add_argument("-o", "--output", type=Path, help="write it to this file instead")
    args = parser.parse_args(argv)
    if not args.dump_openapi:
        parser.error("nothing to do: use --dump-openapi (ridgevalley serve runs the service)")
    text = json.dumps(openapi_document(), indent=2, ensure_ascii=False) + "\n"
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
