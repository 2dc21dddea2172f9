"""The room in the loop: what the robot plays, heard through the simulated room, in real time.

In a process of its own (``RoomLoopProcess``: nothing of the world's holds up its blocks), a
thread reads the loudspeaker sink's monitor (``parec``), convolves the
loudspeaker channel with the world's RIRs for the robot's current pose and arm
setting (uniformly partitioned overlap-save: a block's cost does not grow with
the RIR's length beyond one multiply-add per partition), adds the world's
noise, and writes five channels into the room sink (``pacat``): the loopback
channel as a plain wire, then the four microphones. Latency, buffering and
dropouts are the audio server's, measured by the robot's loopback as on a rig.

The world tells the loop when the robot moved (``retune``) before the move is
answered, so a sweep that follows a move is always heard from the new place.
The microphones' input gain is set once, from the first place heard (the
direct path at the arms' first extension at -12 dBFS for the sweep's
amplitude): a fixed preamp, as on a rig, so the converter's full scale means
something to the driver's clipping check.
"""

from __future__ import annotations

import array
import contextlib
import fcntl
import json
import logging
import os
import subprocess
import sys
import termios
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.audio_server import (
    ALSA_MAPS,
    ROOM_CHANNELS,
    ROOM_SINK,
    SPEAKER_CHANNELS,
    SPEAKER_SINK,
    AudioServer,
    AudioServerError,
    die_with_parent,
)
from sim.world import World

_log = logging.getLogger("roomhear.room_loop")
HEADROOM_DBFS = -12.0
SETTLE_S = 1.0
MAX_BACKLOG_BLOCKS = 4  # blocks the room may be behind the loudspeaker before it drops them


