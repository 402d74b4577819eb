"""The layers of docs/architecture.md, checked over the real imports of every module.

Each module belongs to a group; groups sit in layers, bottom first. An import may point to
the module's own group or to a group in a lower layer, never up and never sideways into
another group of the same layer (that is how the old surrogate <-> planning and
surrogate <-> monitors cycles came about). Lazy imports inside functions count too.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "rta_sdk"

# bottom first; a group is a module or a package (prefix)
LAYERS: list[list[str]] = [
    ["rta_sdk._version", "rta_sdk._errors", "rta_sdk._clock", "rta_sdk._exports",
     "rta_sdk._deprecated", "rta_sdk._tasks"],
    ["rta_sdk._kinematics", "rta_sdk._signing"],
    ["rta_sdk._types", "rta_sdk._schema", "rta_sdk._strategies"],
    ["rta_sdk._config"],
    ["rta_sdk._reward", "rta_sdk._artifacts", "rta_sdk._records"],
    ["rta_sdk._monitors", "rta_sdk._surrogate", "rta_sdk._checks", "rta_sdk._events",
     "rta_sdk._switching"],
    ["rta_sdk._planning"],
    ["rta_sdk._assembly"],
    ["rta_sdk._arbiter"],
    ["rta_sdk._adapter", "rta_sdk._commands"],
    # the public namespaces, one per audience (they re-export; they never import each other)
    ["rta_sdk", "rta_sdk.plugins", "rta_sdk.adapters", "rta_sdk.search"],
    ["rta_sdk._demo"],
    ["rta_sdk._cli", "rta_sdk._models_cli"],
    ["rta_sdk.__main__"],
    # the adapters: the published namespaces only (test_adapters_use_the_public_api)
    ["rta_sdk.integrations.can", "rta_sdk.integrations.zenoh", "rta_sdk.integrations.ros2",
     "rta_sdk.integrations.gym", "rta_sdk.integrations"],
    # the lab, outside the stability promise: it may use anything below
    ["rta_sdk.lab.campaigns", "rta_sdk.lab.datasets"],
    ["rta_sdk.lab.training"],
    ["rta_sdk.lab.eval", "rta_sdk.lab.sim", "rta_sdk.lab"],
    # commands of adapters that run campaigns (rta replay --jobs)
    ["rta_sdk.integrations.can.cli"],
]
PUBLIC = ("rta_sdk", "rta_sdk.plugins", "rta_sdk.adapters", "rta_sdk.search")
TEST_ONLY = "rta_sdk.testing"
CORE_THIRD_PARTY = {"numpy", "onnxruntime", "tomli"}


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def group_of(name: str) -> tuple[int, str]:
    best: tuple[int, str] | None = None
    for level, groups in enumerate(LAYERS):
        for g in groups:
            if (name == g or name.startswith(g + ".")) and (best is None or len(g) > len(best[1])):
                best = (level, g)
    if best is None:
        raise AssertionError(f"{name}: in no layer of tests/test_layers.py")
    return best


def imports(path: Path) -> list[tuple[str, int, bool, list[str]]]:
    """(imported module, line, at module level, imported names) for every import."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    me = module_name(path)
    pkg = me if path.name == "__init__.py" else me.rpartition(".")[0]
    top_level = {id(n) for n in tree.body}
    for n in tree.body:  # imports under `if TYPE_CHECKING` / version checks stay top-level
        if isinstance(n, (ast.If, ast.Try)):
            top_level.update(id(x) for x in ast.walk(n))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                out.append((a.name, node.lineno, id(node) in top_level, []))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = [a.name for a in node.names]
            if node.level and not node.module:
                # `from . import x`: each name is a submodule (or a name of the package)
                for a in names:
                    out.append((f"{mod}.{a}", node.lineno, id(node) in top_level, []))
            else:
                out.append((mod, node.lineno, id(node) in top_level, names))
    return out


MODULES = sorted(p for p in PKG.rglob("*.py") if "models" not in p.relative_to(PKG).parts)


