"""One behavioural suite per driver Protocol, run against every backend and through Zenoh.

Backends: the sim backends in-process; odrive_can_sim (the odrive_can backend
on simulated ODrive axes, python-can virtual bus); sounddevice with a stand-in
device; and the Zenoh proxies in front of the sim backends served by driver
services. Every backend's lifecycle is checked here too.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.audio.backends.sounddevice import SoundDeviceAudio, SoundDeviceOptions
from drivers.service import handlers
from drivers.world.client import WorldClient
from drivers.world.service import serve_world
from roomhear_svc import registry, transport
from roomhear_svc.contracts.lifecycle import LifecycleState, NotActive, bring_up
from roomhear_svc.contracts.messages import ArmsSet, BaseMove, MeasureRequest
from roomhear_svc.contracts.protocols import Arms, Audio, Base
from roomhear_svc.estimation.toa import direct_index, pick
from roomhear_svc.measurement.sweep import SweepConfig
from roomhear_svc.proxies import ArmsProxy, AudioProxy, BaseProxy
from sim.acoustics import render_rirs
from sim.room import Room
from sim.world import create as create_world
from tests.services import free_port

ROOM = {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]}
WORLD = {"room": ROOM, "seed": 2, "start": [1.0, 2.5], "heading_deg": 180.0}
CAN_SIM = {"sim_time_scale": 50.0}


@contextmanager
def zenoh_rig(kind: str) -> Iterator[tuple[object, object]]:
    """A world service and one driver service (sim backend) on a router; yields (proxy, world)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with ExitStack() as st:
        st.enter_context(transport.session(transport.config("router", listen=[ep])))
        srv = st.enter_context(transport.session(transport.config("client", [ep])))
        cli = st.enter_context(transport.session(transport.config("client", [ep])))
        world = create_world(WORLD)
        wsvc = serve_world(srv, "t", world)
        st.callback(wsvc.close)
        backend = registry.create(kind, "sim", {} if kind != "audio" else {"fidelity": "rir"}, WorldClient(srv, "t"))
        bring_up(backend)
        dsvc = transport.Service(srv, "t", kind)
        for verb, h in handlers(kind, backend, threading.Lock()).items():
            dsvc.serve(verb, h)
        st.callback(dsvc.close)
        time.sleep(0.2)
        proxy = {"base": BaseProxy, "arms": ArmsProxy, "audio": AudioProxy}[kind](cli, "t", 10.0)
        yield proxy, world


@contextmanager
def backend(kind: str, name: str) -> Iterator[tuple[object, object]]:
    if name == "zenoh":
        with zenoh_rig(kind) as got:
            yield got
        return
    world = create_world(WORLD)
    opts = {**CAN_SIM, "channel": f"{kind}-{time.monotonic_ns()}"} if name == "odrive_can_sim" else {}
    b = registry.create(kind, name, {"fidelity": "rir"} if kind == "audio" else opts, world)
    bring_up(b)
    try:
        yield b, world
    finally:
        b.close()


# --- Base --------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["sim", "odrive_can_sim", "zenoh"])
def test_base_contract(name):
    with backend("base", name) as (base, world):
        assert isinstance(base, Base)
        p0 = base.pose()
        assert (p0.x_m, p0.y_m, p0.heading_rad) == (0.0, 0.0, 0.0)  # odometry starts at the start pose
        r = base.move(BaseMove(dx_m=0.3, dy_m=0.2, dtheta_rad=0.0))
        assert not r.contact and r.travelled_m == pytest.approx(np.hypot(0.3, 0.2), abs=1e-4)
        assert (r.odometry.x_m, r.odometry.y_m) == pytest.approx((0.3, 0.2), abs=1e-4)
        assert r.odometry.heading_rad == pytest.approx(0.0, abs=1e-4)
        pose = base.pose()
        assert (pose.x_m, pose.y_m) == pytest.approx((0.3, 0.2), abs=1e-4)
        # the world moved the robot accordingly (start at (1, 2.5) heading 180 degrees)
        assert world.pose[:2] == pytest.approx([0.7, 2.3], abs=1e-4)
        # a move into the wall behind the start stops at contact and says so
        moves = [base.move(BaseMove(dx_m=0.5, dy_m=0.0)) for _ in range(2)]  # 0.7 m of room left
        assert not moves[0].contact and moves[1].contact and moves[1].travelled_m < 0.1
        assert world.room.contains(world.pose[None, :2], margin=world.clearance_radius() - 1e-3)[0]
        base.stop()


def test_base_refuses_a_step_that_is_too_long():
    with pytest.raises(ValidationError, match="step length"):
        BaseMove(dx_m=0.4, dy_m=0.4)


