"""The package's layers only point down, and no modules import each other in a circle.

Every module of ``python/sempose`` is parsed with :mod:`ast`; every import counts, at module
level or inside a function, under ``if TYPE_CHECKING:`` too (the package needs no exception).
Each module belongs to the layer of its longest prefix in :data:`LAYERS` (bottom first; see
docs/design.md, Layers). A module may import modules of its own layer or of layers below it.
A new module or subpackage must be given a layer here.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "python" / "sempose"

#: Layers, bottom first: (name, module prefixes). Modules of a subpackage inherit its layer;
#: ``sempose`` stands for the package's ``__init__`` alone.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("floor", ("sempose", "sempose._geom", "sempose.errors", "sempose.atomic", "sempose.device",
               "sempose.config_loader", "sempose.outputs")),
    ("geometry", ("sempose.geometry", "sempose.geometry_torch", "sempose.metrics", "sempose.render")),
    ("labels, data", ("sempose.labels", "sempose.data")),
    ("model", ("sempose.model", "sempose.checkpoint")),
    ("evaluation, synth", ("sempose.evaluation", "sempose.synth")),
    ("predict", ("sempose.predict", "sempose.overlay", "sempose.export")),
    ("train", ("sempose.train",)),
    ("demo", ("sempose.demo",)),
    ("commands", ("sempose.commands", "sempose.cli")),
)  # fmt: skip


def module_names(root: Path) -> dict[str, Path]:
    """Dotted name -> file of every module under ``root`` (the package folder)."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """The modules of the package that module ``name`` (file ``path``) imports, anywhere in it.
    ``from a import b`` is an import of ``a.b`` when that is a module, else of ``a``."""
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:
                sub = f"{mod}.{a.name}"
                out.add(sub if sub in known else mod)
    root = name.split(".")[0]
    return {m for m in out if m == root or m.startswith(root + ".")}


def layer_of(module: str) -> int:
    """Index in :data:`LAYERS` of the longest prefix of ``module``; ValueError when none fits."""
    best, best_len = -1, -1
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            inside = module.startswith(p + ".") and p != "sempose"  # the root package: itself only
            if (module == p or inside) and len(p) > best_len:
                best, best_len = i, len(p)
    if best < 0:
        raise ValueError(module)
    return best


def import_graph(root: Path) -> dict[str, set[str]]:
    mods = module_names(root)
    known = set(mods) | {f"{root.name}._geom"}  # the compiled core has no .py file
    return {name: imports_of(name, path, known) for name, path in mods.items()}


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    """``"a (layer) -> b (layer)"`` for every import from a lower layer to a higher one."""
    bad = []
    for mod, targets in sorted(graph.items()):
        for t in sorted(targets):
            lo, hi = layer_of(mod), layer_of(t)
            if hi > lo:
                bad.append(f"{mod} ({LAYERS[lo][0]}) -> {t} ({LAYERS[hi][0]})")
    return bad


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (or a module importing
    itself), each sorted (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph.get(v, ()):
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph(PACKAGE)


def test_every_module_has_a_layer(graph) -> None:
    missing = []
    for mod in sorted(set(graph) | {t for ts in graph.values() for t in ts}):
        try:
            layer_of(mod)
        except ValueError:
            missing.append(mod)
    assert not missing, f"give these modules a layer in LAYERS (tests/test_layers.py): {missing}"
    assert len(graph) > 50  # the walk found the package


def test_imports_only_point_down(graph) -> None:
    bad = upward_imports(graph)
    assert not bad, "imports from a lower layer to a higher one:\n" + "\n".join(bad)


def test_no_import_cycles(graph) -> None:
    cycles = import_cycles(graph)
    assert not cycles, f"modules that import each other in a circle: {cycles}"


def _write(root: Path, files: dict[str, str]) -> Path:
    pkg = root / "sempose"
    for rel, text in files.items():
        p = pkg / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return pkg


def test_the_checks_catch_a_planted_upward_import_and_cycle(tmp_path) -> None:
    """The walk sees function-level, relative and ``from package import module`` imports."""
    pkg = _write(
        tmp_path,
        {
            "__init__.py": "",
            "geometry.py": "def f():\n    from sempose.train import trainer\n",
            "metrics.py": "from . import geometry\n",
            "train/__init__.py": "",
            "train/trainer.py": "import sempose.train.run\n",
            "train/run.py": "from sempose.train import trainer\n",
        },
    )
    g = import_graph(pkg)
    assert g["sempose.metrics"] == {"sempose.geometry"}
    assert upward_imports(g) == ["sempose.geometry (geometry) -> sempose.train.trainer (train)"]
    assert import_cycles(g) == [["sempose.train.run", "sempose.train.trainer"]]
