"""Room impulse responses of the simulated world.

Two engines render the same physics (image method, pressure amplitude
``beta**order / distance`` as pyroomacoustics uses, Hann-windowed sinc pulses of
81 taps):

- ``pra``: pyroomacoustics. ``ShoeBox`` at the inverse-Sabine image order for
  axis-aligned rectangles; ``Room.from_corners`` at a low image order for other
  polygons (its cost grows exponentially with the order) plus a statistical tail.
- ``fast``: ours. Exact images up to a low order (a closed-form lattice for
  rectangles, the generic image tree otherwise) plus the same statistical tail.
  Its early part is the same arrivals as ``pra``; it exists for Monte-Carlo runs.

Sample 0 of every returned RIR is the moment of emission: pyroomacoustics'
fixed delay of ``frac_delay_length // 2`` samples is removed.

A room with a height is a prism: the loudspeaker and the microphones sit in one
horizontal plane ``mic_height_m`` above the floor; every plan image combines
with the floor-ceiling mirror series (``sim.images.vertical_images``), each
reflection scaled by its surface's ``sqrt(1 - absorption)``. pyroomacoustics
renders the same room as a 3D ``ShoeBox`` or an extruded polygon, with air
absorption when asked (the fast engine has none: docs/acoustics.md).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from sim import furniture
from sim.images import image_sources, lattice, vertical_images
from sim.room import Room

PULSE_TAPS = 81  # pyroomacoustics' default frac_delay_length
Engine = Literal["pra", "fast"]


def absorption(room: Room) -> float:
    """The walls' energy absorption coefficient (``Room.absorptions``: 2D Sabine for a flat room).

    The same formula as ``pyroomacoustics.inverse_sabine``, so both engines use the
    same walls; it holds for any polygon, not only rectangles.
    """
    return room.absorptions()["walls"]


_HALF = PULSE_TAPS // 2
_J = np.arange(PULSE_TAPS) - _HALF
_BLOCK_TAPS = 1 << 22  # taps summed at once: 32 MB a block for values, as many for indices
_TAPER = np.hanning(PULSE_TAPS) * -np.where(_J % 2 == 0, 1.0, -1.0) / np.pi


def _pulses(n_mics: int, n: int, delays: np.ndarray, amps: np.ndarray) -> np.ndarray:
    """RIRs (rows) made of Hann-windowed sinc pulses at fractional sample delays.

    The window sits on the integer grid as in pyroomacoustics, so both engines
    produce sample-identical early arrivals. ``sin(pi (j - f)) = -(-1)^j sin(pi f)``
    gives all 81 taps of a pulse from one sine. Pulses are written into a buffer
    padded by a pulse length on each side, so none needs clipping. The images are
    summed a block at a time so that a long render holds one block's taps, not all
    of them (0.5 s of a 6x5x3 room has some 10^6 pulses: 1.9 GB at once).
    """
    delays = np.broadcast_to(delays, (n_mics, delays.shape[-1]))
    amps = np.broadcast_to(amps, delays.shape)
    width = n + 2 * PULSE_TAPS
    buf = np.zeros(n_mics * width)
    rows = (np.arange(n_mics) * width)[:, None, None] + _J + PULSE_TAPS
    step = max(1, _BLOCK_TAPS // (n_mics * PULSE_TAPS))
    for k in range(0, delays.shape[1], step):
        d, a = delays[:, k : k + step], amps[:, k : k + step]
        ip = np.floor(d).astype(np.int64)
        frac = np.maximum(d - ip, 1e-9)
        keep = (ip > -_HALF) & (ip < n + _HALF)
        vals = (np.where(keep, a, 0.0) * np.sin(np.pi * frac))[..., None] * _TAPER / (_J - frac[..., None])
        idx = np.clip(ip, -_HALF, n + _HALF)[..., None] + rows
        buf += np.bincount(idx.reshape(-1), vals.reshape(-1), minlength=buf.size)
    return buf.reshape(n_mics, width)[:, PULSE_TAPS : PULSE_TAPS + n].copy()


def tail_images(
    room: Room,
    source: np.ndarray,
    exact: np.ndarray,
    r_max: float,
    alpha: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Random image sources standing in for the orders the exact part leaves out.

    In 2D the images of a room tile the plane at one per room area ``A``, each
    of amplitude ``beta^n / r`` after ``n = r P / (pi A)`` reflections on
    average (P: perimeter). The exact images account for every arrival until
    their cumulative count within radius r falls behind ``pi r^2 / A``; beyond
    that radius, random images are drawn with the density the exact ones lack
    (binned per 0.5 m of radius). Being points in the plane, they reach the four
    microphones coherently, as real higher-order images do.
    """
    d = np.sort(np.linalg.norm(exact - source, axis=1))
    area = room.area
    complete = np.flatnonzero(np.arange(1, d.size + 1) >= np.pi * d**2 / area)
    r0 = float(d[complete[-1]]) if complete.size else 0.0
    if r0 >= r_max:
        return np.zeros((0, 2)), np.zeros(0)
    edges = np.arange(r0, r_max + 0.5, 0.5)
    have = np.bincount(((d[d >= r0] - r0) / 0.5).astype(np.int64), minlength=edges.size)[: edges.size - 1]
    want = np.pi * (edges[1:] ** 2 - edges[:-1] ** 2) / area
    counts = rng.poisson(np.clip(want - have, 0.0, None))
    lo, hi = np.repeat(edges[:-1], counts), np.repeat(edges[1:], counts)
    r = np.sqrt(rng.uniform(lo**2, hi**2))
    phi = rng.uniform(0.0, 2 * np.pi, r.size)
    pos = source + np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
    refl = r * room.perimeter / (np.pi * area)
    return pos, np.sqrt(1.0 - alpha) ** refl


