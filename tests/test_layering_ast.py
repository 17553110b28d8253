"""Import direction, read from the source with ``ast`` (docs/ARCHITECTURE.md, "Layers").

Every ``import`` of ``hybridorbit`` counts, including those inside functions (a lazy import is
still a dependency). The subpackages in layer order, each importing only those before it:

    io, checks, astro, safety, conjunction, mission, estimation, policies, closedloop,
    training, experiments, cli     (then the top level: ``hybridorbit/__init__``, the -m shims)

with these further rules:

- ``io`` and ``checks`` (atomic writes, range checks), ``astro`` and ``safety`` import nothing
  of ours;
- ``astro``, ``safety``, ``conjunction`` and ``mission`` import no torch;
- ``closedloop.loop`` receives its parts as objects: it imports no ``policies``, ``safety`` or
  ``estimation``;
- only ``cli`` (and the top-level shims over it) imports ``argparse``: engines take arguments;
- no module imports another package's private module or name (a dotted component starting
  with ``_``, e.g. ``hybridorbit.mission._sim``), only the package that holds it does;
- no import cycle between modules (a module importing its own package's ``__init__``, the
  re-export pattern, is not an edge).

tests/astro/test_layering.py checks the astro floor at run time (``sys.modules``).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOT_PACKAGE = "hybridorbit"

ORDER = (
    "io",
    "checks",
    "astro",
    "safety",
    "conjunction",
    "mission",
    "estimation",
    "policies",
    "closedloop",
    "training",
    "experiments",
    "cli",
)
LAYERS = tuple(f"{ROOT_PACKAGE}.{name}" for name in ORDER)
IMPORTS_NOTHING_OF_OURS = tuple(f"{ROOT_PACKAGE}.{n}" for n in ("io", "checks", "astro", "safety"))
NO_TORCH = tuple(f"{ROOT_PACKAGE}.{n}" for n in ("astro", "safety", "conjunction", "mission"))
PARTS_AS_OBJECTS = f"{ROOT_PACKAGE}.closedloop.loop"
ARGPARSE_ALLOWED = (f"{ROOT_PACKAGE}.cli",)


@dataclass(frozen=True)
class Import:
    importer: str  # dotted module name of the file
    target: str  # the full dotted name imported (module, or module.name for ``from``)
    line: int


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(root: Path, path: Path) -> list[Import]:
    importer = _module_name(root, path)
    # A relative import starts from the module's own package.
    package = importer.split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []
    for node in ast.walk(tree):  # every node: imports inside functions count too
        if isinstance(node, ast.Import):
            found += [Import(importer, alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            found += [Import(importer, f"{module}.{a.name}", node.lineno) for a in node.names]
    return found


def _resolve(target: str, modules: set[str]) -> str:
    """The longest prefix of ``target`` that is a module of ours (``target`` may end in a name)."""
    parts = target.split(".")
    for k in range(len(parts), 0, -1):
        if ".".join(parts[:k]) in modules:
            return ".".join(parts[:k])
    return target


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def _rank(module: str) -> int:
    """Position of the module's layer in ``LAYERS``; the top level (``hybridorbit`` itself and
    its shims) ranks above every layer."""
    for k, layer in enumerate(LAYERS):
        if _within(module, layer):
            return k
    return len(LAYERS)


def _layer_ok(importer: str, imported: str) -> bool:
    if not _within(imported, ROOT_PACKAGE):
        return True
    if any(_within(importer, p) for p in IMPORTS_NOTHING_OF_OURS):
        return _rank(imported) == _rank(importer)
    if _within(importer, PARTS_AS_OBJECTS) and any(
        _within(imported, f"{ROOT_PACKAGE}.{p}") for p in ("policies", "safety", "estimation")
    ):
        return False
    if imported == ROOT_PACKAGE:
        # the package root registers the env (imports mission): as high as mission's users
        return _rank(importer) > ORDER.index("mission")
    return _rank(imported) <= _rank(importer)


def _private_holder(target: str, packages: set[str]) -> str | None:
    """The package that holds the first private component of ``target``, None if none is."""
    parts = target.split(".")
    for k in range(1, len(parts)):
        name = parts[k]
        if name.startswith("_") and not (name.startswith("__") and name.endswith("__")):
            holder = ".".join(parts[:k])
            # A private module's holder is its package; a private name's, the module's package.
            return holder if holder in packages else holder.rpartition(".")[0]
    return None


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for start in sorted(edges):
        if start in index:
            continue
        work = [(start, iter(sorted(edges.get(start, ()))))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, it = work[-1]
            nxt = next(it, None)
            if nxt is not None:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(edges.get(nxt, ())))))
                elif nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == node:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def violations(root: Path = REPO) -> set[tuple[str, str, str]]:
    """(importer, imported module, rule) for every import against the rules under ``root``."""
    files = sorted((root / ROOT_PACKAGE).rglob("*.py"))
    modules = {_module_name(root, f) for f in files}
    packages = {_module_name(root, f) for f in files if f.name == "__init__.py"}
    found = set()
    edges: dict[str, set[str]] = {m: set() for m in modules}
    for imp in (imp for f in files for imp in _imports(root, f)):
        top = imp.target.split(".")[0]
        if top == "torch" and any(_within(imp.importer, p) for p in NO_TORCH):
            found.add((imp.importer, "torch", "torch"))
        if top == "argparse" and not any(_within(imp.importer, p) for p in ARGPARSE_ALLOWED):
            found.add((imp.importer, "argparse", "argparse"))
        if top != ROOT_PACKAGE:
            continue
        imported = _resolve(imp.target, modules)
        if not _layer_ok(imp.importer, imported):
            found.add((imp.importer, imported, "layer"))
        holder = _private_holder(imp.target, packages)
        if holder is not None and not _within(imp.importer, holder):
            found.add((imp.importer, imported, "private"))
        # a module importing an ancestor package (the re-export pattern) is no cycle edge
        if imported in modules and not _within(imp.importer, imported):
            edges[imp.importer].add(imported)
    for comp in _cycles(edges):
        found.add((comp[0], " <-> ".join(comp[1:]), "cycle"))
    return found


def test_the_walk_sees_every_subpackage():
    files = list((REPO / ROOT_PACKAGE).rglob("*.py"))
    assert len(files) > 80
    seen = {f.relative_to(REPO / ROOT_PACKAGE).parts[0] for f in files}
    for name in ORDER:
        assert name in seen or f"{name}.py" in seen, name


def test_import_direction_has_no_violation():
    found = violations()
    assert not found, "imports against the layering (importer, imported, rule):\n" + "\n".join(
        map(str, sorted(found))
    )


def test_the_rules_catch_lazy_relative_private_upward_cyclic_and_argparse_imports(tmp_path):
    files = {
        "hybridorbit/__init__.py": "",
        "hybridorbit/safety/__init__.py": "from . import _inner\n",  # own private module: fine
        # lazy, still an upward import
        "hybridorbit/safety/_inner.py": "def f():\n    import hybridorbit.policies.lqr\n",
        "hybridorbit/policies/__init__.py": "",
        "hybridorbit/policies/lqr.py": (
            "from hybridorbit.safety._inner import f\nfrom hybridorbit.mission import env\n"
        ),
        "hybridorbit/mission/__init__.py": "",
        "hybridorbit/mission/env.py": "from hybridorbit.mission._sim import X\nimport torch.nn\n",
        "hybridorbit/mission/_sim.py": "from ..astro import frames\n",
        "hybridorbit/astro/__init__.py": "",
        "hybridorbit/astro/frames.py": "from hybridorbit.closedloop import loop\n",
        "hybridorbit/closedloop/__init__.py": "",
        "hybridorbit/closedloop/loop.py": (
            "from hybridorbit.mission import _sim\nimport hybridorbit.estimation\n"
        ),
        "hybridorbit/estimation/__init__.py": "",
        "hybridorbit/training/__init__.py": "",
        "hybridorbit/training/a.py": "import argparse\nfrom hybridorbit.training import b\n",
        "hybridorbit/training/b.py": "def g():\n    from hybridorbit.training.a import x\n",
        "hybridorbit/experiments/__init__.py": "",
        "hybridorbit/experiments/sweep.py": "from hybridorbit.cli import common\n",
        "hybridorbit/cli/__init__.py": "",
        "hybridorbit/cli/common.py": "import argparse\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    assert violations(tmp_path) == {
        ("hybridorbit.safety._inner", "hybridorbit.policies.lqr", "layer"),
        ("hybridorbit.policies.lqr", "hybridorbit.safety._inner", "private"),
        ("hybridorbit.mission.env", "torch", "torch"),
        ("hybridorbit.astro.frames", "hybridorbit.closedloop.loop", "layer"),
        ("hybridorbit.closedloop.loop", "hybridorbit.mission._sim", "private"),
        ("hybridorbit.closedloop.loop", "hybridorbit.estimation", "layer"),
        ("hybridorbit.training.a", "argparse", "argparse"),
        ("hybridorbit.training.a", "hybridorbit.training.b", "cycle"),
        ("hybridorbit.experiments.sweep", "hybridorbit.cli.common", "layer"),
        # the planted upward imports close two cycles as well
        ("hybridorbit.policies.lqr", "hybridorbit.safety._inner", "cycle"),
        (
            "hybridorbit.astro.frames",
            "hybridorbit.closedloop.loop <-> hybridorbit.mission._sim",
            "cycle",
        ),
    }


def test_a_planted_upward_import_in_the_real_tree_fails(tmp_path):
    """The real tree, copied, with one lazy upward import planted in the safety filter."""
    import shutil

    shutil.copytree(REPO / ROOT_PACKAGE, tmp_path / ROOT_PACKAGE)
    target = tmp_path / ROOT_PACKAGE / "safety" / "records.py"
    target.write_text(
        target.read_text() + "\n\ndef _planted():\n    from hybridorbit.closedloop import loop\n"
    )
    assert ("hybridorbit.safety.records", "hybridorbit.closedloop.loop", "layer") in violations(
        tmp_path
    )
