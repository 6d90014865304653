"""Imports run downward only, the pure packages stay pure, and no module changes global state at import.

The layers of `planner_controller/` (docs/architecture.md, "The tree"), lowest first:

| layer | unit | job |
|---|---|---|
| 0 | `exits.py`, `grid.py`, `stats.py`, `bounded.py` | how a run ends; grid geometry; timing; caps on a mission |
| 1 | `plan.py` | the handoff: the route the planner gives the controller |
| 2 | `planning/`, `control/` | the discrete planner and the continuous control, pure; neither imports the other |
| 3 | `scenario.py` | the scenario file, read and checked |
| 4 | `flight/` | the clock drivers, the plant link, the run folder, metrics, figures, replay |
| 5 | `studies/` | tuning, sweeps, experiments, their reports |
| 6 | `api.py` | the Python API |
| 7 | `cli.py` | the command line |
| 8 | `__main__.py` | `python -m planner_controller` |

A module may import its own unit and any unit of a lower layer, never a higher one nor a sibling of its own
layer. The package's `__init__.py` is the API's facade: it imports the API lazily (PEP 562), so at module
level it imports nothing of the package and every module may `import planner_controller` (for `version()`).
The pure units (`PURE`) import, directly or through what they import, no sockets, threads, processes, event
loops, plotting, run-folder writers or Dask, and open no files. No module of the package plots or changes
global state (the garbage collector, signal handlers, logging, warnings, the environment, the matplotlib
backend) when it is imported. Imports under `if TYPE_CHECKING:` count for the layers only.

The checker reads the code with `ast`; it imports nothing of what it checks. `test_the_checker_*` plant bad
imports in a synthetic tree and expect them found.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import networkx as nx

REPO = Path(__file__).resolve().parent.parent
PACKAGE = "planner_controller"
LAYERS = {"exits": 0, "grid": 0, "stats": 0, "bounded": 0, "plan": 1, "planning": 2, "control": 2,
          "scenario": 3, "flight": 4, "studies": 5, "api": 6, "cli": 7, "__main__": 8}
PURE = ("exits", "grid", "stats", "plan", "planning", "control")
BANNED = {  # top-level modules a pure unit must not reach, with why
    "socket": "a socket", "ssl": "a socket", "selectors": "a socket", "http": "a socket", "urllib": "a socket",
    "threading": "a thread", "_thread": "a thread", "concurrent": "a thread or process pool",
    "multiprocessing": "a process", "subprocess": "a process", "asyncio": "an event loop",
    "matplotlib": "plotting", "rerun": "plotting (Rerun)", "pyarrow": "a run-folder writer",
    "dask": "a Dask cluster", "distributed": "a Dask cluster", "fmpy": "the plant's FMU", "tqdm": "a progress bar",
}
FILE_CALLS = {"open", "write_text", "write_bytes", "mkdir", "makedirs", "touch", "unlink", "rmtree"}
STATE_CALLS = {  # module-level calls that change the process's state, by the dotted name called
    "matplotlib.use", "gc.freeze", "gc.disable", "gc.enable", "gc.set_threshold", "gc.callbacks.append",
    "signal.signal", "signal.alarm", "signal.pthread_sigmask", "sys.setswitchinterval", "sys.setrecursionlimit",
    "logging.basicConfig", "logging.disable", "warnings.filterwarnings", "warnings.simplefilter", "os.chdir",
    "os.umask", "os.putenv", "os.environ.setdefault", "os.environ.update", "atexit.register",
    "faulthandler.enable", "random.seed", "np.random.seed", "numpy.random.seed", "plt.switch_backend",
    "matplotlib.pyplot.switch_backend", "matplotlib.rcParams.update", "plt.rcParams.update", "tracemalloc.start",
}
STATE_IMPORTS = ("matplotlib.pyplot", "pylab")  # importing pyplot picks a backend and registers figures


@dataclass(frozen=True)
class Import:
    source: str  # the importing module, dotted
    target: str  # the imported module, dotted (a module of the tree, or an outside top-level name)
    line: int
    typing_only: bool  # under `if TYPE_CHECKING:`
    lazy: bool  # inside a function: made when it is called, not at import


def modules(root: Path) -> dict[str, Path]:
    """Every module of the tree's packages (planner_controller and the repo's other top-level packages)."""
    found = {}
    for init in sorted(root.glob("*/__init__.py")):
        for path in sorted(init.parent.rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def _nodes_under(tree: ast.AST, kinds: tuple[type, ...], test: str = "") -> set[int]:
    """The ids of the nodes inside a node of `kinds` (an `if` only when its test mentions `test`)."""
    nodes: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, kinds) and (not test or test in ast.unparse(node.test)):
            nodes.update(id(sub) for stmt in node.body for sub in ast.walk(stmt))
    return nodes


def imports(name: str, path: Path, known: dict[str, Path]) -> list[Import]:
    """What module `name` (at `path`) imports, each target resolved to a known module or an outside name."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    typing_only = _nodes_under(tree, (ast.If,), "TYPE_CHECKING")
    lazy = _nodes_under(tree, (ast.FunctionDef, ast.AsyncFunctionDef))
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[:len(package) - node.level + 1] + ([node.module] if node.module else []))
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base for alias in node.names]
        else:
            continue
        for target in targets:
            resolved = target
            while resolved and resolved not in known:
                resolved = resolved.rpartition(".")[0]
            found.append(Import(name, resolved or target.split(".")[0], node.lineno, id(node) in typing_only,
                                id(node) in lazy))
    return found


