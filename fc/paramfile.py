"""Parameters that persist: ``fc-params-<N>.toml`` in the working directory (SPEC: Instances and
ports), written safely, loaded at start.

What is stored: the values that differ from their defaults, as PX4 saves only the parameters that
were changed. A default that improves in a later version then reaches every vehicle that never
touched it, and the file stays short and readable. Entries the fc cannot use are kept in the file
when it is rewritten if they name a parameter this fc does not have (a file shared with another
version keeps its values), and dropped if they are bad values of known parameters (they are
replaced at the next save).

Format: a flat TOML table, one ``NAME = value`` per line, written by the fc::

    # fc parameters that differ from their defaults (SPEC: Instances and ports). ...
    ASMC_GAMMA = 0.1
    MIS_TAKEOFF_ALT = 2.5

Values are written as the shortest decimal that gives back the same float32 (the MAVLink wire type)
-- ``0.1``, not ``0.10000000149011612`` -- and INT32 parameters as integers.

Bad files (decided as PX4 does where PX4 decides, docs/GCS-SERVICES.md):
- An entry for an unknown parameter, a value that is not a number, out of range or not finite: one
  warning line naming the file, the key and why; the entry is ignored (the default stays) and the fc
  starts -- PX4's ``param import`` likewise skips a parameter it does not know and goes on.
- A file that cannot be read or is not TOML: :class:`ParamFileError` with one line naming the file
  (and the line); the fc refuses to start (SPEC: a bad file exits non-zero with one clear line).
  Starting on defaults instead would overwrite the user's values at the first save.

Writing: temp file in the same directory, ``fsync``, ``os.replace``, ``fsync`` of the directory --
a reader (or the next start) sees the complete old or the complete new file, also when the process
is killed in the middle (tests/test_paramfile.py kills writers in a loop).

Interface for the daemon::

    path = resolve_param_file(args.param_file, instance)     # None for --param-file none
    loaded = load_params(path, store)                        # ParamFileError -> exit 2
    for issue in loaded.issues: warn(str(issue))             # one line each
    ... apply --param, MAV_SYS_ID from -i ...                # these are not saved
    saver = ParamSaver(store, path, loaded).start()          # None path: memory only
    ... MAV_CMD_PREFLIGHT_STORAGE: result, text = saver.storage_command(p1)
    ... at exit: saver.close()                               # writes what is pending

The saver listens to the store (``ParamStore.subscribe``): the callback only records the change and
wakes the saver's thread, which writes ``debounce_s`` (0.5 s) after the last change -- never on the
control loop.
"""
from __future__ import annotations

import math
import os
import re
import struct
import threading
import time
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fc.params import ParamError, ParamStore

__all__ = [
    "DEFAULT_NAME", "ParamFileError", "ParamFileIssue", "LoadResult", "resolve_param_file", "read_param_file",
    "load_params", "write_param_file", "format_value", "ParamSaver",
]

DEFAULT_NAME = "fc-params-{instance}.toml"
HEADER = ("# fc parameters that differ from their defaults (SPEC: Instances and ports).\n"
          "# Written by the fc when a parameter changes; edit only while the fc is stopped.\n")
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")

# MAV_RESULT values (common.xml), to keep this module free of the MAVLink dialect
_ACCEPTED, _DENIED, _UNSUPPORTED, _FAILED = 0, 2, 3, 4


class ParamFileError(ValueError):
    """The parameter file as a whole cannot be used; ``str()`` is the one line to print."""


@dataclass(frozen=True, slots=True)
class ParamFileIssue:
    path: Path
    key: str
    reason: str

    def __str__(self) -> str:
        return f"{self.path}: {self.key}: {self.reason}; ignored, the default stays"


@dataclass
class LoadResult:
    path: Path | None
    existed: bool = False
    applied: dict[str, float] = field(default_factory=dict)  # name -> value set into the store
    issues: list[ParamFileIssue] = field(default_factory=list)
    unknown: dict[str, Any] = field(default_factory=dict)  # entries for parameters this fc lacks


def resolve_param_file(arg: str | os.PathLike | None, instance: int = 0,
                       cwd: str | os.PathLike | None = None) -> Path | None:
    """``--param-file`` -> the file to use: None/'' -> ``<cwd>/fc-params-<N>.toml``; 'none' (any
    case) -> None (parameters in memory only); else that path."""
    if arg is None or str(arg) == "":
        return Path(cwd if cwd is not None else os.getcwd()) / DEFAULT_NAME.format(instance=int(instance))
    if str(arg).strip().lower() == "none":
        return None
    return Path(arg)


