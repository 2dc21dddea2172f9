"""A real audio device through ``sounddevice`` (PortAudio): play the sweep, record, deconvolve.

Channel map (rig file): ``output_channel`` drives the loudspeaker; the same sweep
goes out on ``loopback_output_channel``, wired straight back into
``loopback_input_channel``, so every measurement carries its own latency
(playback to capture, converters included); ``mic_channels`` are the four
microphones in arm order. The latency is removed to the sample and its
fraction goes into ``t0_s``, so sample 0 is the emission. Averaged sweeps
(``MeasureRequest.averages``) are played one after another in one stream and
their recordings averaged, provided every one came back at the same latency
and the loopback shows no buffer lost (``drivers.audio.quality``).

``sounddevice`` is imported only when the backend starts, so this module loads
(and is tested, with a stand-in device) on machines without PortAudio.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from drivers.audio.quality import RecordingFault, check_loopback, check_recording, device_xrun
from roomhear_svc.contracts.lifecycle import LifecycleBackend
from roomhear_svc.contracts.messages import Measurement, MeasureRequest
from roomhear_svc.estimation.toa import refine
from roomhear_svc.measurement.sweep import Sweep, SweepConfig, deconvolve

LATENCY_TOLERANCE_SAMPLES = 0.1  # averaged sweeps must share the converters' delay (1 us, 0.3 mm at 96 kHz)


class SoundDeviceOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")
    device: str | int | None = Field(None, description="PortAudio device name or index; None: the default")
    sweep: SweepConfig = SweepConfig()
    output_channel: int = Field(0, ge=0, le=63)
    loopback_output_channel: int = Field(1, ge=0, le=63)
    loopback_input_channel: int = Field(0, ge=0, le=63)
    mic_channels: list[int] = Field([1, 2, 3, 4], min_length=4, max_length=4)
    max_latency_s: float = Field(0.2, gt=0, le=2.0)
    lead_in_s: float = Field(
        0.1, ge=0, le=2.0, description="silence before the first sweep: a stream's start-up glitches land in it"
    )


class SoundDeviceAudio(LifecycleBackend):
    def __init__(self, opts: SoundDeviceOptions, sd: Any = None) -> None:
        self.sd = sd
        self.o = opts
        self.sweep = Sweep(opts.sweep)
        self.seq = 0
        self.last_latency_samples: float | None = None  # the loopback's, of the last measurement
        self.sweep_latencies_samples: list[float] = []  # ... of each of its sweeps

    def on_configure(self) -> None:
        """Load PortAudio (only a rig needs it), find the device and check the channel map against it,
        before anything plays."""
        if self.sd is None:
            import sounddevice  # noqa: PLC0415

            self.sd = sounddevice
        ins, outs = self._channels()
        o = self.o
        for name, chans, have, way in (
            ("mic_channels", o.mic_channels, ins, "input"),
            ("loopback_input_channel", [o.loopback_input_channel], ins, "input"),
            ("output_channel", [o.output_channel], outs, "output"),
            ("loopback_output_channel", [o.loopback_output_channel], outs, "output"),
        ):
            if max(chans) >= have:
                raise ValueError(
                    f"{name}: channel {max(chans)} is past the device's {have} {way} channels (allowed: 0-{have - 1})"
                )

    def _channels(self) -> tuple[int, int]:
        """The device's input and output channel counts; a device that is not there, named clearly."""
        sd, want = self.sd, self.o.device
        if want is None:
            i, o = sd.query_devices(kind="input"), sd.query_devices(kind="output")
            return int(i["max_input_channels"]), int(o["max_output_channels"])
        devices = list(sd.query_devices())
        if isinstance(want, int):
            found = [devices[want]] if 0 <= want < len(devices) else []
        else:
            found = [d for d in devices if d["name"] == want] or [d for d in devices if want in d["name"]]
        if len(found) != 1:
            names = ", ".join(repr(d["name"]) for d in devices) or "none"
            how = "no audio device" if not found else f"{len(found)} audio devices"
            raise ValueError(f"device: {how} named {want!r} (there are: {names})")
        return int(found[0]["max_input_channels"]), int(found[0]["max_output_channels"])

    def measure(self, req: MeasureRequest, started: Callable[[], None] | None = None) -> Measurement:
        self.require_active("measure")
        if req.mics_m is None:
            raise ValueError("mics_m: a real audio device needs the microphone positions from the arms' state")
        o, sweep = self.o, self.sweep
        cfg = req.sweep or o.sweep
        if req.sweep is not None and req.sweep != o.sweep:
            sweep = Sweep(cfg)
        fs = cfg.fs_hz
        n_rir = int(round(req.rir_length_s * fs))
        n_lat = int(o.max_latency_s * fs)
        x = sweep.signal
        period = x.size + n_rir + n_lat  # one sweep, the latency and the RIR: a sweep's slot in the stream
        n_out = max(o.output_channel, o.loopback_output_channel) + 1
        lead = int(o.lead_in_s * fs)
        out = np.zeros((lead + period * req.averages, n_out), dtype=np.float32)
        for j in range(req.averages):
            at = lead + j * period
            out[at : at + x.size, [o.output_channel, o.loopback_output_channel]] = x[:, None]
        mapping = [c + 1 for c in (o.loopback_input_channel, *o.mic_channels)]
        if started is not None:  # the blocking call below plays at once
            started()
        # Averaged sweeps play in one stream: a new stream starts at a new latency (an audio
        # server's by a few hundred samples), one stream keeps it to the sample.
        sd = self.sd
        rec = sd.playrec(out, samplerate=fs, input_mapping=mapping, device=o.device, dtype="float32", blocking=True)
        rec = np.asarray(rec, dtype=float).T  # channels x samples
        if device_xrun(sd.get_status() if hasattr(sd, "get_status") else None):
            raise RecordingFault("xrun", "the device reported an input overflow or output underflow")
        total = np.zeros((rec.shape[0], period))
        first, lats = 0.0, []
        for j in range(req.averages):
            seg = rec[:, lead + j * period : lead + (j + 1) * period]
            check_recording(seg, 1.0)  # float32 samples: full scale is 1.0
            check_loopback(seg[0], x, n_lat)
            loop = deconvolve(seg[:1], sweep, n_lat)[0]
            lat = float(refine(loop, np.array([int(np.argmax(loop))]))[0][0])
            lats.append(lat)
            if j == 0:
                first = lat
            elif abs(lat - first) > LATENCY_TOLERANCE_SAMPLES:
                # Averaging sweeps that arrived at different delays would smear every echo.
                raise RecordingFault("xrun", f"the loopback latency moved by {lat - first:+.2f} samples between sweeps")
            total += seg
        whole = int(np.round(first))  # the rest, within half a sample, goes into t0_s
        self.last_latency_samples, self.sweep_latencies_samples = first, lats
        rirs = deconvolve(total[1:] / req.averages, sweep, n_rir, latency_samples=whole)
        self.seq += 1
        return Measurement(
            fs_hz=fs,
            rirs=rirs,
            mics_m=np.asarray(req.mics_m, dtype=float),
            t0_s=-(first - whole) / fs,
            timestamp_s=time.time(),
            seq=self.seq,
            averages=req.averages,
        )

    def on_halt(self) -> None:
        """Emergency stop: silence the loudspeaker now (the blocking playrec returns, and is refused)."""
        self.sd.stop()


def create(options: dict[str, Any]) -> SoundDeviceAudio:
    return SoundDeviceAudio(SoundDeviceOptions(**options))
