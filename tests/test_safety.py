"""Safety in the drivers themselves: emergency stop on moving CAN axes, the axis watchdog, speed limits,
bus errors, faulty recordings, and the restart policy of `roomhear up`."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.arms.backends.odrive_can import ArmsCanOptions
from drivers.arms.backends.odrive_can_sim import ArmsCanSimOptions, SimulatedArmsODrive
from drivers.audio.backends.sim import SimAudio, SimAudioOptions
from drivers.audio.quality import RecordingFault, check_loopback, check_recording, device_xrun
from drivers.base.backends.odrive_can import BaseCanOptions
from drivers.can import cansimple as cs
from drivers.can.odrive import AxisFault, ODriveBus
from drivers.service import Safety, handlers
from roomhear_svc import transport
from roomhear_svc.contracts.latch import Latch
from roomhear_svc.contracts.lifecycle import bring_up
from roomhear_svc.contracts.messages import ArmsSet, MeasureRequest, Rearm
from roomhear_svc.up import BACKOFF_S, MAX_RESTARTS, Supervisor
from sim.odrive import SimulatedODrives
from sim.world import create as create_world
from tests.test_contracts import FakeDevice, sounddevice_backend

ROOM = {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]}


@pytest.mark.timing
def test_an_emergency_stop_halts_moving_can_axes_within_100ms_and_latches_until_rearmed():
    """Real time (time scale 1): the extensions take 2.5 s for 0.4 m; the stop comes 0.4 s in."""
    opts = ArmsCanSimOptions(channel=f"estop-{time.monotonic_ns()}", sim_time_scale=1.0)
    arms = SimulatedArmsODrive(opts)
    bring_up(arms)
    lock = threading.Lock()
    safety = Safety("arms", "t", arms)
    verbs = handlers("arms", arms, lock, safety)
    try:
        out: list[tuple[bool, object]] = []
        cmd = ArmsSet(rotation_rad=0.0, extensions_m=[0.5] * 4).model_dump_json().encode()
        mover = threading.Thread(target=lambda: out.append(transport.handle(verbs["set"], cmd)))
        mover.start()
        time.sleep(0.4)
        assert any(abs(arms.sim.axes[n].sample(arms.sim.now())[1]) > 1.0 for n in opts.extension_nodes)
        t0 = time.monotonic()
        safety.on_estop()
        while any(abs(ax.sample(arms.sim.now())[1]) > 0 for ax in arms.sim.axes.values()):
            assert time.monotonic() - t0 < 1.0
            time.sleep(0.001)
        halted_in = time.monotonic() - t0
        print(f"CAN axes at rest {halted_in * 1000:.1f} ms after the estop")  # docs/reliability.md
        mover.join(5)
        assert halted_in < 0.1, f"axes still moving {halted_in * 1000:.0f} ms after the stop"
        ok, err = out[0]
        assert not ok and b'"estopped"' in err  # the cut command says so
        short = [arms.sim.position(n) * opts.lead_m_per_turn + 0.1 for n in opts.extension_nodes]
        assert all(0.1 < e < 0.45 for e in short)
        again = ArmsSet(rotation_rad=0.0, extensions_m=[0.2] * 4).model_dump_json().encode()
        ok, err = transport.handle(verbs["set"], again)
        assert not ok and b'"estopped"' in err
        assert [arms.sim.position(n) * opts.lead_m_per_turn + 0.1 for n in opts.extension_nodes] == short
        assert transport.handle(safety.rearm(lock), Rearm(latch=safety.latch_state.seq).model_dump_json().encode())[0]
        ok, st = transport.handle(verbs["set"], again)
        assert ok and json.loads(st)["extensions_m"] == pytest.approx([0.2] * 4, abs=1e-4)
    finally:
        safety.close()
        arms.close()


def test_the_axis_watchdog_stops_a_move_when_its_host_falls_silent():
    channel = f"wd-{time.monotonic_ns()}"
    sim = SimulatedODrives([7], channel, watchdog_timeout_s=0.3)
    bus = ODriveBus("virtual", channel, [7], watchdog_feed_s=0.05)
    try:
        bus.wait_heartbeats(2.0)
        bus.arm_and_wait(7, 2.0, 4.0)
        bus.send(7, cs.SET_INPUT_POS, cs.set_input_pos(10.0))  # 5 s of motion; nobody polls it
        time.sleep(0.8)
        assert sim.axes[7].state == 8 and sim.axes[7].error == 0  # fed: still armed and moving
        bus._closing.set()  # the host hangs: no more frames
        bus._feeder.join(1.0)
        time.sleep(0.5)
        ax = sim.axes[7]
        assert ax.error & cs.AXIS_ERROR_WATCHDOG_TIMER_EXPIRED and ax.state == cs.AXIS_STATE_IDLE
        p, v, _ = ax.sample(sim.now())
        assert v == 0.0 and 0.5 < p < 5.0
    finally:
        bus.close()
        sim.close()


def test_a_bus_error_is_an_axis_fault():
    channel = f"buserr-{time.monotonic_ns()}"
    sim = SimulatedODrives([4], channel)
    bus = ODriveBus("virtual", channel, [4])
    try:
        bus.wait_heartbeats(2.0)
        bus.bus.shutdown()
        with pytest.raises(AxisFault, match="CAN bus error"):
            bus.move_to({4: 1.0}, 1.0)
    finally:
        bus.notifier.stop()
        sim.close()


@pytest.mark.parametrize(
    ("options", "field"),
    [
        (ArmsCanOptions, {"traj_vel_turns_s": 100.0}),
        (ArmsCanOptions, {"turret_traj_vel_turns_s": 40.0}),
        (ArmsCanOptions, {"max_extension_speed_m_s": 2.0}),
        (BaseCanOptions, {"traj_vel_turns_s": 4.0}),
        (BaseCanOptions, {"max_speed_m_s": 3.0}),
    ],
)
def test_speed_limits_are_enforced_by_the_driver_options(options, field):
    name = next(iter(field))
    with pytest.raises(ValidationError, match=name):
        options(**field)


# --- recordings ---------------------------------------------------------------------------
def sim_audio(faults: dict[int, str]) -> tuple[SimAudio, object]:
    world = create_world({"room": ROOM, "start": [2.0, 2.0], "seed": 1, "engine": "fast"})
    world.set_arms(0.0, np.full(4, 0.3))
    audio = SimAudio(world, SimAudioOptions(fidelity="sweep", faults=faults))
    bring_up(audio)
    return audio, world


@pytest.mark.parametrize("kind", ["clipped", "silent", "xrun"])
def test_a_faulty_recording_is_detected_and_measured_again(kind):
    audio, _ = sim_audio({1: kind})
    verbs = handlers("audio", audio, threading.Lock(), max_attempts=3)
    ok, ans = transport.handle(verbs["measure"], MeasureRequest(rir_length_s=0.03).model_dump_json().encode())
    assert ok and audio.attempts == 2  # the faulty one, then a good one
    with pytest.raises(RecordingFault, match=kind):  # and the fault is real: the check finds it alone
        sim_audio({1: kind})[0].measure(MeasureRequest(rir_length_s=0.03))


def test_a_recording_that_stays_faulty_is_reported_after_the_bounded_attempts():
    audio, _ = sim_audio({1: "clipped", 2: "xrun", 3: "silent"})
    verbs = handlers("audio", audio, threading.Lock(), max_attempts=3)
    ok, err = transport.handle(verbs["measure"], b"{}")
    assert not ok and b'"recording_fault"' in err and b"silent" in err and audio.attempts == 3


def test_the_sounddevice_backend_checks_its_recordings():
    audio, _, mics = sounddevice_backend()
    req = MeasureRequest(rir_length_s=0.05, mics_m=mics.tolist())
    dev: FakeDevice = audio.sd
    dev.gain = 1.0  # the preamps turned up: the room is far louder than full scale
    with pytest.raises(RecordingFault, match="clipped"):
        audio.measure(req)
    dev.gain, dev.xrun = 0.05, True
    with pytest.raises(RecordingFault, match="xrun"):
        audio.measure(req)
    dev.xrun = False
    assert audio.measure(req).rirs.shape == (4, 2400)


def test_the_sounddevice_backend_averages_sweeps_of_one_stream_that_share_one_latency():
    audio, _, mics = sounddevice_backend()
    dev: FakeDevice = audio.sd
    req = MeasureRequest(rir_length_s=0.05, mics_m=mics.tolist())
    one = audio.measure(req)
    three = audio.measure(req.model_copy(update={"averages": 3}))
    assert dev.played == 1 + 1 and three.averages == 3  # three sweeps, one stream: one latency for them all
    assert np.allclose(three.rirs, one.rirs, rtol=0, atol=1e-6 * np.max(np.abs(one.rirs)))  # a noiseless device
    assert three.t0_s == pytest.approx(one.t0_s, abs=1e-9)
    o = audio.o
    lead, sweep = int(o.lead_in_s * 48_000), audio.sweep.signal.size
    period = sweep + 2400 + int(o.max_latency_s * 48_000)
    # A sample slipped in the silence between two sweeps: the second came back a sample later.
    dev.glitch = ("insert", lead + period - 1000, 1)
    with pytest.raises(RecordingFault, match="latency moved by \\+1.00 samples between sweeps"):
        audio.measure(req.model_copy(update={"averages": 2}))


@pytest.mark.parametrize("how", ["zero", "insert"])
def test_a_buffer_lost_inside_a_sweep_is_found_on_the_loopback_though_the_device_said_nothing(how):
    audio, _, mics = sounddevice_backend()
    dev: FakeDevice = audio.sd
    dev.glitch = (how, int(audio.o.lead_in_s * 48_000) + dev.latency + 12_000, 256)
    # a gap of zeros is found first as exact silence inside the recording; the loopback's fit finds it too
    with pytest.raises(RecordingFault, match="xrun: channel 0: (256 samples of exact silence|the loopback is not)"):
        audio.measure(MeasureRequest(rir_length_s=0.05, mics_m=mics.tolist()))
    dev.glitch = None
    assert audio.measure(MeasureRequest(rir_length_s=0.05, mics_m=mics.tolist())).rirs.shape == (4, 2400)
    x = audio.sweep.signal  # and the loopback's own test, on the loopback alone
    lost = np.r_[np.zeros(100), x]
    lost[12_000:12_256] = lost[12_256:12_512]  # a buffer repeated: no zeros for the silence check
    with pytest.raises(RecordingFault, match="the loopback is not the sweep played"):
        check_loopback(lost, x, 1000)


def test_only_lost_samples_count_as_an_xrun_in_portaudios_flags():
    from types import SimpleNamespace

    flags = {"input_overflow": False, "output_underflow": False, "input_underflow": False}
    assert not device_xrun(SimpleNamespace(**flags))
    assert not device_xrun(SimpleNamespace(**{**flags, "input_underflow": True}))  # capture padded at its start
    assert device_xrun(SimpleNamespace(**{**flags, "input_overflow": True}))
    assert device_xrun(SimpleNamespace(**{**flags, "output_underflow": True}))


def test_a_refused_averages_count_renders_nothing():
    audio, world = sim_audio({})
    verbs = handlers("audio", audio, threading.Lock(), max_attempts=3)
    ok, err = transport.handle(verbs["measure"], b'{"rir_length_s": 0.03, "averages": 100}')
    assert not ok and b'"averages"' in err and b"64" in err
    assert world.renders == 0 and audio.attempts == 0


def test_the_recording_checks_on_plain_signals():
    rng = np.random.default_rng(0)
    good = 0.1 * rng.standard_normal((4, 1000))
    check_recording(good, 1.0)
    with pytest.raises(RecordingFault, match="channel 2"):
        bad = good.copy()
        bad[2, :10] = 1.0
        check_recording(bad, 1.0)
    with pytest.raises(RecordingFault, match="silent"):
        quiet = good.copy()
        quiet[1] *= 1e-5
        check_recording(quiet, 1.0)
    late = good.copy()
    late[:, :300] = 0.0  # the sound arrives after the latency, and
    late[:, -200:] = 0.0  # the segment may end in silence: neither is a gap
    check_recording(late, 1.0)
    with pytest.raises(RecordingFault, match=r"xrun: channel 3: .*exact silence"):
        gap = late.copy()
        gap[3, 600:640] = 0.0  # a buffer the server filled with zeros
        check_recording(gap, 1.0)


# --- supervision --------------------------------------------------------------------------
def test_the_restart_policy_backs_off_resets_when_healthy_and_gives_up():
    sup = Supervisor()
    t = sup.started
    delays = [sup.died(t + i) for i in range(1, 7)]
    assert delays == [*BACKOFF_S, BACKOFF_S[-1]]
    sup.started = t + 10
    assert sup.died(t + 10 + 61) == BACKOFF_S[0]  # a minute of health resets the back-off
    sup = Supervisor()
    got = [sup.died(sup.started + i * 0.1) for i in range(MAX_RESTARTS + 1)]
    assert None not in got[:MAX_RESTARTS] and got[MAX_RESTARTS] is None


class _Backend:
    """Records what the latch asks of it."""

    lifecycle = "active"

    def __init__(self) -> None:
        self.calls: list[str] = []

    def halt(self) -> None:
        self.calls.append("halt")

    def recover(self) -> None:
        self.calls.append("recover")


def test_a_rearm_issued_before_a_later_estop_never_releases_it():
    """E-stop 1, a re-arm of it waiting behind a long measurement, e-stop 2: the re-arm is refused,
    the latch holds, the backend is halted after its recover; only a re-arm naming stop 2 releases."""
    backend = _Backend()
    lock = threading.Lock()
    safety = Safety("audio", "t", backend)
    rearm = safety.rearm(lock)
    try:
        safety.on_estop()
        n = json.loads(safety.state(b""))["latch"]
        assert n == 1 and safety.tripped.is_set()
        lock.acquire()  # a long measurement holds the driver
        out: list[tuple[bool, object]] = []
        waiting = threading.Thread(
            target=lambda: out.append(transport.handle(rearm, Rearm(latch=n).model_dump_json().encode()))
        )
        waiting.start()
        time.sleep(0.2)  # the re-arm is waiting for the lock
        safety.on_estop()  # the second stop
        lock.release()
        waiting.join(5)
        ok, err = out[0]
        assert not ok
        e = json.loads(err)["error"]
        assert e["code"] == "stale_rearm" and e["field"] == "latch" and "latest is 2" in e["message"]
        assert safety.tripped.is_set()
        with pytest.raises(transport.RemoteError, match="estopped"):
            safety.check()
        assert "recover" not in backend.calls  # refused once the lock was had, before anything re-armed
        ok, _ = transport.handle(rearm, Rearm(latch=2).model_dump_json().encode())
        assert ok and not safety.tripped.is_set()
        ok, err = transport.handle(rearm, b"{}")  # a re-arm must say which stop it releases
        assert not ok and json.loads(err)["error"]["field"] == "latch"
    finally:
        safety.close()


def test_a_stop_during_the_backends_recover_is_kept_and_the_backend_halted_again():
    lock = threading.Lock()

    class Slow(_Backend):
        def recover(self) -> None:
            super().recover()
            safety.on_estop()  # arrives while the backend re-arms

    backend = Slow()
    safety = Safety("arms", "t", backend)
    try:
        safety.on_estop()
        ok, err = transport.handle(safety.rearm(lock), Rearm(latch=1).model_dump_json().encode())
        assert not ok and json.loads(err)["error"]["code"] == "stale_rearm"
        assert safety.tripped.is_set() and backend.calls[-2:] == ["recover", "halt"]
    finally:
        safety.close()


def test_the_robots_latch_is_released_only_for_the_latest_stop():
    latch = Latch("roomhear/t/planner/safety")
    latch.trip()
    assert latch.stale(1) is None
    latch.trip()
    refused = latch.release(1)
    assert refused is not None and refused.code == "stale_rearm" and "roomhear/t/planner/safety" in refused.message
    assert latch.tripped.is_set()
    assert latch.release(2) is None and not latch.tripped.is_set()
    assert Latch("k", latched=True).seq == 1  # a latch kept from before a restart is stop one