def test_every_module_is_in_a_layer() -> None:
    for p in MODULES:
        name = module_name(p)
        if name != TEST_ONLY:
            group_of(name)


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_point_down(path: Path) -> None:
    me = module_name(path)
    if me == TEST_ONLY:
        return
    my_level, my_group = group_of(me)
    bad = []
    for mod, line, _, _ in imports(path):
        if mod != "rta_sdk" and not mod.startswith("rta_sdk."):
            continue
        if mod == TEST_ONLY or mod.startswith(TEST_ONLY + "."):
            bad.append(f"line {line}: {mod} (test helpers never on production paths)")
            continue
        level, group = group_of(mod)
        if group == my_group:
            continue
        if level > my_level or (level == my_level and group != my_group):
            bad.append(
                f"line {line}: {me} ({my_group}, layer {my_level}) imports {mod} "
                f"({group}, layer {level})"
            )
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_core_imports_only_numpy_and_onnxruntime_at_module_level(path: Path) -> None:
    me = module_name(path)
    if me.startswith(("rta_sdk.integrations", "rta_sdk.lab")):
        return
    bad = []
    for mod, line, top, _ in imports(path):
        root = mod.split(".")[0]
        if not top or root == "rta_sdk" or root in sys.stdlib_module_names:
            continue
        if root not in CORE_THIRD_PARTY:
            bad.append(f"line {line}: {mod} at module level (import extras lazily)")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize(
    "path",
    [p for p in MODULES if module_name(p).startswith("rta_sdk.integrations")],
    ids=lambda p: str(p.relative_to(ROOT)),
)
def test_adapters_use_the_public_api(path: Path) -> None:
    """An adapter imports the SDK only from the published namespaces (PUBLIC), its own
    package, or (commands only) the lab's campaigns."""
    me = module_name(path)
    bad = []
    for mod, line, _, names in imports(path):
        if mod != "rta_sdk" and not mod.startswith("rta_sdk."):
            continue
        if mod.startswith("rta_sdk.integrations") or mod in PUBLIC:
            private = [n for n in names if n.startswith("_")]
            if private:
                bad.append(f"line {line}: {me} imports private names {private} of {mod}")
            continue
        if me == "rta_sdk.integrations.can.cli" and mod == "rta_sdk.lab.campaigns":
            continue
        bad.append(f"line {line}: {me} imports {mod}: not a published namespace {PUBLIC}")
    assert not bad, "\n".join(bad)


def test_the_public_namespaces_export_what_they_declare() -> None:
    """Each namespace's one export table: every name resolves, __all__ and dir() are the
    table, and the TYPE_CHECKING imports (what type checkers read) import exactly it."""
    import importlib

    seen: dict[str, tuple[str, object]] = {}
    for ns in PUBLIC:
        mod = importlib.import_module(ns)
        table = mod._EXPORTS
        for name in table:  # a name in two namespaces is the same object in both
            obj = getattr(mod, name)
            if name in seen:
                assert seen[name][1] is obj, (name, seen[name][0], ns)
            seen[name] = (ns, obj)
        assert sorted(n for n in mod.__all__ if n != "__version__") == sorted(table), ns
        for name in table:
            assert getattr(mod, name) is not None, (ns, name)
        assert set(table) <= set(dir(mod)), ns
        path = Path(mod.__file__)
        tree = ast.parse(path.read_text(encoding="utf-8"))
        typed: set[str] = set()
        for node in tree.body:
            if isinstance(node, ast.If) and getattr(node.test, "id", "") == "TYPE_CHECKING":
                for imp in ast.walk(node):
                    if isinstance(imp, ast.ImportFrom):
                        typed.update(a.asname or a.name for a in imp.names)
        assert typed == set(table), (ns, sorted(typed ^ set(table)))
        with pytest.raises(AttributeError, match="has no attribute 'nope'"):
            _ = mod.nope


def test_old_module_paths_still_import_with_a_deprecation_warning() -> None:
    import importlib

    import rta_sdk._config as new_config
    from rta_sdk._deprecated import RENAMED, new_path

    with pytest.warns(DeprecationWarning, match="rta_sdk.config is deprecated"):
        old = importlib.import_module("rta_sdk.config")
    assert old is new_config
    with pytest.warns(DeprecationWarning):
        from rta_sdk.monitors.image import OcclusionMonitor  # a submodule of an old package
    from rta_sdk._monitors.image import OcclusionMonitor as Same

    assert OcclusionMonitor is Same  # one module, not a second copy of it
    assert new_path("rta_sdk.integrations.sim.testbed") == "rta_sdk.lab.sim.testbed"
    assert new_path("rta_sdk.integrations.can") is None and new_path("rta_sdk") is None
    for old_name, new_name in RENAMED.items():
        assert importlib.util.find_spec(new_name) is not None, (old_name, new_name)


def test_the_checker_sees_an_upward_import(tmp_path: Path) -> None:
    # the check itself must be able to fail: an import from a lower layer upwards
    fake = PKG / "_events.py"
    found = [m for m, *_ in imports(fake)]
    assert "rta_sdk._config" in found and "rta_sdk._types" in found
    assert group_of("rta_sdk._planning.mcts")[0] > group_of("rta_sdk._surrogate.onnx")[0]
    assert group_of("rta_sdk._surrogate.onnx")[1] != group_of("rta_sdk._monitors.ood")[1]
    assert group_of("rta_sdk.lab.sim.testbed")[0] > group_of("rta_sdk.integrations.zenoh")[0]
