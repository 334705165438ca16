"""The lab's subpackages import each other in one direction only (docs/contributing.md, "Layers"):

    base < bags < viewing < running < analysis < stability < the main job (hogan_lab.mainjob)

A module may import its own subpackage and any lower layer, never a higher one, at module level or
inside a function alike (a local import hides an edge, it does not remove it). The test reads every
import statement of lab/hogan_lab with ast; it names each import that points upwards."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

LAB = Path(__file__).resolve().parents[1] / "lab" / "hogan_lab"
LAYERS = ("base", "bags", "viewing", "running", "analysis", "stability", "")  # "": hogan_lab's own modules


def layer_of(module: str) -> str:
    """'hogan_lab.bags.writer' -> 'bags'; 'hogan_lab.mainjob' -> '' (the top)."""
    parts = module.split(".")
    if len(parts) == 1:
        return ""
    sub = parts[1] if len(parts) > 2 or (len(parts) == 2 and (LAB / parts[1]).is_dir()) else ""
    if sub not in LAYERS:
        raise AssertionError(f"{module}: subpackage {sub!r} has no layer in tests/test_layers.py LAYERS")
    return sub


def imports(path: Path, package: str) -> list[tuple[int, str]]:
    """(line, absolute module) of every hogan_lab import in the file, relative ones resolved."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "hogan_lab"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] == "hogan_lab":
                if mod.count(".") == 1 and (LAB / mod.split(".")[1]).is_dir():  # from hogan_lab.x import y
                    out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]
                else:
                    out.append((node.lineno, mod))
    return out


def upward_imports(root: Path = LAB) -> list[str]:
    bad = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root.parent).with_suffix("")
        parts = rel.parts[:-1] if path.name == "__init__.py" else rel.parts
        module = ".".join(parts)  # a package's __init__ is the package itself
        package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
        own = layer_of(module)
        for line, target in imports(path, package):
            tgt = layer_of(target)
            if tgt != own and LAYERS.index(tgt) > LAYERS.index(own):
                bad.append(f"{path.relative_to(root.parent)}:{line}: {own or 'top'} imports {target} "
                           f"({tgt or 'top'}, a higher layer)")
    return bad


def test_the_lab_imports_downwards_only():
    assert upward_imports() == []


def test_every_subpackage_has_a_layer():
    subs = {p.name for p in LAB.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert subs == set(LAYERS) - {""}, subs


def test_the_check_names_an_upward_import(tmp_path):
    """A bags module importing the orchestrator (and one doing it inside a function) is named."""
    root = tmp_path / "hogan_lab"
    for sub in ("bags", "running"):
        (root / sub).mkdir(parents=True)
        (root / sub / "__init__.py").write_text("")
    (root / "__init__.py").write_text("")
    (root / "running" / "orchestrator.py").write_text("from hogan_lab.bags import writer\n")
    (root / "bags" / "writer.py").write_text("def f():\n    from hogan_lab.running.orchestrator import run\n")
    (root / "bags" / "cli.py").write_text("from ..running import orchestrator\n")
    global LAB
    saved, LAB = LAB, root
    try:
        bad = upward_imports(root)
    finally:
        LAB = saved
    assert len(bad) == 2, bad
    assert any("bags/writer.py:2: bags imports hogan_lab.running.orchestrator" in b for b in bad), bad
    assert any("bags/cli.py:1" in b for b in bad), bad


@pytest.mark.parametrize("module, layer", [("hogan_lab.mainjob", ""), ("hogan_lab.bags.writer", "bags"),
                                           ("hogan_lab.base.rosenv", "base")])
def test_layer_of(module, layer):
    assert layer_of(module) == layer


# Inside stability, the sweep's modules in one direction too: each imports only the ones before it;
# the other stability modules (the embedded path, the analysis, the criterion, the axes) import none.
SWEEP_ORDER = ("cells", "cache", "dask_backend", "runner", "outputs", "blackbox", "sweep", "interface_study",
               "longruns")


def sweep_order_violations(root: Path = LAB) -> list[str]:
    bad = []
    for path in sorted((root / "stability").glob("*.py")):
        own = path.stem
        for line, target in imports(path, "hogan_lab.stability"):
            parts = target.split(".")
            tgt = parts[2] if len(parts) > 2 and parts[1] == "stability" else None
            if tgt not in SWEEP_ORDER or tgt == own:
                continue
            if own not in SWEEP_ORDER or SWEEP_ORDER.index(tgt) > SWEEP_ORDER.index(own):
                bad.append(f"stability/{path.name}:{line}: imports stability.{tgt} (later in SWEEP_ORDER)")
    return bad


def test_the_sweep_modules_import_in_order():
    assert sweep_order_violations() == []
    assert {p.stem for p in (LAB / "stability").glob("*.py")} >= set(SWEEP_ORDER)


def test_the_sweep_order_check_names_a_backward_import(tmp_path):
    (tmp_path / "stability").mkdir()
    (tmp_path / "stability" / "cells.py").write_text("def f():\n    from hogan_lab.stability import runner\n")
    (tmp_path / "stability" / "runner.py").write_text("from .cells import Cell\n")
    (tmp_path / "stability" / "sampled.py").write_text("from hogan_lab.stability.outputs import table_csv\n")
    bad = sweep_order_violations(tmp_path)
    assert sorted(bad) == ["stability/cells.py:2: imports stability.runner (later in SWEEP_ORDER)",
                           "stability/sampled.py:1: imports stability.outputs (later in SWEEP_ORDER)"], bad
