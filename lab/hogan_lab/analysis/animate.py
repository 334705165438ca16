"""hogan-animate: a bag alone rendered into an animation of the arm striking the barrier.

Each run is a column: the plan view on top (the parallelogram's link 1, link 2 with its rear
extension, crank and coupler from /rig/truth/joints and the rig geometry in the bag's
configuration; the joystick tip from /rig/truth/tip; the barrier; x0 from /virtual_position;
the measured force as an arrow at the tip) and below it the force trace |F| against the
ideal's (hogan_lab.analysis.ideal, with its impact impulse as an arrow), both growing with time.
Several bags are drawn side by side on one clock.

    hogan-animate BAG [BAG...] [--out PATH.gif|.mp4|.png] [--fps N] [--speed X]
                  [--start S] [--end S] [--still T] [--dpi N] [--quiet]

Frames are at simulated times t_i = start + i * speed / fps for every t_i <= end (so
floor((end - start) * fps / speed) + 1 frames); each shows the newest sample at or before
t_i. GIF through matplotlib (Agg) and Pillow; MP4 through the ffmpeg binary of the
imageio-ffmpeg wheel (or one on PATH). Rendering blits: the static parts are drawn once,
each frame redraws only the moving artists.

The measured force is the joystick reading rotated into the base frame with the true link-2
angle (|F| is the same whichever angle rotates it). Times are relative to the first sample.
"""
from __future__ import annotations

import argparse
import math
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from impedance_controller import kinematics
from rig_bus import topics
from rig_sim.markers import joint_points
from hogan_lab.base.nodeparams import barrier_mounted as _barrier_mounted
from hogan_lab.base.nodeparams import default_params
from hogan_lab.analysis.analyze import run_start
from hogan_lab.analysis.runconfig import run_setup
from hogan_lab.bags.bagio import open_bag
from hogan_lab.analysis.ideal import Barrier, IdealResult, ideal_for_task
from hogan_lab.bags.format import BagError

__all__ = ["AnimRun", "Animator", "AnimateError", "load_animation", "frame_times", "mechanism_segments",
           "write_gif", "write_mp4", "main", "TIP_COLOUR", "BARRIER_COLOUR"]

# Colours used by no other artist of the plan view, so a frame can be checked on its pixels.
TIP_COLOUR = "#e6007e"  # joystick tip (magenta)
BARRIER_COLOUR = "#8c4b1e"  # barrier face (brown)
LINK_COLOUR = "#1f4e9c"
LINKAGE_COLOUR = "0.5"  # crank and coupler
X0_COLOUR = "#2ca02c"
FORCE_COLOUR = "#d62728"
IDEAL_GREY = "0.65"
COLUMN_IN = (4.0, 6.4)  # inches per run (width, height); at the default dpi 320 x 512 px, multiples of 16
DEFAULT_DPI = 80
IDEAL_DT_S = 0.001  # grid of the ideal's force trace
MARGIN_M = 0.02  # around the mechanism in the plan view
ARROW_MAX_M = 0.12  # the largest measured force is drawn this long at most
ARROW_M_PER_N = 0.02  # else 2 cm per newton
GEOMETRY_KEYS = ("arm.l1_m", "arm.l2_m", "arm.crank_a_m")  # link 1, link 2, crank lengths, m (rig_sim parameters)
TIME_TOL_S = 1e-9  # a frame time within this of the last sample still gets a frame


class AnimateError(ValueError):
    """A bag that cannot be animated (missing topics, no samples); the message says why."""


