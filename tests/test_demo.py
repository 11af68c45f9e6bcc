"""`make demo` (mavlink_tools.demo) stopped with Ctrl-C: one line, status 130, no traceback, and no
process of the stack left behind, wherever the SIGINT lands (flying, drawing the figures)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mavlink_tools.demo import INTERRUPTED

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(120)


def _children_of_stack(out: Path) -> list[str]:
    """Processes still running with this test's output directory on their command line."""
    r = subprocess.run(["pgrep", "-af", str(out)], capture_output=True, text=True)
    return [ln for ln in r.stdout.splitlines() if "pgrep" not in ln]


@pytest.mark.parametrize("when", ["flying", "figures"])
def test_ctrl_c_ends_with_one_line(tmp_path, when):
    out = tmp_path / "demo"
    p = subprocess.Popen([sys.executable, "-m", "mavlink_tools.demo", "--out", str(out), "--duration", "20",
                          "--no-pin"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    marker = "OFFBOARD at t" if when == "flying" else "summary (judged"
    seen = []
    try:
        end = time.monotonic() + 90
        while time.monotonic() < end:
            line = p.stdout.readline()
            if not line:
                break
            seen.append(line)
            if marker in line:
                os.kill(p.pid, signal.SIGINT)
                break
        else:
            pytest.fail("demo never got there: " + "".join(seen[-5:]))
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5)
    assert p.returncode == 130, (p.returncode, err)
    assert "Traceback" not in err, err
    assert err.strip().splitlines() == [INTERRUPTED], err
    assert _children_of_stack(out) == []
