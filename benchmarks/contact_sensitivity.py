"""How much the finger–finger contact results depend on the coupled search's resolution (JSON).

    python benchmarks/contact_sensitivity.py

Builds the 18 mm library on a 2 mm grid twice per hand (identified T42, parallel-finger preset):
with the default search of ``t42_env.contact`` and with a finer one (the 24 two-joint moves added
to the 8 single-joint ones, last step 0.0625° instead of 0.25°), and prints the gradient graph's
largest SCCs and how much the energies of the caged contact cells moved (J). It swaps module
constants and recompiles the kernels: a measurement, not an API.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np

import t42_env.contact as contact
from agents.graph import EnergyGradientGraph
from t42_env import EnergyMapLibrary, HandParams

_KERNELS = ("_refine", "_free_pair", "_free_pairs", "_refine_cells")


def _set_search(directions: np.ndarray, final_step: float) -> None:
    contact._DIRECTIONS = directions
    contact._refine.py_func.__globals__["FINAL_STEP"] = final_step
    for name in _KERNELS:
        getattr(contact, name).recompile()


def _sccs(lib: EnergyMapLibrary) -> dict:
    g = EnergyGradientGraph.from_library(lib)
    sizes = sorted((len(c) for c in g.strongly_connected_components()), reverse=True)
    return {"nodes": g.n_nodes, "top_sccs": sizes[:4]}


def main() -> None:
    default_dirs, default_final = contact._DIRECTIONS.copy(), contact.FINAL_STEP
    two = [d for d in itertools.product((-1.0, 0.0, 1.0), repeat=4) if sum(map(abs, d)) == 2]
    fine_dirs = np.vstack([default_dirs, np.array(two)])
    out = {}
    for name, base in (("t42", HandParams.t42()), ("parallel", HandParams.t42_parallel_estimate())):
        hand = base.replace(finger_contact=True)
        lib = EnergyMapLibrary.build(hand, 0.018, grid_spacing=0.002)
        _set_search(fine_dirs, math.radians(0.0625))
        fine = EnergyMapLibrary.build(hand, 0.018, grid_spacing=0.002)
        _set_search(default_dirs, default_final)
        both = lib.finger_contact & lib.caged & fine.caged
        change = np.abs(fine.energy - lib.energy)[both]
        out[name] = {
            "default_search": _sccs(lib),
            "finer_search": _sccs(fine),
            "contact_cell_energy_change_J": dict(zip(
                ("p50", "p90", "p99", "max"),
                np.percentile(change, [50, 90, 99, 100]).round(4).tolist(), strict=True)),
        }
    print(json.dumps({"benchmark": "finger_contact_search_sensitivity", "radius_mm": 18,
                      "grid_mm": 2, "hands": out}, indent=1))


if __name__ == "__main__":
    main()