@dataclass
class AnimRun:
    """One bag's arrays on its sample instants (base frame, SI; t from the first sample)."""

    label: str
    t: np.ndarray  # (N,) s
    q: np.ndarray  # (N, 2) absolute angles q1, q2 of links 1 and 2, rad
    tip: np.ndarray  # (N, 2) joystick tip, m
    x0: np.ndarray | None  # (N, 2) virtual position, m (None: not in the bag)
    force: np.ndarray  # (N, 2) measured force on the environment, base frame, N
    l1_m: float  # link 1, m
    l2_m: float  # link 2, m
    crank_m: float  # crank length a, m
    barrier: Barrier
    ideal: IdealResult  # on a fine grid, t from 0
    notes: list[str] = field(default_factory=list)
    # (N, 2) m: a barrier on a spring, its displacement from its rest place at each sample (/rig/truth/barrier);
    # None: a rigid barrier (drawn where it stands)
    barrier_shift: np.ndarray | None = None

    @property
    def t_end(self) -> float:
        return float(self.t[-1])


def link_end(q: np.ndarray, l1_m: float, l2_m: float) -> np.ndarray:
    """L(q), the end of link 2, for rows of absolute angles q (N, 2), rad: (N, 2), m (kinematics.rows)."""
    return kinematics.rows(l1_m, l2_m, q)["x"]


def _hold_idx(ref_ns: np.ndarray, stamp_ns: np.ndarray) -> np.ndarray:
    """Index of the newest message stamped at or before each reference (the first before any)."""
    order = np.argsort(stamp_ns, kind="stable")
    i = np.searchsorted(stamp_ns[order], ref_ns, side="right") - 1
    return order[np.clip(i, 0, None)]


def _title(cfg: dict[str, Any], bag_path: Path) -> str:
    v = cfg.get("variant") or {}
    name = str(v.get("name") or bag_path.name).replace("_", " ")
    return f"fig. {v['figure']}: {name}" if v.get("figure") else name


def load_animation(bag_path: str | Path) -> AnimRun:
    """Read what the animation draws from a bag; AnimateError/BagError naming what is missing."""
    bag_path = Path(bag_path)
    if not bag_path.exists():
        raise BagError(f"{bag_path}: no such bag")
    bag = open_bag(bag_path)
    in_bag = bag.topics()  # not `topics`: that is rig_bus.topics
    setup = run_setup(bag)
    notes = [n for n in setup.notes if "default" in n]
    if topics.TRUTH_JOINTS in in_bag:
        joints = bag.to_arrays(topics.TRUTH_JOINTS)
    elif topics.JOINT_POTS in in_bag:
        joints = bag.to_arrays(topics.JOINT_POTS)
        notes.append("no /rig/truth/joints: the arm is drawn from the pots (/rig/joint_pots)")
    else:
        raise AnimateError(f"{bag_path}: neither /rig/truth/joints nor /rig/joint_pots is in the bag; "
                           "nothing to draw the arm from")
    if topics.JOYSTICK not in in_bag:
        raise AnimateError(f"{bag_path}: topic /rig/joystick is not in the bag; no measured force to draw")
    s_ns = joints["stamp_ns"]
    _, first = np.unique(s_ns, return_index=True)  # lockstep resends repeat a stamp
    first = np.sort(first)
    ref_ns = s_ns[first]
    if ref_ns.size < 2:
        raise AnimateError(f"{bag_path}: {ref_ns.size} joint sample(s); need at least 2")
    q = joints["position"][first, :2]
    joy = bag.to_arrays(topics.JOYSTICK)
    f_js = joy["force"][_hold_idx(ref_ns, joy["stamp_ns"])]
    force = kinematics.to_base_rows(q[:, 1], f_js)
    rig = dict(setup.rig)
    missing = [k for k in GEOMETRY_KEYS if k not in rig]
    if missing:
        rig.update({k: default_params("rig_sim")[k] for k in missing})
        notes.append(f"the bag's rig configuration has no {', '.join(missing)}: rig_sim's defaults were assumed")
    l1, l2, a = (float(rig[k]) for k in GEOMETRY_KEYS)
    if topics.TRUTH_TIP in in_bag:
        tr = bag.to_arrays(topics.TRUTH_TIP)
        tip = tr["xy"][_hold_idx(ref_ns, tr["stamp_ns"])]
    else:
        tip = link_end(q, l1, l2)
        notes.append("no /rig/truth/tip: the tip is drawn at L(q), the end of link 2")
    x0 = None
    if topics.VIRTUAL_POSITION in in_bag:
        xm = bag.to_arrays(topics.VIRTUAL_POSITION)
        x0 = xm["xy"][_hold_idx(ref_ns, xm["stamp_ns"])]
    else:
        notes.append("no /virtual_position: x0 is not drawn")
    barrier_shift = None
    if topics.TRUTH_BARRIER in in_bag:
        tb = bag.to_arrays(topics.TRUTH_BARRIER)
        barrier_shift = tb["xy"][_hold_idx(ref_ns, tb["stamp_ns"])] - np.asarray(setup.barrier.p, float)
    elif _barrier_mounted(rig):
        notes.append("the barrier is on a spring but the bag has no /rig/truth/barrier: drawn at its rest place")
    t0_ns, _how = run_start(bag, in_bag, setup.config, ref_ns)  # the analysis' time base, t = 0 at t_0
    if int(ref_ns.min()) < t0_ns:
        raise AnimateError(f"{bag_path}: a sample stamped {int(ref_ns.min())} ns precedes the run's start "
                           f"t_0 = {t0_ns} ns ({_how})")
    t = (ref_ns - np.int64(t0_ns)) * 1e-9
    M, B, K = setup.impedance
    t_end = max(float(t[-1]), float((setup.config.get("scenario") or {}).get("duration_s", 0.0)))
    ideal = ideal_for_task(M, B, K, setup.profile, setup.barrier, t_end,
                           np.arange(0.0, t_end + 1e-12, IDEAL_DT_S))
    return AnimRun(_title(setup.config, bag_path), t, q, tip, x0, force, l1, l2, a, setup.barrier, ideal, notes,
                   barrier_shift)


