"""Imports sit at module level, where a reader looks for a module's dependencies.

An import inside a function is allowed in two cases only:

1. its module belongs to HEAVY_OR_OPTIONAL below: a dependency that costs start-up time or is optional,
   kept out of the modules and commands that do not need it (each entry says why, with its measured cost);
2. the import's statement carries `# local import: <reason>` on one of its lines: a genuine import
   cycle, or a project module that would pull a heavy dependency into a path that must stay light.

The test reads every import statement of src/ and lab/ with ast and names each function-level import
that is neither, as file:line.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHECKED_ROOTS = ("src", "lab")

# Costs: `python -c "import numpy, yaml; t=perf_counter(); import M"` in the set-up .venv, median of 3, on
# the 2-core development machine under its usual load (the cores already load numpy and yaml).
_ROS = ("ROS: the cores, the analysis, the embedded sweep cells, bag writing and every --help load no ROS "
        "package; rclpy costs 54 ms (130 ms cold), rclpy.serialization 43 ms, and an interface package "
        "2-11 ms on top of it, for code that only runs on a live graph")
HEAVY_OR_OPTIONAL: dict[str, str] = {
    "rclpy": _ROS,
    "rcl_interfaces": _ROS,
    "std_msgs": _ROS,
    "std_srvs": _ROS,
    "rosgraph_msgs": _ROS,
    "builtin_interfaces": _ROS,
    "matplotlib": "420 ms for matplotlib.figure (124 ms for matplotlib alone): only the commands that draw "
                  "pay it, never their --help, the runs or the metrics",
    "PIL": "Pillow, 15 ms: hogan-animate's GIF and still output only, after matplotlib has drawn the frames",
    "imageio_ffmpeg": "optional, 20 ms: the ffmpeg binary for MP4s; without the wheel, an ffmpeg on PATH",
    "distributed": "optional backend, 510 ms: hogan-sweep --scheduler/--dask only; the local pool needs none",
    "foxglove": "23 ms, hogan-view's server only: composed and the orchestrator import the bridge's constants",
}

LOCAL_REASON = re.compile(r"#\s*local import:\s*\S")


def _python_files(root: Path) -> list[Path]:
    out = []
    for sub in CHECKED_ROOTS:
        out += [p for p in sorted((root / sub).rglob("*.py"))
                if not {"build", "install", ".venv", "__pycache__"} & set(p.relative_to(root).parts)]
    return out


def _target(node: ast.Import | ast.ImportFrom) -> list[str]:
    """The top-level package names an import statement loads ('' for a relative import)."""
    if isinstance(node, ast.Import):
        return [a.name.split(".")[0] for a in node.names]
    return [""] if node.level else [(node.module or "").split(".")[0]]


def unjustified_local_imports(root: Path = ROOT) -> list[str]:
    """'file:line: statement' for each function-level import neither in HEAVY_OR_OPTIONAL nor commented."""
    bad = []
    for path in _python_files(root):
        rel = path.relative_to(root).as_posix()
        text = path.read_text()
        lines = text.splitlines()

        def visit(node: ast.AST, in_function: bool) -> None:
            for child in ast.iter_child_nodes(node):
                if in_function and isinstance(child, (ast.Import, ast.ImportFrom)):
                    span = lines[child.lineno - 1:child.end_lineno]
                    if (not all(t in HEAVY_OR_OPTIONAL for t in _target(child))
                            and not any(LOCAL_REASON.search(s) for s in span)):
                        bad.append(f"{rel}:{child.lineno}: {span[0].strip()}")
                visit(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

        visit(ast.parse(text, filename=rel), False)
    return bad


def test_every_function_level_import_is_heavy_optional_or_explained():
    bad = unjustified_local_imports()
    assert bad == [], ("function-level imports that belong at module level (or need '# local import: <reason>'):\n"
                       + "\n".join(bad))


def test_the_check_names_a_plain_local_import(tmp_path):
    pkg = tmp_path / "src" / "pkg"
    pkg.mkdir(parents=True)
    (tmp_path / "lab").mkdir()
    (pkg / "m.py").write_text(
        "import os\n"
        "def f():\n"
        "    import json\n"                                   # named: stdlib, no reason
        "    from . import sibling\n"                         # named: relative, no reason
        "    import rclpy\n"                                  # allowed: in the set
        "    from matplotlib import (\n"
        "        pyplot)\n"                                   # allowed: in the set, two lines
        "    from .cyc import g  # local import: cyc imports this module\n"  # allowed: explained
        "    import rclpy, yaml\n"                            # named: yaml is not in the set
        "class C:\n"
        "    def m(self):\n"
        "        def inner():\n"
        "            import re\n"                             # named: nested function
        "        return inner\n")
    assert unjustified_local_imports(tmp_path) == [
        "src/pkg/m.py:3: import json",
        "src/pkg/m.py:4: from . import sibling",
        "src/pkg/m.py:9: import rclpy, yaml",
        "src/pkg/m.py:13: import re",
    ]
