"""The CAN backends speak ODrive CAN Simple: frames decoded with cantools against a DBC.

Every frame test runs against the project's own description of the frames
(``drivers/can/roomhear-cansimple.dbc``, written from ODrive's protocol
documentation) and, where ``../shared/reference/odrive-cansimple.dbc`` exists
beside the checkout (CI), against ODrive's published DBC too; a clone with
nothing beside it shows those as skipped, with the reason.
"""

import math
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from drivers.arms.backends.odrive_can_sim import create as sim_arms_create
from drivers.can import cansimple as cs
from drivers.can.odrive import AxisFault, ODriveBus
from roomhear_svc.contracts.lifecycle import bring_up
from roomhear_svc.contracts.messages import ArmsSet
from sim.odrive import SimulatedODrives

OURS = Path(cs.__file__).resolve().parent / "roomhear-cansimple.dbc"
PUBLISHED = Path(__file__).resolve().parents[2] / "shared" / "reference" / "odrive-cansimple.dbc"


def load_dbc(which: str):
    path = OURS if which == "roomhear" else PUBLISHED
    if not path.exists():
        pytest.skip(f"ODrive's published DBC is not beside this checkout ({path}): the project's own DBC is used")
    return cantools.database.load_file(str(path))


@pytest.fixture(scope="module", params=["roomhear", "odrive"])
def dbc(request):
    return load_dbc(request.param)


def test_our_dbc_agrees_with_odrives_published_one_on_every_frame_we_use():
    ours, theirs = load_dbc("roomhear"), load_dbc("odrive")
    payload_free = {cs.ESTOP, cs.CLEAR_ERRORS}  # no signals: the published 0.5 file leaves them out
    for m in ours.messages:
        if m.frame_id in payload_free:
            continue
        t = theirs.get_message_by_frame_id(m.frame_id)
        assert t.name == m.name
        for sig in m.signals:
            if sig.name.endswith("_Flag"):  # the 0.5.3 heartbeat flags: inside the published Axis_State word
                ref = t.get_signal_by_name("Axis_State")
            else:
                ref = t.get_signal_by_name(sig.name)
                assert (sig.is_float, sig.scale, sig.offset) == (ref.is_float, ref.scale, ref.offset), sig.name
                assert sig.start == ref.start, sig.name
            assert ref.start <= sig.start and sig.start + sig.length <= ref.start + ref.length, sig.name


class Recorder(can.Listener):
    def __init__(self):
        self.frames: list[can.Message] = []

    def on_message_received(self, msg):
        self.frames.append(msg)


def decode(dbc, msg):
    node, cmd = msg.arbitration_id >> 5, msg.arbitration_id & 0x1F
    return node, dbc.get_message_by_frame_id(cmd).name, dbc.decode_message(cmd, bytes(msg.data), decode_choices=False)


def test_arms_commands_decode_to_the_intended_values(dbc, tmp_path):
    channel = f"dbc-{time.monotonic_ns()}"
    tap = can.Bus(interface="virtual", channel=channel)
    rec = Recorder()
    notifier = can.Notifier(tap, [rec])
    arms = sim_arms_create(
        {"channel": channel, "sim_time_scale": 50.0, "turret_gear_ratio": 20.0, "lead_m_per_turn": 0.004}, None
    )
    bring_up(arms)
    try:
        rec.frames.clear()
        arms.set(ArmsSet(rotation_rad=math.pi / 4, extensions_m=[0.2, 0.3, 0.4, 0.5]))
        time.sleep(0.3)  # a heartbeat or two after the move
        frames = list(rec.frames)  # the move's; closing sets the axes idle after it
    finally:
        arms.close()
        notifier.stop()
        tap.shutdown()
    want = {0: 20.0 / 8, 1: 25.0, 2: 50.0, 3: 75.0, 4: 100.0}  # turns: 1/8 turret turn x 20; (e - 0.1) / 0.004
    got = {}
    seen = set()
    for msg in frames:
        if msg.is_remote_frame:  # position polls, and the watchdog's feed whenever its period comes round
            assert msg.arbitration_id & 0x1F in (cs.GET_ENCODER_ESTIMATES, cs.GET_VBUS_VOLTAGE)
            continue
        if msg.arbitration_id & 0x1F in (cs.CLEAR_ERRORS, cs.ESTOP):  # no payload, not in the 0.5 DBC
            assert msg.dlc == 0
            continue
        node, name, sig = decode(dbc, msg)
        seen.add(name)
        if name == "Set_Input_Pos":
            got[node] = sig["Input_Pos"]  # float32 in the DBC
            assert sig["Vel_FF"] == 0 and sig["Torque_FF"] == 0
        elif name == "Heartbeat":
            assert sig["Axis_Error"] == 0 and sig["Axis_State"] & 0xFF == cs.AXIS_STATE_CLOSED_LOOP_CONTROL
        elif name == "Get_Encoder_Estimates":
            assert np.isfinite(sig["Pos_Estimate"]) and np.isfinite(sig["Vel_Estimate"])
    assert {"Set_Input_Pos", "Heartbeat", "Get_Encoder_Estimates"} <= seen
    assert got.keys() == want.keys()
    for n, turns in want.items():
        assert got[n] == pytest.approx(turns, abs=1e-5)