def unit(name: str) -> str | None:
    """The unit of a package module: its subpackage of planner_controller, or the top-level module itself."""
    parts = name.split(".")
    if parts[0] != PACKAGE:
        return None
    if len(parts) == 1:
        return "__init__"
    return parts[1]


def _module_level_calls(tree: ast.Module):
    """The calls and imports a module makes when it is imported (outside functions and classes)."""
    pending = list(tree.body)
    while pending:
        node = pending.pop()
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef | ast.Lambda):
            continue
        if isinstance(node, ast.If) and "__name__" in ast.unparse(node.test):
            continue  # `if __name__ == "__main__":` runs only as a script
        yield node
        pending.extend(ast.iter_child_nodes(node))


def state_changes(name: str, path: Path) -> list[str]:
    """What a module does to the process when it is imported: calls in STATE_CALLS, pyplot imports,
    assignments into os.environ or a module's globals (sys.*, gc.*, matplotlib.rcParams)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    problems = []
    for node in _module_level_calls(tree):
        where = f"{path}:{getattr(node, 'lineno', '?')}"
        if isinstance(node, ast.Call) and ast.unparse(node.func) in STATE_CALLS:
            problems.append(f"{where}: {name} calls {ast.unparse(node.func)}() at import")
        elif isinstance(node, ast.Import | ast.ImportFrom):
            module = node.module if isinstance(node, ast.ImportFrom) else None
            names = [module] if module else [alias.name for alias in node.names]
            if isinstance(node, ast.ImportFrom) and module == "matplotlib":
                names += [f"matplotlib.{alias.name}" for alias in node.names]
            for imported in names:
                if imported in STATE_IMPORTS:
                    problems.append(f"{where}: {name} imports {imported} at import (import it where it draws)")
        elif isinstance(node, ast.Assign | ast.AugAssign):
            for target in node.targets if isinstance(node, ast.Assign) else [node.target]:
                text = ast.unparse(target)
                if text.startswith(("os.environ", "sys.", "gc.", "matplotlib.rcParams", "plt.rcParams", "signal.")):
                    problems.append(f"{where}: {name} sets {text} at import")
    return problems


def file_calls(name: str, path: Path) -> list[str]:
    """Calls in a pure module that open, write or make files."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    problems = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            called = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
            if called in FILE_CALLS:
                problems.append(f"{path}:{node.lineno}: {name} (pure) calls {ast.unparse(node.func)}(): "
                                "no file I/O in the pure packages")
    return problems


