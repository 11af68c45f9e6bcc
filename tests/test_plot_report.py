"""Figures (mavlink_tools.plot) and the HTML report (mavlink_tools.report) from a synthetic flight
logged with the real FlightLogger; the report's numbers are checked against the log itself."""
from __future__ import annotations

import base64
import math
import re
from pathlib import Path

import numpy as np
import pytest

try:  # tests/ as a package or as rootdir-relative modules
    from tests.test_flightlog import synthetic_flight, write_flight
except ImportError:  # pragma: no cover
    from test_flightlog import synthetic_flight, write_flight

from fc.flightlog import TraceRecorder
from mavlink_tools import logs, plot, report

PNG = b"\x89PNG\r\n\x1a\n"
RATE = 250.0


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("flight")
    csv = d / "truth.csv"
    path, _ = write_flight(d / "logs", csv, duration_s=8.0, rate_hz=RATE, mass_change=(5.0, 0.686))
    return path, csv


def _is_png(p: Path) -> bool:
    return p.stat().st_size > 5000 and p.read_bytes()[:8] == PNG


def test_plot_flight_writes_fig2_to_10(flight: tuple[Path, Path], tmp_path: Path) -> None:
    path, csv = flight
    paths = plot.plot_flight(logs.load_flight(path), logs.load_truth_csv(csv), tmp_path / "figs")
    assert [p.stem for p in paths] == list(plot.FIGURES.values())
    assert all(_is_png(p) for p in paths)


def test_plot_without_truth_and_from_in_process_trace(tmp_path: Path) -> None:
    rec = TraceRecorder()
    for core, mode, armed, now_us, _t in synthetic_flight(duration_s=3.0):
        rec.log_step(core, mode, armed, now_us)
    paths = plot.plot_flight(rec.to_dict(), None, tmp_path, true_mass=0.486, title="in-process")
    assert len(paths) == 9 and all(_is_png(p) for p in paths)


def test_plot_observer_noise_two_levels(tmp_path: Path) -> None:
    flights = []
    for label, noise in (("baro noise 0.02 m", 0.02), ("baro noise 0.2 m", 0.2)):
        d = tmp_path / label.replace(" ", "_")
        csv = d / "truth.csv"
        d.mkdir()
        p, _ = write_flight(d, csv, duration_s=3.0, noise=noise)
        flights.append((label, logs.load_flight(p), logs.load_truth_csv(csv)))
    out = plot.plot_observer_noise(flights, tmp_path / "fig10.png")
    assert out == tmp_path / "fig10.png" and _is_png(out)
    # the two flights really differ in their baro noise
    s = [np.std(plot.baro_relative(lg) + np.interp(lg["t"], tr["t"], tr["z"])) for _, lg, tr in flights]
    assert s[0] == pytest.approx(0.02, rel=0.3) and s[1] == pytest.approx(0.2, rel=0.3)


def _armed(d: dict) -> np.ndarray:
    return d["armed"].astype(bool)


