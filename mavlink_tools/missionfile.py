"""Mission files: QGroundControl ``.plan`` (JSON) and ``QGC WPL 110`` text, plus expectations.

Both load into a :class:`MissionFile`: MAVLink mission items (MISSION_ITEM_INT layout: x/y in degE7
for global frames), the planned home, and the checks ``mavtool mission run`` evaluates.

Expectations live in the ``.plan`` itself under an extra top-level ``"expect"`` key (QGC and
MAVSDK's importer ignore unknown keys), or in a sidecar ``FILE.expect.toml`` / ``FILE.expect.json``
next to any mission file (a sidecar wins). Either holds a list of checks; see
:data:`mavlink_tools.expect.CHECKS` and docs/GCS.md.
"""
from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from fc.mission import (
    DO_COMMANDS,
    FRAME_GLOBAL,
    FRAME_GLOBAL_INT,
    GLOBAL_FRAMES,
    NAV_WAYPOINT,
    MissionItem,
    validate_item,
)


class MissionFileError(ValueError):
    """A mission or expectation file that cannot be used; the message names the file and the place."""


@dataclass
class MissionFile:
    path: Path
    items: list[MissionItem]
    home: tuple[float, float, float] | None = None  # planned home (lat, lon, alt AMSL)
    expect: list[dict] = field(default_factory=list)
    kind: str = "plan"


def _num(v, where: str) -> float:
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MissionFileError(f"{where}: expected a number, got {v!r}")
    return float(v)


def _item(seq, frame, command, current, autocontinue, params, x, y, z) -> MissionItem:
    glob = frame in GLOBAL_FRAMES
    scale = 1e7 if glob else 1e4

    def e7(v: float) -> int:
        return int(round(v * scale)) if math.isfinite(v) else 0

    return MissionItem(seq, frame, command, current, autocontinue, params[0], params[1], params[2], params[3],
                       e7(x), e7(y), z)


def load_plan(path: Path, data: dict | None = None) -> MissionFile:
    if data is None:
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise MissionFileError(f"{path}: not valid JSON: {exc.msg} at line {exc.lineno}") from None
    if not isinstance(data, dict) or data.get("fileType") != "Plan":
        raise MissionFileError(f"{path}: not a QGroundControl plan (fileType must be \"Plan\")")
    mission = data.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise MissionFileError(f"{path}: mission.items: missing or not a list")
    home = None
    ph = mission.get("plannedHomePosition")
    if isinstance(ph, list) and len(ph) >= 3 and all(isinstance(v, (int, float)) for v in ph[:3]):
        home = (float(ph[0]), float(ph[1]), float(ph[2]))
    items: list[MissionItem] = []
    for i, it in enumerate(mission["items"]):
        where = f"{path}: mission.items[{i}]"
        if not isinstance(it, dict):
            raise MissionFileError(f"{where}: not an object")
        if it.get("type") != "SimpleItem":
            raise MissionFileError(f"{where}: type {it.get('type')!r} not supported (only SimpleItem)")
        for k in ("command", "frame", "params"):
            if k not in it:
                raise MissionFileError(f"{where}: missing {k!r}")
        params = it["params"]
        if not isinstance(params, list) or len(params) != 7:
            raise MissionFileError(f"{where}.params: expected a list of 7 numbers or null")
        p = [_num(v, f"{where}.params[{k}]") for k, v in enumerate(params)]
        cmd, frame = it["command"], it["frame"]
        if not isinstance(cmd, int) or not isinstance(frame, int):
            raise MissionFileError(f"{where}: command and frame must be integers")
        items.append(_item(len(items), frame, cmd, 0, 1 if it.get("autoContinue", True) else 0, p[:4],
                           p[4], p[5], p[6]))
    mf = MissionFile(path, items, home, kind="plan")
    if "expect" in data:
        mf.expect = _expect_list(data["expect"], f"{path}: expect")
    return mf