def check(root: Path) -> list[str]:
    """Every breach of the rules (module docstring) in the tree at `root`, one line each; [] when none."""
    known = modules(root)
    package = {name: path for name, path in known.items() if name.split(".")[0] == PACKAGE}
    problems = []
    edges = {name: imports(name, path, known) for name, path in known.items()}
    for name, path in package.items():
        own = unit(name)
        problems += state_changes(name, path)
        if own == "__init__":
            problems += [f"{path}:{i.line}: the package's __init__ imports {i.target} at module level (the API "
                         "loads lazily)" for i in edges[name]
                         if not (i.typing_only or i.lazy) and unit(i.target) not in (None, "__init__")]
            continue
        if own not in LAYERS:
            problems.append(f"{path}: {name}: unit {own!r} has no layer (add it to LAYERS in tests/test_layers.py)")
            continue
        for i in edges[name]:
            theirs = unit(i.target)
            if theirs in (None, own, "__init__") or theirs not in LAYERS:
                continue
            if LAYERS[theirs] >= LAYERS[own]:
                how = "a sibling" if LAYERS[theirs] == LAYERS[own] else "a higher layer"
                problems.append(f"{path}:{i.line}: {own} (layer {LAYERS[own]}) imports {i.target}, {how} "
                                f"({theirs}, layer {LAYERS[theirs]}): imports run downward only")
        if own in PURE:
            problems += file_calls(name, path)
            problems += [f"{path}: {name} (pure) reaches {top} ({why}) through {' -> '.join(chain)}"
                         for top, why, chain in banned_reach(name, edges)]
    graph = nx.DiGraph([(i.source, i.target) for found in edges.values() for i in found
                        if not i.typing_only and i.target in package and i.source in package
                        and i.target != PACKAGE and i.source != i.target])
    for cycle in sorted(sorted(c) for c in nx.strongly_connected_components(graph) if len(c) > 1):
        problems.append(f"import cycle: {', '.join(cycle)}")
    return list(dict.fromkeys(problems))  # one line per breach, however many names one import takes


def banned_reach(name: str, edges: dict[str, list[Import]]) -> list[tuple[str, str, list[str]]]:
    """The BANNED outside modules `name` imports, directly or through the tree's modules it imports."""
    seen, found, queue = {name: [name]}, [], [name]
    while queue:
        current = queue.pop(0)
        for i in edges.get(current, []):
            if i.typing_only:
                continue
            top = i.target.split(".")[0]
            if i.target not in edges:
                if top in BANNED and all(f[0] != top for f in found):
                    found.append((top, BANNED[top], seen[current] + [i.target]))
            elif i.target not in seen:
                seen[i.target] = seen[current] + [i.target]
                queue.append(i.target)
    return found


def test_the_tree_keeps_its_layers():
    assert check(REPO) == []


def test_every_layer_folder_says_its_job():
    for folder in ("planning", "control", "flight", "studies"):
        init = REPO / PACKAGE / folder / "__init__.py"
        assert ast.get_docstring(ast.parse(init.read_text())), f"{init}: a docstring saying the folder's job"


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    """A synthetic tree at tmp_path: the layer packages with one clean module each, then `files`."""
    base = {"planner_controller/__init__.py": '"""facade"""\n',
            "planner_controller/grid.py": "import math\n",
            "planner_controller/exits.py": "import enum\n",
            "planner_controller/planning/__init__.py": "",
            "planner_controller/planning/planner.py": "import math\nfrom planner_controller.grid import math\n",
            "planner_controller/control/__init__.py": "",
            "planner_controller/control/laws.py": "from planner_controller import grid\n",
            "planner_controller/scenario.py": "from planner_controller.planning import planner\n",
            "planner_controller/flight/__init__.py": "",
            "planner_controller/flight/runtime.py": "import socket\nimport threading\n"
                                                    "from planner_controller import scenario\n",
            "planner_controller/studies/__init__.py": "",
            "planner_controller/studies/sweep.py": "import planner_controller\nfrom ..flight import runtime\n",
            "planner_controller/cli.py": "def main():\n    from planner_controller.studies import sweep\n",
            "protocol/__init__.py": "", "protocol/transport.py": "import socket\n",
            "protocol/messages.py": "import math\n"}
    for rel, text in {**base, **files}.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    return tmp_path


