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
    fig, axes = plt.subplots(n_mics, 1, figsize=(11, 2.2 * n_mics), sharex=True)
    t_ms = np.arange(rirs.shape[1]) / fs * 1e3
    for m, ax in enumerate(np.atleast_1d(axes)):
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
    np.atleast_1d(axes)[0].legend(handles=handles, loc="upper right", fontsize=8, ncol=4)
    np.atleast_1d(axes)[-1].set_xlabel("time after emission (ms); y clipped to show the echoes")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