def mechanism_segments(q: Sequence[float], l1_m: float, l2_m: float, crank_m: float) -> dict[str, np.ndarray]:
    """The parallelogram at absolute angles q = (q1, q2), rad: {part: (2, 2) end points, m}.

    Shoulder at the origin, elbow at l1 u1, link 2 from its rear extension's end
    l1 u1 - a u2 to its tip l1 u1 + l2 u2, the crank from the origin to -a u2 (pointing away
    from link 2), the coupler (length l1) from -a u2 to l1 u1 - a u2 (rig_sim.mechanism).
    """
    p = joint_points(l1_m, l2_m, crank_m, float(q[0]), float(q[1]))
    return {"link1": np.array([p["shoulder"], p["elbow"]]), "link2": np.array([p["coupler_end"], p["link_end"]]),
            "crank": np.array([p["shoulder"], p["crank_end"]]), "coupler": np.array([p["crank_end"], p["coupler_end"]])}


def frame_times(t_start: float, t_end: float, fps: float, speed: float) -> np.ndarray:
    """Simulated times of the frames: t_start + i speed / fps for every one <= t_end, s."""
    for name, v in (("fps", fps), ("speed", speed)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    if not (math.isfinite(t_start) and math.isfinite(t_end)) or t_end < t_start:
        raise ValueError(f"the time window [{t_start}, {t_end}] s is empty")
    n = int(math.floor((t_end - t_start) * fps / speed + TIME_TOL_S)) + 1
    return t_start + np.arange(n) * (speed / fps)


class Animator:
    """The figure of one or more runs, drawn once; `frame(t)` gives the RGB image at time t."""

    def __init__(self, runs: Sequence[AnimRun], dpi: int = DEFAULT_DPI, speed: float = 1.0) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.patches import FancyArrowPatch

        if not runs:
            raise ValueError("runs: need at least one")
        self.runs = list(runs)
        self.speed = speed
        cols = len(self.runs)
        self.fig = Figure(figsize=(COLUMN_IN[0] * cols, COLUMN_IN[1]), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        axes = self.fig.subplots(2, cols, height_ratios=[2.0, 1.0], squeeze=False)
        self.fig.subplots_adjust(left=0.17 / cols, right=1.0 - 0.03 / cols, top=0.95, bottom=0.07, hspace=0.22,
                                 wspace=0.28)
        lim = self._plan_limits()
        fmax = max(max(float(np.linalg.norm(r.force, axis=1).max()), float(np.linalg.norm(r.ideal.force, axis=1).max()))
                   for r in self.runs)
        fmax = max(fmax, 1.0)
        self.arrow_scale = min(ARROW_M_PER_N, ARROW_MAX_M / fmax)  # m per N
        self.plan_axes = []
        self._dyn: list[list[Any]] = []
        for c, r in enumerate(self.runs):
            ap, af = axes[0, c], axes[1, c]
            self.plan_axes.append(ap)
            self._static_plan(ap, r, lim)
            self._static_force(af, r, fmax)
            d: dict[str, Any] = {"barrier": self._barrier_artists if r.barrier_shift is not None else []}
            kw = dict(animated=True, solid_capstyle="round")
            d["coupler"], = ap.plot([], [], color=LINKAGE_COLOUR, lw=2.0, zorder=4, **kw)
            d["crank"], = ap.plot([], [], color=LINKAGE_COLOUR, lw=3.0, zorder=4, **kw)
            d["link1"], = ap.plot([], [], color=LINK_COLOUR, lw=3.5, zorder=5, **kw)
            d["link2"], = ap.plot([], [], color=LINK_COLOUR, lw=3.5, zorder=5, **kw)
            d["joints"], = ap.plot([], [], ls="none", marker="o", ms=3.5, mfc="white", mec="k", mew=0.8, zorder=6,
                                   animated=True)
            d["trail"], = ap.plot([], [], color="k", lw=0.9, zorder=3, animated=True)
            d["x0"], = ap.plot([], [], ls="none", marker="+", ms=9, mew=2.0, color=X0_COLOUR, zorder=7, animated=True)
            d["arrow"] = FancyArrowPatch((0, 0), (0, 0), arrowstyle="-|>", mutation_scale=9, color=FORCE_COLOUR,
                                         lw=2.0, zorder=8, animated=True, shrinkA=0.0, shrinkB=0.0)
            ap.add_patch(d["arrow"])
            d["tip"], = ap.plot([], [], ls="none", marker="o", ms=7, mfc=TIP_COLOUR, mec=TIP_COLOUR, mew=0.0,
                                zorder=9, animated=True)
            d["clock"] = ap.text(0.03, 0.97, "", transform=ap.transAxes, ha="left", va="top", fontsize=8,
                                 animated=True)
            d["f_ideal"], = af.plot([], [], color=IDEAL_GREY, lw=3.0, zorder=2, animated=True)
            d["f_meas"], = af.plot([], [], color="k", lw=1.2, zorder=3, animated=True)
            d["impulses"] = []
            top = fmax * 1.12
            for t_i, P in r.ideal.impacts:
                ann = af.annotate("", xy=(t_i, top), xytext=(t_i, 0.0), animated=True, zorder=4,
                                  arrowprops=dict(arrowstyle="-|>", color="tab:red", lw=1.5))
                txt = af.text(t_i, top, f" ideal impulse {P:.3f} N s", color="tab:red", fontsize=7, va="top",
                              ha="left", animated=True)
                d["impulses"].append((t_i, ann, txt))
            d["cursor"] = af.axvline(0.0, color="0.3", lw=0.6, zorder=1, animated=True)
            self._dyn.append(d)  # type: ignore[arg-type]
        self.canvas.draw()  # everything not animated
        self._bg = self.canvas.copy_from_bbox(self.fig.bbox)
        self.size_px = self.canvas.get_width_height()  # (width, height)

    # ---- static parts -------------------------------------------------------------------------
    def _plan_limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        pts = []
        for r in self.runs:
            stride = max(1, r.t.size // 400)
            for qk in r.q[::stride]:
                pts.extend(mechanism_segments(qk, r.l1_m, r.l2_m, r.crank_m).values())
            pts.append(r.tip)
            pts.append(r.barrier.p[None, :])
            if r.x0 is not None:
                pts.append(r.x0)
        p = np.vstack([np.reshape(a, (-1, 2)) for a in pts])
        lo, hi = p.min(axis=0) - MARGIN_M, p.max(axis=0) + MARGIN_M
        return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))

    def _static_plan(self, ax: Any, r: AnimRun, lim: tuple[tuple[float, float], tuple[float, float]]) -> None:
        (x_lo, x_hi), (y_lo, y_hi) = lim
        span = 4.0 * max(x_hi - x_lo, y_hi - y_lo)
        p, tan, n = r.barrier.p, r.barrier.tangent, r.barrier.n
        a, b = p - span * tan, p + span * tan
        band = np.array([a, b, b + 0.03 * n, a + 0.03 * n])  # 3 cm behind the face, hatched
        moving = r.barrier_shift is not None  # on a spring: drawn each frame where it is then
        self._barrier_artists = [
            *ax.fill(band[:, 0], band[:, 1], facecolor="none", edgecolor="0.55", hatch="////", lw=0.0, zorder=0,
                     animated=moving),
            *ax.plot([a[0], b[0]], [a[1], b[1]], color=BARRIER_COLOUR, lw=2.0, zorder=1, solid_capstyle="butt",
                     animated=moving)]
        if r.x0 is not None:
            ax.plot(r.x0[:, 0], r.x0[:, 1], color=X0_COLOUR, lw=0.7, alpha=0.5, zorder=2)
        ax.plot([0.0], [0.0], marker="s", ms=6, color="k", zorder=3)  # the base: shoulder and motor axes
        ax.set_xlim(x_lo, x_hi)
        ax.set_ylim(y_lo, y_hi)
        ax.set_aspect("equal", adjustable="box")
        ax.set_title(r.label, fontsize=9)
        ax.set_xlabel("x [m]", fontsize=8)
        ax.set_ylabel("y [m]", fontsize=8)
        ax.tick_params(labelsize=7)
        from matplotlib.lines import Line2D

        handles = [Line2D([], [], color=LINK_COLOUR, lw=3, label="links 1, 2"),
                   Line2D([], [], color=LINKAGE_COLOUR, lw=2.5, label="crank, coupler"),
                   Line2D([], [], ls="none", marker="o", color=TIP_COLOUR, label="joystick tip"),
                   Line2D([], [], ls="none", marker="+", mew=2, color=X0_COLOUR, label="$x_0$"),
                   Line2D([], [], color=FORCE_COLOUR, lw=2, label=f"force ({self.arrow_scale * 100:.2g} cm/N)")]
        # free of arm and path
        ax.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.0, 0.2), fontsize=6, frameon=False)

    def _static_force(self, ax: Any, r: AnimRun, fmax: float) -> None:
        t_end = max(rr.t_end for rr in self.runs)
        ax.set_xlim(0.0, t_end)
        ax.set_ylim(-0.05 * fmax, fmax * 1.3)
        ax.axhline(0.0, color="0.3", lw=0.5)
        ax.set_xlabel("time [s]", fontsize=8)
        ax.set_ylabel("interface force |F| [N]", fontsize=8)
        ax.tick_params(labelsize=7)
        from matplotlib.lines import Line2D

        ax.legend(handles=[Line2D([], [], color="k", lw=1.2, label="measured"),
                           Line2D([], [], color=IDEAL_GREY, lw=3, label="ideal")],
                  loc="upper right", fontsize=7, frameon=False)

    # ---- frames ---------------------------------------------------------------------------------
    def frame(self, t_s: float) -> np.ndarray:
        """(H, W, 3) uint8 RGB of the figure at simulated time t_s (s from the first sample)."""
        self.canvas.restore_region(self._bg)
        for r, d in zip(self.runs, self._dyn):
            k = int(np.searchsorted(r.t, t_s + TIME_TOL_S, side="right")) - 1
            k = min(max(k, 0), r.t.size - 1)
            segs = mechanism_segments(r.q[k], r.l1_m, r.l2_m, r.crank_m)
            for part, xy in segs.items():
                d[part].set_data(xy[:, 0], xy[:, 1])
            pivots = np.array([[0.0, 0.0], segs["link1"][1], segs["crank"][1], segs["coupler"][1]])
            d["joints"].set_data(pivots[:, 0], pivots[:, 1])
            d["trail"].set_data(r.tip[: k + 1, 0], r.tip[: k + 1, 1])
            d["tip"].set_data([r.tip[k, 0]], [r.tip[k, 1]])
            if r.x0 is not None:
                d["x0"].set_data([r.x0[k, 0]], [r.x0[k, 1]])
            f = r.force[k]
            arrow_on = float(np.hypot(*f)) * self.arrow_scale > 1e-4  # shorter than 0.1 mm: not drawn
            d["arrow"].set_visible(arrow_on)
            if arrow_on:
                d["arrow"].set_positions(tuple(r.tip[k]), tuple(r.tip[k] + self.arrow_scale * f))
            d["clock"].set_text(f"t = {r.t[k]:.3f} s" + (f"   ({self.speed:g}x)" if self.speed != 1.0 else ""))
            j = int(np.searchsorted(r.ideal.t, t_s, side="right"))
            d["f_ideal"].set_data(r.ideal.t[:j], np.linalg.norm(r.ideal.force[:j], axis=1))
            d["f_meas"].set_data(r.t[: k + 1], np.linalg.norm(r.force[: k + 1], axis=1))
            d["cursor"].set_xdata([t_s, t_s])
            if d["barrier"]:
                from matplotlib.transforms import Affine2D

                shift = Affine2D().translate(*r.barrier_shift[k])
                for a in d["barrier"]:
                    a.set_transform(shift + a.axes.transData)
            artists = list(d["barrier"]) + [d[p] for p in ("trail", "coupler", "crank", "link1", "link2", "joints",
                                                           "x0", "arrow", "tip", "clock", "f_ideal", "f_meas",
                                                           "cursor")]
            for t_i, ann, txt in d["impulses"]:
                if t_s >= t_i:
                    artists += [ann, txt]
            for a in sorted(artists, key=lambda a: a.get_zorder()):
                if a.get_visible():
                    self.fig.draw_artist(a)
        # Pixels as drawn (no blit to a screen is needed: Agg's buffer is the frame).
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()

    def frames(self, times: np.ndarray) -> Iterator[np.ndarray]:
        for t in times:
            yield self.frame(float(t))


