"""The simulator's HIL endpoint: serves a ``World`` to an fc over MAVLink, as jMAVSim / Gazebo do.

Three ways to run (SPEC "Lockstep"):

* **lockstep** (default): send the sample of step k, wait for the HIL_ACTUATOR_CONTROLS whose
  ``time_usec`` echoes it, then integrate step k+1 with those controls. Replies with any other
  ``time_usec`` are stale (counted, ignored); without a reply for ``reply_timeout_s`` of wall time
  the same sample is sent again (a warning says so) and the wait goes on: nothing is integrated
  without the fc's answer. ``speed`` 0 runs as fast as the two processes go, ``speed`` N paces
  the simulated clock to N x the wall clock.
* **realtime**: free-run on the wall clock, one physics step every 1/rate_hz s, with the last
  controls received (the fc then runs its own fixed-rate timer).

Per step the simulator sends, in this order: HIL_GPS when the world has a fix due (10 Hz by
default), HIL_SENSOR (every step; the fc's step trigger, so everything of step k is in before
it), and HIL_STATE_QUATERNION (ground truth) at ``truth_rate_hz`` of simulated time (50 Hz by
default; an fc may change it with SET_MESSAGE_INTERVAL 115 as PX4 does).

The bridge starts after the fc's first HEARTBEAT (printing a waiting line every few seconds) and
then talks only to that fc. Ground truth goes to ``--log FILE.csv`` (SPEC header, one row per
step, buffered) and a status line is printed every ``status_every_s`` of wall time.
"""
from __future__ import annotations

import math
import select
import socket
import sys
import time
from dataclasses import dataclass

from fc.geometry import DEFAULT_ORIGIN
from fc.links import hil
from fc.messages import ActuatorCommand

SPEC_TRUTH_HEADER = ("t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r",
                     "mass", "w1", "w2", "w3", "w4")

_ACT = hil.MSG_HIL_ACTUATOR_CONTROLS
_HB = hil.MSG_HEARTBEAT
_CMD_LONG = hil.mavlink.MAVLINK_MSG_ID_COMMAND_LONG
_FastAct = hil.FastActuatorControls
_actuator_payload = hil.actuator_payload
_payload_to_cmd = hil.payload_to_cmd
_perf_ns = time.perf_counter_ns
_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0)


@dataclass
class BridgeConfig:
    duration_s: float | None = None  # None / 0 / inf: until stopped
    speed: float = 1.0  # lockstep pacing: 0 = as fast as possible, N = N x real time
    realtime: bool = False
    log_path: str | None = None
    truth_rate_hz: float = 50.0
    status_every_s: float = 5.0
    resend_s: float = 0.05  # lockstep: resend a sample whose reply has not come within this (wall; UDP)
    reply_timeout_s: float = 1.0  # TCP (reliable: nothing to resend early) and the warning's first time
    wait_msg_every_s: float = 3.0
    heartbeat_s: float = 1.0  # the simulator's own HEARTBEAT (wall): a restarted simulator introduces itself
    stats_path: str | None = None  # --stats-file: counters at exit (JSON)
    spin_us: int = 0  # lockstep over plain UDP: busy-wait up to this long (wall us) for the reply before blocking
    quiet: bool = False


RESEND_COPIES = 2  # a resend goes out twice: one lost copy costs nothing more


class TruthLog:
    """Ground-truth CSV, one row per step, written in blocks (no I/O on most steps)."""

    def __init__(self, path: str, header=SPEC_TRUTH_HEADER, block_rows: int = 2000):
        if isinstance(header, str):
            header = header.split(",")
        self.f = open(path, "w", buffering=1 << 20)  # noqa: SIM115 - closed in close()
        self.f.write(",".join(header) + "\n")
        self._fmt = ",".join(["%.9g"] * len(header)) + "\n"
        self._rows: list[str] = []
        self._block = block_rows
        self.rows = 0

    def add(self, row) -> None:
        self._rows.append(self._fmt % tuple(row))
        self.rows += 1
        if len(self._rows) >= self._block:
            self.flush()

    def flush(self) -> None:
        if self._rows:
            self.f.write("".join(self._rows))
            self._rows.clear()
        self.f.flush()

    def close(self) -> None:
        try:
            self.flush()
        finally:
            self.f.close()


