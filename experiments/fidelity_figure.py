"""Figures of how the model meets the recordings: real object positions over the model's caged
workspace and its largest SCCs (``t42 plot fidelity``), and recorded against replayed object
tracks (``t42 plot replay``)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from agents.graph import EnergyGradientGraph
from experiments.drawing import save_laid_out
from t42_env import EnergyMapLibrary, HandParams
from t42_env.recordings import Recording
from t42_env.replay import Prediction, ReplayWindows

REPLAY_TRACK_EVERY = 5
"""Window starts (of 2 s each) between drawn replays: one 10 s replay every 10 s."""

_SCC_COLOURS = ("tab:blue", "tab:orange", "tab:green")


def plot_fidelity(
    hand: HandParams,
    recordings: Sequence[Recording],
    out: str | Path,
    *,
    radius: float = 0.0175,
    reference: HandParams | None = None,
) -> Path:
    """Panels (the identified ``hand`` and, if given, a ``reference`` hand): the caged workspace
    of the 100-map library for ``radius`` (m), its three largest SCCs, and the recorded object
    positions of the recordings whose object has that radius."""
    hands = [("model", hand)] + ([("reference", reference)] if reference is not None else [])
    real = [r.object_xy for r in recordings if abs(r.object_radius - radius) < 1e-6]
    pts = np.concatenate(real) * 1e3 if real else np.zeros((0, 2))
    fig, axes = plt.subplots(1, len(hands), figsize=(6.2 * len(hands), 5.0), dpi=120,
                             squeeze=False)
    for ax, (label, h) in zip(axes[0], hands, strict=True):
        lib, _ = EnergyMapLibrary.cached(h, radius)
        g = EnergyGradientGraph.from_library(lib)
        X, Y = np.meshgrid(lib.xs * 1e3, lib.ys * 1e3, indexing="ij")
        ax.contourf(X, Y, lib.caged_any.astype(float), levels=[0.5, 1.5], colors=["#eeeeee"])
        ax.contour(X, Y, lib.caged_any.astype(float), levels=[0.5], colors="#999999",
                   linewidths=0.8)
        comps = sorted(g.strongly_connected_components(), key=len, reverse=True)[:3]
        for k, c in enumerate(comps):
            p = g.positions[c] * 1e3
            ax.scatter(p[:, 0], p[:, 1], s=5, c=_SCC_COLOURS[k], lw=0,
                       label=f"SCC {k + 1}: {len(c)} of {g.n_nodes} nodes")
        if len(pts):
            ax.scatter(pts[::5, 0], pts[::5, 1], s=1, c="k", alpha=0.4, lw=0,
                       label=f"recorded object ({len(real)} runs)")
        b = h.base_half_separation * 1e3
        ax.plot([-b, b], [0, 0], "ks-", ms=5)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_title(f"{label}: b = {b:.1f} mm, outward limit "
                     f"{np.degrees(h.proximal_min_angle):.0f}°, R = {radius * 1e3:g} mm",
                     fontsize=9)
        ax.legend(fontsize=7, loc="lower right", markerscale=3)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    return save_laid_out(fig, out)


def plot_replay(
    windows: Sequence[ReplayWindows], predictions: dict[str, Sequence[Prediction]],
    out: str | Path, *, names: Sequence[str] = ("world", "frictionless"),
    every: int = REPLAY_TRACK_EVERY,
) -> Path:
    """One panel per recording: the recorded object track (black) and, from every
    ``every``-th window start, each named predictor's open-loop replay of the longest horizon
    (its end marked), in mm over the hand frame."""
    n = len(windows)
    cols = min(n, 3)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.4 * rows), dpi=110,
                             squeeze=False)
    colours = dict(zip(names, ("tab:blue", "tab:red", "tab:green", "tab:purple"), strict=False))
    for ax, (r, win) in zip(axes.ravel(), enumerate(windows), strict=False):
        rec = win.recording
        ax.plot(rec.object_xy[:, 0] * 1e3, rec.object_xy[:, 1] * 1e3, "k-", lw=0.8,
                label="recorded object")
        for name in names:
            if name not in predictions:
                continue
            pos, held = predictions[name][r]
            for k in range(0, win.n_windows, every):
                m = int(win.length[k])
                track = pos[k, : m + 1] * 1e3
                ax.plot(track[:, 0], track[:, 1], "-", color=colours[name], lw=0.9, alpha=0.8,
                        label=name if k == 0 else None)
                ax.plot(track[-1, 0], track[-1, 1], "o" if held[k, m] else "x", ms=3,
                        color=colours[name])
        ax.set_aspect("equal")
        ax.set_title(f"{rec.name} (R = {rec.object_radius * 1e3:g} mm)", fontsize=9)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.legend(fontsize=7, loc="lower right")
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    # Two lines: one panel (a single held-out run) is narrower than the title in one.
    fig.suptitle("Open-loop replay of the held-out runs\n10 s windows from the recorded start "
                 "(o: still held, x: dropped)", fontsize=10)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    return save_laid_out(fig, out)
