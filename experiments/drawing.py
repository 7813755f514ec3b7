"""Matplotlib helpers shared by the figures: the hand, the object, workspace axes in mm."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # figures are files; never open a window

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Circle, Polygon
from numpy.typing import NDArray

from experiments.inputs import image_path
from t42_env.hand import LEFT, RIGHT, HandParams, finger_points

MM = 1e3  # metres → millimetres on every axis


def capsule_outline(a: NDArray, b: NDArray, half_thickness: float, n: int = 12) -> NDArray:
    """Polygon (k, 2) of a capsule around segment a→b (same units as the inputs)."""
    d = b - a
    ang = np.arctan2(d[1], d[0])
    t1 = np.linspace(ang + np.pi / 2, ang + 3 * np.pi / 2, n)
    t2 = np.linspace(ang - np.pi / 2, ang + np.pi / 2, n)
    cap_a = a + half_thickness * np.stack([np.cos(t1), np.sin(t1)], axis=-1)
    cap_b = b + half_thickness * np.stack([np.cos(t2), np.sin(t2)], axis=-1)
    return np.concatenate([cap_a, cap_b])


def draw_hand(
    ax: Axes, hand: HandParams, q_left: NDArray, q_right: NDArray, *, color: str = "0.35"
) -> None:
    """Draw both fingers (capsules, joints) and the palm, in mm."""
    for side, q in ((LEFT, q_left), (RIGHT, q_right)):
        base, joint, tip = finger_points(hand, side, q[0], q[1])
        for a, b in ((base, joint), (joint, tip)):
            outline = capsule_outline(a * MM, b * MM, hand.link_half_thickness * MM)
            ax.add_patch(Polygon(outline, closed=True, fc=color, ec="k", alpha=0.55, lw=0.8))
        ax.plot(*(np.array([base, joint, tip]) * MM).T, "k.-", lw=0.8, ms=4)
    b = hand.base_half_separation * MM
    ax.plot([-b - 15, b + 15], [0, 0], color="k", lw=3)  # palm


def draw_object(ax: Axes, xy: NDArray, radius: float, **style) -> None:
    """Draw the cylinder (a disk in the plane) at ``xy`` (m)."""
    kw = {"fc": "tab:orange", "ec": "k", "alpha": 0.8, "zorder": 5} | style
    ax.add_patch(Circle(tuple(np.asarray(xy) * MM), radius * MM, **kw))


def workspace_axes_mm(ax: Axes, title: str = "") -> None:
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    if title:
        ax.set_title(title)


def save(fig: plt.Figure, path: str | os.PathLike[str], *, dpi: float | str = 130,
         bbox_inches: str | None = "tight") -> str:
    """Save and close a figure; returns the path written (``.png`` added when ``path`` has no
    suffix, as Matplotlib does)."""
    out = image_path(path)
    fig.savefig(out, dpi=dpi, bbox_inches=bbox_inches)
    plt.close(fig)
    return str(out)


def save_laid_out(fig: plt.Figure, path: str | os.PathLike[str]) -> Path:
    """Lay out (``tight_layout``), save at the figure's own dpi, unclipped, and close a figure
    whose panels fill its canvas; returns the path written (as :func:`save`)."""
    fig.tight_layout()
    return Path(save(fig, path, dpi="figure", bbox_inches=None))
