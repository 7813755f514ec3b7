"""Does any spring candidate of ``t42 identify`` connect the graph? For each candidate: the
largest SCC share of its 18 mm gradient graph and the heights of its maps' energy minima.

    .venv/bin/python -m experiments.compliance_graphs          # 27 candidates, ≈ 1 min, JSON
"""

from __future__ import annotations

import json

import numpy as np

from agents.graph import EnergyGradientGraph
from t42_env import EnergyMapLibrary, HandParams
from t42_env.identification import compliance_candidates


def candidate_graphs(hand: HandParams, *, radius: float = 0.018, grid_spacing: float = 0.002
                     ) -> list[dict[str, object]]:
    """One row per compliance candidate around ``hand``: its change, the largest SCC's share of
    the nodes and the range of the 100 maps' energy-minimum heights (m)."""
    rows = []
    for change, h in compliance_candidates(hand):
        lib = EnergyMapLibrary.build(h, radius, grid_spacing=grid_spacing)
        g = EnergyGradientGraph.from_library(lib)
        largest = max(len(c) for c in g.strongly_connected_components())
        energy = np.where(np.isfinite(lib.energy), lib.energy, np.inf).reshape(lib.n_maps, -1)
        k = np.argmin(energy, axis=1)
        has = np.isfinite(energy[np.arange(lib.n_maps), k])
        heights = np.tile(lib.ys, lib.xs.size)[k[has]]
        rows.append({**change, "largest_scc_share": largest / g.n_nodes,
                     "minima_y_m": [float(heights.min()), float(heights.max())]})
    return rows


def main() -> None:
    rows = candidate_graphs(HandParams.t42())
    shares = [r["largest_scc_share"] for r in rows]
    print(json.dumps({"candidates": rows, "largest_scc_share_range": [min(shares), max(shares)],
                      "highest_minimum_y_m": max(r["minima_y_m"][1] for r in rows)}, indent=1))


if __name__ == "__main__":
    main()
