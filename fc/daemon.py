"""`fc --sitl`: the flight-controller daemon. ONE non-blocking event loop over the HIL socket, the
ground-station socket(s) and a signal wake-up socket (one ``poll`` object; ``select`` for the
real-time timer's microsecond timeouts); nothing in it ever blocks on a ground station. In lockstep
the HIL socket is read first (the next sample is nearly always waiting) and every socket is polled
at least every SWEEP_S of wall time and whenever the HIL socket is empty (docs/SITL.md).

Lockstep (default), PX4's SimulatorMavlink contract::

    HIL_SENSOR(time_usec) -> stack.control_step (fc.stack.FlightStack: estimate, control)
                          -> exactly one HIL_ACTUATOR_CONTROLS(time_usec, flags=1)   (sent at once)
                          -> stack.commander_step (modes, failsafes, navigator: the next setpoint),
                             flight log record, gcs.tick(time_usec)   (after the reply; 250 Hz of sim time)
    HIL_GPS               -> stack.gps
    HIL_STATE_QUATERNION  -> ignored (ground truth: never used for control)

The fc's clock is the simulator's ``time_usec`` (SPEC 'Clock'): every time the fc sends anywhere
is simulated time. A HIL_SENSOR repeating the last ``time_usec`` (the simulator resending after a
lost reply) gets the same reply again without a second control step; an older one is ignored.

Faults (SPEC "HIL link faults", docs/SITL.md): a sample more than 1 s older than the last, or one
after 2 s of silence and a new HEARTBEAT from the simulator (unless it continues the old clock), is
a new simulation: the stack is reset (disarmed, estimator and controller), a new flight log begins,
the GCS schedule restarts. With no sample for 1 s of wall time the GCS link runs on the wall clock
(HEARTBEAT CRITICAL, a STATUSTEXT naming the simulator) until samples return. Counters
``hil.resends`` / ``hil.dups`` / ``hil.late`` in the stats file, summed up in a STATUSTEXT every
10 s of wall time while they grow.

``--realtime``: a fixed-rate timer (``select`` until shortly before the deadline, then a short
spin) runs one control step per tick on the newest sample received; ticks without a new sample
are counted and skipped (dt always comes from ``time_usec``), late ticks are measured
(lateness = start of the step minus its deadline) and whole missed periods counted.

Robustness: HIL input is accepted only from the simulator's address; an exception while handling
one packet is caught, counted, and logged once per kind (and a sample that raised still gets its
one reply: the previous motor command). SIGINT / SIGTERM: zero motors are sent, sockets closed,
logs flushed, statistics printed (and written to ``--stats-file``).

Latency (``perf_counter_ns``, ring buffer of the last 16384 steps, p50 / p99 printed at exit):
``latency_us`` = sensor datagram received -> reply complete and handed to ``sendto``;
``latency_incl_sendto_us`` = ... -> ``sendto`` returned. The two differ by more than the syscall:
on loopback the kernel wakes the simulator inside ``sendto`` and often runs it on this CPU at once
(wake-up preemption), so the second one includes some of the simulator's own step.
"""
from __future__ import annotations

import json
import os
import select
import socket
import sys
import time
import traceback
from array import array
from dataclasses import dataclass, field

from fc.links import hil
from fc.links.hil.convert import _WHOLE_GROUPS
from fc.messages import ActuatorCommand, GpsSample, SensorSample
from fc.modes import SEV_CRITICAL, SEV_NOTICE, SEV_WARNING

_SENSOR = hil.MSG_HIL_SENSOR
_GPS = hil.MSG_HIL_GPS
_TRUTH = hil.MSG_HIL_STATE_QUATERNION
_HB = hil.MSG_HEARTBEAT

RING = 1 << 14  # latency / lateness samples kept (the most recent)
SPIN_S = 0.0003  # realtime: busy-wait this tail before each deadline (poll wakes up late)
HOUSEKEEPING_S = 0.5  # lockstep: link service / heartbeat / messages at least this often (wall time)
SWEEP_S = 0.002  # lockstep: ground-station sockets polled at least this often (wall time) while stepping
GCS_TICK_US = 4000  # streams, heartbeats and STATUSTEXT go out at most 4 ms of simulated time late (250 Hz)
NEW_SIM_BACK_US = 1_000_000  # SPEC: a HIL_SENSOR more than 1 s older than the last one is a new simulation ...
NEW_SIM_SILENCE_S = 2.0  # ... or one after this much silence (wall) from a simulator that sent a new HEARTBEAT
SIM_LOST_S = 1.0  # wall: no HIL_SENSOR this long -> the GCS link runs on the wall clock, CRITICAL
LOST_TICK_S = 0.02  # wall: GCS ticks while the simulator is lost (50 Hz)
HIL_SUMMARY_S = 10.0  # wall: a STATUSTEXT summing up the HIL link's resends / duplicates / late samples
LOG_FLUSH_S = 0.1  # wall: the flight log's buffer goes to its writer thread at least this often
IDLE_PUMP_S = 0.004  # no sample for this long (wall): file transfers are pumped on the wall clock
_perf_ns = time.perf_counter_ns
_monotonic = time.monotonic
_FastSensor = hil.FastSensor
_msg_to_sensor = hil.msg_to_sensor
_sensor_payload = hil.sensor_payload
_FcUdpLink = hil.FcUdpLink
_whole_groups = hil.whole_groups
_whole_groups_get = _WHOLE_GROUPS.get
_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0)