def test_the_checker_passes_a_clean_synthetic_tree(tmp_path):
    assert check(_tree(tmp_path, {})) == []


def test_the_checker_finds_a_pure_package_reaching_a_socket_a_thread_or_matplotlib(tmp_path):
    root = _tree(tmp_path, {"planner_controller/planning/bad.py": "import socket\n",
                            "planner_controller/control/bad.py": "def f():\n    from threading import Thread\n",
                            "planner_controller/stats.py": "def f():\n    import matplotlib.figure\n",
                            "planner_controller/planning/wire.py": "from protocol.transport import socket\n"})
    found = check(root)
    assert any("planning.bad (pure) reaches socket (a socket)" in p for p in found), found
    assert any("control.bad (pure) reaches threading (a thread)" in p for p in found), found
    assert any("stats (pure) reaches matplotlib (plotting)" in p for p in found), found
    assert any("wire (pure) reaches socket (a socket) through planner_controller.planning.wire -> protocol."
               "transport -> socket" in p for p in found), found
    assert len(found) == 4, found


def test_the_checker_finds_upward_and_sibling_imports(tmp_path):
    root = _tree(tmp_path, {"planner_controller/planning/up.py": "from planner_controller.flight.runtime import x\n",
                            "planner_controller/control/side.py": "from planner_controller.planning import planner\n",
                            "planner_controller/flight/up.py": "from ..studies import sweep\n",
                            "planner_controller/grid.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                                          "    from planner_controller.scenario import S\n"})
    found = check(root)
    assert any("planning (layer 2) imports planner_controller.flight.runtime, a higher layer" in p for p in found)
    assert any("control (layer 2) imports planner_controller.planning.planner, a sibling" in p for p in found)
    assert any("flight (layer 4) imports planner_controller.studies.sweep, a higher layer" in p for p in found)
    assert any("grid (layer 0) imports planner_controller.scenario, a higher layer" in p for p in found)
    assert any("planning.up (pure) reaches socket" in p for p in found)  # through flight.runtime
    assert len(found) == 6, found  # and planning.up reaches threading the same way


def test_the_checker_finds_state_changed_at_import_files_cycles_and_unknown_units(tmp_path):
    root = _tree(tmp_path, {
        "planner_controller/flight/plots.py": "import matplotlib\nmatplotlib.use('Agg')\nimport matplotlib.pyplot\n"
                                              "def draw():\n    import matplotlib.pyplot as plt\n",
        "planner_controller/flight/loop.py": "import gc\nimport os\ntry:\n    gc.freeze()\nexcept Exception:\n"
                                             "    pass\nos.environ['X'] = '1'\n",
        "planner_controller/studies/a.py": "from planner_controller.studies import b\n",
        "planner_controller/studies/b.py": "from planner_controller.studies import a\n",
        "planner_controller/control/save.py": "def save(p):\n    p.write_text('x')\n",
        "planner_controller/extras/__init__.py": "",
        "planner_controller/__init__.py": "from planner_controller import cli\n"})
    found = check(root)
    expected = ["flight.plots calls matplotlib.use() at import", "imports matplotlib.pyplot at import",
                "flight.loop calls gc.freeze() at import", "flight.loop sets os.environ['X'] at import",
                "import cycle: planner_controller.studies.a, planner_controller.studies.b",
                "control.save (pure) calls p.write_text(): no file I/O",
                "unit 'extras' has no layer", "the package's __init__ imports planner_controller.cli"]
    for text in expected:
        assert any(text in p for p in found), (text, found)
    assert len(found) == len(expected), found
