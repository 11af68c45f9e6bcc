"""Parameter persistence (fc/paramfile.py): fc-params-<N>.toml, load rules for bad files, the
debounced saver, PREFLIGHT_STORAGE, and atomic writes under SIGKILL (writers killed in a loop)."""
from __future__ import annotations

import os
import random
import signal
import struct
import subprocess
import sys
import textwrap
import time
import tomllib
from pathlib import Path

import pytest

from fc.paramfile import (
    DEFAULT_NAME,
    ParamFileError,
    ParamSaver,
    format_value,
    load_params,
    read_param_file,
    resolve_param_file,
    write_param_file,
)
from fc.params import ParamDef, ParamStore
from fc.registry import default_store

REPO = Path(__file__).resolve().parents[1]


def small_store() -> ParamStore:
    return ParamStore([
        ParamDef("MAV_SYS_ID", 1, 1, 255, "", "System id"),
        ParamDef("ASMC_GAMMA", 0.15, 0.0, 2.0, "kg s^2/m^2", "mass adaptation gain"),
        ParamDef("MIS_TAKEOFF_ALT", 1.0, 0.2, 50.0, "m", "take-off altitude"),
        ParamDef("SYS_AUTOSTART", 4001, 0, 9_999_999, "", "airframe"),
        ParamDef("COM_ARM_WO_GPS", 0, 0, 1, "", "arm without GPS"),
    ])


def f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0]


