"""Pictures: matplotlib on the Agg backend (no screen needed)."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ORDER_COLOURS = ["black", "tab:red", "tab:orange", "tab:green", "tab:purple"]


def plot_rirs(
    path: str,
    rirs: np.ndarray,
    fs: float,
    picked: Sequence[np.ndarray],
    truth: Sequence[Sequence[tuple[float, int]]],
    title: str = "",
) -> None:
    """Four RIRs with true arrivals (vertical lines, coloured by order) and picked TOAs (crosses)."""
    n_mics = rirs.shape[0]
    fig, grid = plt.subplots(n_mics, 1, figsize=(11, 2.2 * n_mics), sharex=True, squeeze=False)
    axes = grid[:, 0]
    t_ms = np.arange(rirs.shape[1]) / fs * 1e3
    for m, ax in enumerate(axes):
        h = rirs[m]
        ax.plot(t_ms, h, lw=0.6, color="0.35")
        top = float(np.max(np.abs(h))) or 1.0
        for toa, order in truth[m]:
            if toa * 1e3 <= t_ms[-1]:
                ax.axvline(toa * 1e3, color=ORDER_COLOURS[min(order, 4)], lw=0.8, alpha=0.6, ls="--")
        if len(picked[m]):
            idx = np.clip(np.round(np.asarray(picked[m]) * fs).astype(int), 0, h.shape[0] - 1)
            ax.plot(np.asarray(picked[m]) * 1e3, h[idx], "x", color="tab:blue", ms=5, label="picked TOA")
        ax.set_ylim(-0.3 * top, 0.35 * top)
        ax.set_ylabel(f"mic {m + 1}")
    handles = [plt.Line2D([], [], color=ORDER_COLOURS[k], ls="--", label=f"true order {k}") for k in range(3)]
    handles.append(plt.Line2D([], [], color="tab:blue", marker="x", ls="", label="picked TOA"))
    axes[0].legend(handles=handles, loc="upper right", fontsize=8, ncol=4)
    axes[-1].set_xlabel("time after emission (ms); y clipped to show the echoes")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def verdict(result: dict) -> str:
    """What a map's title says first when it is not a verified success: a picture is looked at
    without its JSON, and a failed map drawn like a good one would be a confident wrong answer."""
    if not result.get("success"):
        return f"FAILED ({result.get('reason', 'no reason given')}): "
    if result.get("verified") is False:
        return "UNVERIFIED: "
    return ""


def plot_map(path: str, result: dict, title: str = "") -> None:
    """The map of a mission result: true room (if known), estimated walls and corners, the path, the clusters,
    and in orange what the closure did not verify (walls not heard along their edges, corners not shown)."""
    fig, ax = plt.subplots(figsize=(8, 7))
    truth = result.get("truth")
    pts = [np.asarray(result["trajectory"])[:, :2]]
    if truth:
        tc = np.asarray(truth["corners"])
        ax.fill(tc[:, 0], tc[:, 1], color="0.92", zorder=0)
        ax.plot(*np.vstack([tc, tc[:1]]).T, color="0.3", lw=2.5, label="true room", zorder=1)
        pts.append(tc)
    if result.get("clusters"):
        cp = np.array([c["position"] for c in result["clusters"]])
        ax.scatter(cp[:, 0], cp[:, 1], s=8, color="tab:purple", alpha=0.5, label="image-source clusters", zorder=2)
        pts.append(cp)
    span = np.vstack(pts)
    lo, hi = span.min(axis=0) - 0.5, span.max(axis=0) + 0.5
    for k, w in enumerate(result.get("walls", [])):
        p, n = np.asarray(w["point"]), np.asarray(w["normal"])
        t = np.array([-n[1], n[0]])
        seg = np.array([p - 50 * t, p + 50 * t])
        ax.plot(
            seg[:, 0], seg[:, 1], color="tab:red", lw=0.8, ls="--", label="estimated wall lines" if k == 0 else None
        )
    if result.get("corners"):
        ec = np.asarray(result["corners"])
        ax.plot(*np.vstack([ec, ec[:1]]).T, color="tab:red", lw=1.5, label="estimated room")
        ax.plot(ec[:, 0], ec[:, 1], "o", color="tab:red", ms=5)
    # what the closure did not verify, where it is: an opening may be there
    for k, (x0, y0, x1, y1) in enumerate(result.get("unheard_stretches", [])):
        label = "wall not heard along its edge (> 1 m)" if k == 0 else None
        ax.plot([x0, x1], [y0, y1], color="tab:orange", lw=4, alpha=0.8, solid_capstyle="butt", label=label, zorder=3)
    if result.get("unshown_corners"):
        uc = np.asarray(result["unshown_corners"])
        ax.plot(uc[:, 0], uc[:, 1], "o", mfc="none", mec="tab:orange", mew=2, ms=14, label="corner not shown", zorder=3)
    # surfaces heard inside the room (furniture), where their echoes reflected: never part of the room
    for k, r in enumerate(r for r in result.get("reflectors", []) if r.get("heard_m")):
        (x0, y0), (x1, y1) = r["heard_m"]
        label = "reflector (furniture), as heard" if k == 0 else None
        ax.plot([x0, x1], [y0, y1], color="tab:brown", lw=3, solid_capstyle="butt", label=label, zorder=3)
    tr = np.asarray(result["trajectory"])
    ax.plot(tr[:, 0], tr[:, 1], "-", color="tab:blue", lw=1, label="trajectory")
    for i, sp in enumerate(result.get("stop_poses", []), start=1):
        ax.plot(sp[0], sp[1], "o", color="tab:blue", ms=4)
        ax.annotate(str(i), (sp[0], sp[1]), textcoords="offset points", xytext=(3, 3), fontsize=7, color="tab:blue")
    ax.plot(0, 0, "^", color="tab:green", ms=10, label="start (origin of the map)")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x (m), robot start frame")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper right", fontsize=8)
    if result.get("height_m") is not None:
        true_h = (truth or {}).get("height_m")
        title += f"\nheight {result['height_m']:.3f} m" + (f" (true {true_h:.3f} m)" if true_h is not None else "")
        title += f", microphone plane {result['mic_height_m']:.3f} m above the floor"
    ax.set_title(verdict(result) + title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
