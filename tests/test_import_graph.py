"""The import graph of ``icsrl_mav`` and ``sim_vehicle``, built from the source with ``ast``: no import
cycles (function-level imports included), nothing outside the command line imports it, and parts of
a size one can read (no function over 150 lines outside argparse tables, no class over 450 lines).

Nodes are modules; a package is the node of its ``__init__.py``. Every ``import`` and ``from ... import``
anywhere in a file counts (module level, inside functions, under ``TYPE_CHECKING``); relative imports are
resolved; ``from pkg import name`` is an edge to ``pkg.name`` when that is a module, else to ``pkg``.
Importing ``pkg.sub`` is an edge to ``pkg.sub`` only, not to ``pkg`` (Python runs ``pkg/__init__.py``
first, but counting that would turn every ``__init__`` that re-exports its submodules into a false
cycle); importing ``pkg`` itself, or a name that ``pkg/__init__.py`` defines, is an edge to ``pkg``.
Modules imported by a name computed at run time (``importlib.import_module``: cli.py's commands,
the factories of methods.py's registry) are not in the graph."""

from __future__ import annotations

import ast
import itertools
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("icsrl_mav", "sim_vehicle")
MAX_CLASS_LINES = 450
MAX_FUNCTION_LINES = 150
# The command line: what only the command line (and ``python -m icsrl_mav``) may import.
COMMAND_LINE = ("icsrl_mav.cli", "icsrl_mav.commands")
COMMAND_LINE_USERS = (*COMMAND_LINE, "icsrl_mav.__main__")
# Calls that make an argparse table: a function made mostly of them may be long.
ARGPARSE_CALLS = frozenset(
    {
        "add_argument",
        "add_argument_group",
        "add_mutually_exclusive_group",
        "add_parser",
        "add_subparsers",
        "set_defaults",
    }
)
ARGPARSE_SHARE = 0.75


@dataclass(frozen=True)
class Source:
    name: str  # dotted module name; a package is named without ``.__init__``
    path: Path
    tree: ast.Module

    @property
    def is_package(self) -> bool:
        return self.path.name == "__init__.py"

    @property
    def where(self) -> str:
        return str(self.path.relative_to(ROOT))


def _sources() -> dict[str, Source]:
    out = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            name = ".".join(parts)
            out[name] = Source(name, path, ast.parse(path.read_text(), filename=str(path)))
    return out


def _imported(source: Source, node: ast.Import | ast.ImportFrom, modules: set[str]) -> set[str]:
    """The local modules that one import statement of ``source`` imports."""

    def known(name: str) -> str | None:
        """``name`` if it is a module of ours, else its longest prefix that is (``pkg.mod.attr`` -> ``pkg.mod``)."""
        parts = name.split(".")
        while parts and ".".join(parts) not in modules:
            parts.pop()
        return ".".join(parts) or None

    if isinstance(node, ast.Import):
        found = {known(a.name) for a in node.names}
    else:
        base = node.module or ""
        if node.level:
            package = source.name.split(".") if source.is_package else source.name.split(".")[:-1]
            package = package[: len(package) - (node.level - 1)]
            base = ".".join([*package, *([node.module] if node.module else [])])
        found = set()
        for alias in node.names:
            sub = f"{base}.{alias.name}"
            found.add(sub if sub in modules else known(base))
    return {m for m in found if m and m != source.name}


def _graph(sources: dict[str, Source]) -> dict[str, dict[str, int]]:
    """module -> {module it imports: line of the first such import}."""
    modules = set(sources)
    graph: dict[str, dict[str, int]] = {}
    for name, source in sources.items():
        edges: dict[str, int] = {}
        for node in ast.walk(source.tree):
            if isinstance(node, ast.Import | ast.ImportFrom):
                for dep in _imported(source, node, modules):
                    edges[dep] = min(edges.get(dep, node.lineno), node.lineno)
        graph[name] = edges
    return graph


