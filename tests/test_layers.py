"""The import-layer contract: data_schemas <- labeler | sim | viewer <- trainer <- benchmarks.

A package may import its own modules and those of lower layers only; packages of one layer
do not import each other; and no module imports itself back through any chain, including
imports written inside functions (those are how cycles hid before). Read from the source
with `ast`, so nothing is imported to check it.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = {"data_schemas": 0, "labeler": 1, "sim": 1, "viewer": 1, "trainer": 2, "benchmarks": 3}
#: The same rule inside trainer/, between its wings: core <- data <- policy <- train |
#: evaluation | distill <- offline <- the commands (the modules directly in trainer/).
WINGS = {
    "trainer.core": 0,
    "trainer.data": 1,
    "trainer.policy": 2,
    "trainer.train": 3,
    "trainer.evaluation": 3,
    "trainer.distill": 3,
    "trainer.offline": 4,
    "trainer": 5,
}


def module_files(root: Path = ROOT) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the layered packages."""
    out = {}
    for pkg in LAYERS:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def imported_names(module: str, path: Path) -> Iterator[str]:
    """Every dotted name `module` imports, at any depth of its syntax tree; `from X import
    y` yields both X and X.y, since y may be a submodule."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            yield base
            yield from (f"{base}.{a.name}" for a in node.names)


def import_graph(modules: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the project modules it imports (a name resolves to its longest module)."""
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, path in modules.items():
        for name in imported_names(mod, path):
            while name and name not in modules:
                name = name.rpartition(".")[0]
            if name and name != mod:
                graph[mod].add(name)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[v] = min(low[v], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    """'a -> b' for each import of a higher layer or of a sibling package."""
    bad = []
    for a, targets in graph.items():
        pa = a.split(".")[0]
        for b in sorted(targets):
            pb = b.split(".")[0]
            if pa != pb and LAYERS[pb] >= LAYERS[pa]:
                bad.append(f"{a} -> {b}")
    return bad


def wing(module: str) -> str:
    """The trainer wing `module` belongs to ("trainer" for the modules directly in it)."""
    head = ".".join(module.split(".")[:2])
    return head if head in WINGS else "trainer"


def wing_violations(graph: dict[str, set[str]]) -> list[str]:
    """'a -> b' for each trainer module importing a higher or sibling wing."""
    bad = []
    for a, targets in graph.items():
        if a.split(".")[0] != "trainer":
            continue
        for b in sorted(t for t in targets if t.split(".")[0] == "trainer"):
            wa, wb = wing(a), wing(b)
            if wa != wb and WINGS[wb] >= WINGS[wa]:
                bad.append(f"{a} -> {b}")
    return bad


GRAPH = import_graph(module_files())


def test_every_package_imports_only_lower_layers():
    assert layer_violations(GRAPH) == []


def test_trainer_wings_import_only_lower_wings():
    assert wing_violations(GRAPH) == []


def test_every_trainer_module_is_in_a_wing_or_a_command():
    """Only the commands (and the package's lazy API) sit directly in trainer/."""
    top = sorted(m for m in module_files() if m.startswith("trainer") and wing(m) == "trainer")
    assert top == [
        "trainer",
        "trainer.cli",
        "trainer.distill_cli",
        "trainer.eval_cli",
        "trainer.flags",
    ]


def test_no_import_cycles_even_through_function_local_imports():
    assert cycles(GRAPH) == []


def test_the_checker_sees_cycles_and_violations(tmp_path):
    """The contract can fail: a planted cycle (via a function-local import) and an upward
    import are both reported."""
    for rel, text in {
        "data_schemas/__init__.py": "",
        "data_schemas/a.py": "def f():\n    from data_schemas import b\n",
        "data_schemas/b.py": "from . import a\n",
        "data_schemas/c.py": "import trainer.x\n",
        "trainer/__init__.py": "",
        "trainer/x.py": "from data_schemas.a import f\n",
        "trainer/core/__init__.py": "",
        "trainer/core/y.py": "import trainer.policy.z\n",
        "trainer/policy/__init__.py": "",
        "trainer/policy/z.py": "",
    }.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    for pkg in ("labeler", "sim", "viewer", "benchmarks"):
        (tmp_path / pkg).mkdir()
    graph = import_graph(module_files(tmp_path))
    assert cycles(graph) == [["data_schemas.a", "data_schemas.b"]]
    assert layer_violations(graph) == ["data_schemas.c -> trainer.x"]
    assert wing_violations(graph) == ["trainer.core.y -> trainer.policy.z"]
