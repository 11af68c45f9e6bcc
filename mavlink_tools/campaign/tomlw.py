"""A small TOML writer for the files a campaign leaves behind (replay scenarios, airframes,
parameter files): tables, arrays of tables, numbers, strings, booleans, arrays. Floats are written
with ``repr`` so that ``tomllib`` reads back the very same value (replays are exact)."""
from __future__ import annotations

import math
import re

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else '"' + k.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if hasattr(v, "item"):  # numpy scalar
        return _value(v.item())
    raise TypeError(f"cannot write {type(v).__name__} as TOML: {v!r}")


def _is_aot(v) -> bool:
    return isinstance(v, (list, tuple)) and len(v) > 0 and all(isinstance(x, dict) for x in v)


def dumps(data: dict, header: str = "") -> str:
    """TOML text of a nested dict (``header``: comment lines put first)."""
    out: list[str] = [f"# {ln}" if ln else "#" for ln in header.splitlines()] if header else []

    def table(d: dict, prefix: str) -> None:
        plain = [(k, v) for k, v in d.items() if not isinstance(v, dict) and not _is_aot(v)]
        for k, v in plain:
            out.append(f"{_key(k)} = {_value(v)}")
        for k, v in d.items():
            name = f"{prefix}.{_key(k)}" if prefix else _key(k)
            if isinstance(v, dict):
                out.append("")
                out.append(f"[{name}]")
                table(v, name)
            elif _is_aot(v):
                for item in v:
                    out.append("")
                    out.append(f"[[{name}]]")
                    table(item, name)

    table(data, "")
    return "\n".join(out).lstrip("\n") + "\n"
