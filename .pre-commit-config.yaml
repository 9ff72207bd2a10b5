# pre-commit (https://pre-commit.com): `pre-commit install` once, then every commit runs
# what `make lint` runs, with the project's own pinned tools from .venv (make install).
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format --check
        entry: .venv/bin/ruff format --check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy (strict, whole project)
        entry: .venv/bin/mypy
        language: system
        pass_filenames: false
        types: [python]
      - id: lint-imports
        name: import layering (lint-imports)
        entry: .venv/bin/lint-imports
        language: system
        pass_filenames: false
        types: [python]
