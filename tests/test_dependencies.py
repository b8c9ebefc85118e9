"""Runtime dependencies are exactly what the runtime code imports; test-only ones sit in ``dev``."""

from __future__ import annotations

import ast
import re
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUNTIME_PACKAGES = ("icsrl_mav", "sim_vehicle")


def _requirement_names(requirements: list[str]) -> set[str]:
    return {re.split(r"[<>=!~\[; ]", r, maxsplit=1)[0].lower().replace("_", "-") for r in requirements}


def _imported_distributions() -> dict[str, set[str]]:
    """Third-party distribution -> the runtime files that import it."""
    dists = packages_distributions()
    local = set(RUNTIME_PACKAGES)
    found: dict[str, set[str]] = {}
    for package in RUNTIME_PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split(".")[0]
                    if top in local or top in sys.stdlib_module_names:
                        continue
                    for dist in dists.get(top, [top]):
                        found.setdefault(dist.lower().replace("_", "-"), set()).add(str(path.relative_to(ROOT)))
    return found


def test_runtime_dependencies_are_exactly_the_runtime_imports() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = _requirement_names(project["dependencies"])
    # Optional extras other than dev (e.g. `train`: tensorboard) may be imported, lazily, at run time.
    optional = set().union(
        *(_requirement_names(reqs) for name, reqs in project["optional-dependencies"].items() if name != "dev")
    )
    imported = _imported_distributions()
    # mavsdk-grpc ships the same top-level module name as mavsdk; only mavsdk matters here.
    missing = set(imported) - declared - optional
    unused = declared - set(imported)
    assert not missing, f"imported at runtime but not declared: { {d: sorted(imported[d]) for d in missing} }"
    assert not unused, f"declared runtime dependencies that no runtime module imports: {sorted(unused)}"


def test_dev_extra_holds_the_test_only_tools() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    dev = _requirement_names(project["optional-dependencies"]["dev"])
    assert {"pytest", "ruff", "nashpy", "pymap3d"} <= dev