def test_arming_sends_the_documented_mode_and_state(dbc):
    channel = f"arm-{time.monotonic_ns()}"
    tap = can.Bus(interface="virtual", channel=channel)
    rec = Recorder()
    notifier = can.Notifier(tap, [rec])
    sim = SimulatedODrives([7], channel)
    bus = ODriveBus("virtual", channel, [7])
    try:
        bus.wait_heartbeats(2.0)
        bus.arm(7, vel=3.0, accel=6.0)
        time.sleep(0.05)
    finally:
        bus.close()
        sim.close()
        notifier.stop()
        tap.shutdown()
    decoded = [decode(dbc, m) for m in rec.frames if not m.is_remote_frame and m.arbitration_id >> 5 == 7]
    by_name = {name: sig for _, name, sig in decoded}
    assert by_name["Set_Controller_Mode"] == {"Control_Mode": 3, "Input_Mode": 5}  # position, trapezoidal
    assert by_name["Set_Axis_State"] == {"Axis_Requested_State": 8}  # closed loop
    assert by_name["Set_Traj_Vel_Limit"]["Traj_Vel_Limit"] == pytest.approx(3.0)
    assert by_name["Set_Traj_Accel_Limits"] == {
        "Traj_Accel_Limit": pytest.approx(6.0),
        "Traj_Decel_Limit": pytest.approx(6.0),
    }


def test_every_frame_is_logged_in_a_format_python_can_reads(tmp_path):
    log = tmp_path / "arms.log"
    arms = sim_arms_create({"channel": f"log-{time.monotonic_ns()}", "sim_time_scale": 50.0, "can_log": str(log)}, None)
    bring_up(arms)
    arms.set(ArmsSet(rotation_rad=0.3, extensions_m=[0.3] * 4))
    arms.close()
    frames = list(can.LogReader(str(log)))
    ids = {f.arbitration_id & 0x1F for f in frames}
    assert {cs.HEARTBEAT, cs.SET_INPUT_POS, cs.GET_ENCODER_ESTIMATES, cs.SET_AXIS_STATE} <= ids
    sent = [f for f in frames if f.arbitration_id & 0x1F == cs.SET_INPUT_POS]
    assert len(sent) == 5


def test_a_silent_axis_is_a_fault_not_a_hang():
    channel = f"silent-{time.monotonic_ns()}"
    sim = SimulatedODrives([3], channel)
    bus = ODriveBus("virtual", channel, [3], reply_timeout_s=0.05, heartbeat_timeout_s=0.3)
    try:
        bus.wait_heartbeats(2.0)
        sim.inject(3, "reply")
        with pytest.raises(AxisFault, match="frame timeout"):
            bus.estimates(3)
        sim.inject(3, "heartbeat")
        time.sleep(0.4)
        with pytest.raises(AxisFault, match="no heartbeat"):
            bus.heartbeat(3)
        sim.heal(3)
        time.sleep(0.25)
        assert bus.heartbeat(3).axis_error == 0 and bus.estimates(3) == (0.0, 0.0)
    finally:
        bus.close()
        sim.close()


def test_an_axis_error_is_reported_with_its_odrive_code_and_recoverable():
    channel = f"err-{time.monotonic_ns()}"
    sim = SimulatedODrives([2], channel, time_scale=20.0)
    bus = ODriveBus("virtual", channel, [2])
    try:
        bus.wait_heartbeats(2.0)
        bus.arm(2, 5.0, 10.0)
        time.sleep(0.15)
        sim.inject(2, "error", cs.AXIS_ERROR_MOTOR_FAILED)
        time.sleep(0.25)
        with pytest.raises(AxisFault, match=r"MOTOR_FAILED \(0x40\)") as e:
            bus.move_to({2: 1.0}, timeout_s=2.0)
        assert e.value.code == cs.AXIS_ERROR_MOTOR_FAILED
        bus.recover(2, 5.0, 10.0)
        assert bus.move_to({2: 1.0}, timeout_s=5.0)[2] == pytest.approx(1.0, abs=1e-3)
    finally:
        bus.close()
        sim.close()


def test_heartbeat_layout_round_trips():
    hb = cs.Heartbeat(0x4000, 8, trajectory_done=True, controller_error=True)
    assert cs.Heartbeat.decode(hb.encode()) == hb
    assert cs.frame_id(3, cs.SET_INPUT_POS) == 0x6C
    with pytest.raises(ValueError, match="node_id"):
        cs.frame_id(64, 1)
