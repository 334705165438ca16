"""Figures (hogan_lab.analysis.figures): PNGs are written with the expected pixel size."""
from __future__ import annotations

import struct

import numpy as np
import pytest

from trajectory_virtual.params import default_profile
from hogan_lab.analysis.figures import DPI, FIGSIZE_COLUMN_IN, FIGSIZE_RUN_IN, figure_for_run, figure_ideal, \
    figure_side_by_side
from hogan_lab.analysis.ideal import DEFAULT_BARRIER, ideal_for_task
from hogan_lab.analysis.metrics import RunData

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_size(path) -> tuple[int, int]:
    """(width, height) in pixels from the PNG's IHDR chunk."""
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def ideal():
    return ideal_for_task(0.8, 3.0, 65.67, default_profile("circle"), DEFAULT_BARRIER, 5.0, np.linspace(0.0, 5.0, 1001))


@pytest.fixture(scope="module")
def runs(ideal):
    """Two synthetic runs: the ideal at 9 ms with noise, and one with bounces."""
    t = np.arange(0.0, 5.0, 0.009)
    r = RunData.from_ideal(ideal_for_task(0.8, 3.0, 65.67, default_profile("circle"), DEFAULT_BARRIER, 5.0, t))
    rng = np.random.default_rng(0)
    noisy = RunData(t=r.t, x=r.x + rng.normal(0, 3e-4, r.x.shape), force=r.force + rng.normal(0, 0.05, r.force.shape),
                    x0=r.x0, label="fig. 3")
    fb = r.force.copy()
    i0 = int(np.searchsorted(r.t, ideal.contact_intervals[0][0]))
    for k in range(3):
        fb[i0 + 7 * k:i0 + 7 * k + 3, 1] = 4.0
        fb[i0 + 7 * k + 3:i0 + 7 * k + 7, 1] = 0.0
    bouncing = RunData(t=r.t, x=r.x, force=fb, x0=r.x0, label="fig. 4")
    return {"Fig. 3: with force feedback": noisy, "Fig. 4: without": bouncing}


def expected(size_in) -> tuple[int, int]:
    return round(size_in[0] * DPI), round(size_in[1] * DPI)


def test_figure_ideal_png(tmp_path, ideal):
    p = figure_ideal(ideal, tmp_path / "fig2.png")
    assert p.exists() and p.stat().st_size > 10_000  # a drawn figure, not an empty canvas (~1 kB)
    assert png_size(p) == expected(FIGSIZE_RUN_IN)


def test_figure_for_run_png(tmp_path, ideal, runs):
    run = runs["Fig. 3: with force feedback"]
    p = figure_for_run(run, ideal, "Fig. 3", tmp_path / "sub" / "fig3.png")  # creates the folder
    assert p.stat().st_size > 10_000
    assert png_size(p) == expected(FIGSIZE_RUN_IN)


def test_figure_side_by_side_png(tmp_path, ideal, runs):
    p = figure_side_by_side(ideal, runs, tmp_path / "fig234.png")
    assert p.stat().st_size > 20_000
    w, h = png_size(p)
    assert (w, h) == (round(3 * FIGSIZE_COLUMN_IN[0] * DPI), round(FIGSIZE_COLUMN_IN[1] * DPI))


def test_bad_inputs(tmp_path, ideal):
    with pytest.raises(ValueError, match="run: expected a RunData"):
        figure_for_run("not a run", ideal, "x", tmp_path / "a.png")
    with pytest.raises(ValueError, match=r"runs\['r'\]"):
        figure_side_by_side(ideal, {"r": ideal}, tmp_path / "b.png")
