"""The sweep's cache: one JSON file per cell, named by its key (cells.cell_key). Only the process that
runs the sweep writes it, whichever backend ran the cells, so the backends share one cache."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np


def write_json(path: Path, data: dict[str, Any]) -> None:
    """data as JSON at path (numpy scalars as Python's, NaN refused)."""
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(data, sort_keys=True, allow_nan=False, default=_nan_none))
    os.replace(tmp, path)  # atomic: an interrupted write leaves no half file


def _nan_none(o: Any) -> Any:
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"not JSON: {o!r}")


def load_cached(cache_dir: Path, key: str) -> dict[str, Any] | None:
    """The cached row of a key, or None (a damaged file counts as missing)."""
    p = Path(cache_dir) / f"{key}.json"
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return None
