"""How much the finger–finger contact results depend on the coupled solver's settings (JSON).

    python benchmarks/contact_sensitivity.py

Builds the 18 mm library on a 2 mm grid per hand (identified T42, parallel-finger preset) with
the default solver of ``t42_env.contact`` and with two changed ones, and prints the gradient
graph's largest SCCs and how much the energies of the caged contact cells moved (J):

* ``tight``: the local solver far more precise — every start and the best one solved to
  10⁻¹⁵ J instead of 10⁻⁸ / 10⁻¹³ J. This measures whether the local solve has converged.
* ``short_steps``: its trust region 2° instead of 8° and its path checked every 0.5° instead of
  2°. A local solver ends in the minimum its path leads to; this measures how much that
  depends on the path (longer steps can pass over a ridge of the energy to a lower minimum).
* ``fine_grid``: the per-cell global start's grid of each finger's configurations 31 × 19
  (5° steps) instead of 16 × 10 (10°). This measures how much the choice among local minima
  depends on where the global start looks.

It swaps module constants (and recompiles the kernels for the compile-time ones): a
measurement, not an API.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

import t42_env.contact as contact
from agents.graph import EnergyGradientGraph
from t42_env import EnergyMapLibrary, HandParams

_KERNELS = ("_path_clear", "_descend", "_refine", "_free_pair", "_free_pairs", "_refine_cells")


@contextmanager
def _settings(compiled: dict[str, float], called: dict[str, object]) -> Iterator[None]:
    """Module constants swapped for the duration: ``compiled`` ones are baked into the kernels
    (recompiled), ``called`` ones are read by ``couple_grid`` at each call."""
    globs = contact._descend.py_func.__globals__
    old_c = {k: globs[k] for k in compiled}
    old_v = {k: getattr(contact, k) for k in called}

    def apply(c: dict, v: dict) -> None:
        globs.update(c)
        for k, x in v.items():
            setattr(contact, k, x)
        if c:
            for name in _KERNELS:
                getattr(contact, name).recompile()

    apply(compiled, called)
    try:
        yield
    finally:
        apply(old_c, old_v)


def _sccs(lib: EnergyMapLibrary) -> dict:
    g = EnergyGradientGraph.from_library(lib)
    sizes = sorted((len(c) for c in g.strongly_connected_components()), reverse=True)
    return {"nodes": g.n_nodes, "top_sccs": sizes[:4]}


def _change(lib: EnergyMapLibrary, other: EnergyMapLibrary) -> dict:
    both = lib.finger_contact & lib.caged & other.caged
    signed = (other.energy - lib.energy)[both]
    change = np.abs(signed)
    return {
        "cells": int(both.sum()),
        "caged_cells_changed": int((lib.caged != other.caged).sum()),
        "contact_cell_energy_change_J": dict(zip(
            ("p50", "p90", "p99", "max"),
            np.percentile(change, [50, 90, 99, 100]).tolist(), strict=True)),
        "share_changed_over_1e-6_J": round(float(np.mean(change > 1e-6)), 5),
        # Negative: the variant finds lower minima than the default.
        "mean_signed_change_J": float(signed.mean()),
    }


VARIANTS = {
    "tight": ({}, {"TOLERANCE": 1e-15, "COARSE_TOLERANCE": 1e-15}),
    "short_steps": ({"MAX_STEP": math.radians(2.0), "PATH_STEP": math.radians(0.5)}, {}),
    "fine_grid": ({}, {"CELL_GRID": (31, 19)}),
}


def main() -> None:
    out = {}
    for name, base in (("t42", HandParams.t42()), ("parallel", HandParams.t42_parallel_estimate())):
        hand = base.replace(finger_contact=True)
        lib = EnergyMapLibrary.build(hand, 0.018, grid_spacing=0.002)
        out[name] = {"default": _sccs(lib)}
        for variant, (compiled, called) in VARIANTS.items():
            with _settings(compiled, called):
                other = EnergyMapLibrary.build(hand, 0.018, grid_spacing=0.002)
            out[name][variant] = {**_sccs(other), **_change(lib, other)}
    print(json.dumps({"benchmark": "finger_contact_solver_sensitivity", "radius_mm": 18,
                      "grid_mm": 2, "hands": out}, indent=1))


if __name__ == "__main__":
    main()
