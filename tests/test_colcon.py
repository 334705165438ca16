"""The colcon workspace builds (colcon from PyPI, no ROS sourced) and an installed executable starts."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from helpers import REPO, VENV_BIN

pytestmark = pytest.mark.graph


def _colcon() -> str:
    exe = VENV_BIN / "colcon"
    if not exe.exists():
        pytest.fail(f"colcon is not installed in {VENV_BIN} (requirements.txt pins colcon-common-extensions)")
    return str(exe)


def test_colcon_build_and_run_installed_executable(tmp_path, child_env):
    ws = tmp_path / "ros_ws"
    ws.mkdir()
    env = dict(child_env)
    # colcon's ament_python build needs setuptools from this venv; no ROS is sourced.
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    r = subprocess.run(
        [_colcon(), "build", "--base-paths", str(REPO / "src"), "--event-handlers", "console_direct-"],
        cwd=ws, env=env, capture_output=True, text=True, timeout=300,
    )
    assert r.returncode == 0, f"colcon build failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    install = ws / "install"
    for pkg in ("rig_sim", "trajectory_virtual", "impedance_controller"):
        exe = install / pkg / "lib" / pkg / pkg
        assert exe.is_file(), f"{exe} was not installed (ros2 run {pkg} {pkg} would not find it)"
        cfg = install / pkg / "share" / pkg / "config" / f"{pkg}.yaml"
        assert cfg.is_file(), f"{cfg} was not installed"
        assert (install / pkg / "share" / "ament_index" / "resource_index" / "packages" / pkg).is_file()

    # Start the installed trajectory_virtual the way `ros2 run` does (lib/<pkg>/<exe>), with the
    # install prefix on AMENT_PREFIX_PATH and its site-packages first, so the installed copy runs.
    site = next((install / "trajectory_virtual" / "lib").glob("python3*/site-packages"))
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(
        [str(install / p) for p in ("rig_sim", "trajectory_virtual", "impedance_controller")] + [sys.prefix]
    )
    env["PYTHONPATH"] = str(site)
    exe = install / "trajectory_virtual" / "lib" / "trajectory_virtual" / "trajectory_virtual"
    proc = subprocess.Popen([str(exe)], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        lines = []
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "streaming" in line:
                break
        assert any("streaming" in l for l in lines), "installed executable did not start:\n" + "".join(lines)
        assert proc.poll() is None
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=15)
        assert proc.returncode == 0, f"exit code {proc.returncode}:\n{''.join(lines)}{out}"
        # It must have run the installed copy, found through the ament index.
        probe = subprocess.run(
            [sys.executable, "-c", "import trajectory_virtual, sys; print(trajectory_virtual.__file__)"],
            env=env, capture_output=True, text=True, timeout=30,
        )
        assert str(site) in probe.stdout, probe.stdout + probe.stderr
    finally:
        if proc.poll() is None:
            proc.kill()
