"""A plugin law on the real impedance_controller process: the example (examples/passivity_law) named by its
entry point and by its import path answers bit for bit what the core gives with the same law, its state
(the passivity observer) carried from sample to sample; a bad plugin is one line, exit 2, before the node
answers anything."""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from helpers import spin_until
from test_controller_node import T_NS, _ProbeOnly

from impedance_controller.cycle import JOY, POTS, X0, ControllerCycle
from impedance_controller.params import ControllerConfig, default_model, default_params

pytestmark = pytest.mark.graph

EXE = str(Path(sys.executable).parent / "impedance_controller")
MODEL = default_model()
ENTRY, IMPORT_PATH = "passivity", "passivity_law.law:PassivityLaw"
PARAMS = {"alpha_max_nspm": 8.0, "delay_samples": 1}
N = 30


def _sample(k: int):
    """Sample k: the elbow oscillating (0.1 rad, 0.8 rad per sample) about the pose where x0 is: the torque,
    held a sample late, lags the motion and does work on the arm (the delayed spring is active), so the
    observer goes below zero and the damper acts."""
    q = np.array([0.6, 2.1 + 0.1 * math.sin(0.8 * k)])
    x0 = MODEL.tip_position((0.6, 2.1))
    return q, np.array([0.2, -0.1]), x0


def _cmd(law: str, law_params: str) -> list[str]:
    # a JSON object on a ROS command line: quoted again inside, or ROS's YAML reading makes it a mapping
    return [EXE, "--ros-args", "-p", f"law:={law}", "-p", f"law_params:={json.dumps(law_params)}",
            "-p", "stats_period_s:=100.0"]


@pytest.mark.parametrize("law", [ENTRY, IMPORT_PATH])
def test_the_node_runs_the_plugin_bit_for_bit(law, child_env):
    import os

    import rclpy

    cfg = ControllerConfig.from_params({**default_params(), "law": law, "law_params": json.dumps(PARAMS)})
    ref = ControllerCycle(cfg)
    os.environ["ROS_DOMAIN_ID"] = child_env["ROS_DOMAIN_ID"]
    proc = subprocess.Popen(_cmd(law, json.dumps(PARAMS)), env=child_env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    rig = None
    try:
        rig = _ProbeOnly(ctx)
        damped = 0
        for k in range(N):
            q, f, x0 = _sample(k)
            want = None
            for kind, v in ((X0, x0), (POTS, q), (JOY, f)):
                got = ref.offer(kind, k * T_NS, v)
                if got:
                    want = got[0]
            damped += ref.law.alpha_nspm > 0.0
            rig.send(k * T_NS, q, f, x0)
            assert spin_until(rig.ex, lambda: k * T_NS in rig.tau_stamps, 20.0), f"no answer to sample {k}"
            np.testing.assert_array_equal(rig.tau[rig.tau_stamps.index(k * T_NS)], want.torque, err_msg=f"k={k}")
        assert damped > 0, "the sequence never drove the observer below zero: it shows nothing of the state"
        assert ref.counts["law_errors"] == 0
        proc.send_signal(signal.SIGINT)
        assert spin_until(rig.ex, lambda: len(rig.stats) >= 1, 10.0), "no final stats"
        assert rig.stats[-1]["law_errors"] == 0 and rig.stats[-1]["cycles"] == N
        assert proc.wait(timeout=15) == 0
        assert f"law {law}" in proc.stderr.read()  # the start-up line names the law running
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if rig is not None:
            rig.close()
        rclpy.try_shutdown(context=ctx)


BAD_MODULE = textwrap.dedent("""\
    from impedance_controller.laws import Law

    class NotALaw:
        pass

    class Refuses(Law):
        name = "refuses"

        @classmethod
        def from_config(cls, cfg):
            raise ValueError("law_params.gain must be > 0, got -1")

        def step(self, q, qdot, f_joystick, x0, period_s):
            raise AssertionError("never reached")
    """)


@pytest.mark.parametrize("law, law_params, words", [
    ("no_such_module_h7:Law", "{}", ["no_such_module_h7", "does not import"]),
    ("broken_plugin_h7:Law", "{}", ["broken_plugin_h7", "does not import", "ZeroDivisionError"]),
    ("plugins_h7:Missing", "{}", ["plugins_h7", "has no 'Missing'"]),
    ("plugins_h7:NotALaw", "{}", ["NotALaw", "not a subclass of impedance_controller.laws.Law"]),
    ("plugins_h7:Refuses", "{}", ["law 'plugins_h7:Refuses'", "law_params.gain must be > 0"]),
    (ENTRY, json.dumps({"alpha_max_nspm": -2.0}), ["law 'passivity'", "law_params.alpha_max_nspm", "-2.0"]),
    (IMPORT_PATH, json.dumps({"delay": 1}), ["law 'passivity_law.law:PassivityLaw'", "unknown ['delay']"]),
    (ENTRY, "[1, 2]", ["law_params", "expected a JSON object"]),
    ("no_such_entry_point_h7", "{}", ["law: must be one of", "passivity", "no_such_entry_point_h7"]),
])
def test_a_bad_plugin_is_one_line_and_exit_2(law, law_params, words, child_env, tmp_path):
    (tmp_path / "plugins_h7.py").write_text(BAD_MODULE)
    (tmp_path / "broken_plugin_h7.py").write_text("1 / 0\n")
    env = {**child_env, "PYTHONPATH": f"{tmp_path}:{child_env.get('PYTHONPATH', '')}".rstrip(":")}
    r = subprocess.run(_cmd(law, law_params), env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("impedance_controller: bad parameters: "), lines[0]
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert "Traceback" not in r.stderr and "stats" not in r.stderr  # refused before the node ran