RENDER_BUDGET_PULSES = 1 << 22  # what one render may sum: 0.8 s of a 6x5x3 room (some 6 s of CPU), 2D past 2 s


class RenderTooLong(ValueError):
    """A render whose images would hold the world too long; the message names ``duration_s``."""


def render_pulses(room: Room, duration_s: float, n_mics: int) -> float:
    """The pulses a render sums: every image within ``c * duration_s`` (one per room area in the
    plane, per room volume in 3D, as the tail draws them) at each microphone. Its memory is bounded
    by ``_pulses``' blocks; its time (about 2 us a pulse here) is what the budget bounds."""
    r = room.c * duration_s
    images = 4.0 / 3.0 * np.pi * r**3 / room.volume if room.is_3d else np.pi * r**2 / room.area
    return float(images * n_mics)


def check_render(room: Room, duration_s: float, n_mics: int, budget: float = RENDER_BUDGET_PULSES) -> None:
    """Refuse, before anything is allocated, a render beyond the budget (cubic in the length in 3D:
    2 s of a 6x5x3 room is 6e7 pulses, which held the world's lock for minutes and, before renders
    were summed in blocks, 36 GiB)."""
    need = render_pulses(room, duration_s, n_mics)
    if need <= budget:
        return
    longest = duration_s * (budget / need) ** (1 / 3 if room.is_3d else 1 / 2)
    raise RenderTooLong(
        f"duration_s: {duration_s:g} s of this room's RIRs would sum {need:.2g} pulses; "
        f"at most {np.floor(longest * 1000) / 1000:g} s here (a budget of {budget:.2g} pulses a render)"
    )