# ---- output -------------------------------------------------------------------------------------


class Progress:
    """A progress bar on stderr (redrawn in place on a terminal, a line per 10 % otherwise)."""

    def __init__(self, total: int, what: str, enabled: bool = True, stream: Any = None) -> None:
        self.total, self.what, self.enabled = total, what, enabled
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self._last_decile = -1

    def update(self, done: int) -> None:
        if not self.enabled:
            return
        frac = done / self.total if self.total else 1.0
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        line = f"hogan-animate: [{bar}] {done}/{self.total} {self.what}, {time.monotonic() - self.t0:.1f} s"
        if self.tty:
            self.stream.write("\r" + line + ("\n" if done >= self.total else ""))
            self.stream.flush()
        elif int(10 * frac) > self._last_decile:
            self._last_decile = int(10 * frac)
            print(line, file=self.stream, flush=True)


def _palette_image(samples: list[np.ndarray], colours: int = 96) -> Any:
    """One palette for every frame, so colours never flicker: the artists' own colours exactly
    (small markers would be lost to a median cut), the rest from a few frames stacked."""
    from matplotlib.colors import to_rgb
    from PIL import Image

    exact = [tuple(round(255 * c) for c in to_rgb(k)) for k in
             (TIP_COLOUR, BARRIER_COLOUR, LINK_COLOUR, LINKAGE_COLOUR, X0_COLOUR, FORCE_COLOUR, IDEAL_GREY,
              "tab:red", "k", "w")]
    q = Image.fromarray(np.vstack(samples)).quantize(colors=colours - len(exact), method=Image.Quantize.MEDIANCUT,
                                                     dither=Image.Dither.NONE)
    used = len(q.getcolors(maxcolors=256) or [])
    rgb = [tuple(q.getpalette()[3 * i:3 * i + 3]) for i in range(used)]
    flat = [v for c in exact + [c for c in rgb if c not in exact] for v in c]
    pal = Image.new("P", (1, 1))
    pal.putpalette(flat + [0] * (768 - len(flat)))
    return pal


