"""Does contact friction connect the graph? The flow graph of the same hand in three worlds.

    .venv/bin/python -m experiments.friction_graph                       # ≈ 20 min, JSON
    .venv/bin/python -m experiments.friction_graph --actions-per-node 2  # ≈ 5 min
    .venv/bin/python -m experiments.friction_graph --worlds sim mujoco-frictionless mujoco

The energy model's flow graph is one-way where the real object lives (``docs/design/paper.md``).
Its maps are frictionless: a conservative energy of position cannot hold a sticking contact.
This experiment builds the flow graph (:meth:`EnergyGradientGraph.from_flow`: from each node,
one control period under an action, an edge to the node it lands nearest) of the same library in
each world — the energy flow the env simulates, the MuJoCo twin with no friction at all, the
twin with its default friction (identified by replay: pads μ = 2, a 50 g object;
``docs/friction_graph.json`` was measured with the sourced μ = 1.16 / 0.3) — on the *same*
(node, action) pairs: a seeded draw of ``--actions-per-node`` of each node's caging actions (all
of them would take the twin ≈ 1 h at 18 mm), each started as the env starts an episode (the
servos at the node's loosest caging pair, the object at rest). It reports each graph's component
structure and how often a transition from the recorded region (y 60–91 mm) moves the object away
from the palm. The twin's transitions are cached (``$T42_CACHE_DIR``) chunk by chunk, so an
interrupted run resumes where it stopped.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
import warnings
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.graph import DEFAULT_NODE_STEP, EnergyGradientGraph
from t42_env import EnergyMapLibrary, HandParams
from t42_env.dynamics import EnergyFlowDynamics, FlowParams
from t42_env.files import array_checksum, atomic_write
from t42_env.maps import default_cache_dir

WORLDS = ("sim", "mujoco-frictionless", "mujoco")
"""The worlds, by ``t42 compare --backend`` name: the energy flow without noise, the MuJoCo twin
with all friction off, the twin with its default (identified) friction."""
RECORDED_Y = (0.060, 0.091)
"""m: the recorded 18 mm … 35 mm objects' heights, 1st–99th percentile (``t42 fidelity``,
``where_the_object_lives``)."""
CHUNK = 500
"""Transitions per cache chunk of a twin world."""

Flow = Callable[[NDArray[np.int64], NDArray[np.float64]], tuple[NDArray, NDArray]]


def sampled_pairs(l_idx: NDArray[np.int64], xy: NDArray[np.float64], per_node: int,
                  seed: int) -> NDArray[np.bool_]:
    """Which of the (map, node) pairs ``from_flow`` asks for are run: ``per_node`` maps drawn
    per node (all if it has fewer), by a generator seeded with ``seed`` — the same pairs in
    every world, since they depend on the library only."""
    rng = np.random.default_rng(seed)
    keep = np.zeros(l_idx.size, dtype=bool)
    _, node = np.unique(xy, axis=0, return_inverse=True)
    node = node.ravel()
    for n in range(int(node.max()) + 1 if node.size else 0):
        at = np.flatnonzero(node == n)
        keep[rng.choice(at, size=min(per_node, at.size), replace=False)] = True
    return keep


def world_flow(library: EnergyMapLibrary, world: str, *, per_node: int, seed: int,
               progress: bool = True) -> tuple[Flow, dict[str, Any]]:
    """The ``flow`` of :meth:`EnergyGradientGraph.from_flow` in ``world`` on the sampled pairs
    (the others are reported as not held: no edge), and a dict that collects each run
    transition's start, displacement and held flag once it has run."""
    record: dict[str, Any] = {}

    def dynamics():
        if world == "sim":
            return EnergyFlowDynamics(library, FlowParams(process_noise=0.0,
                                                          observation_noise=0.0))
        from t42_env.twin.backend import make_mujoco_dynamics

        return make_mujoco_dynamics(library, FlowParams(observation_noise=0.0),
                                    frictionless=world == "mujoco-frictionless")

    def flow(l_idx: NDArray[np.int64], xy: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
        keep = sampled_pairs(l_idx, xy, per_node, seed)
        run = np.flatnonzero(keep)
        out = np.array(xy, dtype=float)
        held = np.zeros(l_idx.size, dtype=bool)
        dyn = dynamics()
        # A twin's transitions are its parameters' too: a changed default must not reuse them.
        twin = None if world == "sim" else dataclasses.asdict(dyn.twin.params)
        key = hashlib.sha256(json.dumps([library.key, world, per_node, seed, twin]).encode())
        store = (None if world == "sim"
                 else default_cache_dir() / f"friction_graph_{key.hexdigest()[:16]}")
        moved, still = _run(dyn, l_idx[run], xy[run], store, progress, world)
        out[run], held[run] = moved, still
        record.update(start=xy[run], landing=moved, held=still)
        return out, held

    return flow, record


def _run(dyn: Any, maps: NDArray[np.int64], xy: NDArray[np.float64], store: Path | None,
         progress: bool, label: str) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Each transition: reset at xy[k] (the env's start rule), apply maps[k] for one period.
    With ``store``, chunks already saved there are loaded instead of run again."""
    landing, held = np.empty_like(xy), np.zeros(len(xy), dtype=bool)
    chunks = range(0, len(xy), CHUNK)
    if progress:
        from tqdm.auto import tqdm

        chunks = tqdm(chunks, desc=label, unit="chunk", file=sys.stderr)
    rng = np.random.default_rng(0)  # unused by noise-free backends, required by reset
    for start in chunks:
        part = slice(start, start + CHUNK)
        path = None if store is None else store / f"{start}.npz"
        # A chunk is keyed by the transitions it holds (its maps and starts) and checksummed.
        key = array_checksum(maps[part], xy[part])
        if path is not None and path.exists():
            try:
                with np.load(path, allow_pickle=False) as saved:
                    got_l, got_h = saved["landing"], saved["held"]
                    if str(saved["key"]) != key:
                        raise ValueError("stored for other transitions")
                    if str(saved["checksum"]) != array_checksum(got_l, got_h):
                        raise ValueError("fails its checksum")
                landing[part], held[part] = got_l, got_h
                continue
            except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
                warnings.warn(f"rerunning twin transitions: cached chunk {path} unusable "
                              f"({exc})", stacklevel=2)
        for k in range(*part.indices(len(xy))):
            obs = (dyn.reset(xy[k], rng), dyn.apply(int(maps[k])))[1]
            landing[k], held[k] = np.asarray(obs.position), bool(obs.caged)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_write(path) as tmp, open(tmp, "wb") as f:
                np.savez(f, landing=landing[part], held=held[part], key=np.array(key),
                         checksum=np.array(array_checksum(landing[part], held[part])))
    dyn.close()
    return landing, held


def graph_report(graph: EnergyGradientGraph, record: dict[str, Any],
                 node_step: float) -> dict[str, object]:
    """Component structure of ``graph`` and the recorded region's upward transitions."""
    sizes = sorted((len(c) for c in graph.strongly_connected_components()), reverse=True)
    up = graph.positions[graph.dst, 1] - graph.positions[graph.src, 1]
    start, landing, held = record["start"], record["landing"], record["held"]
    region = held & (start[:, 1] >= RECORDED_Y[0]) & (start[:, 1] <= RECORDED_Y[1])
    dy = landing[region, 1] - start[region, 1]
    return {
        "nodes": graph.n_nodes, "edges": graph.n_edges,
        "largest_scc": sizes[0] if sizes else 0,
        "largest_scc_share": sizes[0] / graph.n_nodes if graph.n_nodes else 0.0,
        "next_scc": sizes[1] if len(sizes) > 1 else 0,
        "top_sccs": sizes[:5],
        "upward_edge_share": float(np.mean(up > 0.5 * node_step)) if up.size else 0.0,
        "transitions": int(held.size), "held_share": float(held.mean()) if held.size else 0.0,
        "recorded_region": {
            "transitions": int(region.sum()),
            "up_gt_1mm": float(np.mean(dy > 1e-3)) if dy.size else None,
            "down_gt_1mm": float(np.mean(dy < -1e-3)) if dy.size else None,
            "dy_median_mm": 1e3 * float(np.median(dy)) if dy.size else None,
        },
    }


def world_graphs(library: EnergyMapLibrary, worlds: Sequence[str] = WORLDS, *,
                 per_node: int = 8, seed: int = 0, node_step: float = DEFAULT_NODE_STEP,
                 progress: bool = True) -> dict[str, tuple[EnergyGradientGraph, dict]]:
    """Each world's flow graph and its transitions (:func:`world_flow`), on the same sampled
    (node, action) pairs."""
    for w in worlds:
        if w not in WORLDS:
            raise ValueError(f"unknown world {w!r}; choose from {', '.join(WORLDS)}")
    if per_node < 1:
        raise ValueError(f"actions per node must be ≥ 1, got {per_node}")
    out = {}
    for w in worlds:
        flow, record = world_flow(library, w, per_node=per_node, seed=seed, progress=progress)
        out[w] = (EnergyGradientGraph.from_flow(library, flow, node_step=node_step), record)
    return out


def friction_graphs(library: EnergyMapLibrary, worlds: Sequence[str] = WORLDS, *,
                    per_node: int = 8, seed: int = 0, node_step: float = DEFAULT_NODE_STEP,
                    progress: bool = True,
                    graphs: dict[str, tuple[EnergyGradientGraph, dict]] | None = None
                    ) -> dict[str, object]:
    """One :func:`graph_report` per world (``graphs``: :func:`world_graphs`' result, if the
    caller has it)."""
    graphs = graphs if graphs is not None else world_graphs(
        library, worlds, per_node=per_node, seed=seed, node_step=node_step, progress=progress)
    return {"radius_m": library.object_radius, "actions_per_node": per_node, "seed": seed,
            "node_step_m": node_step, "finger_contact": library.hand.finger_contact,
            "worlds": {w: graph_report(g, rec, node_step) for w, (g, rec) in graphs.items()}}


def plot_friction_graphs(library: EnergyMapLibrary,
                         graphs: dict[str, tuple[EnergyGradientGraph, dict]],
                         out: str | Path) -> str:
    """One panel per world: the caged workspace (grey), the largest SCC of its flow graph and
    the band the recorded object lives in (y 60–91 mm)."""
    from experiments.drawing import plt, save, workspace_axes_mm

    titles = {"sim": "energy flow (the env)", "mujoco-frictionless": "MuJoCo twin, no friction",
              "mujoco": "MuJoCo twin, pad friction"}
    fig, axes = plt.subplots(1, len(graphs), figsize=(5.0 * len(graphs), 2.6), dpi=120,
                             squeeze=False)
    x, y = np.meshgrid(library.xs * 1e3, library.ys * 1e3, indexing="ij")
    for ax, (w, (g, _)) in zip(axes[0], graphs.items(), strict=True):
        ax.contourf(x, y, library.caged_any.astype(float), levels=[0.5, 1.5], colors=["#eeeeee"])
        for band in RECORDED_Y:
            ax.axhline(band * 1e3, color="k", lw=0.8, ls="--")
        comps = sorted(g.strongly_connected_components(), key=len, reverse=True)
        if comps:
            p = g.positions[comps[0]] * 1e3
            ax.scatter(p[:, 0], p[:, 1], s=4, c="tab:blue", lw=0,
                       label=f"largest SCC: {len(comps[0])} of {g.n_nodes} nodes")
            ax.legend(loc="upper right", fontsize=7)
        workspace_axes_mm(ax, f"{titles.get(w, w)}")
    fig.suptitle(f"{library.object_radius * 1e3:g} mm flow graphs on the same (node, action) "
                 f"pairs; dashed: the recorded object's band", fontsize=9)
    fig.tight_layout()
    return save(fig, out)


def main(argv: Sequence[str] | None = None) -> int:
    from experiments.inputs import positive_int, radius_mm, random_seed

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius-mm", type=radius_mm, default=18.0)
    ap.add_argument("--actions-per-node", type=positive_int, default=8)
    ap.add_argument("--seed", type=random_seed, default=0)
    ap.add_argument("--worlds", nargs="+", choices=WORLDS, default=list(WORLDS))
    ap.add_argument("-o", "--output", default=None, help="also write the JSON here")
    ap.add_argument("--plot", default=None, metavar="FILE",
                    help="also draw each world's largest SCC over the workspace (PNG)")
    args = ap.parse_args(argv)
    library, _ = EnergyMapLibrary.cached(HandParams.t42(), args.radius_mm * 1e-3)
    graphs = world_graphs(library, args.worlds, per_node=args.actions_per_node, seed=args.seed)
    report = friction_graphs(library, per_node=args.actions_per_node, seed=args.seed,
                             graphs=graphs)
    text = json.dumps(report, indent=1)
    if args.output:
        Path(args.output).write_text(text + "\n")
    if args.plot:
        print(plot_friction_graphs(library, graphs, args.plot), file=sys.stderr)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
