"""Who imports what (docs/ARCHITECTURE.md): the ground-station tools stay light, the parameter
registry's base imports none of its clients, and no fc module looks up another's attributes by name."""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("fc.estimation", "fc.control", "fc.commander", "fc.navigator", "fc.failsafe", "fc.core", "fc.stack")


def _modules_after(stmt: str) -> list[str]:
    code = f"import sys, json; {stmt}; print(json.dumps(sorted(sys.modules)))"
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.parametrize("module", ["mavlink_tools.client", "mavlink_tools.cli", "mavlink_tools.missionfile"])
def test_ground_station_tools_load_no_flight_code(module):
    loaded = _modules_after(f"import {module}")
    assert [m for m in loaded if m.startswith(HEAVY)] == []


def test_param_registry_base_imports_none_of_its_clients():
    loaded = _modules_after("import fc.params")
    assert [m for m in loaded if m.startswith("fc.") and m != "fc.params"] == []


def test_no_attribute_lookups_by_name_in_fc():
    """getattr / hasattr / setattr with a literal name reach around a module's interface; the
    doors are typed (fc.messages) and public methods. Allowed: probes of a platform or library
    feature (socket.MSG_DONTWAIT, os.O_CLOEXEC, pymavlink's C CRC)."""
    probes = {"MSG_DONTWAIT", "mcrf4xx", "O_CLOEXEC"}
    bad = []
    for path in sorted((ROOT / "fc").rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                    and node.func.id in ("getattr", "hasattr") and len(node.args) >= 2
                    and isinstance(node.args[1], ast.Constant) and node.args[1].value not in probes):
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.func.id}(..., {node.args[1].value!r})")
    assert bad == []