# --- Arms --------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["sim", "odrive_can_sim", "zenoh"])
def test_arms_contract(name):
    with backend("arms", name) as (arms, world):
        assert isinstance(arms, Arms)
        st = arms.set(ArmsSet(rotation_rad=0.7, extensions_m=[0.2, 0.3, 0.4, 0.25]))
        assert st.ok
        assert st.rotation_rad == pytest.approx(0.7, abs=1e-4)
        assert st.extensions_m == pytest.approx([0.2, 0.3, 0.4, 0.25], abs=1e-4)
        assert world.rotation_rad == pytest.approx(0.7, abs=1e-4)
        again = arms.state()
        assert again.extensions_m == pytest.approx(st.extensions_m, abs=1e-6)
        # the robot starts 1 m from a wall: fully extended arms would touch it
        world.move(0.5, 0.0, 0.0)  # now 0.5 m from it
        bad = arms.set(ArmsSet(rotation_rad=0.0, extensions_m=[0.5] * 4))
        assert not bad.ok and "wall" in bad.detail
        assert np.max(world.extensions_m) < 0.5  # nothing reached the wall
        ok = arms.set(ArmsSet(rotation_rad=0.0, extensions_m=[0.3] * 4))  # and it recovers
        assert ok.ok and world.extensions_m == pytest.approx([0.3] * 4, abs=1e-4)
        arms.stop()


@pytest.mark.parametrize("ext", [[0.05, 0.3, 0.3, 0.3], [0.3, 0.3, 0.3, 0.6], [0.3, 0.3, float("nan"), 0.3]])
def test_arms_refuse_extensions_out_of_range(ext):
    with pytest.raises(ValidationError, match=r"extensions_m"):
        ArmsSet(rotation_rad=0.0, extensions_m=ext)


# --- Audio -------------------------------------------------------------------------------
class FakeDevice:
    """A stand-in for the sounddevice module: a room of known RIRs behind a device with latency."""

    def __init__(self, rirs: np.ndarray, latency: int, fs: float, gain: float = 0.05, xrun: bool = False):
        self.rirs, self.latency, self.fs = rirs, latency, fs
        self.gain = gain  # the microphone preamps: the room's RIRs are far louder than full scale at unit gain
        self.xrun = xrun
        self.played = 0
        self.glitch: tuple[str, int, int] | None = None  # ("zero" | "insert", at sample, samples): a buffer lost

    DEVICES = (
        {"name": "stand-in", "max_input_channels": 5, "max_output_channels": 2},
        {"name": "HDMI out", "max_input_channels": 0, "max_output_channels": 8},
    )

    def query_devices(self, device=None, kind=None):  # sounddevice's: every device, or the default's
        return self.DEVICES[0] if kind is not None else list(self.DEVICES)

    def stop(self):
        self.stopped = True  # sounddevice.stop(): whatever plays, silenced

    def get_status(self):
        return self.xrun  # PortAudio's CallbackFlags are truthy when an xrun happened

    def playrec(self, out, samplerate, input_mapping, device, dtype, blocking):
        assert samplerate == self.fs and len(input_mapping) == 5 and blocking
        self.played += 1
        x = out[:, 0].astype(float)
        n = out.shape[0]
        rec = np.zeros((n, 5))
        rec[self.latency :, 0] = out[: n - self.latency, 1]  # the electrical loopback
        for m in range(4):
            y = np.convolve(x, self.rirs[m])[: n - self.latency]
            rec[self.latency :, 1 + m] = self.gain * y
        if self.glitch is not None:
            how, at, k = self.glitch
            if how == "zero":  # the samples lost, the rest on time
                rec[at : at + k] = 0.0
            else:  # a buffer came late: silence, then everything after it k samples later
                rec = np.concatenate([rec[:at], np.zeros((k, 5)), rec[at:]])[:n]
        return np.clip(rec, -1.0, 1.0).astype(np.float32)  # a converter cannot go past full scale


def sounddevice_backend():
    room = Room.rectangle(6, 5)
    src = np.array([2.0, 2.0])
    mics = np.array([[0.3, 0], [0, 0.3], [-0.3, 0], [0, -0.3]])
    rirs = render_rirs(room, src, src + mics, 48_000, 0.05, "fast")
    dev = FakeDevice(rirs, latency=317, fs=48_000)
    opts = SoundDeviceOptions(sweep=SweepConfig(fs_hz=48_000, duration_s=0.5))
    audio = SoundDeviceAudio(opts, sd=dev)
    bring_up(audio)
    return audio, rirs, mics


