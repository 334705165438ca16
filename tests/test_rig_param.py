"""`hogan-rig param` against running nodes (separate processes, a leased domain): a change accepted and
read back, a refusal with the node's own reason and exit 1, the node's warn line for it, and the errors
(no such node within the timeout, a value that is no parameter value, a name the node does not have)."""
from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml
from helpers import VENV_BIN

pytestmark = pytest.mark.graph


def _rig(env: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(VENV_BIN / "hogan-rig"), *args], env=env, capture_output=True, text=True, timeout=90)


def _wait_in_log(log: Path, text: str, timeout_s: float = 10.0) -> str:
    end = time.monotonic() + timeout_s
    while text not in log.read_text():
        assert time.monotonic() < end, f"no {text!r} in {log.name}:\n{log.read_text()[-2000:]}"
        time.sleep(0.05)  # polling the node's log for the line
    return log.read_text()


def test_hogan_rig_param_accepts_reads_back_and_refuses_with_the_nodes_reason(child_env, tmp_path):
    from impedance_controller.params import SPEC, ControllerConfig, default_params

    logs = {n: tmp_path / f"{n}.log" for n in ("impedance_controller", "rig_sim")}
    argv = {"impedance_controller": [str(VENV_BIN / "impedance_controller")],
            "rig_sim": [str(VENV_BIN / "rig_sim")]}
    procs = {}
    try:
        for n, a in argv.items():
            with open(logs[n], "w") as fh:
                procs[n] = subprocess.Popen(a, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                            env=child_env, start_new_session=True)
        # the first call waits for the node's parameter services itself (--timeout)
        r = _rig(child_env, "param", "get", "/impedance_controller", "B", "--timeout", "60")
        assert r.returncode == 0, r.stderr
        assert yaml.safe_load(r.stdout) == default_params()["B"]

        r = _rig(child_env, "param", "set", "/impedance_controller", "B", "[5.0,0.0,0.0,5.0]")
        assert r.returncode == 0, r.stdout + r.stderr
        r = _rig(child_env, "param", "get", "impedance_controller", "B")  # with or without the leading /
        assert r.returncode == 0 and yaml.safe_load(r.stdout) == [5.0, 0.0, 0.0, 5.0], r.stdout + r.stderr
        # a diagonal of 2 in whole numbers: sent as floats (the parameter's type), accepted
        r = _rig(child_env, "param", "set", "/impedance_controller", "B", "[4, 4]")
        assert r.returncode == 0, r.stdout + r.stderr
        assert yaml.safe_load(_rig(child_env, "param", "get", "/impedance_controller", "B").stdout) == [4.0, 4.0]

        # a negative K: refused by the node's validation, its words on stderr, exit 1, K unchanged
        bad = [-5.0, 0.0, 0.0, 5.0]
        with pytest.raises(ValueError) as why:
            ControllerConfig.from_params({**default_params(), "B": [4.0, 4.0], "K": bad})
        r = _rig(child_env, "param", "set", "/impedance_controller", "K", "[-5.0,0.0,0.0,5.0]")
        assert r.returncode == 1, r.stdout + r.stderr
        assert str(why.value) in r.stderr and "refused K" in r.stderr, r.stderr
        r = _rig(child_env, "param", "get", "/impedance_controller", "K")
        assert yaml.safe_load(r.stdout) == default_params()["K"], r.stdout
        text = _wait_in_log(logs["impedance_controller"], "parameter change refused (K=")
        line = next(ln for ln in text.splitlines() if "parameter change refused (K=" in ln)
        assert line.startswith("[WARN]") and str(why.value) in line, line

        # the rig's fixed parameters: refused, logged at warn by the rig too
        r = _rig(child_env, "param", "set", "/rig_sim", "duration_s", "5")
        assert r.returncode == 1 and "fixed for a run" in r.stderr, r.stdout + r.stderr
        text = _wait_in_log(logs["rig_sim"], "parameter change refused (duration_s=5.0)")
        assert any(ln.startswith("[WARN]") and "fixed for a run" in ln for ln in text.splitlines()), text[-2000:]

        r = _rig(child_env, "param", "list", "/impedance_controller")
        assert r.returncode == 0 and set(SPEC.names) <= set(r.stdout.split()), r.stdout

        r = _rig(child_env, "param", "set", "/impedance_controller", "k_diag", "[100.0,100.0]")
        assert r.returncode == 1 and "has no parameter 'k_diag'" in r.stderr, r.stderr
        r = _rig(child_env, "param", "get", "/impedance_controller", "k_diag")
        assert r.returncode == 1 and "has no parameter 'k_diag'" in r.stderr, r.stderr
        r = _rig(child_env, "param", "set", "/impedance_controller", "B", "[[5.0,0],[0,5.0]]")  # no nested lists
        assert r.returncode == 2 and "not a ROS parameter value" in r.stderr, r.stderr
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        codes = {}
        for n, p in procs.items():
            try:
                codes[n] = p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                codes[n] = p.wait(5)
    assert codes == {"impedance_controller": 0, "rig_sim": 0}, codes


def test_hogan_rig_param_without_the_node(child_env):
    r = _rig(child_env, "param", "get", "/impedance_controller", "B", "--timeout", "1.5")
    assert r.returncode == 1, r.stdout + r.stderr
    assert "no node /impedance_controller" in r.stderr and "within 1.5 s" in r.stderr, r.stderr
