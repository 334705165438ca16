"""Package metadata and entry points: setup.cfg (declarative)."""
from setuptools import setup

setup()