def wait_until(pred, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def test_resolve_the_file_name(tmp_path):
    assert DEFAULT_NAME.format(instance=2) == "fc-params-2.toml"
    assert resolve_param_file(None, 3, cwd=tmp_path) == tmp_path / "fc-params-3.toml"
    assert resolve_param_file("", 0, cwd=tmp_path) == tmp_path / "fc-params-0.toml"
    for none in ("none", "None", "NONE"):
        assert resolve_param_file(none, 0) is None
    assert resolve_param_file("best_params.toml", 5) == Path("best_params.toml")


def test_load_applies_good_entries_and_names_the_bad_ones(tmp_path):
    p = tmp_path / "fc-params-0.toml"
    p.write_text(textwrap.dedent("""\
        ASMC_GAMMA = 0.1
        MIS_TAKEOFF_ALT = 99.0
        SYS_AUTOSTART = 5001
        NOT_A_PARAM = 3.5
        MAV_SYS_ID = "two"
        COM_ARM_WO_GPS = true
        ["QUOTED KEY"]
        x = 1
        """))
    store = small_store()
    res = load_params(p, store)
    assert res.existed and res.applied == {"ASMC_GAMMA": 0.1, "SYS_AUTOSTART": 5001.0}
    assert store["ASMC_GAMMA"] == 0.1 and store["SYS_AUTOSTART"] == 5001
    assert store["MIS_TAKEOFF_ALT"] == 1.0 and store["MAV_SYS_ID"] == 1  # bad entries: defaults stay
    lines = [str(i) for i in res.issues]
    assert len(lines) == 5
    assert f"{p}: MIS_TAKEOFF_ALT: 99 outside [0.2, 50] m; ignored, the default stays" in lines
    assert f"{p}: NOT_A_PARAM: no such parameter in this fc; ignored, the default stays" in lines
    assert f"{p}: MAV_SYS_ID: not a number: 'two'; ignored, the default stays" in lines
    assert f"{p}: COM_ARM_WO_GPS: not a number: True; ignored, the default stays" in lines
    assert any(line.startswith(f"{p}: QUOTED KEY: no such parameter") for line in lines)
    assert all("\n" not in line for line in lines)
    assert set(res.unknown) == {"NOT_A_PARAM", "QUOTED KEY"}  # kept in the file at the next save


def test_non_finite_values_are_refused(tmp_path):
    p = tmp_path / "f.toml"
    p.write_text("ASMC_GAMMA = nan\nMIS_TAKEOFF_ALT = inf\n")
    store = small_store()
    res = load_params(p, store)
    assert not res.applied and len(res.issues) == 2 and store["ASMC_GAMMA"] == 0.15
    assert "finite" in str(res.issues[0])


def test_a_file_that_is_not_a_parameter_file_stops_the_start(tmp_path):
    bad = tmp_path / "fc-params-0.toml"
    bad.write_text("ASMC_GAMMA = 0.1\nMIS_TAKEOFF_ALT = = 3\n")
    store = small_store()
    with pytest.raises(ParamFileError) as e:
        load_params(bad, store)
    msg = str(e.value)
    assert msg.startswith(f"{bad}: not a TOML parameter file") and "line 2" in msg and "\n" not in msg
    assert store["ASMC_GAMMA"] == 0.15  # nothing applied from a file that is refused
    binary = tmp_path / "b.toml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ParamFileError, match="not a text file"):
        read_param_file(binary)
    with pytest.raises(ParamFileError, match="is a directory"):
        read_param_file(tmp_path)
    res = load_params(tmp_path / "absent.toml", store)  # no file yet: the first start
    assert not res.existed and not res.applied and not res.issues
    assert load_params(None, store).path is None  # --param-file none


def test_values_are_written_readably_and_read_back_exactly_on_the_wire(tmp_path):
    assert format_value(0.1) == "0.1"
    assert format_value(f32(0.1)) == "0.1"  # what a MAVLink PARAM_SET of 0.1 stores
    assert format_value(f32(0.486)) == "0.486"
    assert format_value(2.0) == "2.0" and format_value(4001, is_int=True) == "4001"
    assert format_value(1 / 3) == repr(1 / 3)  # not a float32: exact
    assert format_value(f32(1e-5)) in ("1e-05", "1e-5")
    p = tmp_path / "w.toml"
    vals = {"A_F32": f32(0.1), "B_F64": 1 / 3, "C_INT": 4001.0, "D_SMALL": f32(1.2345e-7), "E_NEG": -2.5}
    write_param_file(p, vals, int_names={"C_INT"}, extra={"OTHER_VERSION": 7, "NAME WITH SPACE": 1.5})
    text = p.read_text()
    assert text.startswith("# fc parameters") and "C_INT = 4001\n" in text and "A_F32 = 0.1\n" in text
    back = tomllib.loads(text)
    assert f32(back["A_F32"]) == vals["A_F32"] and back["B_F64"] == vals["B_F64"]
    assert f32(back["D_SMALL"]) == vals["D_SMALL"] and back["C_INT"] == 4001 and back["E_NEG"] == -2.5
    assert back["OTHER_VERSION"] == 7 and back["NAME WITH SPACE"] == 1.5
    assert not list(tmp_path.glob(".w.toml.tmp-*"))


def test_saver_writes_changes_not_start_up_overrides(tmp_path):
    p = tmp_path / "fc-params-1.toml"
    p.write_text("ASMC_GAMMA = 0.1\nFUTURE_PARAM = 2.0\n")
    store = small_store()
    loaded = load_params(p, store)
    store.set("MIS_TAKEOFF_ALT", 3.0)  # --param MIS_TAKEOFF_ALT=3 (wins over the file, not saved)
    store.set("MAV_SYS_ID", 2)  # from -i 1
    saver = ParamSaver(store, p, loaded, debounce_s=0.05, int_names={"SYS_AUTOSTART"}).start()
    try:
        store.set("SYS_AUTOSTART", 5001)  # PARAM_SET from a ground station
        assert wait_until(lambda: saver.writes >= 1)
        assert tomllib.loads(p.read_text()) == {"ASMC_GAMMA": 0.1, "SYS_AUTOSTART": 5001, "FUTURE_PARAM": 2.0}
        store.set("ASMC_GAMMA", 0.15)  # back to the default: no longer stored
        store.set("MIS_TAKEOFF_ALT", 2.5)  # changed after start: stored
        saver.flush()
        assert tomllib.loads(p.read_text()) == {"SYS_AUTOSTART": 5001, "MIS_TAKEOFF_ALT": 2.5, "FUTURE_PARAM": 2.0}
    finally:
        saver.close()


def test_saver_debounces_a_burst_of_changes(tmp_path):
    p = tmp_path / "fc-params-0.toml"
    store = small_store()
    saver = ParamSaver(store, p, debounce_s=0.3).start()
    try:
        for i in range(200):
            store.set("MIS_TAKEOFF_ALT", 1.0 + i * 0.01)
        assert wait_until(lambda: saver.writes >= 1)
        assert saver.writes < 200  # not one write per change
        saver.flush()
        assert tomllib.loads(p.read_text())["MIS_TAKEOFF_ALT"] == pytest.approx(2.99)
    finally:
        saver.close()


def test_memory_only_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    store = small_store()
    path = resolve_param_file("none", 0)
    saver = ParamSaver(store, path, load_params(path, store)).start()
    store.set("ASMC_GAMMA", 0.3)
    assert saver.storage_command(1)[0] == 0 and saver.storage_command(0)[0] == 2  # save: nothing; load: DENIED
    saver.close()
    assert list(tmp_path.iterdir()) == []


def test_preflight_storage_reset_save_and_load(tmp_path):
    p = tmp_path / "fc-params-0.toml"
    store = small_store()
    saver = ParamSaver(store, p, debounce_s=0.05).start()
    try:
        store.set("MAV_SYS_ID", 3)
        store.set("ASMC_GAMMA", 0.4)
        store.set("MIS_TAKEOFF_ALT", 4.0)
        saver.flush()
        result, text = saver.storage_command(2)  # reset to defaults
        assert result == 0 and "reset to defaults (2 changed)" in text
        assert store["ASMC_GAMMA"] == 0.15 and store["MIS_TAKEOFF_ALT"] == 1.0
        assert store["MAV_SYS_ID"] == 3  # the instance's identity stays
        assert wait_until(lambda: tomllib.loads(p.read_text()) == {"MAV_SYS_ID": 3.0})
        p.write_text("ASMC_GAMMA = 0.7\n")  # edited while running, then "load" (p1 = 0)
        result, text = saver.storage_command(0)
        assert result == 0 and store["ASMC_GAMMA"] == 0.7 and "1 values" in text
        assert saver.storage_command(1) == (0, f"Parameters saved to {p}")
        assert saver.storage_command(3)[0] == 3 and saver.storage_command(float("nan"))[0] == 3
        assert saver.storage_command(0.5)[0] == 3
    finally:
        saver.close()


def test_stale_temp_files_are_cleaned_at_start(tmp_path):
    p = tmp_path / "fc-params-0.toml"
    (tmp_path / ".fc-params-0.toml.tmp-123-456").write_text("half")
    ParamSaver(small_store(), p).start().close()
    assert not list(tmp_path.glob(".fc-params-0.toml.tmp-*"))


WRITER = """
import os, sys, time
from fc.paramfile import write_param_file
_write = os.write
def slow_write(fd, data):  # a slow disk: 1 kB per system call, so that kills land inside writes
    n = _write(fd, bytes(data[:1024]))
    time.sleep(0.0005)
    return n
os.write = slow_write
path, n, k = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
print("ready", flush=True)
while True:
    k += 1
    write_param_file(path, {f"P{i:04d}": float(k) for i in range(n)})
"""


def test_a_writer_killed_mid_write_never_leaves_a_torn_file(tmp_path):
    """SIGKILL a process that rewrites the file as fast as it can (its disk made slow: 1 kB per
    write call), 25 times at random moments: the file is always a complete version (every key, all
    of the same version), also when the kill lands inside a write (a temp file is left behind)."""
    p = tmp_path / "fc-params-0.toml"
    n = 4000  # ~70 kB a version: a write takes long enough to be hit
    write_param_file(p, {f"P{i:04d}": 0.0 for i in range(n)})
    rnd = random.Random(2)
    versions = set()
    mid_write = 0
    for run in range(25):
        w = subprocess.Popen([sys.executable, "-c", WRITER, str(p), str(n), str(run * 100_000)], cwd=REPO,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
        try:
            assert w.stdout.readline().strip() == b"ready", w.stderr.read()
            time.sleep(rnd.uniform(0.0, 0.15))
        finally:
            os.kill(w.pid, signal.SIGKILL)
            w.wait(5)
            w.stdout.close()
            w.stderr.close()
        table = tomllib.loads(p.read_text())
        assert len(table) == n
        vals = set(table.values())
        assert len(vals) == 1, f"torn file: {len(vals)} versions in it"
        versions |= vals
        temps = list(tmp_path.glob(".fc-params-0.toml.tmp-*"))
        mid_write += bool(temps)  # killed while a new version was being written
        for t in temps:
            t.unlink()
    assert mid_write >= 5, f"only {mid_write} of 25 kills landed inside a write: the test proved little"
    assert len(versions) > 10  # and the file did move on between kills


def test_a_value_survives_a_restart_and_a_kill(tmp_path):
    """Two processes in a row in the same directory, the first killed after its change was saved."""
    code = textwrap.dedent("""
        import sys, time
        from fc.registry import default_store
        from fc.paramfile import ParamSaver, load_params, resolve_param_file
        store = default_store()
        path = resolve_param_file(None, 0)
        saver = ParamSaver(store, path, load_params(path, store), debounce_s=0.05).start()
        if sys.argv[1] == "set":
            store.set("ASMC_GAMMA", 0.0625)
            while saver.writes == 0:
                time.sleep(0.01)
            print("saved", flush=True)
            time.sleep(60)  # killed here
        else:
            print(store["ASMC_GAMMA"], flush=True)
    """)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    a = subprocess.Popen([sys.executable, "-c", code, "set"], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                         start_new_session=True)
    try:
        assert a.stdout.readline().strip() == b"saved"
    finally:
        os.kill(a.pid, signal.SIGKILL)
        a.wait(5)
        a.stdout.close()
    assert (tmp_path / "fc-params-0.toml").exists()
    b = subprocess.run([sys.executable, "-c", code, "get"], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=60)
    assert b.stdout.strip() == "0.0625", b.stderr
    assert default_store()["ASMC_GAMMA"] != 0.0625


def test_int32_parameters_are_written_as_integers(tmp_path):
    store = ParamStore([ParamDef("SYS_AUTOSTART", 4001, 0, 9_999_999, "", "airframe", type="INT32"),
                        ParamDef("MIS_TAKEOFF_ALT", 1.0, 0.2, 50.0, "m", "take-off altitude")])
    p = tmp_path / "fc-params-0.toml"
    saver = ParamSaver(store, p).start()
    store.set("SYS_AUTOSTART", 5001)
    store.set("MIS_TAKEOFF_ALT", 3.0)
    saver.close()
    text = p.read_text()
    assert "SYS_AUTOSTART = 5001\n" in text and "MIS_TAKEOFF_ALT = 3.0\n" in text
