"""Draw docs/figures/conventions.png: the arm, its frames and the positive direction of every signal.

The geometry comes from the packages' default YAML files (src/rig_sim/config/rig_sim.yaml,
src/trajectory_virtual/config/trajectory_virtual.yaml), so the figure shows the real default rig
and task. The arm is drawn at the middle of the chord (x0 of the task pressing into the barrier)
and, faintly, at its start pose. Run from anywhere:

    MPLBACKEND=Agg .venv/bin/python docs/figures/make_conventions_figure.py
"""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 (after the backend is chosen)
import numpy as np  # noqa: E402
import yaml  # noqa: E402
from matplotlib.patches import FancyArrowPatch  # noqa: E402

from rig_sim.mechanism import inverse_kinematics  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
OUT = Path(__file__).resolve().parent / "conventions.png"


def _params(rel: str, node: str) -> dict:
    """The ros__parameters of `node` in the params file at ROOT/rel."""
    with open(ROOT / rel, encoding="utf-8") as fh:
        return yaml.safe_load(fh)[node]["ros__parameters"]


def _arrow(ax, p, v, color, label=None, lw=2.0, ls="-", text_off=(0.0, 0.0), fs=9):
    """An arrow from p along v (m), with an optional label at its head."""
    p = np.asarray(p, float)
    v = np.asarray(v, float)
    ax.add_patch(FancyArrowPatch(p, p + v, arrowstyle="-|>", mutation_scale=12, color=color, lw=lw, ls=ls,
                                 zorder=6))
    if label:
        q = p + v + np.asarray(text_off)
        ax.text(q[0], q[1], label, color=color, fontsize=fs, ha="center", va="center", zorder=7)


def _angle_arc(ax, centre, r, a0, a1, color, label, label_r=None):
    """An arc from angle a0 to a1 (rad, counter-clockwise positive) with an arrow head at a1."""
    t = np.linspace(a0, a1, 60)
    c = np.asarray(centre, float)
    ax.plot(c[0] + r * np.cos(t), c[1] + r * np.sin(t), color=color, lw=1.2, zorder=5)
    tip = c + r * np.array([math.cos(a1), math.sin(a1)])
    tangent = np.array([-math.sin(a1), math.cos(a1)]) * math.copysign(1.0, a1 - a0)
    ax.add_patch(FancyArrowPatch(tip - 0.004 * tangent, tip, arrowstyle="-|>", mutation_scale=10, color=color,
                                 zorder=6))
    lr = label_r if label_r is not None else r + 0.018
    am = 0.5 * (a0 + a1)
    ax.text(c[0] + lr * math.cos(am), c[1] + lr * math.sin(am), label, color=color, fontsize=10,
            ha="center", va="center", zorder=7)


def _torque_arc(ax, centre, r, a_mid, color, half_span=0.7):
    """A counter-clockwise arrow round `centre` (a positive torque about +z)."""
    _angle_arc(ax, centre, r, a_mid - half_span, a_mid + half_span, color, "")