def render_rirs(
    room: Room,
    source: np.ndarray,
    mics: np.ndarray,
    fs: float = 96_000,
    duration_s: float = 0.1,
    engine: Engine = "pra",
    exact_order: int | None = None,
    rng: np.random.Generator | None = None,
    mic_height_m: float | None = None,
    air_absorption: bool = False,
) -> np.ndarray:
    """RIRs from ``source`` to each microphone (rows), ``duration_s`` long, sample 0 = emission.

    ``exact_order``: image order rendered exactly (``pra`` rectangles: the
    inverse-Sabine order, ignoring this; polygons: default 2; ``fast``: default 3).
    ``rng`` seeds the statistical tail; without it there is no tail. In a room with a
    height, ``source`` and ``mics`` are plan positions in the plane ``mic_height_m``
    above the floor; ``air_absorption`` applies to ``pra`` only.
    """
    source = np.asarray(source, dtype=float)
    mics = np.atleast_2d(np.asarray(mics, dtype=float))
    if room.is_3d:
        if mic_height_m is None:
            raise ValueError("mic_height_m: a room with a height needs the acoustic plane's height above the floor")
        return _render_3d(room, source, mics, mic_height_m, fs, duration_s, engine, exact_order, rng, air_absorption)
    pts = np.vstack([source, mics])
    dims = room.shoebox_dims
    inside = (
        bool(np.all((pts > 0) & (pts < np.asarray(dims)))) if dims is not None else bool(np.all(room.contains(pts)))
    )
    if not inside:
        raise ValueError("source and microphones must lie inside the room")
    n = int(round(duration_s * fs))
    alpha = absorption(room)
    beta = math.sqrt(1.0 - alpha)
    if engine == "pra":
        return _render_pra(room, source, mics, fs, n, alpha, dims, exact_order, rng)
    if engine != "fast":
        raise ValueError(f"engine: must be 'pra' or 'fast', got {engine!r}")
    order = 3 if exact_order is None else exact_order
    if dims is not None:
        sign, offset, orders = lattice(dims[0], dims[1], order)
        pos = sign * source + offset
        gain = np.broadcast_to(beta**orders, (mics.shape[0], orders.size))
    else:
        ims = image_sources(room, source, mics, order)
        pos = np.array([im.position for im in ims])
        vis = np.array([im.visible for im in ims]).T  # mics x images
        gain = np.where(vis, beta ** np.array([im.order for im in ims]), 0.0)
    if rng is not None:
        reach = room.c * duration_s + float(np.max(np.linalg.norm(mics - source, axis=1)))
        tpos, tgain = tail_images(room, source, pos, reach, alpha, rng)
        pos = np.concatenate([pos, tpos])
        gain = np.concatenate([gain, np.broadcast_to(tgain, (mics.shape[0], tgain.size))], axis=1)
    dist = np.linalg.norm(pos[None, :, :] - mics[:, None, :], axis=2)
    return _pulses(mics.shape[0], n, dist / room.c * fs, gain / np.maximum(dist, 1e-3))


def _inside(room: Room, pts: np.ndarray) -> bool:
    dims = room.shoebox_dims
    if dims is not None:
        return bool(np.all((pts > 0) & (pts < np.asarray(dims))))
    return bool(np.all(room.contains(pts)))


def inverse_sabine_order(room: Room) -> int:
    """The image order pyroomacoustics' ``inverse_sabine`` picks for the room's Sabine RT60 (3D)."""
    import pyroomacoustics as pra

    assert room.height is not None
    lo, hi = room.corners.min(axis=0), room.corners.max(axis=0)
    _, order = pra.inverse_sabine(room.sabine_rt60(), [*(hi - lo), room.height], c=room.c)
    return int(order)


def _render_3d(
    room: Room,
    source: np.ndarray,
    mics: np.ndarray,
    z: float,
    fs: float,
    duration_s: float,
    engine: Engine,
    exact_order: int | None,
    rng: np.random.Generator | None,
    air_absorption: bool,
) -> np.ndarray:
    assert room.height is not None
    if not (_inside(room, np.vstack([source, mics])) and 0.0 < z < room.height):
        raise ValueError("source and microphones must lie inside the room")
    n = int(round(duration_s * fs))
    a = room.absorptions()
    if engine == "pra" and room.furniture:
        raise ValueError("engine: pyroomacoustics has no finite reflectors; a furnished room renders with 'fast'")
    if engine == "pra":
        return _render_pra_3d(room, source, mics, z, fs, n, a, exact_order, rng, air_absorption)
    if engine != "fast":
        raise ValueError(f"engine: must be 'pra' or 'fast', got {engine!r}")
    order = 3 if exact_order is None else exact_order
    bw, bf, bc = (math.sqrt(1.0 - a[k]) for k in ("walls", "floor", "ceiling"))
    dims = room.shoebox_dims
    if dims is not None:
        sign, offset, orders = lattice(dims[0], dims[1], order)
        plan = sign * source + offset
        plan_gain = np.broadcast_to(bw**orders, (mics.shape[0], orders.size))
    else:
        ims = image_sources(room, source, mics, order)
        plan = np.array([im.position for im in ims])
        orders = np.array([im.order for im in ims])
        plan_gain = np.where(np.array([im.visible for im in ims]).T, bw**orders, 0.0)
    dz, fl, ce = vertical_images(room.height, z, order)
    keep = orders[:, None] + (fl + ce)[None, :] <= order  # plan image x vertical image
    pi, vi = np.nonzero(keep)
    pos = np.column_stack([plan[pi], dz[vi]])
    gain = plan_gain[:, pi] * (bf ** fl[vi] * bc ** ce[vi])[None, :]
    mics3 = np.column_stack([mics, np.zeros(mics.shape[0])])
    src3 = np.array([*source, 0.0])
    if room.furniture:  # in the furniture's frame, z above the floor; back to the acoustic plane's after
        up = np.array([0.0, 0.0, z])
        cut = furniture.shadowed(room.furniture, pos + up, orders[pi] + fl[vi] + ce[vi], src3 + up, mics3 + up)
        gain = np.where(cut, 0.0, gain)
        fpos, fgain = furniture.reflections(room.furniture, src3 + up, mics3 + up)
        pos, gain = np.concatenate([pos, fpos - up]), np.concatenate([gain, fgain], axis=1)
    if rng is not None:
        reach = room.c * duration_s + float(np.max(np.linalg.norm(mics - source, axis=1)))
        tpos, tgain = tail_images_3d(room, src3, pos, reach, a, rng)
        pos = np.concatenate([pos, tpos])
        gain = np.concatenate([gain, np.broadcast_to(tgain, (mics.shape[0], tgain.size))], axis=1)
    dist = np.linalg.norm(pos[None, :, :] - mics3[:, None, :], axis=2)
    return _pulses(mics.shape[0], n, dist / room.c * fs, gain / np.maximum(dist, 1e-3))


