"""Fig. 1 of the paper: an energy map, its gradient arrows and the hand around the object."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from experiments.drawing import MM, draw_hand, draw_object, plt, save, workspace_axes_mm
from t42_env.energy import hand_equilibrium
from t42_env.maps import EnergyMapLibrary


def caged_position_under(lib: EnergyMapLibrary, l: int) -> np.ndarray:
    """A representative caged position of map ``l``: the caged node nearest the caged region's
    centroid (m)."""
    i, j = np.nonzero(lib.caged[l])
    if i.size == 0:
        raise ValueError(f"map {l} cages the object nowhere")
    pts = np.stack([lib.xs[i], lib.ys[j]], axis=-1)
    return pts[np.argmin(np.linalg.norm(pts - pts.mean(axis=0), axis=1))]


def plot_energy_map(
    lib: EnergyMapLibrary,
    actuation: ArrayLike,
    path: str,
    *,
    object_xy: ArrayLike | None = None,
    arrow_step: float = 0.004,
) -> str:
    """Write Fig. 1 for ``actuation`` to ``path``: energy contours (J) over the workspace (mm),
    the grid of γ arrows every ``arrow_step`` m and the hand at equilibrium around the object."""
    l = lib.map_index(actuation)
    xy = caged_position_under(lib, l) if object_xy is None else np.asarray(object_xy, float)
    if not lib.is_caged(l, xy):
        raise ValueError(f"the object at {np.round(xy * MM, 1).tolist()} mm is not caged there")
    eq = hand_equilibrium(lib.hand, lib.object_radius, xy[None], lib.actuations[l])

    fig, ax = plt.subplots(figsize=(6.0, 6.4))
    X, Y = np.meshgrid(lib.xs * MM, lib.ys * MM, indexing="ij")
    cs = ax.contourf(X, Y, lib.energy[l], levels=24, cmap="viridis")
    ax.contour(X, Y, lib.energy[l], levels=24, colors="k", linewidths=0.3, alpha=0.5)
    fig.colorbar(cs, ax=ax, label="energy M (J)", shrink=0.8)
    s = max(1, round(arrow_step / lib.grid_spacing))
    g = lib.gradient[l][:, ::s, ::s]
    norm = np.hypot(g[0], g[1])
    with np.errstate(invalid="ignore", divide="ignore"):
        u, v = g[0] / norm, g[1] / norm  # direction only; magnitude spans orders of magnitude
    ax.quiver(X[::s, ::s], Y[::s, ::s], u, v, color="tab:red", scale=40, width=0.003)
    draw_hand(ax, lib.hand, eq.q_left[0], eq.q_right[0])
    draw_object(ax, xy, lib.object_radius)
    (x0, x1), (_, y1) = lib.bounds
    reach = lib.hand.finger_length * MM
    ax.set_xlim(x0 * MM - 25, x1 * MM + 25)
    ax.set_ylim(-8, max(y1 * MM, reach) + 15)
    a = lib.actuations[l]
    workspace_axes_mm(
        ax,
        f"Energy map, actuation [{a[0]:.1f}, {a[1]:.1f}], R = {lib.object_radius * MM:.0f} mm\n"
        "arrows: direction of γ = −∇M",
    )
    return save(fig, path)
