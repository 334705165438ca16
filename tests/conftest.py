"""Shared fixtures. Every ROS process a test starts runs on loopback in a domain of its own."""
from __future__ import annotations

import os
import sys

import pytest

from hogan_lab.base.rosenv import ensure_local_discovery, lease_domain, ros_env

# In-process rclpy (tests that create nodes themselves) gets the same environment as the
# children: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (rule 1) plus the project's loopback-only
# Fast DDS profile (rig_bus.dds; LOCALHOST alone listens on every interface).
ensure_local_discovery()
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def ros_domain():
    """A ROS_DOMAIN_ID that no concurrent test or experiment on this machine holds."""
    with lease_domain() as lease:
        yield lease.domain_id


@pytest.fixture
def child_env(ros_domain):
    """Environment for child ROS processes of one test (loopback, own domain)."""
    return ros_env(ros_domain)


@pytest.fixture
def inproc_ros(ros_domain, monkeypatch):
    """rclpy initialised in this process on a leased domain; shut down afterwards."""
    import rclpy

    monkeypatch.setenv("ROS_DOMAIN_ID", str(ros_domain))
    for k, v in ros_env(ros_domain).items():
        if k.startswith(("ROS_", "FASTRTPS_", "FASTDDS_")):
            monkeypatch.setenv(k, v)
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.fixture(scope="session", autouse=True)
def busy_machine():
    """HOGAN_BUSY=N: N CPU-bound `python -c 'while True: pass'` processes beside the whole session.

    The suite must pass on a loaded machine: realtime tests assert what holds under load, the
    zero-miss figures of an idle machine are the benchmark's (benchmarks/run_all.py). Killed at the end.
    """
    import subprocess

    raw = os.environ.get("HOGAN_BUSY", "0").strip() or "0"
    try:
        n = int(raw)
    except ValueError:
        raise pytest.UsageError(f"HOGAN_BUSY={raw!r}: expected a whole number of busy processes") from None
    if n < 0:
        raise pytest.UsageError(f"HOGAN_BUSY={n}: expected >= 0 busy processes")
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL)
             for _ in range(n)]
    try:
        yield n
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait(10)