@pytest.mark.parametrize("name", ["sim", "zenoh", "sounddevice"])
def test_audio_contract(name):
    if name == "sounddevice":
        audio, rirs, mics = sounddevice_backend()
        req = MeasureRequest(rir_length_s=0.05, mics_m=mics.tolist())
        calls = []
        m = audio.measure(req, started=lambda: calls.append(audio.sd.played))
        assert calls == [0] and audio.sd.played == 1  # told before the sweep played, once
        assert m.rirs.shape == (4, 2400) and m.fs_hz == 48_000
        assert abs(m.t0_s) <= 0.5 / 48_000  # whole samples of latency removed, the rest in t0
        for k in range(4):
            assert np.corrcoef(m.rirs[k, :2000], rirs[k, :2000])[0, 1] > 0.98
            arr = pick(m.rirs[k], 48_000)
            true = np.linalg.norm(mics[k]) / 343.0
            d = direct_index(arr, true - m.t0_s, 1e-4)
            assert d is not None and abs(arr.toa_s[d] + m.t0_s - true) * 48_000 < 0.05
        with pytest.raises(ValueError, match="mics_m"):
            audio.measure(MeasureRequest(rir_length_s=0.05))
        return
    with backend("audio", name) as (audio, world):
        assert isinstance(audio, Audio)
        world.set_arms(0.2, np.array([0.3, 0.3, 0.3, 0.3]))
        calls = []
        m = audio.measure(MeasureRequest(rir_length_s=0.05), started=lambda: calls.append(world.renders))
        assert len(calls) == 1 and world.renders == 1  # told once, before the answer
        if name == "sim":
            assert calls == [0]  # ... and before the room was heard (over Zenoh the driver may be quicker)
        assert m.rirs.shape == (4, 4800) and m.fs_hz == 96_000
        assert m.mics_m.shape == (4, 2)
        assert np.linalg.norm(m.mics_m, axis=1) == pytest.approx([0.3] * 4)
        d = np.linalg.norm(m.mics_m[0]) / 343.0 * 96_000
        assert int(np.argmax(m.rirs[0])) in (int(np.floor(d)), int(np.ceil(d)))  # sample 0 is the emission
        m3 = audio.measure(MeasureRequest(rir_length_s=0.05, averages=3))  # three sweeps in place, one request
        assert m3.averages == 3 and world.renders == 1 + 3  # the world heard each sweep
        assert np.array_equal(m3.rirs, m.rirs)  # a noiseless room: the mean of equal sweeps


def test_a_proxy_reports_a_structured_error_and_nothing_moves():
    with backend("arms", "zenoh") as (arms, world):
        before = (world.rotation_rad, world.extensions_m.copy())
        raw = transport.call
        with pytest.raises(transport.RemoteError) as e:
            raw(arms.s, "roomhear/t/arms/set", b'{"rotation_rad": 0.1, "extensions_m": [0.3, 0.3, 0.9, 0.3]}')
        assert e.value.code == "invalid_request" and e.value.field == "extensions_m"
        with pytest.raises(transport.RemoteError) as e2:
            raw(arms.s, "roomhear/t/arms/set", b"not json")
        assert e2.value.code == "invalid_request"
        assert (world.rotation_rad, world.extensions_m.tolist()) == (before[0], before[1].tolist())


