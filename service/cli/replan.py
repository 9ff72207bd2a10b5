"""``ridgevalley replan --once``: re-plan standing missions on new terrain, then exit.

For cron or a systemd timer; ``ridgevalley serve`` runs the same job on an interval
when ``replan_interval_s`` is set. Settings come from the environment, ``--config``
and these options, like ``serve``. Exit status: 0 when the run finished (or another
runner held the lock, so there was nothing to do), 4 when plans were still pending at
``replan_timeout_s`` (the next run settles them), 1 when the run failed, 2 for bad
settings. Also runnable as ``python -m service.cli.replan``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from service.config import Settings, SettingsError, load_settings, settings_help
from service.storage.store import Store
from service.work.dask import check_installed

EXIT = {"done": 0, "locked": 0, "incomplete": 4, "failed": 1, "interrupted": 1}


def _settings(args: argparse.Namespace) -> Settings:
    config = Path(args.config) if args.config is not None else None
    settings = load_settings(
        config,
        database_path=args.db,
        workers=args.workers,
        terrain_inbox=args.inbox,
        replan_webhook_url=args.webhook,
        dask_scheduler=args.dask_scheduler,
    )
    if settings.dask_scheduler is not None:
        check_installed()
    return settings


def summary_lines(report: dict[str, Any]) -> list[str]:
    """Return the job's output for people: one line per event."""
    if report["status"] == "locked":
        holder = report.get("lock") or {}
        return [f"another re-plan run holds the lock (pid {holder.get('pid')}); nothing done"]
    lines = [f"re-plan run {report['run_id']}: {report['status']}"]
    inbox = report.get("inbox", {})
    if inbox.get("error"):
        lines.append(f"  inbox: {inbox['error']}")
    lines += [f"  ingested {f['name']} as tile {f['tile_id']}" for f in inbox.get("ingested", [])]
    lines += [
        f"  QUARANTINED {f['name']}: [{f['code']}] {f['detail']}"
        for f in inbox.get("quarantined", [])
    ]
    lines += [f"  new terrain: tile {t}" for t in report.get("terrain_registered", [])]
    lines += [f"  re-queued orphaned plan {p}" for p in report.get("recovered_plans", [])]
    lines += [
        f"  queued mission {q['mission_id']} revision {q['revision']} on tile {q['tile_id']}"
        for q in report.get("queued", [])
    ]
    for s in report.get("settled", []):
        head = f"  mission {s['mission_id']} revision {s['revision']}: {s['status']}"
        change = s.get("change")
        if s["status"] == "failed":
            head += f" [{s['error_code']}]"
        elif change:
            head += (
                f", {'CHANGED' if change['changed'] else 'unchanged'}: moved max "
                f"{change['max_distance_m']:.1f} m, mean {change['mean_distance_m']:.1f} m, "
                f"length {change['length_m']['change']:+.1f} m"
            )
        lines.append(head)
    lines += [
        f"  skipped mission {s['mission_id']}: {s['reason']}" for s in report.get("skipped", [])
    ]
    webhook = report.get("webhook", {})
    if webhook.get("error"):
        lines.append(f"  webhook failed: {webhook['error']}")
    if report.get("error"):
        lines.append(f"  error [{report['error']['code']}]: {report['error']['detail']}")
    return lines


def cmd_replan(args: argparse.Namespace) -> int:
    """Run the re-plan job once and print what it did."""
    from service.replan.loop import run_once

    if not args.once:
        raise SettingsError(
            "give --once (cron/systemd), or set replan_interval_s and run `ridgevalley serve`"
        )
    settings = _settings(args)
    with Store.open(settings.database_path, busy_timeout_s=settings.busy_timeout_s) as store:
        store.migrate()
        report = asyncio.run(run_once(settings, store))
    if args.json:
        sys.stdout.write(json.dumps(report, indent=2) + "\n")
    else:
        sys.stdout.write("\n".join(summary_lines(report)) + "\n")
    sys.stdout.flush()
    return EXIT.get(report["status"], 1)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``replan`` options to `parser`."""
    parser.add_argument("--once", action="store_true", help="run the job once, then exit")
    parser.add_argument("--db", help="SQLite database file (default var/ridgevalley.sqlite3)")
    parser.add_argument("--workers", type=int, help="planning worker processes (default 2)")
    parser.add_argument(
        "--dask-scheduler",
        metavar="ADDRESS",
        help="fan the plans out on this Dask cluster (tcp://HOST:PORT or tls://HOST:PORT)",
    )
    parser.add_argument("--inbox", help="folder of new DEM files (default: replan setting)")
    parser.add_argument("--webhook", help="URL to POST the run's new revisions to")
    parser.add_argument("--config", help="TOML file of settings")
    parser.add_argument("--json", action="store_true", help="print the run's report as JSON")
    parser.set_defaults(handler=cmd_replan)


def register(subparsers: Any) -> None:
    """Add ``replan`` to the ``ridgevalley`` subcommands."""
    add_arguments(
        subparsers.add_parser(
            "replan",
            help="re-plan standing missions on new terrain (cron: replan --once)",
            epilog=settings_help(),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``replan`` on its own (``python -m service.cli.replan``)."""
    import logging

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    parser = argparse.ArgumentParser(prog="ridgevalley replan")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return cmd_replan(args)
    except SettingsError as exc:
        sys.stderr.write(f"error [{exc.code}]: {exc}\n")
        return 2


if __name__ == "__main__":
    sys.exit(main())
