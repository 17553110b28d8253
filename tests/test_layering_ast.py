"""Import direction, read from the source with ``ast`` (docs/ARCHITECTURE.md, "Layers").

Every ``import`` of the four packages counts, including those inside functions (a lazy import is
still a dependency). The rules:

- ``safety`` imports nothing of ours;
- ``estimation`` and ``policies`` import, of ours, only ``hybridorbit.astro`` and
  ``hybridorbit.mission`` (and their own package);
- ``hybridorbit.astro`` imports only itself; ``hybridorbit.mission`` only itself and
  ``hybridorbit.astro``; neither imports torch;
- ``hybridorbit.loop`` receives its parts as objects: it imports no ``policies``, ``safety`` or
  ``estimation``;
- no module imports another package's private module or name (a dotted component starting
  with ``_``, e.g. ``hybridorbit.mission._sim``), only the package that holds it does.

tests/astro/test_layering.py checks the same direction at run time (``sys.modules``).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("hybridorbit", "policies", "safety", "estimation")

# Violations present today: (importer module, imported module, rule). Fix one, delete its line:
# the test fails on a listed entry that no longer occurs, so this set only shrinks. Empty: a
# new violation fails the test.
KNOWN_VIOLATIONS: set[tuple[str, str, str]] = set()

# Of our packages, what each layer may import besides itself (modules outside every layer, the
# CLIs and experiment wiring, are free).
ALLOWED = {
    "safety": (),
    "estimation": ("hybridorbit.astro", "hybridorbit.mission"),
    "policies": ("hybridorbit.astro", "hybridorbit.mission"),
    "hybridorbit.astro": (),
    "hybridorbit.mission": ("hybridorbit.astro",),
    "hybridorbit.loop": ("hybridorbit",),  # but no policies, safety or estimation
}
NO_TORCH = ("hybridorbit.astro", "hybridorbit.mission")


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


def _layer(module: str) -> str | None:
    matches = [layer for layer in ALLOWED if _within(module, layer)]
    return max(matches, key=len) if matches else None


def _layer_ok(layer: str, imported: str) -> bool:
    if _within(imported, layer):
        return True
    if layer == "hybridorbit.loop":
        return not any(_within(imported, p) for p in ("policies", "safety", "estimation"))
    return any(_within(imported, p) for p in ALLOWED[layer])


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


def violations(root: Path = REPO) -> set[tuple[str, str, str]]:
    """(importer, imported module, rule) for every import against the rules under ``root``."""
    files = [f for pkg in PACKAGES if (root / pkg).is_dir() for f in (root / pkg).rglob("*.py")]
    modules = {_module_name(root, f) for f in files}
    packages = {_module_name(root, f) for f in files if f.name == "__init__.py"}
    found = set()
    for imp in (imp for f in sorted(files) for imp in _imports(root, f)):
        top = imp.target.split(".")[0]
        if top == "torch" and any(_within(imp.importer, p) for p in NO_TORCH):
            found.add((imp.importer, "torch", "torch"))
        # The physics kernels stay free of the RL stack (the package's __init__ registers the
        # env with gymnasium; no astro module may lean on it).
        if top == "gymnasium" and _within(imp.importer, "hybridorbit.astro"):
            found.add((imp.importer, "gymnasium", "gymnasium"))
        if top not in PACKAGES:
            continue
        imported = _resolve(imp.target, modules)
        layer = _layer(imp.importer)
        if layer is not None and not _layer_ok(layer, imported):
            found.add((imp.importer, imported, "layer"))
        holder = _private_holder(imp.target, packages)
        if holder is not None and not _within(imp.importer, holder):
            found.add((imp.importer, imported, "private"))
    return found


def test_the_walk_sees_the_packages():
    files = [f for pkg in PACKAGES for f in (REPO / pkg).rglob("*.py")]
    assert len(files) > 50
    assert {f.relative_to(REPO).parts[0] for f in files} == set(PACKAGES)


def test_import_direction_has_no_new_violation():
    new = violations() - KNOWN_VIOLATIONS
    assert not new, "imports against the layering (importer, imported, rule):\n" + "\n".join(
        map(str, sorted(new))
    )


def test_known_violations_only_shrink():
    fixed = KNOWN_VIOLATIONS - violations()
    assert not fixed, "no longer occurs: delete from KNOWN_VIOLATIONS:\n" + "\n".join(
        map(str, sorted(fixed))
    )


def test_the_rules_catch_lazy_relative_private_and_torch_imports(tmp_path):
    files = {
        "safety/__init__.py": "from . import _inner\n",  # own private module: fine
        "safety/_inner.py": "def f():\n    import policies.lqr\n",  # lazy, still a layer breach
        "policies/__init__.py": "",
        "policies/lqr.py": "from safety._inner import f\nfrom hybridorbit.mission import env\n",
        "policies/sac/__init__.py": "from hybridorbit.mission.env import _helper\n",
        "hybridorbit/__init__.py": "",
        "hybridorbit/mission/__init__.py": "",
        "hybridorbit/mission/env.py": "from hybridorbit.mission._sim import X\nimport torch.nn\n",
        "hybridorbit/mission/_sim.py": "from ..astro import frames\n",
        "hybridorbit/astro/__init__.py": "",
        "hybridorbit/astro/frames.py": "from hybridorbit import loop\n",
        "hybridorbit/loop.py": "from hybridorbit.mission import _sim\nimport estimation\n",
        "estimation/__init__.py": "",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    assert violations(tmp_path) == {
        ("safety._inner", "policies.lqr", "layer"),
        ("policies.lqr", "safety._inner", "layer"),
        ("policies.lqr", "safety._inner", "private"),
        ("policies.sac", "hybridorbit.mission.env", "private"),
        ("hybridorbit.mission.env", "torch", "torch"),
        ("hybridorbit.astro.frames", "hybridorbit.loop", "layer"),
        ("hybridorbit.loop", "hybridorbit.mission._sim", "private"),
        ("hybridorbit.loop", "estimation", "layer"),
    }
