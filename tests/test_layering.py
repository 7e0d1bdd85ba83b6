"""The import graph in layers, read from the source (every import, module-level or inside a
function): spec/io/paths ← core ← learn ← the edges (train, evaluate, gym, experiment), zoo
beside core with numpy and safetensors only, view used only at the edges. An arrow back up is a
failure naming the module and the import."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from conftest import parse_source

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "jaxcross"


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports, as dotted names (``from a import b`` gives ``a`` and
    ``a.b``, so a submodule imported by name counts)."""
    names = set()
    for node in ast.walk(parse_source(path)):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path.relative_to(ROOT)}: relative import"
            names.add(node.module)
            names |= {f"{node.module}.{a.name}" for a in node.names}
    return names


def _modules(folder: str) -> list[Path]:
    return sorted((PACKAGE / folder).rglob("*.py"))


def _under(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


EDGES = ("jaxcross.train", "jaxcross.evaluate", "jaxcross.cli", "jaxcross.gym", "experiment")
DRAWING = ("jaxcross.view", "pygame", "matplotlib")
FORBIDDEN = {
    "core": ("jaxcross.learn", "jaxcross.zoo", *DRAWING, *EDGES),
    "learn": (*DRAWING, *EDGES),
    "zoo": ("jaxcross.core", "jaxcross.learn", *DRAWING, *EDGES, "jax", "flax", "optax"),
    "view": ("jaxcross.learn", *EDGES),
}


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_no_import_reaches_back_up(layer):
    modules = _modules(layer)
    assert modules, layer
    bad = [f"{m.relative_to(ROOT)} imports {name}" for m in modules
           for name in sorted(_imports(m)) if _under(name, FORBIDDEN[layer])]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("helper", ["spec.py", "io.py", "paths.py"])
def test_the_jax_free_helpers_import_no_other_layer(helper):
    names = _imports(PACKAGE / helper)
    ours = {n for n in names if n.startswith("jaxcross")}
    assert ours <= {"jaxcross.spec", "jaxcross.io", "jaxcross.paths"}, ours
    assert not {n.split(".")[0] for n in names} & {"jax", "flax", "optax", "pygame", "matplotlib"}


def test_the_check_sees_a_back_import(tmp_path):
    """The reader finds a lazy import inside a function, as it must to guard the layers."""
    source = tmp_path / "m.py"
    source.write_text("def f():\n    from jaxcross.view import plots\n    return plots\n")
    assert _under("jaxcross.view.plots", FORBIDDEN["core"])
    assert "jaxcross.view.plots" in _imports(source)