@dataclass
class DaemonConfig:
    sim: hil.Endpoint = field(default_factory=lambda: hil.parse_endpoint(hil.DEFAULT_SIM_ENDPOINT))
    gcs: list = field(default_factory=list)  # ground-station links (fc.links.gcs.LinkConfig)
    sysid: int = 1  # MAVLink system id (instance + 1)
    instance: int = 0
    realtime: bool = False
    rate_hz: float = 500.0
    log_dir: str | None = None
    stats_file: str | None = None
    status_every_s: float = 10.0
    wait_msg_every_s: float = 3.0
    sim_silent_s: float = 3.0
    quiet: bool = False
    log_ab_s: float = 0.0  # benchmark: > 0 turns the flight log on and off every log_ab_s of wall time
    sample_every_s: float = 0.0  # > 0: every this many s of simulated time, record RSS, descriptors, latency p99
    spin_us: int = 0  # lockstep over UDP: busy-wait up to this long (wall us) for the next sample before blocking


class Ring:
    """Fixed-size ring of int64 samples with percentiles."""

    def __init__(self, n: int = RING):
        self.a = array("q", bytes(8 * n))
        self.n = n
        self.count = 0  # samples added; the next goes to count % n

    def add(self, v: int) -> None:
        c = self.count
        self.a[c % self.n] = v
        self.count = c + 1

    def values(self) -> list[int]:
        k = min(self.count, self.n)
        return sorted(self.a[:k]) if self.count <= self.n else sorted(self.a)

    def summary_us(self) -> dict:
        v = self.values()
        if not v:
            return {"n": 0, "p50": None, "p99": None, "max": None, "mean": None}

        def pct(p: float) -> float:
            return v[min(len(v) - 1, int(round(p * (len(v) - 1))))] / 1000.0

        return {"n": self.count, "p50": round(pct(0.50), 1), "p99": round(pct(0.99), 1),
                "max": round(v[-1] / 1000.0, 1), "mean": round(sum(v) / len(v) / 1000.0, 1)}


