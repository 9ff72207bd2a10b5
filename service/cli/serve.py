"""``ridgevalley serve``: run the planning service (uvicorn, embedded SQLite, local workers).

Settings come from the environment (``RIDGEVALLEY_*``), an optional TOML file
(``--config``) and these options, the options winning. Also runnable on its own as
``python -m service.cli.serve``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from service.config import Settings, SettingsError, load_settings, settings_help
from service.work.dask import check_installed


def _settings(args: argparse.Namespace) -> Settings:
    config = Path(args.config) if args.config is not None else None
    settings = load_settings(
        config,
        host=args.host,
        port=args.port,
        database_path=args.db,
        workers=args.workers,
        dask_scheduler=args.dask_scheduler,
    )
    if settings.dask_scheduler is not None:
        check_installed()
    return settings


def bind_host(host: str) -> str:
    """Return `host` as the server binds it: ``[::1]`` (as URLs write it) is ``::1``."""
    return host.strip().strip("[]")


def banner(settings: Settings) -> str:
    """Return the start-up lines: where the service listens and how it authenticates."""
    bind = bind_host(settings.host)
    url = f"http://{'[' + bind + ']' if ':' in bind else bind}:{settings.port}"
    if settings.auth_mode == "open":
        auth = (
            "auth: OPEN development mode (no tokens configured): any local client may use "
            f"the API; it listens on {settings.host} only. Set RIDGEVALLEY_TOKENS for real use."
        )
    else:
        auth = f"auth: bearer tokens ({len(settings.tokens)} operator(s) configured)"
    vehicles = ", ".join(sorted(settings.vehicles)) or "none configured"
    if settings.dask_scheduler is None:
        runs = f"workers: {settings.workers}"
    else:
        runs = f"plans run on the Dask scheduler {settings.dask_scheduler}"
    return (
        f"ridgevalley service on {url}/v1 (API docs: {url}/docs)\n"
        f"{auth}\n"
        f"database: {settings.database_path.resolve()}; {runs}; vehicles: {vehicles}\n"
    )


def cmd_serve(args: argparse.Namespace) -> int:
    """Start the service and block until it is stopped (Ctrl-C)."""
    import uvicorn

    from service.main import create_app

    settings = _settings(args)
    sys.stdout.write(banner(settings))
    sys.stdout.flush()
    uvicorn.run(
        create_app(settings),
        host=bind_host(settings.host),
        port=settings.port,
        log_level=args.log_level,
        timeout_graceful_shutdown=10,
    )
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``serve`` options to `parser`."""
    parser.add_argument("--host", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="TCP port (default 8000)")
    parser.add_argument("--db", help="SQLite database file (default var/ridgevalley.sqlite3)")
    parser.add_argument("--workers", type=int, help="planning worker processes (default 2)")
    parser.add_argument(
        "--dask-scheduler",
        metavar="ADDRESS",
        help="plan on this Dask cluster (tcp://HOST:PORT or tls://HOST:PORT) instead of "
        "local workers",
    )
    parser.add_argument("--config", help="TOML file of settings (tokens, vehicles, limits)")
    parser.add_argument(
        "--log-level",
        default="info",
        choices=["critical", "error", "warning", "info", "debug"],
        help="server log level (default %(default)s)",
    )
    parser.set_defaults(handler=cmd_serve)


def register(subparsers: Any) -> None:
    """Add ``serve`` to the ``ridgevalley`` subcommands."""
    add_arguments(
        subparsers.add_parser(
            "serve",
            help="run the planning service (REST API, SQLite, worker pool)",
            epilog=settings_help(),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``serve`` on its own (``python -m service.cli.serve``)."""
    parser = argparse.ArgumentParser(
        prog="ridgevalley serve",
        epilog=settings_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return cmd_serve(args)
    except SettingsError as exc:
        sys.stderr.write(f"error [{exc.code}]: {exc}\n")
        return 2


if __name__ == "__main__":
    sys.exit(main())
