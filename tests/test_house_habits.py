"""The repository's habits stay in step: pre-commit runs exactly what ``make lint`` runs."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _lint_commands() -> list[str]:
    makefile = (ROOT / "Makefile").read_text()
    block = makefile.split("\nlint:", 1)[1].split("\n\n", 1)[0]
    # `ruff check .` there, the staged files here: the same tool and options
    return [
        re.sub(r"\s\.$", "", line.strip().replace("$(BIN)/", ""))
        for line in block.splitlines()[1:]
        if line.startswith("\t")
    ]


def test_pre_commit_runs_what_make_lint_runs() -> None:
    config = (ROOT / ".pre-commit-config.yaml").read_text()
    entries = [
        re.sub(r"\s--force-exclude\b", "", e).replace(".venv/bin/", "").strip()
        for e in re.findall(r"entry:\s*(.+)", config)
    ]
    lint = _lint_commands()
    assert lint, "no lint commands found in the Makefile"
    assert sorted(entries) == sorted(lint)