def tail_images_3d(
    room: Room, source: np.ndarray, exact: np.ndarray, r_max: float, a: dict[str, float], rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``tail_images`` in 3D: images fill space at one per room volume, ``r S / (4 V)`` reflections
    after a path ``r`` (the mean free path ``4V / S``), each on a surface drawn by its area."""
    assert room.height is not None
    vol = room.volume
    d = np.sort(np.linalg.norm(exact - source, axis=1))
    complete = np.flatnonzero(np.arange(1, d.size + 1) >= 4.0 / 3.0 * np.pi * d**3 / vol)
    r0 = float(d[complete[-1]]) if complete.size else 0.0
    if r0 >= r_max:
        return np.zeros((0, 3)), np.zeros(0)
    edges = np.arange(r0, r_max + 0.5, 0.5)
    have = np.bincount(((d[d >= r0] - r0) / 0.5).astype(np.int64), minlength=edges.size)[: edges.size - 1]
    want = 4.0 / 3.0 * np.pi * (edges[1:] ** 3 - edges[:-1] ** 3) / vol
    counts = rng.poisson(np.clip(want - have, 0.0, None))
    lo, hi = np.repeat(edges[:-1], counts), np.repeat(edges[1:], counts)
    r = np.cbrt(rng.uniform(lo**3, hi**3))
    u = rng.standard_normal((r.size, 3))
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    pos = source + r[:, None] * u
    s_walls, s_flat = room.perimeter * room.height, room.area
    surface = s_walls + 2 * s_flat
    log_beta = (
        s_walls * math.log(math.sqrt(1 - a["walls"]))
        + s_flat * (math.log(math.sqrt(1 - a["floor"])) + math.log(math.sqrt(1 - a["ceiling"])))
    ) / surface  # a reflection's mean log amplitude, surfaces weighed by area
    return pos, np.exp(log_beta * r * surface / (4 * vol))


def _render_pra_3d(
    room: Room,
    source: np.ndarray,
    mics: np.ndarray,
    z: float,
    fs: float,
    n: int,
    a: dict[str, float],
    exact_order: int | None,
    rng: np.random.Generator | None,
    air_absorption: bool,
) -> np.ndarray:
    import pyroomacoustics as pra

    assert room.height is not None
    dims = room.shoebox_dims
    mat = {k: pra.Material(a[k]) for k in ("walls", "floor", "ceiling")}
    if dims is not None:
        order = inverse_sabine_order(room) if exact_order is None else exact_order
        walls = {k: mat["walls"] for k in ("east", "west", "north", "south")}
        pr = pra.ShoeBox(
            [*dims, room.height],
            fs=int(fs),
            materials={**walls, "floor": mat["floor"], "ceiling": mat["ceiling"]},
            max_order=int(order),
            air_absorption=air_absorption,
        )
    else:
        order = 2 if exact_order is None else exact_order
        pr = pra.Room.from_corners(
            room.corners.T, fs=int(fs), materials=mat["walls"], max_order=order, air_absorption=air_absorption
        )
        pr.extrude(room.height, materials={"floor": mat["floor"], "ceiling": mat["ceiling"]})
    pr.set_sound_speed(room.c)
    pr.add_source([*source, z])
    pr.add_microphone_array(np.vstack([mics.T, np.full(mics.shape[0], z)]))
    out = _pra_rirs(pr, mics.shape[0], n)
    if dims is None and rng is not None:
        src3 = np.array([*source, z])
        tpos, tgain = tail_images_3d(room, src3, pr.sources[0].images.T, room.c * n / fs + 1.0, a, rng)
        m3 = np.column_stack([mics, np.full(mics.shape[0], z)])
        dist = np.linalg.norm(tpos[None, :, :] - m3[:, None, :], axis=2)
        out += _pulses(mics.shape[0], n, dist / room.c * fs, tgain[None, :] / np.maximum(dist, 1e-3))
    return out


def _pra_rirs(pr: object, n_mics: int, n: int) -> np.ndarray:
    """pyroomacoustics' RIRs, ``n`` samples each, sample 0 the emission (its fixed delay of
    ``frac_delay_length // 2`` samples removed). Its 10 Hz high-pass (zero-phase) is switched off:
    it reshapes the pulses by ~3 %, and the sweep's own band edge already removes DC.
    """
    import pyroomacoustics as pra

    delay = pra.constants.get("frac_delay_length") // 2
    hpf = pra.constants.get("rir_hpf_enable")
    pra.constants.set("rir_hpf_enable", False)
    try:
        pr.compute_rir()  # type: ignore[attr-defined]
    finally:
        pra.constants.set("rir_hpf_enable", hpf)
    out = np.zeros((n_mics, n))
    for m in range(n_mics):
        h = np.asarray(pr.rir[m][0])[delay:]  # type: ignore[attr-defined]
        k = min(n, h.shape[0])
        out[m, :k] = h[:k]
    return out


def _render_pra(
    room: Room,
    source: np.ndarray,
    mics: np.ndarray,
    fs: float,
    n: int,
    alpha: float,
    dims: tuple[float, float] | None,
    exact_order: int | None,
    rng: np.random.Generator | None,
) -> np.ndarray:
    import pyroomacoustics as pra

    if dims is not None:
        _, order = pra.inverse_sabine(room.rt60, list(dims), c=room.c)
        pr = pra.ShoeBox(
            list(dims), fs=int(fs), materials=pra.Material(alpha), max_order=int(order), air_absorption=False
        )
    else:
        order = 2 if exact_order is None else exact_order
        pr = pra.Room.from_corners(
            room.corners.T, fs=int(fs), materials=pra.Material(alpha), max_order=order, air_absorption=False
        )
    pr.set_sound_speed(room.c)
    pr.add_source(source)
    pr.add_microphone_array(mics.T)
    out = _pra_rirs(pr, mics.shape[0], n)
    if dims is None and rng is not None:
        tpos, tgain = tail_images(room, source, pr.sources[0].images.T, room.c * n / fs + 1.0, alpha, rng)
        dist = np.linalg.norm(tpos[None, :, :] - mics[:, None, :], axis=2)
        out += _pulses(mics.shape[0], n, dist / room.c * fs, tgain[None, :] / np.maximum(dist, 1e-3))
    return out


def add_noise(rirs: np.ndarray, direct_peak: np.ndarray, snr_db: float, rng: np.random.Generator) -> np.ndarray:
    """White noise at ``snr_db`` below each row's direct-path peak (peak to noise RMS)."""
    sigma = np.asarray(direct_peak, dtype=float) / 10.0 ** (snr_db / 20.0)
    return rirs + rng.standard_normal(rirs.shape) * sigma[:, None]


def direct_peak(room: Room, source: np.ndarray, mics: np.ndarray) -> np.ndarray:
    """The direct path's amplitude at each microphone (``1 / distance``), the noise reference."""
    return 1.0 / np.maximum(np.linalg.norm(np.atleast_2d(mics) - np.asarray(source), axis=1), 1e-3)
