"""MAVSDK client for the GCS-service tests, run in a subprocess with a hard timeout (MAVSDK can block
inside C calls). Connects as a ground station on ``udpin://127.0.0.1:PORT``, waits for the
autopilot, runs one job and prints one JSON line: {"ok": bool, ...}.

    python tests/mavsdk_services_client.py PORT JOB [ARGS...]

JOBs: ftp-list DIR | ftp-get REMOTE LOCAL_DIR burst|plain | ftp-same LOCAL REMOTE |
      metadata | log-entries | log-get ID OUT_PATH | log-erase |
      battery-metadata GAP_S (telemetry.battery, then component metadata, then the battery again
      at least GAP_S later)
"""
from __future__ import annotations

import asyncio
import json
import sys
import traceback


async def main(port: int, job: str, args: list[str]) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = await mavsdk.first_autopilot(10.0)
    if system is None:
        return {"ok": False, "error": "no autopilot"}
    if job == "ftp-list":
        from mavsdk.asyncio.plugins.ftp import FtpAsync
        ftp = FtpAsync(system)
        data = await ftp.list_directory(args[0])
        return {"ok": True, "entries": [[e.name, int(e.entry_type), int(e.size_bytes)] for e in data.entries]}
    if job == "ftp-get":
        from mavsdk.asyncio.plugins.ftp import FtpAsync, FtpResult
        ftp = FtpAsync(system)
        last = None
        async for result, progress in ftp.download(args[0], args[1], args[2] == "burst"):
            last = (int(result), int(progress.bytes_transferred), int(progress.total_bytes))
            if result == FtpResult.SUCCESS:
                break
        return {"ok": True, "last": last}
    if job == "ftp-same":
        from mavsdk.asyncio.plugins.ftp import FtpAsync
        ftp = FtpAsync(system)
        same = await ftp.are_files_identical(args[0], args[1])
        return {"ok": True, "identical": bool(same)}
    if job == "metadata":
        return {"ok": True, **await _metadata(system)}
    if job == "battery-metadata":
        import time

        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        tel = TelemetryAsync(system)

        async def battery() -> list:
            async for b in tel.subscribe_battery():
                return [float(b.voltage_v), float(b.remaining_percent), int(b.id)]

        t0 = time.monotonic()
        first = await asyncio.wait_for(battery(), 10.0)
        meta = await _metadata(system)
        await asyncio.sleep(max(0.0, float(args[0]) - (time.monotonic() - t0)))
        second = await asyncio.wait_for(battery(), 10.0)
        return {"ok": True, "battery": [first, second], **meta}
    if job == "log-entries":
        from mavsdk.asyncio.plugins.log_files import LogFilesAsync
        lf = LogFilesAsync(system)
        entries = await lf.get_entries()
        return {"ok": True, "entries": [[e.id, e.date, int(e.size_bytes)] for e in entries]}
    if job == "log-get":
        from mavsdk.asyncio.plugins.log_files import LogFilesAsync
        lf = LogFilesAsync(system)
        entries = await lf.get_entries()
        entry = next(e for e in entries if e.id == int(args[0]))
        last = None
        async for _result, progress in lf.download_log_file(entry, args[1]):
            last = float(progress.progress)
        return {"ok": True, "progress": last, "size": int(entry.size_bytes)}
    if job == "log-erase":
        from mavsdk.asyncio.plugins.log_files import LogFilesAsync
        lf = LogFilesAsync(system)
        await lf.erase_all_log_files()
        return {"ok": True}
    return {"ok": False, "error": f"unknown job {job}"}


async def _metadata(system) -> dict:
    """component_metadata: every metadata file of the autopilot (its JSON by type)."""
    from mavsdk.asyncio.plugins.component_metadata import ComponentMetadataAsync, MetadataType
    cm = ComponentMetadataAsync(system)
    got: dict = {}

    async def collect():
        async for upd in cm.subscribe_metadata_available():
            t = int(upd.type)
            if t == int(MetadataType.ALL_COMPLETED):
                return
            got[t] = upd.json_metadata

    task = asyncio.ensure_future(collect())
    await cm.request_autopilot_component()
    await asyncio.wait_for(task, 40.0)
    return {"types": sorted(got), "parameter_json": got.get(int(MetadataType.PARAMETER))}


if __name__ == "__main__":
    try:
        out = asyncio.run(main(int(sys.argv[1]), sys.argv[2], sys.argv[3:]))
    except Exception as exc:  # noqa: BLE001 - reported to the test
        out = {"ok": False, "error": f"{type(exc).__name__}: {exc}", "trace": traceback.format_exc()[-2000:]}
    print(json.dumps(out), flush=True)
    sys.stdout.flush()
    # MAVSDK's threads can keep the interpreter alive: leave at once
    import os
    os._exit(0)