def rss_kb() -> int | None:
    """Resident set size of this process, kB (Linux /proc; None elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * (os.sysconf("SC_PAGE_SIZE") // 1024)
    except (OSError, ValueError, IndexError):
        return None


def open_fds() -> int | None:
    """Open file descriptors of this process (Linux /proc; None elsewhere)."""
    try:
        return len(os.listdir("/proc/self/fd")) - 1  # (the listing's own descriptor)
    except OSError:
        return None


class Daemon:
    """The fc process. Build with a vehicle model, a parameter store and a config; ``run()``."""

    def __init__(self, vehicle, store, cfg: DaemonConfig, out=None, err=None, saver=None):
        """``saver``: the parameter file's fc.paramfile.ParamSaver (started; closed at shutdown)."""
        from fc.links.gcs import GcsServer
        from fc.stack import FlightStack

        self.cfg = cfg
        self.out = out or sys.stdout
        self.err = err or sys.stderr
        self.vehicle = vehicle
        self.store = store
        self.stack = FlightStack(vehicle, store)
        self.core = self.stack.core
        self.commander = self.stack.commander
        self.lockstep = not cfg.realtime
        self.link: hil.HilLink | None = None
        self.gcs = None
        self.logger = None
        self.stop = None
        self.saver = saver
        self._saver_error: str | None = None
        if cfg.log_dir:
            from fc.flightlog import FlightLogger

            # hand-offs to the writer every LOG_FLUSH_S of wall time: what a killed fc loses of its log
            ints = {n for n in store.names() if store.definition(n).type == "INT32"}
            self.logger = FlightLogger(cfg.log_dir, params=store.as_dict(), flush_interval_s=LOG_FLUSH_S,
                                       int_params=ints, px4=self.stack,
                                       info={"sim": str(cfg.sim), "mode": "lockstep" if self.lockstep else "realtime"})
            store.subscribe(self._log_param)
        try:
            self.gcs = GcsServer(cfg.gcs, self.commander, store, self.core, sysid=cfg.sysid,
                                 on_text=self._log_text if self.logger is not None else None,
                                 comm_errors=self._hil_errors, inject_failure=self.stack.inject_failure,
                                 host=self._gcs_host())
            self.link = hil.open_fc_link(cfg.sim, cfg.sysid)
        except BaseException:
            self._close_io()
            raise
        self._sample = SensorSample()
        self._gps = GpsSample()
        self._fallback = ActuatorCommand()
        # clock and step state
        self.now_us = 0
        self.last_t = -1
        self._last_reply = b""
        self._new_sample = False  # realtime: a sample arrived since the last step
        self._sample_rx_ns = 0
        # counters
        self.steps = 0
        self.duplicates = 0
        self.stale = 0
        self.gps_count = 0
        self.truth_ignored = 0
        self.sim_heartbeats = 0
        self.faults: dict[str, int] = {}
        self.latency = Ring()  # sensor datagram received -> reply handed to sendto
        self.latency_send = Ring()  # ... -> sendto returned (includes the peer preempting us on wake-up)
        self.lateness = Ring()
        self.ticks = 0
        self.missed = 0
        self.no_sample_ticks = 0
        self._t_first_ns = 0
        self._t_last_ns = 0
        self._last_sensor_wall = 0.0
        self._warned_stale = False
        self._hil_told: set = set()
        self._gcs_due = 0  # simulated time of the next gcs.tick
        # faults of the link and of the simulator (docs/SITL.md, "HIL link faults")
        self.resends = 0  # replies sent again (a repeated sample)
        self.new_simulations = 0
        self.sim_lost_count = 0  # times the simulator went silent for SIM_LOST_S
        self._hb_after_silence = False  # the simulator sent a HEARTBEAT after NEW_SIM_SILENCE_S of silence
        self._sim_lost = False  # no HIL_SENSOR for SIM_LOST_S: the GCS link runs on the wall clock
        self._wall_ref = (0, 0.0)  # (simulated us, monotonic s): the wall clock's origin while lost
        self._next_lost_tick = 0.0
        self._summary_at = 0.0
        self._summary_base = (0, 0, 0)  # (duplicates, stale, new simulations) at the last summary
        self._t_start_wall = 0.0
        self.series: list[dict] = []  # --sample-interval: RSS, descriptors, latency p99 over simulated time
        self._next_series_us = 0
        # --log-ab (benchmark): logging alternates on / off in windows of wall time; per state the
        # steps and the wall time are summed, so the drift of a shared VM cancels out
        self._log_on = True
        self._ab_ns = int(cfg.log_ab_s * 1e9) if cfg.log_dir and cfg.log_ab_s > 0 else 0
        self._ab_next = 0
        self._ab_start = (0, 0)  # (perf ns, steps) at the start of the current window
        self._ab = {True: [0, 0, 0], False: [0, 0, 0]}  # state -> [steps, ns, windows]
        self._poller = None
        self._poll_fds: tuple = ()
        self._link_fd = -1
        self.spin = hil.SpinWait(cfg.spin_us)  # --spin-us: samples caught by the spin / spins that ran out

    # -- issue 12: the link's file services, parameter storage and reboot -----------------------
    def _gcs_host(self):
        """MAVLink FTP (/log = --log-dir, /etc/extras = the parameter metadata), log download,
        parameter storage, the battery, reboot (docs/GCS-SERVICES.md)."""
        from fc.links.ftp import VirtualFS
        from fc.links.gcs.services import GcsHost
        from fc.param_metadata import ComponentMetadata

        store = self.store
        vfs = VirtualFS()
        if self.cfg.log_dir:
            vfs.add_dir("log", self.cfg.log_dir)
        meta = ComponentMetadata([store.definition(n) for n in store.names()])  # the final registry
        meta.install(vfs)
        lg = self.logger
        return GcsHost(vfs=vfs, metadata=meta, log_dir=self.cfg.log_dir,
                       active_log=(lambda: lg.path) if lg is not None else None, param_saver=self.saver,
                       battery=self.stack.battery_status, on_reboot=self._reboot)

    def _reboot(self) -> None:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN p1 1 (disarmed): the flight software starts again in
        this process (fc.stack.FlightStack.restart); sockets stay, a new flight log begins."""
        self.stack.restart()
        self.core, self.commander = self.stack.core, self.stack.commander
        self.gcs.rebind(self.commander, self.core)
        if self.logger is not None:
            try:
                self.logger.start_flight(self.now_us)
            except Exception as exc:  # noqa: BLE001
                self._fault("flight log restart", exc)
        self.say(f"reboot: flight software restarted ({self.stack.restarts})")

    def _services_idle(self) -> None:
        """File transfers while no sample comes (the simulator stopped or paused): the link's
        budgeted pump, on the wall clock."""
        if self.gcs.services.active and _monotonic() - self._last_sensor_wall > IDLE_PUMP_S:
            try:
                self.gcs.tick(self.now_us)
            except Exception as exc:  # noqa: BLE001
                self._fault("gcs tick", exc)

    # -- flight-log hooks: every STATUSTEXT sent and every parameter change, in simulated time --
    def _log_text(self, severity: int, text: str) -> None:
        try:
            self.logger.log_event(self.now_us, text, severity)
        except Exception as exc:  # noqa: BLE001
            self._fault("flight log event", exc)

    def _log_param(self, name: str, value: float) -> None:
        try:
            self.logger.log_param(name, value, self.now_us)
        except Exception as exc:  # noqa: BLE001
            self._fault("flight log param", exc)

    def _hil_errors(self) -> int:
        """Bad and foreign HIL datagrams (SYS_STATUS errors_comm counts every link)."""
        link = self.link
        return link.bad + link.rx_foreign if link is not None else 0

    # -- output ----------------------------------------------------------------------------------
    def say(self, text: str) -> None:
        if not self.cfg.quiet:
            print(f"fc: {text}", file=self.out, flush=True)

    def warn(self, text: str) -> None:
        print(f"fc: warning: {text}", file=self.err, flush=True)

    def _fault(self, where: str, exc: BaseException) -> None:
        key = f"{where}: {type(exc).__name__}"
        n = self.faults.get(key, 0) + 1
        self.faults[key] = n
        if n == 1:
            tb = traceback.extract_tb(exc.__traceback__)
            at = f" at {os.path.basename(tb[-1].filename)}:{tb[-1].lineno}" if tb else ""
            print(f"fc: error handling {where}: {type(exc).__name__}: {exc}{at} "
                  "(caught and counted; further ones of this kind are not printed)", file=self.err, flush=True)

    # -- the sensor step -------------------------------------------------------------------------
    def _step(self, sample: SensorSample, t_rx_ns: int) -> None:
        """estimate -> control -> one HIL_ACTUATOR_CONTROLS; then the commander (its setpoint flies
        from the next sample), the flight log and the GCS link."""
        link = self.link
        t = sample.time_us
        stepped = False
        try:
            cmd = self.stack.control_step(sample)
            stepped = True
        except Exception as exc:  # never die on input: answer with the previous motor command
            self._fault("sensor step", exc)
            cmd = self._fallback
            cmd.time_us = t
            cmd.gripper = 0.0
        pc = _perf_ns
        try:
            buf = link.codec.encode_controls(cmd, self.lockstep)  # == pack(cmd_to_msg(cmd)), byte for byte
            t_send = pc()  # the reply is complete and handed to the kernel now
            if link.__class__ is _FcUdpLink:  # FcUdpLink.send_bytes, written out
                try:
                    link.sock.sendto(buf, link.addr)
                    link.tx_packets += 1
                except OSError:
                    link.tx_errors += 1
            else:
                link.send_bytes(buf)
            t_sent = pc()
        finally:
            if stepped:  # the answer to a step that raises next: this command (kept after the reply)
                fb = self._fallback
                fb.armed = cmd.armed
                fb.u[:] = cmd.u
        lat, lat_s = self.latency, self.latency_send  # Ring.add, written out (every step)
        c = lat.count
        lat.a[c % lat.n] = t_send - t_rx_ns
        lat.count = c + 1
        c = lat_s.count
        lat_s.a[c % lat_s.n] = t_sent - t_rx_ns
        lat_s.count = c + 1
        self._last_reply = buf
        self.last_t = t
        self.now_us = t
        self.steps += 1
        if not self._t_first_ns:
            self._t_first_ns = t_sent
        self._t_last_ns = t_sent
        # after the reply: nothing below delays the simulator
        if stepped:
            try:
                self.stack.commander_step()
            except Exception as exc:
                self._fault("commander step", exc)
        if self.logger is not None:
            if self._ab_ns and t_sent >= self._ab_next:
                self._ab_window(t_sent)
            if self._log_on:
                try:
                    c = self.commander
                    self.logger.log_step(self.core, c.custom_mode, c.armed, t)
                except Exception as exc:
                    self._fault("flight log", exc)
        due = self._gcs_due
        if not 0 < due - t <= GCS_TICK_US:  # the GCS link at 250 Hz of simulated time (or a new clock)
            self._gcs_due = t + GCS_TICK_US
            try:
                self.gcs.tick(t)
            except Exception as exc:
                self._fault("gcs tick", exc)

    def _ab_window(self, now_ns: int) -> None:
        """--log-ab: close the current window (its steps and wall time go to its state) and
        switch logging over."""
        t0, n0 = self._ab_start
        if t0:
            acc = self._ab[self._log_on]
            acc[0] += self.steps - n0
            acc[1] += now_ns - t0
            acc[2] += 1
            self._log_on = not self._log_on
        self._ab_start = (now_ns, self.steps)
        self._ab_next = now_ns + self._ab_ns

    def _on_sensor(self, t_rx: int, m) -> None:
        t = m.time_usec
        last = self.last_t
        if t <= last or self._hb_after_silence:
            if not self._is_new_simulation(t):
                if t == last:
                    self._last_sensor_wall = _monotonic()  # the simulator is there: it resent
                    self.duplicates += 1
                    if self.lockstep and self._last_reply:
                        self.link.send_bytes(self._last_reply)  # the same answer, no new step
                        self.resends += 1
                    if self._sim_lost:
                        self._sim_back(t)
                    return
                if t < last:
                    self.stale += 1  # a late (delayed or duplicated) datagram: ignored
                    if not self._warned_stale:
                        self._warned_stale = True
                        self.warn(f"HIL_SENSOR time_usec {t} is older than the last one ({last}); ignored "
                                  f"(a late datagram; a new simulation starts {NEW_SIM_BACK_US * 1e-6:g} s back, "
                                  f"or after {NEW_SIM_SILENCE_S:g} s of silence and a new HEARTBEAT)")
                    return
                self._hb_after_silence = False  # the same simulation goes on after a pause
            else:
                self._new_simulation(t)
        if self.last_t < 0:
            self.say(f"simulator connected: first HIL_SENSOR at time_usec {t} "
                     f"({'lockstep' if self.lockstep else f'real time, {self.cfg.rate_hz:g} Hz timer'})")
        self._last_sensor_wall = _monotonic()
        if self._sim_lost:
            self._sim_back(t)
        _msg_to_sensor(m, self._sample)
        if self.lockstep:
            self._step(self._sample, t_rx)
        else:
            self.last_t = t
            self._new_sample = True
            self._sample_rx_ns = t_rx

    # -- faults of the simulator (SPEC "HIL link faults") -------------------------------------------
    def _is_new_simulation(self, t: int) -> bool:
        """SPEC: a sample more than 1 s older than the last one, or one after 2 s of silence from
        a simulator that sent a new HEARTBEAT; a late duplicate (the last time_usec again) is
        neither. After the silence and the HEARTBEAT, a sample that continues the old clock
        (within 1 s after it) is the same simulation going on after a pause."""
        last = self.last_t
        if last < 0:
            return False
        if t < last - NEW_SIM_BACK_US:
            return True
        if self._hb_after_silence and t != last:
            return not last < t <= last + NEW_SIM_BACK_US
        return False

    def _new_simulation(self, t: int) -> None:
        """The simulator restarted: disarm, reset the estimator and the controller (the stack), a new
        flight log, the GCS schedule restarted; the GCS link itself stays up."""
        old = self.last_t
        was_armed = bool(self.commander.armed)
        self.new_simulations += 1
        self._hb_after_silence = False
        self.stack.new_simulation("new simulation (the simulator restarted)")
        self.last_t = -1
        self._last_reply = b""
        self._gcs_due = 0
        self._warned_stale = False
        self._next_series_us = 0
        self.gcs.restart_clock()
        if self.logger is not None:
            try:
                self.logger.start_flight(t)
            except Exception as exc:  # noqa: BLE001
                self._fault("flight log new simulation", exc)
        text = (f"Simulator restarted (time {old * 1e-6:.3f} s -> {t * 1e-6:.3f} s): new simulation, "
                f"{'disarmed, ' if was_armed else ''}estimator and controller reset")
        self.commander.event(SEV_CRITICAL if was_armed else SEV_WARNING, text)
        self.say(text)

    def _sim_lost_now(self, now: float) -> None:
        """No HIL_SENSOR for SIM_LOST_S: say so, CRITICAL, and run the GCS link on the wall clock."""
        self._sim_lost = True
        self.sim_lost_count += 1
        if self.last_t >= 0:
            self._wall_ref = (self.last_t, self._last_sensor_wall)
            text = f"Simulator lost: no HIL_SENSOR from {self.cfg.sim} for {now - self._last_sensor_wall:.1f} s"
        else:
            self._wall_ref = (0, self._t_start_wall)
            text = f"No simulator: no HIL_SENSOR from {self.cfg.sim} yet"
        self.stack.sensors_lost(text)
        self.say(f"{text}: ground-station link on the wall clock")
        self._next_lost_tick = now

    def _sim_back(self, t: int) -> None:
        """Samples again after SIM_LOST_S: back to simulated time (behind the wall clock's)."""
        self._sim_lost = False
        self.gcs.restart_clock()
        self._gcs_due = 0
        text = (f"Simulator back: HIL_SENSOR at {t * 1e-6:.3f} s" if self.steps or self.last_t >= 0
                else f"Simulator connected: first HIL_SENSOR at {t * 1e-6:.3f} s")
        self.commander.event(SEV_NOTICE, text)
        self.say(text)

    def _lost_tick(self, now: float) -> None:
        """The GCS link while the simulator is lost: its clock is the last simulated time plus
        the wall time since then (it only increases)."""
        t0, w0 = self._wall_ref
        t = t0 + int((now - w0) * 1e6)
        if t > self.now_us:
            self.now_us = t
        try:
            self.gcs.tick(self.now_us)
        except Exception as exc:  # noqa: BLE001
            self._fault("gcs tick", exc)

    def _hil_summary(self, now: float) -> None:
        """Every HIL_SUMMARY_S (wall): one STATUSTEXT if the link repeated or lost something."""
        self._summary_at = now + HIL_SUMMARY_S
        d0, s0, n0 = self._summary_base
        dd, ds = self.duplicates - d0, self.stale - s0
        self._summary_base = (self.duplicates, self.stale, self.new_simulations)
        if dd or ds:
            self.commander.event(SEV_NOTICE, f"HIL link: {dd} repeated samples answered again, {ds} late ones "
                                             f"ignored in {HIL_SUMMARY_S:g} s")

    def _series_sample(self) -> None:
        """--sample-interval: RSS (kB), open descriptors and the latency p99 of the recent steps."""
        self._next_series_us = self.now_us + int(self.cfg.sample_every_s * 1e6)
        self.series.append({"t_s": round(self.now_us * 1e-6, 3), "wall_s": round(_monotonic() - self._t_start_wall, 3),
                            "rss_kb": rss_kb(), "fds": open_fds(), "steps": self.steps,
                            "latency_p99_us": self.latency.summary_us()["p99"]})

    def _on_hil(self, limit: int = 0) -> int:
        """Handle what the HIL socket has (at most ``limit`` datagrams, 0 = all); the number of
        messages."""
        return self._dispatch(self.link.recv1() if limit == 1 else self.link.recv(limit))

    def _dispatch(self, msgs) -> int:
        """Handle received HIL messages ((t_rx, message) pairs); their number."""
        for t_rx, m in msgs:
            if m.__class__ is _FastSensor:  # the step's sample, from the codec's fast path
                try:
                    self._on_sensor(t_rx, m)
                except Exception as exc:
                    self._fault(f"HIL message {_SENSOR}", exc)
                continue
            mid = -1
            try:
                mid = m.get_msgId()
                if mid == _SENSOR:
                    self._on_sensor(t_rx, m)
                elif mid == _GPS:
                    self.stack.gps(hil.msg_to_gps(m, self._gps))
                    self.gps_count += 1
                elif mid == _TRUTH:
                    self.truth_ignored += 1
                elif mid == _HB:
                    self.sim_heartbeats += 1
                    if self.last_t >= 0 and _monotonic() - self._last_sensor_wall >= NEW_SIM_SILENCE_S:
                        self._hb_after_silence = True  # (SPEC: the next sample may start a new simulation)
            except Exception as exc:
                self._fault(f"HIL message {mid}", exc)
        return len(msgs)

    # -- heartbeat to the simulator ----------------------------------------------------------------
    def _heartbeat(self) -> None:
        try:
            self.link.send(hil.heartbeat_msg(bool(self.commander.armed)))
        except Exception as exc:
            self._fault("heartbeat", exc)

    # -- loop --------------------------------------------------------------------------------------
    # One poll object over the HIL socket, the GCS socket(s) and the signal wake-up socket, built
    # once and rebuilt only when a socket changes (TCP reconnect): a wake-up costs one poll() and
    # one recv of the datagram that is known to be there (no fd lists, no EAGAIN reads).
    def _fds(self) -> tuple:
        fds = []
        fd = self.link.fileno()
        if fd >= 0:
            fds.append(fd)
        g = self.gcs.fileno()
        if isinstance(g, int):
            if g >= 0:
                fds.append(g)
        else:
            fds.extend(x for x in g if x >= 0)
        fds.append(self.stop.fileno())
        return tuple(fds)

    def _rebuild_poller(self) -> None:
        fds = self._fds()
        if fds == self._poll_fds:
            return
        p = select.poll()
        for fd in fds:
            p.register(fd, select.POLLIN)
        self._poller = p
        self._poll_fds = fds
        self._link_fd = self.link.fileno()

    def _io(self, timeout: float, hil_limit: int = 0) -> None:
        """One poll over every socket (timeout rounded up to whole ms), then handle what is
        readable (HIL first; at most ``hil_limit`` datagrams, 0 = drain)."""
        try:
            ev = self._poller.poll(int(timeout * 1000.0 + 0.999) if timeout > 0 else 0)
        except (InterruptedError, ValueError, OSError):
            return
        if ev:
            self._ready([fd for fd, _ in ev], hil_limit)

    def _io_select(self, timeout: float) -> None:
        """The same with ``select`` (microsecond timeouts, for the real-time timer)."""
        try:
            r, _, _ = select.select(self._poll_fds, (), (), timeout if timeout > 0 else 0)
        except (InterruptedError, ValueError, OSError):
            return
        if r:
            self._ready(r, 0)

    def _ready(self, fds: list, hil_limit: int) -> None:
        link_fd = self._link_fd
        if link_fd in fds:
            self._on_hil(hil_limit)
            if len(fds) == 1:
                return
        stop_fd = self.stop.fileno()
        gcs_ready = False
        for fd in fds:
            if fd == stop_fd:
                self.stop.drain()
            elif fd != link_fd:
                gcs_ready = True
        if gcs_ready:
            try:
                self.gcs.poll(self.now_us)
            except Exception as exc:
                self._fault("gcs poll", exc)

    def _housekeeping(self, now: float) -> float:
        """Heartbeat (1 Hz wall), link service, waiting / silence messages. Returns the next due time."""
        link = self.link
        link.service()
        for e in link.pop_events():
            self.say(e)
            if "connected" in e and "closed" not in e:
                self._heartbeat()
                self._next_hb = now + 1.0
        if now >= self._next_hb:
            self._heartbeat()
            self._next_hb = now + 1.0
        if now >= self._next_wait_msg:
            self._next_wait_msg = now + self.cfg.wait_msg_every_s
            if self.last_t < 0:
                how = "no HIL_SENSOR yet" if link.connected else "connecting"
                self.say(f"waiting for simulator at {self.cfg.sim} ({how})")
            elif now - self._last_sensor_wall > self.cfg.sim_silent_s:
                self.say(f"simulator at {self.cfg.sim} silent for {now - self._last_sensor_wall:.0f} s "
                         f"(last time_usec {self.last_t})")
        if now >= self._next_status:
            self._next_status = now + self.cfg.status_every_s
            if self.steps:
                self._status_line()
        if len(self._hil_told) < 2 and (link.bad or link.rx_foreign):
            self._hil_news()
        if now >= self._summary_at:
            self._hil_summary(now)
        if self.cfg.sample_every_s > 0 and self.now_us >= self._next_series_us:
            self._series_sample()
        sv = self.saver
        if sv is not None and sv.error != self._saver_error:  # a failed parameter write: say it once
            self._saver_error = sv.error
            if sv.error:
                self.warn(sv.error)
                self.commander.event(4, sv.error)  # MAV_SEVERITY_WARNING
        self._rebuild_poller()  # a TCP (re)connect or drop changes the HIL socket
        due = min(self._next_hb, self._next_wait_msg, self._next_status, self._summary_at)
        if not self._sim_lost:
            since = self._last_sensor_wall if self.last_t >= 0 else self._t_start_wall
            if now - since >= SIM_LOST_S:
                self._sim_lost_now(now)
            else:
                due = min(due, since + SIM_LOST_S)
        if self._sim_lost:
            if now >= self._next_lost_tick:
                self._next_lost_tick = now + LOST_TICK_S
                self._lost_tick(now)
            due = min(due, self._next_lost_tick)
        return due

    def _status_line(self) -> None:
        lat = self.latency.summary_us()
        mh = self.core.mass_hat
        self.say(f"t={self.now_us * 1e-6:8.2f} s  armed={int(bool(self.commander.armed))}  "
                 f"steps={self.steps}  m_hat={mh:.3f} kg  latency p50={lat['p50']} us p99={lat['p99']} us")

    def run(self) -> int:
        self.stop = hil.StopFlag()
        now = time.monotonic()
        self._t_start_wall = now
        self._summary_at = now + HIL_SUMMARY_S
        self._next_hb = now + 1.0
        self._next_wait_msg = now + self.cfg.wait_msg_every_s
        self._next_status = now + self.cfg.status_every_s
        gcs_txt = ", ".join(str(e) for e in self.cfg.gcs) or "none"
        self.say(f"SITL {'lockstep' if self.lockstep else 'real time'}; simulator {self.cfg.sim}; "
                 f"ground stations {gcs_txt}")
        self._rebuild_poller()
        self._heartbeat()  # PX4: a HEARTBEAT first, so the simulator starts sending
        self._wall0_ns = time.perf_counter_ns()
        try:
            if self.lockstep:
                self._loop_lockstep()
            else:
                self._loop_realtime()
        finally:
            self.shutdown()
        return 0

    def _loop_lockstep(self) -> None:
        """Lockstep event loop. The simulator's next sample is nearly always waiting when a step
        is done (it ran while this process was sending the reply), so the HIL socket is read first,
        without a poll; a poll over every socket (ground stations, the signal wake-up) runs at
        least every SWEEP_S of wall time, and it is where the loop blocks when the HIL socket is
        empty. Housekeeping runs when due (at least every HOUSEKEEPING_S) or on link news (TCP
        connect / drop).

        On UDP the common case is written out here (docs/SITL.md, "Performance"): one
        ``recvfrom``, the address check, :func:`fc.links.hil.sensor_payload` (no message object)
        and, for the next sample of the same simulation, the sample filled in place and the step.
        Every other datagram (ground truth, GPS, a repeated or late sample, the first one, one
        after a silence) goes to the general path (``link.take`` -> :meth:`_dispatch`), which
        does what it always did."""
        stop, link = self.stop, self.link
        mono = _monotonic
        pc = _perf_ns
        on_hil = self._on_hil
        dispatch = self._dispatch
        payload = _sensor_payload
        wg = _whole_groups_get
        sample = self._sample
        due = 0.0  # housekeeping
        sweep = 0.0  # next poll over every socket while the HIL socket keeps us busy
        poll = None
        link_fd = -1
        recvfrom = None  # the UDP socket's, when the written-out path applies
        peer = None
        spin_ns = max(0, int(self.cfg.spin_us)) * 1000
        while not stop.set:
            now = mono()
            if now >= due or link.events:
                due = min(self._housekeeping(now), now + HOUSEKEEPING_S)
                poll, link_fd = self._poller.poll, self._link_fd  # housekeeping may rebuild them
                recvfrom, peer = self._fast_recv()
            if now < sweep and link_fd >= 0:
                if recvfrom is None:
                    if on_hil(1):
                        continue  # a datagram from the simulator was there and is handled
                else:
                    try:
                        data, addr = recvfrom(65535, _DONTWAIT)
                    except OSError:  # nothing waiting (or an ICMP error): poll
                        data = None
                        if spin_ns:
                            data, addr = self.spin.recv(recvfrom)
                    if data is not None:
                        t_rx = pc()
                        f = payload(data) if addr == peer else None
                        if f is None or not f[0] > self.last_t >= 0 or self._hb_after_silence or self._sim_lost:
                            if dispatch(link.take(data, addr, t_rx)):
                                continue
                            f = None  # (a bad or foreign datagram: on to the poll, as recv1's empty answer)
                        if f is not None:
                            try:  # the next sample: _on_sensor and msg_to_sensor, written out
                                (sample.time_us, sample.ax, sample.ay, sample.az, sample.gx, sample.gy,
                                 sample.gz, sample.mx, sample.my, sample.mz, sample.abs_pressure_hpa, _,
                                 sample.pressure_alt_m, sample.temperature_c, fu, _) = f
                                sample.fields_updated = wg(fu) or _whole_groups(fu)
                                self._step(sample, t_rx)
                            except Exception as exc:
                                self._fault(f"HIL message {_SENSOR}", exc)
                            finally:  # the receive's counters (Codec.feed's, recv1's), after the reply
                                link.codec.fast_rx += 1
                                link.rx_packets += 1
                                self._last_sensor_wall = link.last_rx_wall = mono()
                            continue
            wait = due - now
            if wait > IDLE_PUMP_S and self.gcs.services.active:
                wait = IDLE_PUMP_S  # a file transfer runs: come back to it while no sample comes
            try:  # (blocks until something is readable; returns at once if something is)
                ev = poll(int(wait * 1000.0 + 0.999) if wait > 0 else 0)
            except (InterruptedError, ValueError, OSError):
                continue
            sweep = mono() + SWEEP_S
            self._services_idle()
            if ev:
                if len(ev) == 1 and ev[0][0] == link_fd:
                    if recvfrom is None:
                        on_hil(1)
                    # (UDP: the written-out path above reads it, at once)
                else:
                    self._ready([fd for fd, _ in ev], 1)

    def _fast_recv(self):
        """(the HIL socket's ``recvfrom``, the simulator's address) when the lockstep loop may read
        the UDP socket itself (fc.links.hil.FcUdpLink, whose peer is fixed), else (None, None)."""
        link = self.link
        if link.__class__ is hil.FcUdpLink and link.sock is not None and link.peer is not None:
            return link.sock.recvfrom, link.peer
        return None, None

    def _loop_realtime(self) -> None:
        stop = self.stop
        period_ns = int(round(1e9 / self.cfg.rate_hz))
        pc = time.perf_counter_ns
        deadline = pc() + period_ns
        spin_ns = int(SPIN_S * 1e9)
        while not stop.set:
            now_ns = pc()
            rem = deadline - now_ns
            if rem > spin_ns:
                now = time.monotonic()
                due = self._housekeeping(now)
                self._io_select(min((rem - spin_ns) * 1e-9, due - now, 0.5))
                self._services_idle()
                continue
            while pc() < deadline:  # short spin tail
                pass
            start = pc()
            # the timer counts once the simulator is there (and while it is)
            live = self.last_t >= 0 and time.monotonic() - self._last_sensor_wall < self.cfg.sim_silent_s
            if live:
                self.ticks += 1
                self.lateness.add(start - deadline)
                self._on_hil()  # anything that arrived during the spin
                if self._new_sample:
                    self._new_sample = False
                    self._step(self._sample, self._sample_rx_ns)
                else:
                    self.no_sample_ticks += 1
                    self._no_sample(start, period_ns)
            elif self.last_t >= 0 and self.commander.armed:  # silent for long: a blind landing may be flying
                self._no_sample(start, period_ns)
            deadline += period_ns
            late = pc() - deadline
            if late > 0:  # whole periods lost: skip them (counted), do not burst
                k = late // period_ns + 1
                if live:
                    self.missed += k
                deadline += k * period_ns

    def _no_sample(self, now_ns: int, period_ns: int) -> None:
        """--realtime, a tick without a new sample: the commander's sensor-gap failsafe (fc/failsafe.py:
        dead-reckoned attitude after 20 ms, blind landing after COM_SNS_LOSS_T). When it flies, the
        motors go out now, answering the last sample (the simulator takes the newest controls)."""
        try:
            cmd = self.stack.sensor_gap((now_ns - self._sample_rx_ns) * 1e-9, period_ns * 1e-9)
            if cmd is not None:
                self.link.send_bytes(self.link.encode_controls(cmd, False))
                self.gcs.tick(self.now_us)  # the failsafe's STATUSTEXT and heartbeat go out now
        except Exception as exc:  # noqa: BLE001
            self._fault("sensor gap", exc)

    def _hil_news(self) -> None:
        """One STATUSTEXT for the first bad and the first foreign HIL datagram (housekeeping)."""
        link = self.link
        for kind, n, text in (("bad", link.bad, "HIL link: malformed datagrams from the simulator's address "
                                               "(counted, ignored)"),
                              ("foreign", link.rx_foreign, "HIL link: datagrams from an address other than the "
                                                           "simulator's (ignored)")):
            if n and kind not in self._hil_told:
                self._hil_told.add(kind)
                self.commander.event(4, text)  # MAV_SEVERITY_WARNING

    # -- shutdown ----------------------------------------------------------------------------------
    def _close_io(self) -> None:
        if self.gcs is not None:
            try:
                self.gcs.close()
            except Exception:  # noqa: BLE001
                pass
        if self.link is not None:
            self.link.close()

    def shutdown(self) -> None:
        """Zero motors to the simulator, close sockets, flush logs, print / write statistics."""
        if self.link is not None:
            zero = ActuatorCommand(time_us=max(self.last_t, 0), armed=False)
            try:
                self.link.send(hil.cmd_to_msg(zero, self.lockstep))
            except Exception:  # noqa: BLE001
                pass
        self._close_io()
        if self.saver is not None:
            try:
                self.saver.close()  # writes a pending parameter change
            except Exception as exc:  # noqa: BLE001
                self._fault("parameter file", exc)
        if self.logger is not None:
            try:
                self.logger.stop()
            except Exception as exc:  # noqa: BLE001
                self._fault("flight log close", exc)
        if self.stop is not None:
            self.stop.close()
        st = self.stats()
        lat = st["latency_us"]
        line = (f"exit: {st['steps']} steps, {st['steps_per_s']:.0f} steps/s, sim time {st['sim_time_s']:.3f} s, "
                f"latency p50 {lat['p50']} us p99 {lat['p99']} us "
                f"(to sendto returned: p50 {st['latency_incl_sendto_us']['p50']} us p99 {st['latency_incl_sendto_us']['p99']} us)")
        if not self.lockstep:
            rt = st["realtime"]
            line += (f", lateness p50 {rt['lateness_us']['p50']} us p99 {rt['lateness_us']['p99']} us, "
                     f"missed {rt['missed']} ({rt['missed_pct']:.2f} %), ticks without a new sample "
                     f"{rt['no_sample_ticks']}")
        if self.faults:
            line += f", faults {sum(self.faults.values())}"
        self.say(line)
        if self.cfg.stats_file:
            try:
                with open(self.cfg.stats_file, "w") as f:
                    json.dump(st, f, indent=1)
            except OSError as exc:
                self.warn(f"--stats-file {self.cfg.stats_file}: {exc.strerror}")

    def stats(self) -> dict:
        span = (self._t_last_ns - self._t_first_ns) * 1e-9
        link = self.link
        d = {
            "mode": "lockstep" if self.lockstep else "realtime",
            "steps": self.steps,
            "sim_time_s": max(self.last_t, 0) * 1e-6,
            "wall_s": round(span, 3),
            "steps_per_s": (self.steps - 1) / span if span > 0 and self.steps > 1 else 0.0,
            "latency_us": self.latency.summary_us(),
            "latency_incl_sendto_us": self.latency_send.summary_us(),
            "duplicates": self.duplicates,
            "stale": self.stale,
            "gps": self.gps_count,
            "truth_ignored": self.truth_ignored,
            "faults": dict(self.faults),
            "hil": {"rx": link.rx_packets if link else 0, "bad": link.bad if link else 0,
                    "foreign": link.rx_foreign if link else 0, "tx": link.tx_packets if link else 0,
                    "tx_errors": link.tx_errors if link else 0,
                    # SPEC "HIL link faults": replies sent again, repeated samples, late (older) samples
                    "resends": self.resends, "dups": self.duplicates, "late": self.stale},
            "new_simulations": self.new_simulations,
            "sim_lost": self.sim_lost_count,
            "estimator_resets_at_rest": self.stack.estimator_resets,
            "failures_injected": self.stack.failures.injected,
        }
        if self.cfg.spin_us > 0:
            d["spin"] = self.spin.stats()
        if self.series or self.cfg.sample_every_s > 0:
            d["series"] = list(self.series)
        g = self.gcs
        if g is not None:
            d["gcs"] = {**dict(g.stats), "rx_datagrams": g.rx_datagrams, "errors": dict(g.errors),
                        "refused": self.commander.refused,  # hostile values refused
                        "transfer_s": round(g.services.pump_s, 3)}  # wall time of FTP / log transfers
        d["failsafes"] = list(self.commander.fs.history)
        if self._ab_ns:
            sps = {k: (v[0] / (v[1] * 1e-9) if v[1] else 0.0) for k, v in self._ab.items()}
            d["log_ab"] = {
                "window_s": self._ab_ns * 1e-9,
                "on": {"steps": self._ab[True][0], "wall_s": round(self._ab[True][1] * 1e-9, 3),
                       "windows": self._ab[True][2], "steps_per_s": sps[True]},
                "off": {"steps": self._ab[False][0], "wall_s": round(self._ab[False][1] * 1e-9, 3),
                        "windows": self._ab[False][2], "steps_per_s": sps[False]},
                "overhead_pct": 100.0 * (1.0 - sps[True] / sps[False]) if sps[False] and sps[True] else None,
            }
        if not self.lockstep:
            total = self.ticks + self.missed
            d["realtime"] = {
                "rate_hz": self.cfg.rate_hz,
                "ticks": self.ticks,
                "missed": self.missed,
                "missed_pct": 100.0 * self.missed / total if total else 0.0,
                "no_sample_ticks": self.no_sample_ticks,
                "lateness_us": self.lateness.summary_us(),
            }
        return d
