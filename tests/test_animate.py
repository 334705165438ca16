"""hogan-animate: frame counts, the tip on the barrier at the first impact (on the pixels), errors.

The bags are made without DDS (tests/embedded_bag.py: the lockstep cores, written with the
recorder's BagWriter), 2 s of the test task, through the first impact at about 1.64 s.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.colors import to_rgb
from PIL import Image

from embedded_bag import write_embedded_bag
from hogan_lab.analysis import animate as an
from hogan_lab.bags.bagio import open_bag

DURATION_S = 2.0
COLOUR_TOL = 40  # RGB distance (0-441): anti-aliased edges fall outside, the fill inside


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("animate")
    return {
        "run": write_embedded_bag(root / "run", DURATION_S),
        "no_config": write_embedded_bag(root / "no_config", 0.3, with_config=False, with_state=False),
        "no_joystick": write_embedded_bag(root / "no_joystick", 0.1, drop=("/rig/joystick",)),
    }


def _stamps(bag) -> np.ndarray:
    """Sample instants of the bag, s, read independently of the animation (bag reader only)."""
    s = np.unique(open_bag(bag).to_arrays("/rig/truth/joints")["stamp_ns"])
    return (s - s[0]) * 1e-9


def _first_impact_s(bag) -> float:
    """The first sample with a barrier contact force (the rig's truth), s from the first sample."""
    cf = open_bag(bag).to_arrays("/rig/truth/contact_force")
    k = int(np.argmax(np.linalg.norm(cf["force"], axis=1) > 0.0))
    assert k > 0, "no impact in the bag"
    return float((cf["stamp_ns"][k] - cf["stamp_ns"][0]) * 1e-9)


def _mask(rgb: np.ndarray, colour: str) -> np.ndarray:
    ref = np.array([round(255 * c) for c in to_rgb(colour)], float)
    return np.linalg.norm(rgb.astype(float) - ref, axis=-1) < COLOUR_TOL


def _blobs(mask: np.ndarray) -> list[tuple[float, float, int]]:
    """(row, column, pixels) of each connected patch of the mask, centres in pixels."""
    from scipy import ndimage

    lab, n = ndimage.label(mask)
    out = []
    for i in range(1, n + 1):
        r, c = np.nonzero(lab == i)
        if r.size >= 5:  # not a stray anti-aliased pixel
            out.append((float(r.mean()), float(c.mean()), int(r.size)))
    return out


def barrier_row(rgb: np.ndarray) -> float:
    """Pixel row of the barrier line: the rows where its colour crosses the plan view."""
    per_row = _mask(rgb, an.BARRIER_COLOUR).sum(axis=1)
    assert per_row.max() > 100, "no barrier line in the frame"
    line = per_row > 0.5 * per_row.max()
    r = np.arange(rgb.shape[0])
    return float((r[line] * per_row[line]).sum() / per_row[line].sum())


def tip_rows(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Pixel rows of the tip marker in frames a and b. The legend shows the tip's colour too: its
    patch is the one that stays put between the two frames; the tip is the other."""
    ba, bb = _blobs(_mask(a, an.TIP_COLOUR)), _blobs(_mask(b, an.TIP_COLOUR))
    still = [x for x in ba if any(abs(x[0] - y[0]) < 1 and abs(x[1] - y[1]) < 1 for y in bb)]
    assert len(still) == 1, (ba, bb)  # the legend's marker
    ta = [x for x in ba if x not in still]
    tb = [y for y in bb if not (abs(y[0] - still[0][0]) < 1 and abs(y[1] - still[0][1]) < 1)]
    assert len(ta) == 1 and len(tb) == 1, (ba, bb)
    return ta[0][0], tb[0][0]


def _gif_frames(path) -> list[np.ndarray]:
    im = Image.open(path)
    out = []
    for i in range(im.n_frames):
        im.seek(i)
        out.append(np.asarray(im.convert("RGB")))
    return out


# ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fps,speed", [(20.0, 1.0), (12.0, 0.5), (30.0, 2.5)])
def test_frame_count_from_duration_fps_and_speed(bags, tmp_path, fps, speed, capsys):
    t = _stamps(bags["run"])
    duration = float(t[-1])  # the last sample; the first is t = 0
    expected = math.floor(duration * fps / speed + 1e-9) + 1
    out = tmp_path / "a.gif"
    assert an.main([str(bags["run"]), "--out", str(out), "--fps", str(fps), "--speed", str(speed)]) == 0
    im = Image.open(out)
    assert im.n_frames == expected
    assert abs(im.info["duration"] - 1000 / fps) <= 5 and im.info["loop"] == 0  # GIF delays are in 1/100 s
    err = capsys.readouterr().err
    assert f"{expected}/{expected} frames" in err  # the progress bar, on stderr


def test_window_and_side_by_side(bags, tmp_path):
    out = tmp_path / "two.gif"
    r = an.animate([bags["run"], bags["run"]], out, fps=10.0, speed=1.0, start_s=1.0, end_s=1.5, progress=False)
    assert r["frames"] == 6  # 1.0, 1.1, ..., 1.5
    one = an.Animator([an.load_animation(bags["run"])])
    assert r["size_px"] == (2 * one.size_px[0], one.size_px[1])
    assert Image.open(out).size == r["size_px"]


def test_first_impact_frame_shows_the_tip_on_the_barrier(bags, tmp_path):
    """At the first impact the tip marker sits on the barrier line; half a second before, it is well below."""
    t_imp = _first_impact_s(bags["run"])
    # The animation itself: a frame exactly at the impact sample (the first, with --start).
    gif = tmp_path / "impact.gif"
    assert an.main([str(bags["run"]), "--out", str(gif), "--start", repr(t_imp), "--end", repr(t_imp + 0.05),
                    "--quiet"]) == 0
    frames = _gif_frames(gif)
    before = tmp_path / "before.png"  # a still 0.5 s before: the tip then ~6 cm below the barrier
    assert an.main([str(bags["run"]), "--still", repr(t_imp - 0.5), "--out", str(before)]) == 0
    early = np.asarray(Image.open(before).convert("RGB"))
    row_imp, row_early = tip_rows(frames[0], early)
    assert abs(row_imp - barrier_row(frames[0])) <= 1.5, (row_imp, barrier_row(frames[0]))
    assert row_early - barrier_row(early) > 15, (row_early, barrier_row(early))  # rows grow downwards
    # A still at the impact shows the same.
    png = tmp_path / "impact.png"
    assert an.main([str(bags["run"]), "--still", repr(t_imp), "--out", str(png)]) == 0
    rgb = np.asarray(Image.open(png).convert("RGB"))
    row_still, _ = tip_rows(rgb, early)
    assert abs(row_still - barrier_row(rgb)) <= 1.5, (row_still, barrier_row(rgb))


def test_mechanism_is_the_parallelogram_of_the_rig(bags):
    r = an.load_animation(bags["run"])
    tip_end = an.link_end(r.q, r.l1_m, r.l2_m)
    # The joystick tip is the link end deflected by the force over the joystick's stiffness (mm at most).
    assert np.max(np.linalg.norm(r.tip - tip_end, axis=1)) < 2e-3
    for k in (0, r.t.size // 2, r.t.size - 1):
        s = an.mechanism_segments(r.q[k], r.l1_m, r.l2_m, r.crank_m)
        np.testing.assert_allclose(s["link2"][1], tip_end[k], atol=1e-12)
        np.testing.assert_allclose(np.diff(s["coupler"], axis=0)[0], np.diff(s["link1"], axis=0)[0], atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(np.diff(s["crank"], axis=0)), r.crank_m, atol=1e-12)
        # The crank points away from link 2.
        u2 = np.diff(s["link2"], axis=0)[0]
        assert np.dot(np.diff(s["crank"], axis=0)[0], u2) < 0


def test_mp4(bags, tmp_path):
    if an.ffmpeg_exe() is None:
        pytest.skip("no ffmpeg (imageio-ffmpeg not installed, none on PATH)")
    import imageio_ffmpeg

    out = tmp_path / "a.mp4"
    r = an.animate([bags["run"]], out, fps=25.0, speed=2.0, progress=False)
    n, _secs = imageio_ffmpeg.count_frames_and_secs(str(out))
    assert n == r["frames"] == math.floor(float(_stamps(bags["run"])[-1]) * 25.0 / 2.0 + 1e-9) + 1


def test_bag_without_configuration_warns_and_uses_the_defaults(bags, tmp_path, capsys):
    assert an.main([str(bags["no_config"]), "--out", str(tmp_path / "a.gif"), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "default parameters were assumed" in err


@pytest.mark.parametrize("case,needle", [
    ("missing", "no such bag"),
    ("not_a_bag", "neither a bag folder nor an .mcap file"),
    ("no_joystick", "/rig/joystick is not in the bag"),
    ("bad_suffix", "must be a .gif or an .mp4"),
    ("no_ffmpeg", "MP4 needs ffmpeg"),
])
def test_errors_exit_2_with_one_line(bags, tmp_path, capsys, monkeypatch, case, needle):
    bag, out = bags["run"], tmp_path / "a.gif"
    if case == "missing":
        bag = tmp_path / "nothing_here"
    elif case == "not_a_bag":
        bag = tmp_path / "file.txt"
        bag.write_text("x")
    elif case == "no_joystick":
        bag = bags["no_joystick"]
    elif case == "bad_suffix":
        out = tmp_path / "a.avi"
    elif case == "no_ffmpeg":
        monkeypatch.setattr(an, "ffmpeg_exe", lambda: None)
        out = tmp_path / "a.mp4"
    assert an.main([str(bag), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not out.exists()
