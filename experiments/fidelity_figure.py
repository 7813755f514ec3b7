"""Real object positions over the model's caged workspace and its largest SCCs (``t42 plot
fidelity``): where the recorded T42 moved the object, and where the model's graph connects."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from agents.graph import EnergyGradientGraph
from t42_env import EnergyMapLibrary, HandParams
from t42_env.recordings import Recording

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
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out
