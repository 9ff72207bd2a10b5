"""The layering of the packages, checked on the source itself."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = ("planner", "mavlink")
FORBIDDEN_IN_CORE = {
    "planner": {
        "service",
        "mavlink",
        "sqlite3",
        "socket",
        "subprocess",
        "pymavlink",
        "fastapi",
        "pydantic",
        "uvicorn",
        "starlette",
        "requests",
        "urllib",
        "http",
        "asyncio",
    },
    "mavlink": {"service", "planner", "fastapi", "pydantic", "uvicorn", "starlette", "sqlite3"},
}


def imports_of(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", ["planner", "mavlink", "service"])
def test_packages_are_ours_not_pypi_namesakes(package):
    """PyPI has distributions named planner, service and mavlink: ours must win."""
    module = importlib.import_module(package)
    assert module.__file__ is not None
    assert Path(module.__file__).resolve().is_relative_to(ROOT)


@pytest.mark.parametrize("package", CORE)
def test_core_packages_import_no_framework_or_io(package):
    for path in sorted((ROOT / package).rglob("*.py")):
        bad = imports_of(path) & FORBIDDEN_IN_CORE[package]
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_planner_never_opens_files():
    for path in sorted((ROOT / "planner").rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                func = node.func
                if isinstance(func, ast.Name):
                    bad = func.id in {"open", "print"}
                    name = func.id
                else:
                    name = getattr(func, "attr", "")
                    owner = getattr(func.value, "id", "") if isinstance(func, ast.Attribute) else ""
                    # memfile.open() is an in-memory file; rasterio.open(path) is the disk
                    bad = name in {"read_bytes", "read_text", "write_bytes", "write_text"} or (
                        name == "open" and owner in {"rasterio", "io", "os", "gzip", "builtins"}
                    )
                assert not bad, f"{path.relative_to(ROOT)}:{node.lineno} calls {name}()"


def dotted_imports_of(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


HTTP_FREE_WINGS = ("work", "storage", "replan", "render")


@pytest.mark.parametrize("wing", HTTP_FREE_WINGS)
def test_service_wings_below_the_api_speak_no_http(wing):
    """Ingest, workers, storage, re-planning and pictures raise domain errors, not HTTP ones."""
    files = sorted((ROOT / "service" / wing).rglob("*.py"))
    assert files, f"service/{wing} is empty"
    for path in files:
        bad = {
            name
            for name in dotted_imports_of(path)
            if name.split(".")[0] in {"fastapi", "starlette", "uvicorn"}
            or name.startswith("service.api")
            or name.startswith("service.cli")
        }
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_no_module_imports_a_route_but_the_router():
    for path in sorted((ROOT / "service").rglob("*.py")):
        routes = {n for n in dotted_imports_of(path) if n.startswith("service.api.routes")}
        if path.parent.name == "routes" or path.name in {"router.py", "main.py"}:
            continue
        assert not routes, f"{path.relative_to(ROOT)} imports a route: {sorted(routes)}"
