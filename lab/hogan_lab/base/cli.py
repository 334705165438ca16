"""What the lab's commands share on the command line."""
from __future__ import annotations

import argparse
import sys


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose error is one line and exit 2 (argparse's usage block would be more): the
    commands that take ROS arguments after --ros-args, whose usage text says little about those."""

    def error(self, message: str) -> None:
        print(f"{self.prog}: bad arguments: {message} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(2)
