"""Shared matplotlib helpers for the offline tools: the Agg backend (no display needed), one
figure style, and PNGs written atomically like every other output.

matplotlib is imported on the first figure, not with this module: the command-line tools and
the session processes import this module, and most of their runs draw nothing (pyplot alone
costs a few tenths of a second at every start)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from eha_common.fileio import atomic_path


def pyplot():
    """matplotlib.pyplot on the Agg backend (headless: CI and the bench machine have no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt

BEFORE_STYLE = {"color": "tab:blue", "lw": 0.9, "label": "before optimisation"}
AFTER_STYLE = {"color": "tab:red", "lw": 0.9, "label": "after optimisation"}


def new_figure(nrows: int = 1, ncols: int = 1, *, width_in: float = 7.0, height_in: float = 3.6):
    fig, axes = pyplot().subplots(nrows, ncols, figsize=(width_in, height_in * nrows), squeeze=False)
    return fig, axes


def save_png(fig, path: str | Path, dpi: int = 110) -> Path:
    """Write the figure as PNG through a temporary file, then close it."""
    path = Path(path)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    pyplot().close(fig)
    return path


def before_after_series(path: str | Path, t_s: np.ndarray, before: np.ndarray, after: np.ndarray, *,
                        title: str, ylabel: str, rms_unit: str, window_s: tuple[float, float] | None = None) -> Path:
    """One response curve before and after optimisation (paper Figures 9-11, 13-14), with the
    RMS of each in the legend."""
    fig, axes = new_figure()
    ax = axes[0][0]
    sel = slice(None)
    if window_s is not None:
        sel = (t_s >= window_s[0]) & (t_s <= window_s[1])
    for data, style in ((before, BEFORE_STYLE), (after, AFTER_STYLE)):
        rms = float(np.sqrt(np.mean(np.square(data))))
        ax.plot(t_s[sel], data[sel], **{**style, "label": f"{style['label']} (RMS {rms:.4g} {rms_unit})"})
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    return save_png(fig, path)


def sweep_panels(path: str | Path, x: np.ndarray, *, xlabel: str, title: str,
                 left: Sequence[tuple[str, np.ndarray]], right: Sequence[tuple[str, np.ndarray]],
                 left_title: str, right_title: str) -> Path:
    """Two panels over one swept parameter (paper Figures 6-8: (a) damping, (b) regeneration).
    Each curve gets its own y axis (twin) because the indicators have different units."""
    fig, axes = new_figure(1, 2, width_in=11.0, height_in=3.8)
    for ax, curves, sub in ((axes[0][0], left, left_title), (axes[0][1], right, right_title)):
        colours = ("tab:blue", "tab:red")
        handles = []
        host = ax
        for i, (label, y) in enumerate(curves):
            target = host if i == 0 else host.twinx()
            (h,) = target.plot(x, y, "o-", color=colours[i % 2], ms=3, label=label)
            target.set_ylabel(label, color=colours[i % 2])
            handles.append(h)
        host.set_xlabel(xlabel)
        host.set_title(sub)
        host.grid(True, alpha=0.3)
        host.legend(handles=handles, loc="best", fontsize=8)
    fig.suptitle(title)
    return save_png(fig, path)
