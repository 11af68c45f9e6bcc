"""Shared by the console scripts: argparse that fails with one clear line (SPEC: a bad argument,
file or value exits non-zero with one line on stderr, no traceback)."""
from __future__ import annotations

import argparse
import sys


class OneLineParser(argparse.ArgumentParser):
    """argparse with a one-line error on stderr and exit code 2."""

    def error(self, message: str):  # noqa: D401
        print(f"{self.prog}: error: {message} (see --help)", file=sys.stderr)
        raise SystemExit(2)
