"""Shared fixtures. Every ROS process a test starts runs on loopback in a domain of its own."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from hogan_lab.rosenv import lease_domain, ros_env

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent

# In-process rclpy (tests that create nodes themselves) must also stay on loopback.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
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
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)
