"""A private PulseAudio server with the robot's virtual sound card: the audio twin of the simulated ODrives.

Two null sinks stand for the card. The robot plays into ``roomhear_speaker``
(2 channels: the loudspeaker, the loopback's output); the room in the loop
(``sim.room_loop``) reads that sink's monitor and writes the microphones into
``roomhear_room`` (5 channels: the loopback's input, then the four
microphones), whose monitor is the robot's capture. Both are the server's
defaults, so PortAudio's ALSA ``pulse`` device reaches them with no device
names of ours in the robot's code.

PulseAudio rather than PipeWire or JACK: one daemon with no session manager,
started by a user with nothing system-wide; its null sinks run on the system
clock, so capture and playback share one clock as on a single card. The
server runs from its own folder (socket, state, cookie, configuration): it
never touches, or is touched by, a desktop's sound server. Remixing is off
and the channel maps are ALSA's, so channel k of the robot's stream is
channel k of the sink; float32 at the world's rate throughout, so nothing is
resampled or quantised.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import glob
import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

SPEAKER_SINK = "roomhear_speaker"
ROOM_SINK = "roomhear_room"
# ALSA's channel order for 2 and 5 channels (the ALSA pulse plugin's): with remixing off,
# PulseAudio matches channels by name, so the sinks must use these names to map by index.
ALSA_MAPS = {
    2: "front-left,front-right",
    5: "front-left,front-right,rear-left,rear-right,front-center",
}
SPEAKER_CHANNELS, ROOM_CHANNELS = 2, 5

DEBIAN_PACKAGES = {
    "pulseaudio": "the server (pulseaudio)",
    "pulseaudio-utils": "pacat and parec, the room in the loop's streams",
    "libasound2-plugins": "ALSA's pulse device, PortAudio's way in",
    "libportaudio2": "PortAudio, sounddevice's library",
}


class AudioServerError(RuntimeError):
    pass


def die_with_parent() -> None:
    """For ``Popen(preexec_fn=...)``: on Linux the child gets SIGTERM when the process that started it
    ends, even by SIGKILL, so a killed world leaves no audio server or room behind."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def missing_packages() -> list[str]:
    """The Debian packages this machine lacks for the simulated audio path (empty: all there)."""
    have = {
        "pulseaudio": shutil.which("pulseaudio") is not None,
        "pulseaudio-utils": all(shutil.which(t) for t in ("pacat", "parec", "pactl")),
        "libasound2-plugins": bool(glob.glob("/usr/lib/*/alsa-lib/libasound_module_pcm_pulse.so"))
        or bool(glob.glob("/usr/lib/alsa-lib/libasound_module_pcm_pulse.so")),
        "libportaudio2": ctypes.util.find_library("portaudio") is not None,
    }
    return [p for p in DEBIAN_PACKAGES if not have[p]]


def require_packages() -> None:
    missing = missing_packages()
    if missing:
        why = "; ".join(f"{p}: {DEBIAN_PACKAGES[p]}" for p in missing)
        raise AudioServerError(
            f"the simulated audio path needs Debian packages that are not installed ({why}): "
            f"apt-get install {' '.join(missing)}"
        )


def client_env(folder: str | Path) -> dict[str, str]:
    """What a client process (the audio driver, the room in the loop) needs to reach the server."""
    folder = Path(folder)
    return {
        "PULSE_SERVER": f"unix:{folder / 'native'}",
        "PULSE_CLIENTCONFIG": str(folder / "client.conf"),  # autospawn off: never start a desktop server
        "PULSE_COOKIE": str(folder / "cookie"),
    }


@dataclass
class AudioServer:
    """A private ``pulseaudio`` in ``folder``, with the two sinks at ``fs_hz``: ``start``, then ``stop``."""

    folder: Path
    fs_hz: int
    proc: subprocess.Popen[bytes] | None = None

    def _write_config(self) -> Path:
        f = self.folder
        (f / "state").mkdir(parents=True, exist_ok=True)
        (f / "daemon.conf").write_text(
            "enable-remixing = no\n"
            "default-sample-format = float32le\n"
            f"default-sample-rate = {self.fs_hz}\n"
            "avoid-resampling = yes\n"
            "flat-volumes = no\n"
        )
        (f / "client.conf").write_text("autospawn = no\n")
        lines = [f"load-module module-native-protocol-unix socket={f / 'native'} auth-anonymous=1"]
        for name, n in ((SPEAKER_SINK, SPEAKER_CHANNELS), (ROOM_SINK, ROOM_CHANNELS)):
            lines.append(
                f"load-module module-null-sink sink_name={name} rate={self.fs_hz} channels={n} "
                f"channel_map={ALSA_MAPS[n]} format=float32le sink_properties=device.description={name}"
            )
        lines += [f"set-default-sink {SPEAKER_SINK}", f"set-default-source {ROOM_SINK}.monitor"]
        script = f / "roomhear.pa"
        script.write_text("\n".join(lines) + "\n")
        return script

    def env(self) -> dict[str, str]:
        return client_env(self.folder)

    def start(self, timeout_s: float = 10.0) -> None:
        require_packages()
        script = self._write_config()
        f = self.folder
        env = {
            "PATH": os.environ.get("PATH", "/usr/bin:/bin"),
            "HOME": str(f),
            "PULSE_CONFIG": str(f / "daemon.conf"),
            "PULSE_RUNTIME_PATH": str(f / "run"),
            "PULSE_STATE_PATH": str(f / "state"),
            "PULSE_COOKIE": str(f / "cookie"),
        }
        cmd = [
            "pulseaudio", "-n", "-F", str(script), "--daemonize=no", "--exit-idle-time=-1",
            "--use-pid-file=no", "--disable-shm=yes", "--realtime=no", "--high-priority=no",
            "--log-target=file:" + str(f / "server.log"), "--log-level=notice",
        ]  # fmt: skip
        self.proc = subprocess.Popen(
            cmd, env=env, stdin=subprocess.DEVNULL, start_new_session=True, preexec_fn=die_with_parent
        )
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AudioServerError(f"pulseaudio exited ({self.proc.returncode}): {self._log_tail()}")
            if self.ready():
                return
            time.sleep(0.05)
        self.stop()
        raise AudioServerError(f"pulseaudio did not answer within {timeout_s:.0f} s: {self._log_tail()}")

    def ready(self) -> bool:
        if not (self.folder / "native").exists():
            return False
        r = subprocess.run(
            ["pactl", "list", "short", "sinks"], env={**os.environ, **self.env()}, capture_output=True, text=True
        )
        return r.returncode == 0 and SPEAKER_SINK in r.stdout and ROOM_SINK in r.stdout

    def _log_tail(self) -> str:
        try:
            return " | ".join((self.folder / "server.log").read_text().strip().splitlines()[-3:])
        except OSError:
            return "no log"

    def stop(self) -> None:
        p, self.proc = self.proc, None
        if p is None or p.poll() is not None:
            return
        p.terminate()
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