def write_gif(frames: Iterator[np.ndarray], n: int, path: Path, fps: float, palette_from: list[np.ndarray],
              progress: Progress) -> Path:
    """Quantise each RGB frame to one shared palette and write a looping GIF (Pillow)."""
    from PIL import Image

    pal = _palette_image(palette_from)
    imgs = []
    for i, f in enumerate(frames, start=1):
        imgs.append(Image.fromarray(f).quantize(palette=pal, dither=Image.Dither.NONE))
        progress.update(i)
    if len(imgs) != n:
        raise RuntimeError(f"rendered {len(imgs)} frames, expected {n}")
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=round(1000.0 / fps), loop=0,
                 optimize=False, disposal=1)
    return path


def ffmpeg_exe() -> str | None:
    """The ffmpeg binary: the one inside the imageio-ffmpeg wheel, else one on PATH, else None."""
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return shutil.which("ffmpeg")


def write_mp4(frames: Iterator[np.ndarray], n: int, path: Path, fps: float, size: tuple[int, int],
              progress: Progress, exe: str) -> Path:
    """H.264 MP4 (yuv420p, plays everywhere) through ffmpeg fed raw RGB frames on its stdin."""
    w, h = size
    cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
           "-r", f"{fps:g}", "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-c:v", "libx264",
           "-pix_fmt", "yuv420p", "-crf", "23", "-movflags", "+faststart", str(path)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdin is not None
    count = 0
    try:
        for f in frames:
            proc.stdin.write(np.ascontiguousarray(f).tobytes())
            count += 1
            progress.update(count)
    except BrokenPipeError:
        pass
    _, err = proc.communicate()
    if proc.returncode != 0 or count != n:
        raise RuntimeError(f"ffmpeg failed ({proc.returncode}): {err.decode(errors='replace').strip()[:300]}")
    return path


