"""FlightStack's step in two parts (fc/stack.py): the motor command never waits for the commander;
the daemon (control, reply, commander) and the in-process hosts (``step``) fly the same flight."""
from __future__ import annotations

from pathlib import Path

from bench.rig import Rig, hover_scenario

HOVER = Path(__file__).resolve().parent.parent / "scenarios" / "mass_change.toml"


def _armed_rig() -> Rig:
    r = Rig(hover_scenario(str(HOVER), duration_s=30.0))
    assert r.run(20.0, lambda: r.c.armable), r.texts()
    assert r.c.arm(r.c.now_us)[0] == 0
    return r


def _sp_state(sp) -> str:
    return repr((sp.x, sp.y, sp.z, sp.vx, sp.vy, sp.vz, sp.yaw, sp.idle, sp.att_mode))


def test_control_step_does_not_run_the_commander_and_commander_step_sets_the_next_setpoint():
    r = _armed_rig()
    st, c = r.stack, r.c
    assert c.takeoff(c.home.alt + 1.0, c.now_us)[0] == 0
    sp = c.nav.sp
    s = r.sample
    changed, t0 = 0, c.now_us
    for _ in range(1500):  # 3 s: lift-off and climb
        before, now = _sp_state(sp), c.now_us
        cmd = st.control_step(s)
        # the motor command flies the setpoint of the commander's last step: control_step
        # neither runs the commander nor touches its setpoint
        assert _sp_state(sp) == before and c.now_us == now
        st.commander_step()  # the commander on this sample's estimate: the next setpoint
        changed += _sp_state(sp) != before
        s = r.world.step(cmd.u, cmd.gripper)
    assert changed > 100 and c.now_us > t0  # the commander did step (the climb's ramp)
    assert -r.world.truth.z > 0.5, r.world.truth.z  # and the control steps flew its setpoints


def test_the_split_step_and_step_fly_the_same_flight():
    a, b = _armed_rig(), _armed_rig()
    for r in (a, b):
        assert r.c.takeoff(r.c.home.alt + 1.0, r.c.now_us)[0] == 0
    sa, sb = a.sample, b.sample
    for _ in range(1500):  # 3 s: lift-off and climb
        ca = a.stack.step(sa)
        cb = b.stack.control_step(sb)
        assert cb.u == ca.u and cb.time_us == ca.time_us
        b.stack.commander_step()
        sa = a.world.step(ca.u, ca.gripper)
        sb = b.world.step(cb.u, cb.gripper)
    assert -a.world.truth.z > 0.5 and a.world.truth.z == b.world.truth.z