@contextmanager
def echo_peers() -> Iterator[tuple[transport.Service, object]]:
    """A service ``roomhear/t/echo/*`` and a caller, peers introduced by a router, as the sim rig's services are."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with ExitStack() as st:
        st.enter_context(transport.session(transport.config("router", listen=[ep])))
        srv = st.enter_context(transport.session(transport.config("peer", [ep], ["tcp/127.0.0.1:0"])))
        cli = st.enter_context(transport.session(transport.config("peer", [ep], ["tcp/127.0.0.1:0"])))
        svc = transport.Service(srv, "t", "echo")
        st.callback(svc.close)
        yield svc, cli


def test_array_replies_carry_the_bytes_as_the_payload_in_shared_memory_and_their_json_beside():
    """What docs/protocol.md promises a client in any language: a reply with an attachment is JSON
    there and raw bytes in the payload (shared memory between peers on one host); a full pool or a
    small array falls back to plain bytes that read the same."""
    data = np.arange(4 * 9600, dtype="<f8").tobytes()
    with echo_peers() as (svc, cli):
        svc.serve("big", lambda _: transport.Answer(b'{"n": 1}', data))
        svc.serve("small", lambda _: transport.Answer(b'{"n": 2}', data[:800]))
        svc.serve("json", lambda _: b'{"n": 3}')
        time.sleep(0.3)
        replies = list(cli.get("roomhear/t/echo/big", timeout=5.0))
        assert len(replies) == 1 and replies[0].ok is not None
        assert replies[0].ok.payload.as_shm() is not None  # handed over, not copied through the link
        assert replies[0].ok.attachment.to_bytes() == b'{"n": 1}'
        assert transport.call_full(cli, "roomhear/t/echo/big") == transport.Answer(b'{"n": 1}', data)
        assert transport.call_full(cli, "roomhear/t/echo/small") == transport.Answer(b'{"n": 2}', data[:800])
        assert transport.call_full(cli, "roomhear/t/echo/json") == transport.Answer(b'{"n": 3}')
        held = [list(cli.get("roomhear/t/echo/big", timeout=5.0))[0].ok.payload for _ in range(20)]
        assert any(p.as_shm() is None for p in held)  # 20 x 307 kB held: the 4 MB pool is full, plain bytes
        assert all(p.to_bytes() == data for p in held)


def test_a_call_nobody_serves_fails_at_once_and_says_so():
    ep = f"tcp/127.0.0.1:{free_port()}"
    with ExitStack() as st:
        st.enter_context(transport.session(transport.config("router", listen=[ep])))
        cli = st.enter_context(transport.session(transport.config("client", [ep])))
        t0 = time.monotonic()
        with pytest.raises(transport.NoReply, match="no service answers it"):
            transport.call(cli, "roomhear/t/nobody/here", b"", 10.0)
        assert time.monotonic() - t0 < 5.0  # not the whole timeout


def test_a_trace_logs_each_query_in_causal_order_across_sessions(tmp_path, monkeypatch):
    """``ROOMHEAR_TRACE``: the caller's ``ask`` before the service's ``in``, its handler's ``start`` and
    ``end`` on the verb's own thread, then the caller's ``answered``; unset, nothing is written."""
    with echo_peers() as (svc, cli):
        svc.serve("worker", lambda _: b"{}")
        time.sleep(0.3)
        transport.call(cli, "roomhear/t/echo/worker")  # not traced: the variable is unset
        monkeypatch.setenv(transport.TRACE_ENV, str(tmp_path))
        for _ in range(2):
            transport.call(cli, "roomhear/t/echo/worker")
    (log,) = tmp_path.glob("*.trace")  # both sessions are this process's
    lines = [ln.split(" ", 3) for ln in log.read_text().splitlines()]
    times = [int(t) for t, *_ in lines]
    assert times == sorted(times)
    events = [e for _, e, _, _ in lines]
    assert events == ["ask", "in", "start", "end", "answered"] * 2
    worker = {e: name for _, e, k, name in lines}
    assert worker["in"] != worker["start"] == "echo/worker"  # queued for the verb's own thread


# --- Lifecycle: every backend --------------------------------------------------------------
def _command(kind: str, b):
    if kind == "base":
        return b.move(BaseMove(dx_m=0.1, dy_m=0.0))
    if kind == "arms":
        return b.set(ArmsSet(rotation_rad=0.2, extensions_m=[0.2] * 4))
    return b.measure(MeasureRequest(rir_length_s=0.05, mics_m=[[0.3, 0], [0, 0.3], [-0.3, 0], [0, -0.3]]))


@contextmanager
def lifecycle_subject(kind: str, name: str) -> Iterator[tuple[object, object]]:
    """(backend, probe): ``probe()`` is what the backend has done to the world or the hardware so far."""
    if name == "sounddevice":
        b, _, _ = sounddevice_backend()
        b.close()
        b = SoundDeviceAudio(b.o, sd=b.sd)
        yield b, lambda: b.sd.played
        return
    if name == "odrive_can":  # the hardware backend, on simulated axes it knows nothing of
        from sim.odrive import SimulatedODrives

        channel = f"lc-{kind}-{time.monotonic_ns()}"
        nodes = [5, 6] if kind == "base" else [0, 1, 2, 3, 4]
        axes = SimulatedODrives(nodes, channel, time_scale=50.0)
        try:
            b = registry.create(kind, name, {"channel": channel})
            # where the axes are, not their states: an estop's or a deactivation's idle request lands on
            # the simulated drives a moment after the call returns (test_safety.py and the next test check them)
            yield b, lambda: [round(ax.sample(axes.now())[0], 6) for ax in axes.axes.values()]
            b.close()
        finally:
            axes.close()
        return
    world = create_world(WORLD)
    opts = {"fidelity": "rir"} if kind == "audio" else ({**CAN_SIM, "channel": f"lc-{time.monotonic_ns()}"}
                                                         if name == "odrive_can_sim" else {})  # fmt: skip
    b = registry.create(kind, name, opts, world)
    yield b, lambda: (world.pose.tolist(), world.rotation_rad, list(world.extensions_m), world.renders)
    b.close()


@pytest.mark.parametrize(
    ("kind", "name"),
    [("base", "sim"), ("base", "odrive_can"), ("base", "odrive_can_sim"), ("arms", "sim"), ("arms", "odrive_can"),
     ("arms", "odrive_can_sim"), ("audio", "sim"), ("audio", "sounddevice")],
)  # fmt: skip
def test_every_backend_follows_the_lifecycle_and_refuses_commands_until_active(kind, name):
    with lifecycle_subject(kind, name) as (b, probe):
        S = LifecycleState
        assert b.lifecycle == S.UNCONFIGURED
        before = probe()
        with pytest.raises(NotActive, match="unconfigured"):
            _command(kind, b)
        b.configure()  # the bus or device open, nothing armed
        assert b.lifecycle == S.INACTIVE
        with pytest.raises(NotActive, match="inactive"):
            _command(kind, b)
        assert probe() == before  # built and configured: nothing moved, nothing played
        with pytest.raises(NotActive, match="configure"):
            b.configure()
        b.activate()
        assert b.lifecycle == S.ACTIVE
        _command(kind, b)
        moved = probe()
        assert moved != before
        b.halt()
        assert b.lifecycle == S.ESTOPPED
        with pytest.raises(NotActive, match="estopped"):
            _command(kind, b)
        assert probe() == moved
        b.recover()
        assert b.lifecycle == S.ACTIVE
        _command(kind, b)
        b.deactivate()
        assert b.lifecycle == S.INACTIVE
        settled = probe()
        with pytest.raises(NotActive, match="inactive"):
            _command(kind, b)
        assert probe() == settled
        b.close()
        assert b.lifecycle == S.UNCONFIGURED
        b.close()  # closing twice is harmless


def test_the_hardware_backends_leave_the_motors_idle_until_activated_and_after_deactivation():
    from sim.odrive import CLOSED_LOOP, IDLE, SimulatedODrives

    channel = f"lc-idle-{time.monotonic_ns()}"
    axes = SimulatedODrives([0, 1, 2, 3, 4], channel, time_scale=50.0)
    try:
        arms = registry.create("arms", "odrive_can", {"channel": channel})
        arms.configure()
        time.sleep(0.05)
        assert {ax.state for ax in axes.axes.values()} == {IDLE}  # configured: the bus is open, no motor energised
        arms.activate()
        assert {ax.state for ax in axes.axes.values()} == {CLOSED_LOOP}
        arms.deactivate()
        deadline = time.monotonic() + 2.0
        while {ax.state for ax in axes.axes.values()} != {IDLE}:
            assert time.monotonic() < deadline, "the axes were not set idle"
            time.sleep(0.005)
        arms.close()
    finally:
        axes.close()


def test_only_simulated_backends_are_given_the_world():
    with pytest.raises(ValueError, match="needs a world"):
        registry.create("arms", "odrive_can_sim", {})
    for name in registry.available("arms") + registry.available("base") + registry.available("audio"):
        for kind in ("arms", "base", "audio"):
            if name in registry.available(kind):
                assert registry.wants_world(registry.load(kind, name)) == name.endswith("sim"), (kind, name)


@pytest.mark.parametrize(
    ("options", "error"),
    [
        ({"device": "USB Audio"}, r"device: no audio device named 'USB Audio' \(there are: 'stand-in', 'HDMI out'\)"),
        ({"device": "HDMI out"}, r"mic_channels: channel 4 is past the device's 0 input channels"),
        ({"device": 5}, r"device: no audio device named 5"),
        (
            {"mic_channels": [1, 2, 3, 7]},
            r"mic_channels: channel 7 is past the device's 5 input channels \(allowed: 0-4\)",
        ),
        ({"output_channel": 2}, r"output_channel: channel 2 is past the device's 2 output channels"),
    ],
)
def test_a_sound_card_that_is_not_there_or_too_narrow_is_named_before_anything_plays(options, error):
    _, rirs, _ = sounddevice_backend()
    dev = FakeDevice(rirs, latency=317, fs=48_000)
    audio = SoundDeviceAudio(SoundDeviceOptions(sweep=SweepConfig(fs_hz=48_000, duration_s=0.5), **options), sd=dev)
    with pytest.raises(ValueError, match=error):
        audio.configure()
    assert audio.lifecycle == LifecycleState.UNCONFIGURED and dev.played == 0