def draw() -> Path:
    rig = _params("src/rig_sim/config/rig_sim.yaml", "rig_sim")
    traj = _params("src/trajectory_virtual/config/trajectory_virtual.yaml", "trajectory_virtual")
    arm, bar = rig["arm"], rig["barrier"]
    l1, l2, a = float(arm["l1_m"]), float(arm["l2_m"]), float(arm["crank_a_m"])
    circ = traj["circle"]
    cx, cy = (float(v) for v in circ["center_m"])
    r = float(circ["radius_m"])
    y_face = float(bar["point_m"][1])  # the line where the tip centre stops (barrier normal (0, -1))

    fig, ax = plt.subplots(figsize=(8.6, 7.4), dpi=130)

    # The task: x0's circle and the barrier.
    t = np.linspace(0.0, 2.0 * math.pi, 300)
    ax.plot(cx + r * np.cos(t), cy + r * np.sin(t), color="0.55", lw=1.0, ls="--", zorder=1)
    ax.text(cx - r - 0.008, cy - 0.02, "x0(t): circle,\ncounter-clockwise", color="0.4", fontsize=8,
            ha="right", va="center")
    ax.fill_between([-0.33, 0.33], y_face, y_face + 0.05, color="0.85", zorder=0)
    ax.axhline(y_face, color="0.3", lw=1.5, zorder=1)
    ax.text(-0.32, y_face + 0.025, f"barrier (rigid): tip centre stops on y = {y_face:.2f} m", fontsize=8,
            va="center", color="0.25")

    # Start pose, faint.
    s1, s2 = inverse_kinematics(l1, l2, tuple(rig["initial"]["tip_m"]))
    e0 = l1 * np.array([math.cos(s1), math.sin(s1)])
    tip0 = e0 + l2 * np.array([math.cos(s2), math.sin(s2)])
    ax.plot([0, e0[0], tip0[0]], [0, e0[1], tip0[1]], color="0.75", lw=3, zorder=2, solid_capstyle="round")
    ax.text(tip0[0] + 0.01, tip0[1] - 0.012, "start pose (tip at x0(0))", color="0.55", fontsize=8, ha="left")

    # The arm at the middle of the chord, pressed on the barrier.
    q1, q2 = inverse_kinematics(l1, l2, (cx, y_face))
    u1 = np.array([math.cos(q1), math.sin(q1)])
    u2 = np.array([math.cos(q2), math.sin(q2)])
    elbow = l1 * u1
    tip = elbow + l2 * u2
    crank_tip = -a * u2
    rear = elbow - a * u2
    ax.plot([0, elbow[0]], [0, elbow[1]], color="tab:blue", lw=5, solid_capstyle="round", zorder=3)
    ax.plot([rear[0], tip[0]], [rear[1], tip[1]], color="tab:orange", lw=5, solid_capstyle="round", zorder=3)
    ax.plot([0, crank_tip[0]], [0, crank_tip[1]], color="tab:green", lw=4, solid_capstyle="round", zorder=3)
    ax.plot([crank_tip[0], rear[0]], [crank_tip[1], rear[1]], color="tab:olive", lw=2.5, zorder=3)
    for p in (np.zeros(2), elbow, crank_tip, rear):
        ax.plot(*p, "o", ms=5, mfc="white", mec="k", zorder=4)
    ax.plot(*tip, "o", ms=7, color="k", zorder=4)
    ax.text(*(0.5 * elbow + 0.03 * np.array([u1[1], -u1[0]])), f"link 1\nl1 = {l1:.2f} m", color="tab:blue",
            fontsize=8, ha="left", va="center")
    ax.text(*(elbow + 0.45 * l2 * u2 + np.array([0.02, 0.0])), f"link 2, l2 = {l2:.2f} m\n(+ rear extension a)",
            color="tab:orange", fontsize=8, ha="left", va="bottom")
    ax.text(*(crank_tip + np.array([0.008, -0.012])), f"crank, a = {a:.2f} m (motor 2),\nanti-parallel to link 2",
            color="tab:green", fontsize=8, ha="left", va="top")
    ax.text(*(0.5 * (crank_tip + rear) + np.array([0.012, -0.005])), "coupler", color="tab:olive", fontsize=8,
            ha="left")

    # Base frame at the shoulder (z up, out of the page).
    _arrow(ax, (0, 0), (0.08, 0), "k", "x (base)", text_off=(0.0, -0.014))
    _arrow(ax, (0, 0), (0, 0.08), "k", "y", text_off=(-0.012, 0.0))
    ax.plot(0, 0, "o", ms=9, mfc="white", mec="k", zorder=5)
    ax.plot(0, 0, "o", ms=2.5, color="k", zorder=6)
    ax.text(-0.015, 0.012, "z (out of\nthe page)", fontsize=7, ha="right", va="bottom")

    # Absolute angles from the base x axis, counter-clockwise positive.
    _angle_arc(ax, (0, 0), 0.05, 0.0, q1, "tab:blue", "q1", label_r=0.085)
    ax.plot([elbow[0], elbow[0] + 0.07], [elbow[1], elbow[1]], color="0.5", lw=0.8, ls=":")
    _angle_arc(ax, elbow, 0.045, 0.0, q2, "tab:orange", "q2 (absolute)", label_r=0.068)

    # Positive motor torques: about +z, on link 1 (motor 1) and on the crank (motor 2).
    _torque_arc(ax, (0, 0), 0.12, q1 + 0.35, "tab:purple")
    head1 = 0.12 * np.array([math.cos(q1 + 1.05), math.sin(q1 + 1.05)])
    ax.text(head1[0] - 0.012, head1[1], "tau1 > 0\n(motor 1 on link 1)", color="tab:purple", fontsize=8,
            ha="right", va="center")
    _torque_arc(ax, (0, 0), 0.03, q2 + math.pi, "tab:red", half_span=0.9)
    ax.text(-0.03, -0.045, "tau2 > 0 (motor 2 on the crank,\nturns q2 counter-clockwise)", color="tab:red",
            fontsize=8, ha="right", va="top")

    # Joystick frame at the tip: x along link 2 (elbow to tip), y 90 deg counter-clockwise.
    _arrow(ax, tip, 0.07 * u2, "tab:brown", "x_j", text_off=0.015 * u2)
    _arrow(ax, tip, 0.07 * np.array([-u2[1], u2[0]]), "tab:brown", "y_j",
           text_off=0.015 * np.array([-u2[1], u2[0]]))
    # The force the tip exerts ON the barrier (what the joystick reports), here +y in the base frame.
    _arrow(ax, tip + np.array([0.012, 0.0]), (0.0, 0.075), "tab:red", "F (tip on environment)", lw=2.4,
           text_off=(0.06, 0.012))
    ax.text(*(tip + np.array([0.02, -0.03])), "tip: L(q)", fontsize=8, ha="left")

    ax.set_aspect("equal")
    ax.set_xlim(-0.34, 0.34)
    ax.set_ylim(-0.12, 0.52)
    ax.set_xlabel("x, m (base frame)")
    ax.set_ylabel("y, m (base frame)")
    ax.set_title("Frames and positive directions (default rig, arm at the middle of the chord)", fontsize=10)
    ax.grid(True, lw=0.3, color="0.9")
    fig.tight_layout()
    fig.savefig(OUT)
    plt.close(fig)
    return OUT


if __name__ == "__main__":
    print(draw())
