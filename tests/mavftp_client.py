"""pymavlink's mavftp as a ground station, in its own process (tests/test_ftp.py): list /log, get
/log/flight.ulg, read 1000 bytes at 50 000, then (after a line on stdin: the test turns the link's
loss off for pymavlink's single-shot requests) CRC the file and try @PARAM/param.pck. Prints one
JSON line per phase.

    python tests/mavftp_client.py PORT OUT_FILE

Its own process, as a ground station is: in the test's process, pymavlink's receive loop (it
polls without blocking) and the test autopilot's thread shared one interpreter lock, the burst
crawled at about 80 packets a second, and pymavlink's idle detection (3.7 s without sending) ended
the get in RemoteReplyTimeout in about half the runs of the whole suite."""
from __future__ import annotations

import json
import logging
import sys
import zlib


def main(port: int, out_file: str) -> None:
    from pymavlink import mavftp, mavutil

    crc_lines: list[str] = []

    class Grab(logging.Handler):
        def emit(self, record):
            try:
                crc_lines.append(record.getMessage())
            except Exception:  # noqa: BLE001 - pymavlink's own log format bugs are not ours
                pass

    logging.getLogger().addHandler(Grab())
    logging.getLogger().setLevel(logging.INFO)
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254, source_component=190,
                                      dialect="common")
    if conn.wait_heartbeat(timeout=10) is None:
        print(json.dumps({"phase": "connect", "ok": False}), flush=True)
        return
    ftp = mavftp.MAVFTP(conn, conn.target_system, conn.target_component)
    ret = ftp.cmd_list(["/log"])
    listing = sorted((e.name, e.is_dir, e.size_b) for e in (ret.directory_listing or []))
    got: dict = {}
    ftp.cmd_get(["/log/flight.ulg"], callback=lambda fh: fh is not None and got.setdefault("data", fh.read()))
    ret_get = ftp.process_ftp_reply("OpenFileRO", timeout=60)
    if "data" in got:
        with open(out_file, "wb") as f:
            f.write(got["data"])
    part = ftp.read("/log/flight.ulg", 1000, 50_000)
    print(json.dumps({"phase": "get", "list": ret.error_code.name, "listing": listing,
                      "get": ret_get.error_code.name, "got": len(got.get("data") or b""),
                      "part_crc": zlib.crc32(part) if part is not None else None}), flush=True)
    sys.stdin.readline()  # the test has turned the loss off
    crc_lines.clear()
    # these two end in pymavlink's idle detection, not on the (immediate) answer: 1.5 s instead of
    # its 3.7 s (still above its 1 s retry time); the get above keeps pymavlink's defaults
    ftp.ftp_settings.idle_detection_time = 1.5
    ret = ftp.cmd_crc(["/log/flight.ulg"])
    ftp.cmd_get(["@PARAM/param.pck?withdefaults=1"], callback=lambda fh: None)
    ret_pck = ftp.process_ftp_reply("OpenFileRO", timeout=10)
    print(json.dumps({"phase": "crc", "crc": ret.error_code.name, "crc_lines": [ln for ln in crc_lines if "crc" in ln],
                      "param_pck": ret_pck.error_code.name}), flush=True)
    conn.close()


if __name__ == "__main__":
    main(int(sys.argv[1]), sys.argv[2])