def load_wpl(path: Path, text: str | None = None) -> MissionFile:
    """``QGC WPL 110``: one item a line, tab separated: seq current frame command p1 p2 p3 p4 x y z
    autocontinue. Item 0 is home (QGC and MAVProxy write it): it becomes the planned home and is not
    uploaded, as QGC does for PX4."""
    text = path.read_text() if text is None else text
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines or not lines[0].strip().startswith("QGC WPL 110"):
        raise MissionFileError(f"{path}: first line must be 'QGC WPL 110'")
    rows = []
    for n, ln in enumerate(lines[1:], start=2):
        f = ln.split()
        if len(f) != 12:
            raise MissionFileError(f"{path}:{n}: expected 12 fields, got {len(f)}")
        try:
            seq, cur, frame, cmd = (int(v) for v in f[:4])
            vals = [float(v) for v in f[4:11]]
            auto = int(float(f[11]))
        except ValueError:
            raise MissionFileError(f"{path}:{n}: not a number in {ln.strip()!r}") from None
        rows.append((n, seq, cur, frame, cmd, vals, auto))
    home = None
    items: list[MissionItem] = []
    for _n, seq, _cur, frame, cmd, vals, auto in rows:
        if seq == 0 and cmd == NAV_WAYPOINT and frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT):
            home = (vals[4], vals[5], vals[6])
            continue
        items.append(_item(len(items), frame, cmd, 0, auto, vals[:4], vals[4], vals[5], vals[6]))
    return MissionFile(path, items, home, kind="wpl")


def _expect_list(v, where: str) -> list[dict]:
    if isinstance(v, dict) and "expect" in v:
        v = v["expect"]
    if not isinstance(v, list) or not all(isinstance(c, dict) for c in v):
        raise MissionFileError(f"{where}: expected a list of checks (objects with a 'type')")
    from mavlink_tools.expect import validate_checks

    try:
        validate_checks(v)
    except ValueError as exc:
        raise MissionFileError(f"{where}: {exc}") from None
    return v


def load_sidecar(path: Path) -> list[dict] | None:
    for suffix, loader in ((".expect.toml", "toml"), (".expect.json", "json")):
        p = path.with_name(path.name + suffix)
        if not p.exists():
            continue
        try:
            if loader == "toml":
                data = tomllib.loads(p.read_text())
            else:
                data = json.loads(p.read_text())
        except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
            raise MissionFileError(f"{p}: cannot parse: {exc}") from None
        return _expect_list(data, str(p))
    return None


def load(path: str | Path) -> MissionFile:
    """Load a .plan or QGC WPL file (by content, not by name) and its expectations."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise MissionFileError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"{p}: cannot read: {exc}") from None
    head = text.lstrip()[:16]
    if head.startswith("QGC WPL"):
        mf = load_wpl(p, text)
    elif head.startswith("{"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise MissionFileError(f"{p}: not valid JSON: {exc.msg} at line {exc.lineno}") from None
        mf = load_plan(p, data)
    else:
        raise MissionFileError(f"{p}: neither a QGroundControl .plan (JSON) nor a 'QGC WPL 110' file")
    side = load_sidecar(p)
    if side is not None:
        mf.expect = side
    if not mf.items:
        raise MissionFileError(f"{p}: no mission items")
    for it in mf.items:
        res, why = validate_item(it)
        if res != 0:
            raise MissionFileError(f"{p}: {why}")
    return mf


def describe(it: MissionItem) -> str:
    from fc.mission import COMMAND_NAMES

    name = COMMAND_NAMES.get(it.command, f"CMD {it.command}")
    if it.command in DO_COMMANDS:
        if name == "GRIPPER":
            return f"{it.seq:3d} GRIPPER {'release' if int(it.param2) == 0 else 'grab'}"
        return f"{it.seq:3d} {name} {it.param2:g} m/s"
    if it.frame in GLOBAL_FRAMES:
        ref = "AMSL" if it.frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT) else "rel"
        pos = f"{it.x * 1e-7:.7f} {it.y * 1e-7:.7f} {it.z:.1f} m {ref}"
    else:
        pos = f"frame {it.frame} x={it.x} y={it.y} z={it.z:g}"
    extra = f" hold {it.param1:g} s" if it.param1 and math.isfinite(it.param1) and it.command in (16, 19) else ""
    return f"{it.seq:3d} {name} {pos}{extra}"
