#!/usr/bin/env python3
"""Write docs/parameters.md from the nodes' parameter specs (or, with --check, exit 1 if it is stale).

    .venv/bin/python scripts/gen_parameters.py          # regenerate
    .venv/bin/python scripts/gen_parameters.py --check  # what tests/test_params_spec.py asserts
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "parameters.md"


def render() -> str:
    """The document, from the specs as they are now (a patched spec shows up here too)."""
    import impedance_controller.params
    import rig_sim.config
    import trajectory_virtual.params
    from rig_bus.params import docs_markdown

    return docs_markdown([rig_sim.config.SPEC, trajectory_virtual.params.SPEC, impedance_controller.params.SPEC])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if docs/parameters.md is not current")
    a = ap.parse_args(argv)
    text = render()
    if a.check:
        if not DOC.is_file() or DOC.read_text(encoding="utf-8") != text:
            print(f"{DOC} is not current: run scripts/gen_parameters.py", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(text, encoding="utf-8")
    print(f"wrote {DOC}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