def _strongly_connected(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """Tarjan's components of more than one module (no module imports itself: ``_imported`` drops it)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(start: str) -> None:
        # Iterative, so that a deep chain of imports cannot hit the recursion limit.
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, deps = work[-1]
            for dep in deps:
                if dep not in index:
                    index[dep] = low[dep] = len(index)
                    stack.append(dep)
                    on_stack.add(dep)
                    work.append((dep, iter(sorted(graph[dep]))))
                    break
                if dep in on_stack:
                    low[node] = min(low[node], index[dep])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        components.append(sorted(component))

    for name in sorted(graph):
        if name not in index:
            visit(name)
    return components


def _shortest_cycle(graph: dict[str, dict[str, int]], start: str, within: set[str]) -> list[str]:
    """The shortest chain ``start -> ... -> start`` inside one component (breadth first)."""
    came_from: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following = []
        for node in frontier:
            for dep in sorted(graph[node]):
                if dep not in within:
                    continue
                if dep == start:
                    chain = [node]
                    while chain[-1] != start:
                        chain.append(came_from[chain[-1]])
                    return [*reversed(chain), start]
                if dep not in came_from:
                    came_from[dep] = node
                    following.append(dep)
        frontier = following
    raise AssertionError(f"{start} is in a component but on no cycle")


def _cycles(graph: dict[str, dict[str, int]]) -> list[str]:
    """Each cycle as ``a -> b -> a`` with the line of each import: the shortest one through every module
    of every component, each cycle once."""
    found: dict[frozenset[tuple[str, str]], str] = {}
    for component in _strongly_connected(graph):
        for start in component:
            chain = _shortest_cycle(graph, start, set(component))
            edges = frozenset(itertools.pairwise(chain))
            if edges not in found:
                steps = [f"{a} (line {graph[a][b]})" for a, b in itertools.pairwise(chain)]
                found[edges] = " -> ".join([*steps, chain[-1]])
    return sorted(found.values())


def _is_argparse_table(function: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    """Whether most of the function's lines are statements that call ``add_argument`` and its kin."""
    table_lines: set[int] = set()
    for node in ast.walk(function):
        if isinstance(node, ast.Expr | ast.Assign | ast.AnnAssign | ast.Return) and any(
            isinstance(call, ast.Call) and isinstance(call.func, ast.Attribute) and call.func.attr in ARGPARSE_CALLS
            for call in ast.walk(node)
        ):
            table_lines.update(range(node.lineno, node.end_lineno + 1))  # type: ignore[operator]
    body_lines = function.end_lineno - function.body[0].lineno + 1  # type: ignore[operator]
    return len(table_lines) >= ARGPARSE_SHARE * body_lines


def test_no_import_cycles_function_level_imports_included() -> None:
    cycles = _cycles(_graph(_sources()))
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_nothing_outside_the_command_line_imports_it() -> None:
    """Neither the vehicle nor the core imports ``icsrl_mav.cli`` or ``icsrl_mav.commands``."""
    sources = _sources()

    def in_command_line(name: str, roots: tuple[str, ...]) -> bool:
        return any(name == root or name.startswith(f"{root}.") for root in roots)

    bad = [
        f"{sources[name].where}:{line} imports {dep}"
        for name, edges in sorted(_graph(sources).items())
        if not in_command_line(name, COMMAND_LINE_USERS)
        for dep, line in sorted(edges.items())
        if in_command_line(dep, COMMAND_LINE)
    ]
    assert not bad, "imports into the command line:\n" + "\n".join(bad)


def test_no_class_over_450_lines_and_no_function_over_150_lines_outside_argparse_tables() -> None:
    too_long = []
    for source in _sources().values():
        for node in ast.walk(source.tree):
            if isinstance(node, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
                lines = node.end_lineno - node.lineno + 1  # type: ignore[operator]
                limit = MAX_CLASS_LINES if isinstance(node, ast.ClassDef) else MAX_FUNCTION_LINES
                if lines > limit and (isinstance(node, ast.ClassDef) or not _is_argparse_table(node)):
                    too_long.append(f"{source.where}:{node.lineno} {node.name}: {lines} lines (limit {limit})")
    assert not too_long, "too long:\n" + "\n".join(too_long)


def _graph_of(files: dict[str, str]) -> dict[str, dict[str, int]]:
    sources = {}
    for relative, text in files.items():
        path = ROOT / relative
        parts = list(Path(relative).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        sources[".".join(parts)] = Source(".".join(parts), path, ast.parse(text))
    return _graph(sources)


def test_the_graph_resolves_relative_imports_submodules_and_package_names() -> None:
    """The rules above are only as good as the edges: check them on made-up packages."""
    graph = _graph_of(
        {
            "p/__init__.py": "from .a import f\nfrom p import b\n",
            "p/a.py": "def g():\n    from . import b\n    from .b import h\n",
            "p/b.py": "import p.c.d\nfrom ..p import c\n",
            "p/c/__init__.py": "from .d import x\nfrom . import e\n",
            "p/c/d.py": "import os\nfrom ...p.c import d\n",
            "p/c/e.py": "from .d import x\n",
        }
    )
    assert graph == {
        "p": {"p.a": 1, "p.b": 2},
        "p.a": {"p.b": 2},
        "p.b": {"p.c.d": 1, "p.c": 2},
        "p.c": {"p.c.d": 1, "p.c.e": 2},
        "p.c.d": {},
        "p.c.e": {"p.c.d": 1},
    }
    # An __init__ that re-exports its submodules makes no cycle with them ...
    assert _cycles(graph) == []
    # ... but a submodule that asks its package for a name the __init__ defines does.
    graph = _graph_of({"q/__init__.py": "from .a import f\nVERSION = 1\n", "q/a.py": "from q import VERSION\n"})
    assert _cycles(graph) == ["q (line 1) -> q.a (line 1) -> q"]


def test_an_argparse_table_may_be_long_and_other_functions_may_not() -> None:
    table = "def build(p):\n    p.add_argument('--x')\n" + "    p.add_argument(\n        '--y',\n    )\n" * 60
    other = "def run(x):\n    p.add_argument('--x')\n" + "    x = x + 1\n" * 60
    assert _is_argparse_table(ast.parse(table).body[0])  # type: ignore[arg-type]
    assert not _is_argparse_table(ast.parse(other).body[0])  # type: ignore[arg-type]