def animate(bags: Sequence[str | Path], out: str | Path, fps: float = 25.0, speed: float = 1.0,
            start_s: float | None = None, end_s: float | None = None, dpi: int = DEFAULT_DPI,
            progress: bool = True, warn: Any = None) -> dict[str, Any]:
    """Render bags side by side into out (.gif or .mp4); returns frames, size, seconds taken."""
    out = Path(out)
    kind = out.suffix.lower()
    if kind not in (".gif", ".mp4"):
        raise AnimateError(f"--out {out}: the animation must be a .gif or an .mp4")
    exe = ffmpeg_exe() if kind == ".mp4" else None
    if kind == ".mp4" and exe is None:
        raise AnimateError("MP4 needs ffmpeg: install imageio-ffmpeg (pinned in requirements.txt) or put ffmpeg "
                           "on PATH, or write a .gif")
    if kind == ".gif" and abs(100.0 / fps - round(100.0 / fps)) > 1e-9:
        (warn or _warn)(f"a GIF holds frame delays in 1/100 s: at {fps:g} fps it plays at "
                        f"{100.0 / max(round(100.0 / fps), 1):.4g} fps (10, 20, 25 or 50 are exact)")
    t0 = time.monotonic()
    runs = [load_animation(b) for b in bags]
    for b, r in zip(bags, runs):
        for n in r.notes:
            (warn or _warn)(f"{b}: {n}")
    t_last = max(r.t_end for r in runs)
    times = frame_times(0.0 if start_s is None else start_s, t_last if end_s is None else min(end_s, t_last),
                        fps, speed)
    anim = Animator(runs, dpi=dpi, speed=speed)
    bar = Progress(len(times), "frames", enabled=progress)
    out.parent.mkdir(parents=True, exist_ok=True)
    if kind == ".gif":
        sample = [anim.frame(float(t)) for t in (times[-1], times[len(times) // 2])]
        write_gif(anim.frames(times), len(times), out, fps, sample, bar)
    else:
        write_mp4(anim.frames(times), len(times), out, fps, anim.size_px, bar, exe)  # type: ignore[arg-type]
    return {"out": str(out), "frames": int(len(times)), "size_px": anim.size_px,
            "seconds": round(time.monotonic() - t0, 2), "bytes": out.stat().st_size}


def still(bags: Sequence[str | Path], out: str | Path, t_s: float, dpi: int = DEFAULT_DPI) -> Path:
    """One frame, at simulated time t_s, as a PNG."""
    from PIL import Image

    runs = [load_animation(b) for b in bags]
    anim = Animator(runs, dpi=dpi)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(anim.frame(t_s)).save(out)
    return out


def _warn(text: str) -> None:
    print(f"hogan-animate: warning: {text}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="hogan-animate",
        description="Render recorded bags (alone) into an animation of the arm striking the barrier with the "
                    "force trace growing below it; several bags are drawn side by side.")
    ap.add_argument("bags", nargs="+", help="rosbag2 folders (or .mcap files); two or more: side by side")
    ap.add_argument("-o", "--out", default=None,
                    help="output .gif or .mp4 (.png with --still); default <bag>/animation.gif for one bag, "
                         "./animation.gif for several")
    ap.add_argument("--fps", type=float, default=25.0, help="frames per second of the animation (default 25)")
    ap.add_argument("--speed", type=float, default=1.0,
                    help="simulated seconds per second of animation (default 1; 0.5 = half speed)")
    ap.add_argument("--start", type=float, default=None, help="first frame at this simulated time, s (default 0)")
    ap.add_argument("--end", type=float, default=None, help="last frame at or before this simulated time, s "
                    "(default the last sample)")
    ap.add_argument("--still", type=float, default=None, metavar="T",
                    help="write only the frame at simulated time T, s, as a PNG")
    ap.add_argument("--dpi", type=int, default=DEFAULT_DPI, help=f"pixels per inch (default {DEFAULT_DPI}: "
                    f"{round(COLUMN_IN[0] * DEFAULT_DPI)} x {round(COLUMN_IN[1] * DEFAULT_DPI)} px per bag)")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    for name in ("fps", "speed"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            print(f"hogan-animate: --{name} must be a finite number > 0, got {v}", file=sys.stderr)
            return 2
    if not 10 <= args.dpi <= 600:
        print(f"hogan-animate: --dpi must be in [10, 600], got {args.dpi}", file=sys.stderr)
        return 2
    default_dir = Path(args.bags[0]) if len(args.bags) == 1 and Path(args.bags[0]).is_dir() else Path(".")
    try:
        if args.still is not None:
            out = Path(args.out) if args.out else default_dir / "still.png"
            if out.suffix.lower() != ".png":
                raise AnimateError(f"--out {out}: a still is written as a .png")
            p = still(args.bags, out, args.still, dpi=args.dpi)
            print(f"hogan-animate: wrote {p}")
            return 0
        out = Path(args.out) if args.out else default_dir / "animation.gif"
        r = animate(args.bags, out, fps=args.fps, speed=args.speed, start_s=args.start, end_s=args.end,
                    dpi=args.dpi, progress=not args.quiet)
    except (BagError, AnimateError, ValueError, KeyError) as e:
        msg = " ".join(str(e).split())  # one line
        print(f"hogan-animate: {msg}", file=sys.stderr)
        return 2
    except RuntimeError as e:
        print(f"hogan-animate: {' '.join(str(e).split())}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("hogan-animate: interrupted", file=sys.stderr)
        return 130
    w, h = r["size_px"]
    print(f"hogan-animate: wrote {r['out']} ({r['frames']} frames, {w}x{h} px, {r['bytes'] / 1e6:.2f} MB, "
          f"{r['seconds']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