def test_report_is_self_contained_and_its_numbers_match_the_log(flight: tuple[Path, Path], tmp_path: Path) -> None:
    path, csv = flight
    out = report.write_report(path, csv, tmp_path / "r" / "report.html", {"EXTRA": 1.0})
    text = out.read_text()
    # self-contained: every image inline, no external reference
    assert not re.search(r"""(src|href)\s*=\s*['"](?!data:)""", text)
    assert "http://" not in text.replace("http://www.w3.org", "") and "https://" not in text
    imgs = re.findall(r"src='data:image/png;base64,([A-Za-z0-9+/=]+)'", text)
    assert len(imgs) == 9 and all(base64.b64decode(b)[:8] == PNG for b in imgs)
    for n in range(2, 11):
        assert f"Fig. {n}" in text
    # parameters from the ULog 'P' messages, plus the given ones; events
    for name in ("ALT_K", "ALT_GAMMA", "MIS_TAKEOFF_ALT", "EXTRA"):
        assert f"<td>{name}</td>" in text
    assert "Failsafe: test event" in text and "CRITICAL" in text

    m = report.read_metrics(out)
    d = logs.load_flight(path)
    tr = logs.load_truth_csv(csv)
    a = _armed(d)
    zt = np.interp(d["t"], tr["t"], tr["z"])
    alt_rmse = math.sqrt(np.mean((d["z_d"][a] - zt[a]) ** 2))
    assert m["tracking_source"] == "truth"
    assert m["alt_rmse_m"] == pytest.approx(alt_rmse, rel=1e-9)
    rt = np.interp(d["t"], tr["t"], tr["roll"])
    assert m["roll_rmse_rad"] == pytest.approx(math.sqrt(np.mean((d["roll_d"][a] - rt[a]) ** 2)), rel=1e-9)
    # the summary table shows the same number
    assert f"{alt_rmse:.4g} m" in text
    # mass: exponential convergence from 0.40 to 0.486 with tau 0.5 s -> analytic 2 % time
    t_conv = 0.5 * math.log((0.486 - 0.40) / (0.02 * 0.486))
    assert m["mass_conv_time_s"] == pytest.approx(t_conv, abs=2.0 / RATE)
    assert m["mass_source"] == "truth"
    assert len(m["mass_reconv"]) == 1 and m["mass_reconv"][0]["t_change_s"] == pytest.approx(5.0, abs=1.0 / RATE)
    t_re = 0.5 * math.log((0.686 - d["m_hat"][np.searchsorted(d["t"], 5.0) - 1]) / (0.02 * 0.686))
    assert m["mass_reconv"][0]["reconv_time_s"] == pytest.approx(t_re, abs=2.0 / RATE)
    assert m["mass_final_err_kg"] == pytest.approx(d["m_hat"][a][-1] - 0.686, abs=1e-6)
    # saturation: the synthetic flight saturates motor 1 for its first 10 armed steps
    assert m["saturation_time_s"] == pytest.approx(10 / RATE, rel=1e-6)
    assert m["flight_duration_s"] == pytest.approx(d["t"][a][-1] - d["t"][a][0])
    assert [e["text"] for e in m["events"]] == ["boot", "Armed", "Disarmed", "Failsafe: test event"]


def test_report_without_truth_says_estimate(flight: tuple[Path, Path], tmp_path: Path) -> None:
    path, _ = flight
    out = report.write_report(path, None, tmp_path / "r.html")
    m = report.read_metrics(out)
    d = logs.load_flight(path)
    a = _armed(d)
    assert m["tracking_source"] == "estimate"
    assert m["alt_rmse_m"] == pytest.approx(math.sqrt(np.mean((d["z_d"][a] - d["z"][a]) ** 2)), rel=1e-9)
    assert m["mass_source"] is None and m["mass_conv_time_s"] is None
    assert "vs estimate" in out.read_text()


def test_report_from_in_process_trace(tmp_path: Path) -> None:
    rec = TraceRecorder()
    for core, mode, armed, now_us, _t in synthetic_flight(duration_s=3.0):
        rec.log_step(core, mode, armed, now_us)
    out = report.write_report_data(rec.to_dict(), None, tmp_path / "x.html", {"A": 1.0},
                                   events=[(1.0, 4, "hello")], true_mass=0.486)
    m = report.read_metrics(out)
    assert m["mass_source"] == "given" and m["mass_conv_time_s"] is not None
    assert m["events"] == [{"t_s": 1.0, "severity": 4, "text": "hello"}]


def test_command_line_entry_points(flight: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path, csv = flight
    assert plot.main([str(path), "--truth", str(csv), "-o", str(tmp_path / "f"),
                      "--observer", f"again={path},{csv}"]) == 0
    assert (tmp_path / "f" / "fig10_altitude_observer_compare.png").exists()
    assert report.main([str(path.parent), "-o", str(tmp_path / "r.html")]) == 0  # directory -> newest log
    assert logs.main([str(path)]) == 0
    out = capsys.readouterr().out
    assert "r.html" in out and "fields" in out
    # bad input: exit 1, one line on stderr, no traceback
    for fn in (plot.main, report.main, logs.main):
        assert fn([str(tmp_path / "missing.ulg")]) == 1
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err and "missing.ulg" in err
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(b"not a log at all, sorry" * 10)
    assert report.main([str(bad)]) == 1
    assert "not a ULog" in capsys.readouterr().err