class Bridge:
    """One World served over one HIL link. ``run()`` returns the process exit status."""

    def __init__(self, world, link: hil.HilLink, cfg: BridgeConfig, stop=None, origin=DEFAULT_ORIGIN,
                 out=None, err=None):
        self.world = world
        self.link = link
        self.cfg = cfg
        self.stop = stop  # object with .set (hil.StopFlag) and optionally .fileno()
        self.origin = origin
        self.out = out or sys.stdout
        self.err = err or sys.stderr
        self.rate_hz = float(getattr(world, "rate_hz", 0) or 0) or 500.0
        self.dt_us = int(round(1e6 / self.rate_hz))
        d = cfg.duration_s
        self.end_us = int(round(d * 1e6)) if d and math.isfinite(d) and d > 0 else None
        self.truth_period_us = int(round(1e6 / cfg.truth_rate_hz)) if cfg.truth_rate_hz > 0 else 0
        self._next_truth_us = 0
        self.log = TruthLog(cfg.log_path, getattr(world, "TRUTH_HEADER", None) or SPEC_TRUTH_HEADER) \
            if cfg.log_path else None
        self.cmd = ActuatorCommand()
        # counters (SPEC "HIL link faults": hil.resends, hil.dups, hil.late)
        self.steps = 0
        self.stale = 0  # replies for no sample in flight (older than the last answered, or never sent)
        self.resends = 0  # samples sent again (their reply was late or lost)
        self.dups = 0  # replies for the sample answered just before (a duplicated datagram, a resend's answer)
        self.late = 0  # replies that came after their sample had been resent
        self.stall_max_s = 0.0  # longest wait for one reply (wall)
        self.stalls_over = 0  # waits longer than 2 x resend_s
        self.gps_sent = 0
        self.truth_sent = 0
        self.behind = 0  # realtime / paced: times the wall clock ran ahead and we resynchronised
        self.spin = hil.SpinWait(cfg.spin_us)  # --spin-us: replies caught by the spin / spins that ran out
        self._t_start = 0.0
        self._status_t = 0.0
        self._status_sim_us = 0
        self._sensor_buf = b""
        self._sensor_time_us = -1
        self._poller = None
        self._poll_link_fd = -2
        self._poll_gen = -1  # link.generation when the poller was last checked against the sockets
        self._answered_us = -1  # time_usec of the last sample whose reply was taken
        udp = link.endpoint.proto == "udp"
        self.resend_s = cfg.resend_s if udp else cfg.reply_timeout_s
        self._copies = RESEND_COPIES if udp else 1
        self._next_hb = 0.0
        if udp and link.blocking_wait:  # the blocking wait for the reply must not outlast the resend timer
            link.set_wait(min(hil.WAIT_S, self.resend_s))

    # -- output ----------------------------------------------------------------------------------
    def say(self, text: str) -> None:
        if not self.cfg.quiet:
            print(f"sim-bridge: {text}", file=self.out, flush=True)

    def warn(self, text: str) -> None:
        print(f"sim-bridge: warning: {text}", file=self.err, flush=True)

    def _events(self) -> None:
        for e in self.link.pop_events():
            self.say(e)

    def _stopped(self) -> bool:
        return self.stop is not None and self.stop.set

    def _heartbeat(self, now: float) -> None:
        """The simulator's HEARTBEAT, every heartbeat_s of wall time (the fc takes a HEARTBEAT
        after 2 s of silence as the sign of a restarted simulator)."""
        self._next_hb = now + self.cfg.heartbeat_s
        if self.link.peer is not None or self.link.connected:
            self.link.send(hil.sim_heartbeat_msg())

    def stats(self) -> dict:
        """What ``--stats-file`` holds (JSON)."""
        wall = time.monotonic() - self._t_start if self._t_start else 0.0
        link = self.link
        d = {"steps": self.steps, "sim_time_s": self.world.time_us * 1e-6, "wall_s": round(wall, 3),
             "steps_per_s": self.steps / wall if wall > 0 else 0.0,
             "hil": {"resends": self.resends, "dups": self.dups, "late": self.late, "stale": self.stale,
                     "rx": link.rx_packets, "tx": link.tx_packets, "bad": link.bad, "foreign": link.rx_foreign},
             "resend_ms": self.resend_s * 1e3,
             "stall_max_ms": round(self.stall_max_s * 1e3, 3),
             "stalls_over_2x_resend": self.stalls_over,
             "gps_sent": self.gps_sent, "truth_sent": self.truth_sent, "behind": self.behind}
        if self.cfg.spin_us > 0:
            d["spin"] = self.spin.stats()
        if isinstance(link, hil.FaultyLink):  # sim-bridge --link-loss / --link-dup
            d["link_faults"] = link.stats()
        return d

    def write_stats(self) -> None:
        if not self.cfg.stats_path:
            return
        try:
            import json

            with open(self.cfg.stats_path, "w") as f:
                json.dump(self.stats(), f, indent=1)
        except OSError as exc:
            self.warn(f"--stats-file {self.cfg.stats_path}: {exc.strerror}")

    # -- sending one step ----------------------------------------------------------------------
    def _emit(self, sample) -> None:
        """Send step k: HIL_GPS (if due), HIL_SENSOR, HIL_STATE_QUATERNION (if due); log truth."""
        world, link = self.world, self.link
        gps = world.gps_due()
        if gps is not None:
            link.send_bytes(link.codec.encode_gps(gps))  # == pack(gps_to_msg(gps))
            self.gps_sent += 1
        buf = link.codec.encode_sensor(sample)  # == pack(sensor_to_msg(sample)), byte for byte
        self._sensor_buf = buf
        self._sensor_time_us = sample.time_us
        link.send_bytes(buf)
        t_us = sample.time_us
        if self.truth_period_us and t_us >= self._next_truth_us:
            self._send_truth(sample)
        if self.log is not None:
            self.log.add(world.truth_row())

    def _send_truth(self, sample) -> None:
        """HIL_STATE_QUATERNION of the current time (ground truth; its rate: truth_period_us)."""
        link = self.link
        t_us = sample.time_us
        link.send_bytes(link.codec.encode_truth(t_us, self.world.truth, self.origin, (sample.ax, sample.ay, sample.az)))
        self.truth_sent += 1
        self._next_truth_us = t_us - (t_us % self.truth_period_us) + self.truth_period_us

    def _handle_other(self, m) -> None:
        """Messages other than actuator controls: SET_MESSAGE_INTERVAL for ground truth."""
        if m.get_msgId() == _CMD_LONG and m.command == hil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL \
                and int(m.param1) == hil.MSG_HIL_STATE_QUATERNION:
            iv = m.param2
            if iv < 0:
                self.truth_period_us = 0
            elif iv > 0:
                self.truth_period_us = max(self.dt_us, int(iv))
            self.say(f"ground truth (HIL_STATE_QUATERNION) every {self.truth_period_us} us on request")

    # -- waiting for the fc --------------------------------------------------------------------
    def _fds(self) -> tuple:
        fds = []
        fd = self.link.fileno()
        if fd >= 0:
            fds.append(fd)
        lfd = getattr(self.link, "listen_fileno", None)
        if lfd is not None:
            lfd = lfd()
            if lfd >= 0:
                fds.append(lfd)  # TCP: a (second) fc connecting is handled by link.service()
        if self.stop is not None and hasattr(self.stop, "fileno"):
            fds.append(self.stop.fileno())
        return tuple(fds)

    def _poll(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for any socket (one poll object, rebuilt only when the sockets
        change). True when the HIL socket is readable. Also serves the listener and the stop flag."""
        link_fd = self.link.fileno()
        if link_fd != self._poll_link_fd or self._poller is None:
            fds = self._fds()
            p = select.poll()
            for fd in fds:
                p.register(fd, select.POLLIN)
            self._poller, self._poll_link_fd = p, link_fd
        self._poll_gen = self.link.generation
        try:
            ev = self._poller.poll(int(timeout * 1000.0 + 0.999) if timeout > 0 else 0)
        except InterruptedError:  # pragma: no cover - PEP 475 retries; kept for safety
            return False
        return self._poll_events(ev)

    def _poll_events(self, ev) -> bool:
        hil_ready = False
        link_fd = self._poll_link_fd
        for fd, _ in ev:
            if fd == link_fd:
                hil_ready = True
            elif self.stop is not None and hasattr(self.stop, "fileno") and fd == self.stop.fileno():
                self.stop.drain()
            else:
                self.link.service()
        return hil_ready

    def _select(self, timeout: float) -> None:
        """Wait with microsecond resolution (the real-time loop's timer)."""
        try:
            r, _, _ = select.select(self._fds(), [], [], max(0.0, timeout))
        except InterruptedError:  # pragma: no cover - PEP 475 retries; kept for safety
            return
        if self.stop is not None and hasattr(self.stop, "fileno") and self.stop.fileno() in r:
            self.stop.drain()

    def wait_for_fc(self) -> bool:
        """Block until the fc's first HEARTBEAT (UDP) or connection (TCP). False if stopped."""
        link = self.link
        self.say(f"listening on {link.endpoint}; waiting for the fc's HEARTBEAT")
        next_msg = time.monotonic() + self.cfg.wait_msg_every_s
        while not self._stopped():
            link.service()
            for _t, m in link.recv():
                if m.get_msgId() == _HB:
                    link.peer_sysid = m.get_srcSystem()
            self._events()
            if link.peer is not None:  # UDP: the first HEARTBEAT; TCP: the fc's connection
                return True
            now = time.monotonic()
            if now >= next_msg:
                self.say(f"waiting for the fc on {link.endpoint} ...")
                next_msg = now + self.cfg.wait_msg_every_s
            self._select(min(0.5, next_msg - now))
        return False

    def _wait_reply(self, want_us: int, waited: tuple | None = None):
        """Lockstep: the HIL_ACTUATOR_CONTROLS echoing ``want_us`` -> ActuatorCommand, or None if
        stopped. A sample whose reply has not come within ``resend_s`` (wall) is sent again, as
        RESEND_COPIES datagrams; the second resend follows half a period after the first (two lost
        rounds still end within 2 x resend_s), the later ones every period. A warning after
        reply_timeout_s, and every 5 s after that.

        The hot path is one blocking recvfrom on UDP (``link.blocking_wait``, at most resend_s),
        else one poll (it returns at once when the reply is already there) and one recv of the
        one datagram it announced; the clock, the link's news, the resend timer, the stop flag and
        the status line are looked at only when that did not bring the reply.

        ``waited``: (start, generation) when the caller has done that first wait itself
        (:meth:`_run_lockstep`'s written-out path): the rest of the wait from there."""
        link = self.link
        cmd = self.cmd
        period = self.resend_s
        mono = time.monotonic
        if waited is None:
            gen = link.generation  # a new fc adopted while waiting (UDP takeover, TCP reconnect) is started off
            start = mono()
        else:
            start, gen = waited
        resend_at = start + period
        fd = self._poll_link_fd
        first = waited is None and fd >= 0 and gen == self._poll_gen and not link.events
        if first and link.blocking_wait:
            # UDP: one blocking recvfrom (up to resend_s; a signal is seen after it)
            for _t, m in link.recv1(0):
                if m.__class__ is _FastAct and m.time_usec == want_us:
                    self._answered_us = want_us
                    return hil.msg_to_cmd(m, cmd)
                self._not_the_reply(m, want_us)
        elif first:  # the sockets did not change
            try:
                ev = self._poller.poll(int(min(period, 0.5) * 1000.0 + 0.999))
            except InterruptedError:  # pragma: no cover - PEP 475 retries; kept for safety
                ev = ()
            if len(ev) == 1 and ev[0][0] == fd:
                for _t, m in link.recv1():
                    if m.__class__ is _FastAct and m.time_usec == want_us:
                        self._answered_us = want_us
                        return hil.msg_to_cmd(m, cmd)
                    self._not_the_reply(m, want_us)
            elif ev:
                self._poll_events(ev)
        misses = 0
        warn_at = start + self.cfg.reply_timeout_s
        warned = 0
        while True:
            if self._stopped():
                return None
            now = mono()
            if link.generation != gen:  # a new fc (UDP takeover / TCP reconnect): start it off
                self._events()
                gen = link.generation
                self._heartbeat(now)
                link.send_bytes(self._sensor_buf)
                self.resends += 1
                misses = 1
                resend_at = now + period
            elif now >= resend_at:
                misses += 1
                self.resends += 1
                if link.connected:
                    for _ in range(self._copies):
                        link.send_bytes(self._sensor_buf)
                elif misses == 1 or misses % 100 == 0:
                    self.say(f"fc disconnected; waiting on {link.endpoint} (sim time {want_us * 1e-6:.3f} s)")
                resend_at = now + (0.5 * period if misses == 1 else period)
            if now >= warn_at and link.connected:
                warned += 1
                self.warn(f"no HIL_ACTUATOR_CONTROLS for time_usec {want_us} after {now - start:.0f} s; "
                          f"resending HIL_SENSOR every {period * 1e3:g} ms")
                warn_at = now + (5.0 if warned > 1 else 4.0)
            if now >= self._next_hb:
                self._heartbeat(now)
            if now >= self._status_t + self.cfg.status_every_s:
                self._status()
            if link.events:
                self._events()
            if not link.connected:
                link.service()
            if self._poll(max(0.0, min(resend_at - now, 0.5))):
                for _t, m in link.recv(1):
                    if m.get_msgId() == _ACT and m.time_usec == want_us:
                        self._answered_us = want_us
                        waited = mono() - start
                        if misses:
                            self.late += 1
                        if waited > self.stall_max_s:
                            self.stall_max_s = waited
                        if waited > 2.0 * period:
                            self.stalls_over += 1
                        return hil.msg_to_cmd(m, cmd)
                    self._not_the_reply(m, want_us)

    def _not_the_reply(self, m, want_us: int) -> None:
        mid = m.get_msgId()
        if mid == _ACT:
            if m.time_usec == self._answered_us:
                self.dups += 1  # the sample before, answered again (a duplicate, or the answer to a resend)
            else:
                self.stale += 1  # an answer to no sample in flight (time_usec != want_us)
        elif mid != _HB:
            self._handle_other(m)

    # -- status ----------------------------------------------------------------------------------
    def _status(self, final: bool = False) -> None:
        now = time.monotonic()
        t_us = self.world.time_us
        dwall = now - self._status_t
        rtf = (t_us - self._status_sim_us) * 1e-6 / dwall if dwall > 0 else 0.0
        tr = self.world.truth
        if final:
            wall = now - self._t_start
            sps = self.steps / wall if wall > 0 else 0.0
            self.say(f"done: t={t_us * 1e-6:.3f} s, {self.steps} steps in {wall:.2f} s wall "
                     f"({sps:.0f} steps/s, {t_us * 1e-6 / wall if wall > 0 else 0:.2f}x real time), "
                     f"resends {self.resends}, stale replies {self.stale}, ignored packets {self.link.rx_foreign}, "
                     f"bad packets {self.link.bad}, duplicate replies {self.dups}, late replies {self.late}, "
                     f"longest wait {self.stall_max_s * 1e3:.1f} ms")
        else:
            self.say(f"t={t_us * 1e-6:8.2f} s  rtf={rtf:6.2f}x  alt={-tr.z:7.3f} m  "
                     f"mass={self.world.mass:.3f} kg  steps={self.steps}")
        self._status_t = now
        self._status_sim_us = t_us

    def _done(self) -> bool:
        return self.end_us is not None and self.world.time_us >= self.end_us

    # -- the loops -----------------------------------------------------------------------------
    def run(self) -> int:
        try:
            if not self.wait_for_fc():
                return 0
            self._t_start = self._status_t = time.monotonic()
            self._heartbeat(self._t_start)
            if self.cfg.realtime:
                self._run_realtime()
            else:
                self._run_lockstep()
            self._status(final=True)
            return 0
        finally:
            if self.log is not None:
                self.log.close()
            self.write_stats()

    def _run_lockstep(self) -> None:
        """The lockstep loop: send step k (:meth:`_emit`), wait for its reply (:meth:`_wait_reply`),
        integrate step k+1. On a plain UDP link (no --link-loss / --link-dup) with the blocking
        wait, the common case is written out here (docs/SITL.md, "Performance"): the sample
        encoded and sent, one blocking ``recvfrom``, :func:`fc.links.hil.actuator_payload` (no
        message object) and, for the reply to this sample from the fc, the command filled in
        place (HIL_GPS and ground truth, when due, are sent as :meth:`_emit` sends them). Anything
        else (another datagram, no reply within resend_s, a new fc, the first step) goes through
        the general path, which does what it always did."""
        world = self.world
        speed = self.cfg.speed
        sample = world.first_sample()
        self._status_sim_us = t0_us = sample.time_us
        wall0 = time.perf_counter()
        mode = "as fast as possible" if speed <= 0 else f"paced at {speed:g}x real time"
        self.say(f"lockstep, {self.rate_hz:g} Hz, {mode}"
                 + (f", until t={self.end_us * 1e-6:g} s" if self.end_us else ""))
        link = self.link
        fast = link.__class__ is hil.SimUdpServer and link.blocking_wait
        cmd = self.cmd
        payload = _actuator_payload
        to_cmd = _payload_to_cmd
        mono = time.monotonic
        end_us = self.end_us
        log = self.log
        spin_ns = max(0, int(self.cfg.spin_us)) * 1000 if fast else 0
        while end_us is None or world.time_us < end_us:  # (_done)
            t_us = sample.time_us
            if not fast or self._poll_link_fd < 0 or link.generation != self._poll_gen or link.events:
                self._emit(sample)
                got = self._wait_reply(t_us)
                if got is None:
                    return
            else:  # _emit and _wait_reply's blocking wait, written out
                gen = link.generation
                gps = world.gps_due()
                if gps is not None:
                    link.send_bytes(link.codec.encode_gps(gps))  # == pack(gps_to_msg(gps))
                    self.gps_sent += 1
                buf = link.codec.encode_sensor(sample)  # == pack(sensor_to_msg(sample)), byte for byte
                self._sensor_buf = buf
                self._sensor_time_us = t_us
                peer = link.peer
                if peer is not None:  # SimUdpServer.send_bytes, written out
                    try:
                        link.sock.sendto(buf, _DONTWAIT, peer)
                        link.tx_packets += 1
                    except OSError:
                        link.tx_errors += 1
                if self.truth_period_us and t_us >= self._next_truth_us:
                    self._send_truth(sample)
                if log is not None:
                    log.add(world.truth_row())
                start = mono()
                data = None
                if spin_ns:
                    data, addr = self.spin.recv(link.sock.recvfrom)
                if data is None:
                    try:
                        data, addr = link.sock.recvfrom(65535)
                    except OSError:  # the wait's timeout (resend_s), an ICMP error
                        data = None
                got = None
                if data is not None:
                    f = payload(data) if addr == link.peer else None
                    if f is not None and f[0] == t_us:
                        link.codec.fast_rx += 1
                        link.last_rx_wall = mono()
                        link.rx_packets += 1
                        self._answered_us = t_us
                        got = to_cmd(f, cmd)
                    else:
                        for _t, m in link.take(data, addr, _perf_ns()):
                            if m.__class__ is _FastAct and m.time_usec == t_us:
                                self._answered_us = t_us
                                got = hil.msg_to_cmd(m, cmd)
                                break
                            self._not_the_reply(m, t_us)
                if got is None:  # the rest of the wait: resends, warnings, a new fc, the stop flag
                    got = self._wait_reply(t_us, (start, gen))
                    if got is None:
                        return
            sample = world.step(got.u, got.gripper)
            self.steps += 1
            if speed > 0:
                target = wall0 + (sample.time_us - t0_us) * 1e-6 / speed
                now = time.perf_counter()
                if target > now:
                    time.sleep(target - now)
                elif now - target > 0.25:  # far behind (slow fc): do not burst to catch up
                    wall0 += now - target
                    self.behind += 1
            if self.steps & 255 == 0:
                now = mono()
                if now >= self._status_t + self.cfg.status_every_s:
                    self._status()
                if now >= self._next_hb:
                    self._heartbeat(now)

    def _run_realtime(self) -> None:
        world, link = self.world, self.link
        sample = world.first_sample()
        self._status_sim_us = sample.time_us
        self.say(f"real time, {self.rate_hz:g} Hz, free-running with the last controls received"
                 + (f", until t={self.end_us * 1e-6:g} s" if self.end_us else ""))
        dt = 1.0 / self.rate_hz
        cmd = self.cmd
        t0 = time.perf_counter()
        k = 0
        self._emit(sample)
        while not self._done() and not self._stopped():
            k += 1
            due = t0 + k * dt
            while True:
                for _t, m in link.recv():
                    mid = m.get_msgId()
                    if mid == _ACT:
                        if m.time_usec <= sample.time_us:
                            hil.msg_to_cmd(m, cmd)
                        else:
                            self.stale += 1
                    elif mid != _HB:
                        self._handle_other(m)
                now = time.perf_counter()
                rem = due - now
                if rem <= 0 or self._stopped():
                    break
                link.service()
                self._select(min(rem, 0.05))
            if now - due > 0.25:  # fell far behind the wall clock: resynchronise, do not burst
                t0 += now - due
                self.behind += 1
            sample = world.step(cmd.u, cmd.gripper)
            self.steps += 1
            self._emit(sample)
            if self.steps % 64 == 0:
                self._events()
                now = time.monotonic()
                if now >= self._status_t + self.cfg.status_every_s:
                    self._status()
                if now >= self._next_hb:
                    self._heartbeat(now)