def read_param_file(path: str | os.PathLike) -> dict[str, Any]:
    """The file's table ({} if it does not exist). ParamFileError for anything else that fails."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        return {}
    except IsADirectoryError:
        raise ParamFileError(f"{p}: is a directory, not a parameter file") from None
    except OSError as exc:
        raise ParamFileError(f"{p}: cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParamFileError(f"{p}: not a text file (byte {exc.start} is not UTF-8)") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParamFileError(f"{p}: not a TOML parameter file: {exc} "
                             "(fix or remove it, or start with --param-file none)") from None


def load_params(path: str | os.PathLike | None, store: ParamStore) -> LoadResult:
    """Apply the file's values to ``store`` (range-checked by the store). Entry problems are
    returned as issues; file problems raise ParamFileError; no file = nothing to do."""
    if path is None:
        return LoadResult(None)
    p = Path(path)
    res = LoadResult(p, existed=p.exists())
    table = read_param_file(p)
    for key, value in table.items():
        if key not in store:
            res.unknown[key] = value
            res.issues.append(ParamFileIssue(p, key, "no such parameter in this fc"))
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            shown = "a table" if isinstance(value, dict) else repr(value)
            res.issues.append(ParamFileIssue(p, key, f"not a number: {shown}"))
            continue
        try:
            v = store.check(key, value)
        except ParamError as exc:
            res.issues.append(ParamFileIssue(p, key, str(exc).removeprefix(f"{key}: ")))
            continue
        store.set(key, v)
        res.applied[key] = v
    return res


def format_value(v: float, is_int: bool = False) -> str:
    """TOML text of a value: an integer for INT32 parameters; else the shortest decimal that gives
    back the same float32 when the value is a float32 (what MAVLink carries), else repr()."""
    if is_int and float(v).is_integer():
        return str(int(v))
    v = float(v)
    if v.is_integer() and abs(v) < 1e15:
        return f"{v:.1f}"
    try:
        f32 = struct.unpack("<f", struct.pack("<f", v))[0]
    except OverflowError:
        f32 = None
    if f32 == v:
        for digits in range(1, 10):
            s = f"{v:.{digits}g}"
            if struct.unpack("<f", struct.pack("<f", float(s)))[0] == v:
                return s if any(c in s for c in ".en") else s + ".0"
    return repr(v)


def _key(name: str) -> str:
    return name if _BARE_KEY.match(name) else '"' + name.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _toml_value(v: Any) -> str | None:
    """TOML text of a kept foreign entry (numbers, booleans, strings); None if it cannot be kept."""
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
    return None


def write_param_file(path: str | os.PathLike, values: Mapping[str, float], *,
                     int_names: Iterable[str] = (), extra: Mapping[str, Any] | None = None) -> None:
    """Write ``values`` (+ ``extra`` foreign entries) atomically: temp file, fsync, rename, fsync dir."""
    p = Path(path)
    ints = set(int_names)
    lines = [HEADER]
    for name in sorted(values):
        lines.append(f"{_key(name)} = {format_value(values[name], name in ints)}\n")
    for name in sorted(extra or {}):
        text = _toml_value((extra or {})[name])
        if text is not None and name not in values:
            lines.append(f"{_key(name)} = {text}\n")
    data = "".join(lines).encode("utf-8")
    directory = p.parent if str(p.parent) else Path(".")
    tmp = directory / f".{p.name}.tmp-{os.getpid()}-{threading.get_ident()}"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_CLOEXEC", 0), 0o644)
    try:
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:  # make the rename itself durable (POSIX); not possible everywhere
        dfd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def remove_stale_temps(path: Path) -> None:
    """Temp files left by a writer that was killed (never the file itself)."""
    try:
        for t in path.parent.glob(f".{path.name}.tmp-*"):
            try:
                t.unlink()
            except OSError:
                pass
    except OSError:
        pass


class ParamSaver:
    """Keeps the parameter file in step with the store: changes are recorded by a store listener
    (cheap, any thread) and written by a background thread ``debounce_s`` after the last change.

    ``persisted`` = the file's valid entries + every change made after :meth:`start` (a change back
    to the default removes the entry). Start-up overrides applied before :meth:`start`
    (``--param``, MAV_SYS_ID from ``-i``) are therefore not written. ``path=None``: memory only
    (every method works and writes nothing). ``error`` holds the last write failure (for a
    STATUSTEXT); the fc keeps flying and retries at the next change.
    """

    def __init__(self, store: ParamStore, path: str | os.PathLike | None, loaded: LoadResult | None = None, *,
                 debounce_s: float = 0.5, int_names: Iterable[str] = ()):
        self.store = store
        self.path = Path(path) if path is not None else None
        self.debounce_s = float(debounce_s)
        # INT32 parameters are written as integers: the names given, and any ParamDef typed INT32
        self.int_names = set(int_names) | {
            n for n in store.names() if store.definition(n).type == "INT32"}
        self.persisted: dict[str, float] = dict(loaded.applied) if loaded else {}
        self.extra: dict[str, Any] = dict(loaded.unknown) if loaded else {}
        self.writes = 0
        self.error: str | None = None
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._dirty = False
        self._last_change = 0.0
        self._started = False
        self._closed = False
        self._suspend = 0  # >0 while reset_to_defaults sets many values
        self._thread: threading.Thread | None = None
        self._io_lock = threading.Lock()  # one writer at a time: snapshots reach the disk in order

    # -- lifecycle -------------------------------------------------------------------------------
    def start(self) -> ParamSaver:
        if self._started:
            return self
        self._started = True
        self.store.subscribe(self._on_change)
        if self.path is not None:
            remove_stale_temps(self.path)
            self._thread = threading.Thread(target=self._run, name="param-saver", daemon=True)
            self._thread.start()
        return self

    def close(self, timeout: float = 5.0) -> None:
        """Write what is pending and stop the thread. Idempotent."""
        if self._closed:
            return
        self.flush(timeout)
        self._closed = True
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def __enter__(self) -> ParamSaver:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- changes ---------------------------------------------------------------------------------
    def _on_change(self, name: str, value: float) -> None:
        if self._closed:
            return
        d = self.store.definition(name)
        with self._lock:
            if value == d.default:
                self.persisted.pop(name, None)
            else:
                self.persisted[name] = value
            self._dirty = True
            self._last_change = time.monotonic()
        if not self._suspend:
            self._wake.set()

    @property
    def pending(self) -> bool:
        return self._dirty

    def flush(self, timeout: float = 5.0) -> bool:
        """Write now if anything is pending (from the calling thread); True when the file is current."""
        if self.path is None:
            with self._lock:
                self._dirty = False
            return True
        return self._write_if_dirty()

    def request_write(self) -> None:
        """Write soon, from the saver's thread, without the debounce wait (never blocks)."""
        with self._lock:
            self._dirty = True
            self._last_change = 0.0
        self._wake.set()

    def _write_if_dirty(self) -> bool:
        with self._io_lock:
            with self._lock:
                if not self._dirty:
                    return self.error is None
                values = dict(self.persisted)
                extra = dict(self.extra)
                self._dirty = False
            try:
                write_param_file(self.path, values, int_names=self.int_names, extra=extra)
            except OSError as exc:
                with self._lock:
                    self._dirty = True  # tried again at the next change / flush
                    self.error = f"{self.path}: cannot save parameters: {exc.strerror or exc}"
                return False
            with self._lock:
                self.writes += 1
                self.error = None
            return True

    def _run(self) -> None:
        while not self._closed:
            self._wake.wait()
            if self._closed:
                break
            # debounce: wait until no change for debounce_s
            while not self._closed:
                with self._lock:
                    quiet = time.monotonic() - self._last_change
                if quiet >= self.debounce_s:
                    break
                time.sleep(min(self.debounce_s - quiet, self.debounce_s) + 0.001)
            self._wake.clear()
            self._write_if_dirty()

    # -- MAV_CMD_PREFLIGHT_STORAGE (245) ---------------------------------------------------------
    def reset_to_defaults(self, keep: Iterable[str] = ("MAV_SYS_ID",)) -> list[str]:
        """Every parameter back to its default except ``keep`` (MAV_SYS_ID: the instance's identity,
        set from ``-i``); the file is rewritten without them by the saver's thread right away (the
        caller never waits for the disk). Returns the names changed."""
        keep_set = set(keep)
        changed = []
        self._suspend += 1
        try:
            for name in self.store.names():
                if name in keep_set:
                    continue
                d = self.store.definition(name)
                if self.store.get(name) != d.default:
                    self.store.set(name, d.default)
                    changed.append(name)
            with self._lock:
                for name in list(self.persisted):
                    if name not in keep_set:
                        del self.persisted[name]
                self.extra.clear()
        finally:
            self._suspend -= 1
        self.request_write()
        return changed

    def storage_command(self, p1: float, keep: Iterable[str] = ("MAV_SYS_ID",)) -> tuple[int, str]:
        """MAV_CMD_PREFLIGHT_STORAGE param1 -> (MAV_RESULT, STATUSTEXT): 0 read the file again, 1 write
        it now, 2 reset to defaults (PX4's meanings). Other values: UNSUPPORTED. Writes happen on the
        saver's thread (the answer does not wait for the disk); a failure shows in ``error``."""
        try:
            action = int(p1)
        except (TypeError, ValueError):
            return _UNSUPPORTED, "PREFLIGHT_STORAGE: param1 must be 0, 1 or 2"
        if not math.isfinite(p1) or action != p1 or action not in (0, 1, 2):
            return _UNSUPPORTED, f"PREFLIGHT_STORAGE: param1 {p1:g} is not 0 (load), 1 (save) or 2 (reset)"
        where = str(self.path) if self.path is not None else "memory (--param-file none)"
        if action == 2:
            changed = self.reset_to_defaults(keep)
            return _ACCEPTED, f"Parameters reset to defaults ({len(changed)} changed), saved to {where}"
        if action == 1:
            if self.error:
                return _FAILED, self.error
            self.request_write()
            return _ACCEPTED, f"Parameters saved to {where}"
        if self.path is None:
            return _DENIED, "No parameter file to load (--param-file none)"
        try:
            res = load_params(self.path, self.store)
        except ParamFileError as exc:
            return _FAILED, str(exc)
        with self._lock:
            self.persisted.update(res.applied)
            self.extra.update(res.unknown)
        text = f"Parameters loaded from {where} ({len(res.applied)} values)"
        if res.issues:
            text += f", {len(res.issues)} entries ignored"
        return _ACCEPTED, text
