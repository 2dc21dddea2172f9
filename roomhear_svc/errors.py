"""What a failed command tells its user: one line naming what failed and what to do, never a traceback.

Every ``roomhear`` command (the services' too) ends through ``one_line``: the failures a user can
cause or fix (an endpoint nothing listens on, a port in use, a robot of another name, a busy
planner, a rig file, a kernel without SocketCAN, a missing audio library or device) each have their
sentence here, so the advice is written once and tested once (tests/test_user_path.py). Anything
else is a defect of ours: it is still one line, with the exception's type, and ``ROOMHEAR_DEBUG=1``
brings the traceback back for the report.
"""

from __future__ import annotations

import errno
from typing import Any

HARDWARE_DOC = "docs/hardware.md"


def one_line(exc: BaseException, args: Any = None) -> str:
    """The message for ``exc``; ``args`` (the parsed command line, if any) names the user's options."""
    from pydantic import ValidationError

    from roomhear_svc import transport
    from roomhear_svc.client import ClientError
    from roomhear_svc.contracts.rig import RigError
    from roomhear_svc.statelock import StateLocked

    endpoint = getattr(args, "connect", None) or getattr(args, "listen", None)
    robot = getattr(args, "robot", None) or "rh1"
    if isinstance(endpoint, list):
        endpoint = ", ".join(endpoint)
    if isinstance(exc, (transport.LinkError, StateLocked, ClientError)):
        return str(exc)
    if isinstance(exc, transport.NoReply):
        where = f" at {endpoint}" if endpoint else ""
        return f"{exc}; no robot named {robot!r} answers{where} (`roomhear up` prints its name; --robot)"
    if isinstance(exc, transport.RemoteError):
        if exc.code == "busy":
            to = f" --connect {endpoint}" if endpoint else ""
            return f"{exc.message}: wait for it to end, or cancel it (roomhear cancel{to})"
        if exc.code == "estopped":
            return f"{exc.message}: the robot is emergency-stopped (roomhear rearm)"
        return str(exc)
    if isinstance(exc, RigError):
        text = str(exc)
        return text if text.startswith("--rig") else f"--rig: {text}"
    if isinstance(exc, ValidationError):
        e = exc.errors()[0]
        return f"{'.'.join(str(p) for p in e.get('loc', ()))}: {e.get('msg')}"
    if isinstance(exc, ModuleNotFoundError):
        extra = {"can": "rig", "sounddevice": "rig", "foxglove": "viz", "rosbags": "viz", "mcap": "viz"}
        name = (exc.name or "").split(".")[0]
        if name in extra:
            return f"{name} is not installed: pip install '.[{extra[name]}]' ({HARDWARE_DOC})"
    if isinstance(exc, OSError):
        if exc.errno == errno.EAFNOSUPPORT:
            return (
                "no SocketCAN in this kernel: load vcan or can modules (ip link add dev can0 type vcan), "
                f'or use interface = "virtual" in the rig file; see {HARDWARE_DOC}'
            )
        if "PortAudio library not found" in str(exc):
            return f"PortAudio is not installed: apt install libportaudio2 (or your system's PortAudio); {HARDWARE_DOC}"
        if exc.errno == errno.ENODEV or "No such device" in str(exc):
            return f"{exc}: no such CAN interface; bring it up first (ip link set can0 up; {HARDWARE_DOC})"
    if isinstance(exc, (ValueError, OSError)):
        return _as_option(str(exc)) if args is not None else str(exc)
    return (
        f"internal error, {type(exc).__name__}: {exc} "
        "(a defect of roomhear's: ROOMHEAR_DEBUG=1 shows the traceback for the report)"
    )


# A message that names a world field as the simulator does (``start: ...``), as the option that set it.
FIELD_OPTIONS = {"start": "--start", "room": "--room", "heading_deg": "--heading", "mic_height_m": "--mic-height"}


def _as_option(text: str) -> str:
    field, sep, rest = text.partition(": ")
    return f"{FIELD_OPTIONS[field]}: {rest}" if sep and field in FIELD_OPTIONS else text