class PartitionedConvolver:
    """Streaming convolution of one input with ``C`` filters, in blocks of ``block`` samples."""

    def __init__(self, block: int) -> None:
        self.block = block
        self.prev = np.zeros(block)
        self.spectra: np.ndarray | None = None  # [C, P, block + 1]
        self.fdl = np.zeros((1, block + 1), dtype=complex)  # the last P input blocks' spectra, newest first
        self._lock = threading.Lock()

    def set_filters(self, h: np.ndarray) -> None:
        """Swap in new filters (rows); the input history is kept, so the output changes at once."""
        b = self.block
        c, n = h.shape
        p = max(1, -(-n // b))
        parts = np.zeros((c, p, b))
        parts.reshape(c, -1)[:, :n] = h
        spectra = np.fft.rfft(parts, n=2 * b, axis=-1)
        with self._lock:
            if self.fdl.shape[0] != p:
                fdl = np.zeros((p, b + 1), dtype=complex)
                keep = min(p, self.fdl.shape[0])
                fdl[:keep] = self.fdl[:keep]
                self.fdl = fdl
            self.spectra = spectra

    def process(self, x: np.ndarray) -> np.ndarray:
        """The next ``block`` output samples of every filter ([C, block]) for input block ``x``."""
        b = self.block
        spec = np.fft.rfft(np.concatenate([self.prev, x]))
        self.prev = np.array(x, dtype=float)
        with self._lock:
            self.fdl = np.roll(self.fdl, 1, axis=0)
            self.fdl[0] = spec
            assert self.spectra is not None
            y = np.einsum("cpf,pf->cf", self.spectra, self.fdl)
        return np.fft.irfft(y, n=2 * b, axis=-1)[:, b:]


@dataclass
class LoopOptions:
    block_frames: int = 512
    rir_length_s: float = 0.5
    snr_db: float | None = None  # the world's noise: direct-path peak over noise RMS, per microphone
    sweep_amplitude: float = 0.5  # the robot's sweep level, for the input gain and the SNR
    seed: int = 0


class RoomLoop:
    """``start`` the streams and the thread; ``retune(rirs, peak)`` whenever the robot's place changes."""

    def __init__(self, fs_hz: int, env: dict[str, str], options: LoopOptions) -> None:
        self.fs = int(fs_hz)
        self.env = env
        self.o = options
        self.conv = PartitionedConvolver(options.block_frames)
        self.gain: float | None = None
        self.sigma = np.zeros(4)
        self.rng = np.random.default_rng(np.random.SeedSequence([options.seed & 0xFFFFFFFF, *b"room-loop"]))
        self.blocks = 0  # blocks heard
        self.dropped_blocks = 0  # times the room fell behind and dropped what it was late by
        self._pause_s = 0.0
        self._stop = threading.Event()
        self._procs: list[subprocess.Popen[bytes]] = []
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def retune(self, rirs: np.ndarray, direct_peak: np.ndarray) -> None:
        amp = self.o.sweep_amplitude
        if self.gain is None:
            self.gain = 10 ** (HEADROOM_DBFS / 20) / (amp * float(np.max(direct_peak)))
        self.conv.set_filters(np.asarray(rirs, dtype=float) * self.gain)
        if self.o.snr_db is not None:
            self.sigma = self.gain * amp * np.asarray(direct_peak, dtype=float) / 10 ** (self.o.snr_db / 20)

    def pause(self, seconds: float) -> None:
        """Stop the room for ``seconds`` (a dropout made on purpose: the robot's recording has a gap)."""
        self._pause_s = seconds

    def start(self) -> None:
        if self.conv.spectra is None:
            raise RuntimeError("retune the room loop with the first place's RIRs before starting it")
        common = ["--raw", "--format=float32le", f"--rate={self.fs}"]
        rec = [
            "parec", "-d", f"{SPEAKER_SINK}.monitor", *common, f"--channels={SPEAKER_CHANNELS}",
            f"--channel-map={ALSA_MAPS[SPEAKER_CHANNELS]}", "--latency-msec=10",
        ]  # fmt: skip
        play = [
            "pacat", "--playback", "-d", ROOM_SINK, *common, f"--channels={ROOM_CHANNELS}",
            f"--channel-map={ALSA_MAPS[ROOM_CHANNELS]}", "--latency-msec=40",
        ]  # fmt: skip
        env = {**os.environ, **self.env}
        self._procs = [
            subprocess.Popen(
                rec, env=env, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, preexec_fn=die_with_parent
            ),
            subprocess.Popen(
                play, env=env, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, preexec_fn=die_with_parent
            ),
        ]
        self._thread = threading.Thread(target=self._run, name="room-loop", daemon=True)
        self._thread.start()
        # The streams settle (buffers fill, the sinks pick their latency) in their first second:
        # the room is ready for a sweep after that, as a card is some time after it is powered.
        deadline = time.monotonic() + SETTLE_S + 10.0
        while self.blocks * self.o.block_frames < SETTLE_S * self.fs and time.monotonic() < deadline:
            if self.error is not None or not self._thread.is_alive():
                raise AudioServerError(f"the room in the loop stopped as it started: {self.error!r}")
            time.sleep(0.05)

    def _read_block(self, fd: int, want: int) -> bytes | None:
        """The next block from the monitor, after dropping any backlog past ``MAX_BACKLOG_BLOCKS``.

        A software room that fell behind (its machine busy) would otherwise keep the delay
        for good, queued in the streams; a card's clock never falls behind. So the room drops
        what it is late by, as a dropout, and the robot's loopback sees it if a sweep was on.
        """
        waiting = array.array("i", [0])
        fcntl.ioctl(fd, termios.FIONREAD, waiting)
        late = waiting[0] - MAX_BACKLOG_BLOCKS * want
        if late > 0:
            late -= late % (SPEAKER_CHANNELS * 4)
            while late > 0:
                late -= len(os.read(fd, min(late, 1 << 16)))
            self.dropped_blocks += 1
            _log.warning("the room fell %d samples behind the loudspeaker: dropped them", waiting[0] // 8)
        chunks, got = [], 0
        while got < want:
            c = os.read(fd, want - got)
            if not c:
                return None  # the server went away
            chunks.append(c)
            got += len(c)
        return b"".join(chunks)

    def _run(self) -> None:
        rec, play = self._procs
        assert rec.stdout is not None and play.stdin is not None
        b = self.o.block_frames
        want = b * SPEAKER_CHANNELS * 4
        out = np.zeros((b, ROOM_CHANNELS), dtype=np.float32)
        fd = rec.stdout.fileno()
        try:
            while not self._stop.is_set():
                raw = self._read_block(fd, want)
                if raw is None:
                    return
                if self._pause_s > 0:
                    time.sleep(self._pause_s)
                    self._pause_s = 0.0
                x = np.frombuffer(raw, dtype=np.float32).reshape(b, SPEAKER_CHANNELS)
                mics = self.conv.process(x[:, 0].astype(float))
                if self.o.snr_db is not None:
                    mics = mics + self.rng.standard_normal(mics.shape) * self.sigma[:, None]
                out[:, 0] = x[:, 1]  # the loopback: a wire from output 1 to input 0
                out[:, 1:] = mics.T
                play.stdin.write(out.tobytes())
                play.stdin.flush()
                self.blocks += 1
        except (BrokenPipeError, ValueError, OSError) as exc:
            if not self._stop.is_set():
                self.error = exc

    def stop(self) -> None:
        self._stop.set()
        for p in self._procs:
            if p.poll() is None:
                p.terminate()
        for p in self._procs:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            for s in (p.stdin, p.stdout):
                if s is not None:
                    with contextlib.suppress(OSError):
                        s.close()
        if self._thread is not None:
            self._thread.join(5)


class RoomLoopProcess:
    """The room in the loop in a process of its own, so nothing of the world's (a render, a Zenoh
    handler) ever holds up its blocks; ``retune`` returns once the new RIRs are in place."""

    def __init__(self, fs_hz: int, env: dict[str, str], options: LoopOptions) -> None:
        self.o = options
        spec = json.dumps({"fs_hz": int(fs_hz), "env": env, "options": options.__dict__})
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sim.room_loop", "--child", spec],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            preexec_fn=die_with_parent,
        )

    def _ask(self, head: dict[str, object], body: bytes = b"") -> dict[str, object]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(head).encode() + b"\n" + body)
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise AudioServerError(f"the room in the loop exited ({self.proc.wait()})")
        answer: dict[str, object] = json.loads(line)
        if "error" in answer:
            raise AudioServerError(f"the room in the loop: {answer['error']}")
        return answer

    def retune(self, rirs: np.ndarray, direct_peak: np.ndarray) -> None:
        h = np.ascontiguousarray(rirs, dtype=np.float64)
        self._ask({"do": "retune", "shape": list(h.shape), "peak": np.asarray(direct_peak).tolist()}, h.tobytes())

    def pause(self, seconds: float) -> None:
        self._ask({"do": "pause", "seconds": seconds})

    def status(self) -> dict[str, object]:
        return self._ask({"do": "status"})

    def start(self) -> None:
        self._ask({"do": "start"})

    def stop(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(OSError, AudioServerError, ValueError):
                self._ask({"do": "stop"})
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def _child(spec: str) -> int:
    """The room loop's process: commands on stdin (a JSON line, then any samples), answers on stdout."""
    cfg = json.loads(spec)
    loop = RoomLoop(cfg["fs_hz"], cfg["env"], LoopOptions(**cfg["options"]))
    cmd_in, out = sys.stdin.buffer, sys.stdout
    for line in cmd_in:
        head = json.loads(line)
        answer: dict[str, object] = {}
        try:
            if head["do"] == "retune":
                shape = tuple(head["shape"])
                h = np.frombuffer(cmd_in.read(8 * int(np.prod(shape))), dtype=np.float64).reshape(shape)
                loop.retune(h, np.asarray(head["peak"]))
            elif head["do"] == "start":
                loop.start()
            elif head["do"] == "pause":
                loop.pause(float(head["seconds"]))
            elif head["do"] == "status":
                answer = {"blocks": loop.blocks, "dropped_blocks": loop.dropped_blocks, "failed": repr(loop.error)}
            elif head["do"] == "stop":
                break
        except Exception as exc:  # handed to the world, which owns the room
            answer = {"error": f"{type(exc).__name__}: {exc}"}
        out.write(json.dumps(answer) + "\n")
        out.flush()
    loop.stop()
    out.write("{}\n")
    out.flush()
    return 0


def retune_from(loop: RoomLoopProcess, world: World) -> None:
    """Hand the loop the world's RIRs at the robot's current place (the world's lock held by the caller)."""
    rirs, peak = world.render(loop.o.rir_length_s)
    loop.retune(rirs, peak)


@contextlib.contextmanager
def simulated_card(
    world: World, folder: str | Path, options: LoopOptions
) -> Iterator[tuple[AudioServer, RoomLoopProcess]]:
    """A private audio server with the room in the loop for ``world``, stopped (both) on exit."""
    server = AudioServer(Path(folder), int(world.fs_hz))
    server.start()
    loop = RoomLoopProcess(int(world.fs_hz), server.env(), options)
    try:
        retune_from(loop, world)
        loop.start()
        yield server, loop
    finally:
        loop.stop()
        server.stop()


def main(argv: list[str] | None = None) -> int:
    """``python -m sim.room_loop --folder DIR --world JSON``: a static world's room on a private server,
    until SIGTERM; SIGUSR1 pauses the room for ``--pause-s`` (a dropout, for tests). Prints ``ready``."""
    import argparse
    import signal

    from sim.world import create

    ap = argparse.ArgumentParser(prog="python -m sim.room_loop")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--folder")
    ap.add_argument("--world", help="world options as JSON (sim.world.create)")
    ap.add_argument("--loop", default="{}", help="LoopOptions as JSON")
    ap.add_argument("--pause-s", type=float, default=0.2)
    args = ap.parse_args(argv)
    if args.child:
        return _child(args.child)
    if not (args.folder and args.world):
        ap.error("--folder and --world are required")
    world = create(json.loads(args.world))
    opts = LoopOptions(**json.loads(args.loop))
    stop = threading.Event()
    pauses: list[float] = []
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())

    def dropout(*_: object) -> None:
        pauses.append(args.pause_s)
        stop.set()

    signal.signal(signal.SIGUSR1, dropout)
    try:
        with simulated_card(world, args.folder, opts) as (_, loop):
            print("ready", flush=True)
            while True:
                stop.wait()
                stop.clear()
                if not pauses:
                    break
                loop.pause(pauses.pop())
    except AudioServerError as exc:
        print(f"room loop: {exc}", flush=True)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
