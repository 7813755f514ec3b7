"""``t42 sweep SPEC``: a design study over hand parameters, object radius, graph ε and node
spacing, one independent task per point (serial or on Ray, :mod:`experiments.parallel`).

A spec is a JSON or YAML mapping::

    grid:                       # every combination of these values (optional)
      base_half_separation_mm: [22, 26, 30]
      proximal_min_angle_deg: [-70, -61, -50]
      radius_mm: [18, 22, 27]
    points:                     # and/or an explicit list of points (optional)
      - {radius_mm: 18, epsilon_deg: 30}
    fixed: {grid_mm: 2}         # merged into every point (optional)
    agents: [graph]             # baselines of agents.registry.BASELINES (default: graph)
    episodes: 50                # tasks per point (default 50)
    task_seed: 0                # the task set's seed (default 0)
    task_set: reachable         # or "unrestricted" (default reachable)
    heatmap: {x: base_half_separation_mm, y: proximal_min_angle_deg}   # optional

A point's parameters are ``radius_mm`` (18), ``grid_mm`` (the map grid, 1), ``node_mm`` (the
graph's node spacing, max(2, grid_mm)), ``epsilon_deg`` (22.5) and any field of
:class:`~t42_env.hand.HandParams` — in SI under its own name, or in mm / degrees as
``NAME_mm`` (lengths) / ``NAME_deg`` (angles); everything else is the identified
``HandParams.t42()``, with the fields it *defines* by others kept so (:func:`defined_hand`:
the tendon zero follows the outward limit, the actuator travel the tendon's take-up). Each
point builds or loads its library from the shared cache (:meth:`EnergyMapLibrary.cached`: one
builder per library, others wait on its lock), builds the
paper's graph (:meth:`EnergyGradientGraph.from_library`) and evaluates the agents on one seeded
task set drawn on that graph (:mod:`agents.evaluation`). A point whose physics fails — the
object does not fit, is caged nowhere, or no start has a reachable goal — is a row with
``error`` set, not a failed sweep.

Results are keyed by every parameter of the point (and the energy model's version), so a rerun
or an interrupted sweep computes only what is missing.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments.inputs import MM_PER_M, error_text, float_range, grid_mm
from experiments.parallel import ResultStore, parameter_key, run_tasks
from t42_env.hand import HandParams
from t42_env.memory import MemoryBudgetError

SWEEP_VERSION = 2
"""Bump when what a point computes changes (then every stored row is recomputed)."""
DEFAULT_EPISODES = 50
SPEC_KEYS = ("grid", "points", "fixed", "agents", "episodes", "task_seed", "task_set",
             "heatmap")
KNOBS = ("radius_mm", "grid_mm", "node_mm", "epsilon_deg")
"""A point's non-hand parameters (mm and degrees, as the CLI's flags)."""
_KNOB_TYPES = {
    "radius_mm": float_range(0.0, math.inf, unit="mm"),
    "grid_mm": grid_mm,
    "node_mm": float_range(1.0, 10.0, unit="mm", low_open=False),
    "epsilon_deg": float_range(0.0, 180.0, unit="degrees"),
}
_HAND_FIELDS = {f.name: f for f in dataclasses.fields(HandParams)}
_LENGTHS = tuple(n for n in _HAND_FIELDS
                 if n.endswith(("_length", "_thickness", "_separation", "_radius")))
_ANGLES = tuple(n for n in _HAND_FIELDS if n.endswith(("_angle", "_zero")))
AGENT_METRICS = ("success_rate", "success_ci95", "mean_steps", "drop_rate", "no_path_rate",
                 "timeout_rate", "decision_ms")
GRAPH_METRICS = ("n_nodes", "n_edges", "n_scc", "largest_scc_fraction",
                 "reachable_pair_fraction")
VOLATILE = ("seconds", "cpu_seconds", "library_cache_hit")
"""Columns that differ between two runs of the same point (wall and CPU times of the task, what
the cache held); so do the agents' ``*.decision_ms``."""


# ---------------------------------------------------------------------------- the spec
@dataclass(frozen=True)
class Point:
    """One sweep point: ``label`` the parameters as the spec gave them (its units), the rest
    resolved (SI)."""

    label: dict[str, Any]
    hand: HandParams
    object_radius: float
    grid_spacing: float
    node_step: float
    epsilon: float
    agents: tuple[str, ...]
    episodes: int
    task_seed: int
    reachable: bool
    cache_dir: str | None = None

    @property
    def key(self) -> str:
        """Hash of everything that decides the point's result (not where the cache lives)."""
        from t42_env.maps import MODEL_VERSION

        return parameter_key({
            "sweep_version": SWEEP_VERSION, "model_version": MODEL_VERSION,
            "hand": dataclasses.asdict(self.hand), "object_radius": self.object_radius,
            "grid_spacing": self.grid_spacing, "node_step": self.node_step,
            "epsilon": self.epsilon, "agents": sorted(self.agents), "episodes": self.episodes,
            "task_seed": self.task_seed, "reachable": self.reachable,
        })


@dataclass(frozen=True)
class Spec:
    """A parsed sweep: its points (in order) and the heat map's axes (label keys or None)."""

    points: tuple[Point, ...]
    agents: tuple[str, ...]
    heatmap: tuple[str, str] | None


def load_spec_file(path: str | Path) -> dict[str, Any]:
    """The mapping in a JSON (``.json``) or YAML (``.yaml``/``.yml``) file; ``ValueError``
    naming the file for anything unreadable."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ValueError(f"spec {path}: cannot read it ({exc.strerror or exc})") from exc
    if p.suffix.lower() in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:
            raise ValueError(f"spec {path}: reading YAML needs PyYAML (`pip install pyyaml`, "
                             "part of the ray extra); or write the spec as JSON") from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ValueError(f"spec {path}: not valid YAML ({exc})") from exc
    elif p.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"spec {path}: not valid JSON ({exc})") from exc
    else:
        raise ValueError(f"spec {path}: expected a .json, .yaml or .yml file")
    if not isinstance(data, dict):
        raise ValueError(f"spec {path}: expected a mapping with keys {', '.join(SPEC_KEYS)}")
    return data


def _fail(where: str, message: str) -> ValueError:
    return ValueError(f"{where}: {message}")


def _number(where: str, name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _fail(where, f"{name} must be a finite number, got {value!r}")
    return float(value)


def _hand_value(where: str, name: str, value: Any) -> tuple[str, Any]:
    """(HandParams field, SI value) of one spec entry ``name: value``."""
    if name in _HAND_FIELDS:
        kind = _HAND_FIELDS[name].type
        if kind in ("bool", bool):
            if not isinstance(value, bool):
                raise _fail(where, f"{name} must be true or false, got {value!r}")
            return name, value
        if kind in ("str", str):
            if not isinstance(value, str):
                raise _fail(where, f"{name} must be a string, got {value!r}")
            return name, value
        return name, _number(where, name, value)
    for suffix, fields, scale in (("_mm", _LENGTHS, 1 / MM_PER_M), ("_deg", _ANGLES,
                                                                      math.pi / 180)):
        base = name.removesuffix(suffix)
        if name.endswith(suffix) and base in fields:
            return base, _number(where, name, value) * scale
    rest = ", ".join(n for n in _HAND_FIELDS if n not in _LENGTHS + _ANGLES)
    raise _fail(where, f"unknown parameter {name!r}; a point takes {', '.join(KNOBS)}, and "
                       "HandParams fields in SI, or as NAME_mm (lengths: "
                       f"{', '.join(_LENGTHS)}) or NAME_deg (angles: {', '.join(_ANGLES)}); "
                       f"the others: {rest}")


FOLLOWS = {"proximal_tendon_zero": "proximal_min_angle", "distal_tendon_zero": "distal_rest_angle"}
"""Fields *defined* by another (``HandParams``' docs): the tendon is just taut at a = 0 with the
proximal joint at its outward limit and the distal one at rest. Unless a point sets them, they
follow."""
_TRAVEL_INPUTS = ("proximal_min_angle", "proximal_max_angle", "distal_max_angle",
                  "proximal_tendon_zero", "distal_tendon_zero", "proximal_pulley_radius",
                  "distal_pulley_radius", "spool_radius")


def defined_hand(changes: Mapping[str, Any]) -> HandParams:
    """``HandParams.t42()`` with ``changes`` (SI) and the fields defined by them kept so: the
    tendon zeros (:data:`FOLLOWS`) and ``actuator_travel`` (a = 1 takes the tendon up to both
    joint limits), each unless given. ``ValueError`` from the parameters' own checks."""
    changes = dict(changes)
    for field, source in FOLLOWS.items():
        if source in changes and field not in changes:
            changes[field] = changes[source]
    hand = HandParams.t42().replace(**changes)
    if "actuator_travel" not in changes and any(k in changes for k in _TRAVEL_INPUTS):
        take_up = hand.tendon_angle(hand.proximal_max_angle, hand.distal_max_angle)
        hand = hand.replace(actuator_travel=float(take_up))
    return hand


def make_point(values: Mapping[str, Any], *, where: str, agents: tuple[str, ...],
               episodes: int, task_seed: int, reachable: bool,
               cache_dir: str | None = None) -> Point:
    """Resolve one point's ``values`` (spec names and units); ``ValueError`` starting with
    ``where`` and naming the parameter for anything wrong."""
    knobs: dict[str, float] = {}
    changes: dict[str, Any] = {}
    for name, value in values.items():
        if not isinstance(name, str):
            raise _fail(where, f"parameter names must be strings, got {name!r}")
        if name in _KNOB_TYPES:
            try:
                knobs[name] = _KNOB_TYPES[name](str(_number(where, name, value)))
            except argparse.ArgumentTypeError as exc:
                raise _fail(where, f"{name} {exc}") from None
            continue
        field, si = _hand_value(where, name, value)
        if field in changes:
            raise _fail(where, f"{field} is given twice ({name} and another spelling)")
        changes[field] = si
    try:
        hand = defined_hand(changes)
    except (ValueError, TypeError) as exc:
        raise _fail(where, error_text(exc)) from None
    grid = knobs.get("grid_mm", 1.0)
    radius = knobs.get("radius_mm", 18.0)
    _check_point_memory(hand, radius, grid, where)
    return Point(
        label=dict(values), hand=hand, object_radius=radius / MM_PER_M,
        grid_spacing=grid / MM_PER_M, node_step=knobs.get("node_mm", max(2.0, grid)) / MM_PER_M,
        epsilon=math.radians(knobs.get("epsilon_deg", 22.5)), agents=agents,
        episodes=episodes, task_seed=task_seed, reachable=reachable, cache_dir=cache_dir)


def _check_point_memory(hand: HandParams, radius_mm: float, grid_mm: float, where: str) -> None:
    """The library guard (:func:`t42_env.maps.check_library_memory`) for one point, before the
    sweep starts: a point whose library this machine cannot hold fails the spec, naming it. A
    point whose object does not fit the hand is left to its row's ``error``."""
    from t42_env.maps import check_library_memory

    try:
        check_library_memory(hand, radius_mm / MM_PER_M, grid_mm / MM_PER_M,
                             what=f"{where}: grid_mm {grid_mm:g}: its library",
                             advice="use a coarser grid_mm (memory grows with 1/grid²)")
    except MemoryBudgetError:
        raise
    except ValueError:
        pass  # the object does not fit this hand (workspace_axes): a row with an error


def _values(where: str, name: str, values: Any) -> list[Any]:
    if not isinstance(values, list) or not values:
        raise _fail(where, f"{name} needs a non-empty list of values, got {values!r}")
    return values


def parse_spec(data: Mapping[str, Any], *, source: str = "spec",
               cache_dir: str | None = None) -> Spec:
    """Check a spec mapping (see the module docstring) and resolve its points. Every error
    is a ``ValueError`` naming the entry (and the point) at fault, raised before any work."""
    from agents.registry import BASELINES

    unknown = [k for k in data if k not in SPEC_KEYS]
    if unknown:
        raise _fail(source, f"unknown key {unknown[0]!r}; a spec has {', '.join(SPEC_KEYS)}")
    agents = data.get("agents", ["graph"])
    if (not isinstance(agents, list) or not agents
            or any(a not in BASELINES for a in agents) or len(set(agents)) != len(agents)):
        raise _fail(f"{source}: agents", f"a list of distinct names among "
                                         f"{', '.join(BASELINES)}, got {agents!r}")
    episodes, seed = data.get("episodes", DEFAULT_EPISODES), data.get("task_seed", 0)
    for name, v, low in (("episodes", episodes, 1), ("task_seed", seed, 0)):
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise _fail(f"{source}: {name}", f"must be an integer ≥ {low}, got {v!r}")
    task_set = data.get("task_set", "reachable")
    if task_set not in ("reachable", "unrestricted"):
        raise _fail(f"{source}: task_set", f"'reachable' or 'unrestricted', got {task_set!r}")
    fixed = data.get("fixed", {})
    grid, points = data.get("grid", {}), data.get("points", [])
    for name, v, kind in (("fixed", fixed, dict), ("grid", grid, dict), ("points", points, list)):
        if not isinstance(v, kind):
            raise _fail(f"{source}: {name}", f"must be a {'mapping' if kind is dict else 'list'}")
    if not grid and not points:
        raise _fail(source, "no points: give a grid, a list of points, or both")
    combos = [dict(zip(grid, c, strict=True)) for c in
              itertools.product(*(_values(f"{source}: grid", k, v) for k, v in grid.items()))
              ] if grid else []
    for k, p in enumerate(points):
        if not isinstance(p, dict):
            raise _fail(f"{source}: points[{k}]", f"must be a mapping, got {p!r}")
    resolved = []
    for k, values in enumerate(combos + list(points)):
        where = (f"{source}: grid point {values}" if k < len(combos)
                 else f"{source}: points[{k - len(combos)}]")
        resolved.append(make_point({**fixed, **values}, where=where, agents=tuple(agents),
                                   episodes=episodes, task_seed=seed,
                                   reachable=task_set == "reachable", cache_dir=cache_dir))
    keys = [p.key for p in resolved]
    if len(set(keys)) != len(keys):
        dup = next(p.label for p, k in zip(resolved, keys, strict=True) if keys.count(k) > 1)
        raise _fail(source, f"the point {dup} appears more than once")
    return Spec(points=tuple(resolved), agents=tuple(agents),
                heatmap=_heatmap_axes(data.get("heatmap"), grid, resolved, source))


def _heatmap_axes(heatmap: Any, grid: Mapping[str, Any], points: Sequence[Point],
                  source: str) -> tuple[str, str] | None:
    """The heat map's (x, y) label keys: the spec's, else the first two swept grid keys."""
    varying = [k for k in dict.fromkeys(k for p in points for k in p.label)
               if len({json.dumps(p.label.get(k)) for p in points}) > 1]
    if heatmap is None:
        axes = [k for k in grid if k in varying][:2]
        return (axes[0], axes[1]) if len(axes) == 2 else None
    if not (isinstance(heatmap, dict) and set(heatmap) == {"x", "y"}):
        raise _fail(f"{source}: heatmap", f"a mapping {{x: NAME, y: NAME}}, got {heatmap!r}")
    for axis in ("x", "y"):
        if heatmap[axis] not in varying:
            raise _fail(f"{source}: heatmap.{axis}", f"{heatmap[axis]!r} is not a parameter "
                        f"that varies over the points (those are {', '.join(varying) or 'none'})")
    return heatmap["x"], heatmap["y"]


# ---------------------------------------------------------------------------- one point
def evaluate_point(point: Point) -> dict[str, Any]:
    """Library (shared cache), the paper's graph and its planner, one seeded task set on it,
    every agent of the point on that set: one flat, JSON-ready row."""
    from agents.evaluation import evaluate, make_task_set
    from agents.policies import GraphPlannerPolicy
    from agents.registry import make_agent
    from t42_env.maps import EnergyMapLibrary

    t0, cpu0 = time.perf_counter(), time.process_time()
    row: dict[str, Any] = {"key": point.key, **point.label,
                           "radius_mm": round(point.object_radius * MM_PER_M, 9),
                           "grid_mm": round(point.grid_spacing * MM_PER_M, 9),
                           "node_mm": round(point.node_step * MM_PER_M, 9),
                           "epsilon_deg": round(math.degrees(point.epsilon), 9),
                           "episodes": point.episodes, "error": None}
    row.update(dict.fromkeys(GRAPH_METRICS))
    for name in point.agents:
        row.update({f"{name}.{m}": None for m in _agent_columns()})
    row.update(dict.fromkeys(VOLATILE))
    stage = "library"
    try:
        lib, row["library_cache_hit"] = EnergyMapLibrary.cached(
            point.hand, point.object_radius, grid_spacing=point.grid_spacing,
            cache_dir=point.cache_dir)
        stage = "graph"
        policy = GraphPlannerPolicy.from_library(lib, node_step=point.node_step,
                                                 epsilon=point.epsilon)
        stats = policy.planner.graph.statistics()
        row.update({m: stats[m] for m in GRAPH_METRICS})
        stage = "task set"
        tasks = make_task_set(lib, point.episodes, seed=point.task_seed,
                              reachable=point.reachable, planner=policy.planner)
        for name in point.agents:
            stage = name
            agent = make_agent(name, policy, seed=point.task_seed)
            metrics, _ = evaluate(agent, tasks, lib, name=name)
            row.update(_agent_row(name, metrics.row()))
    except ValueError as exc:  # the physics of this point fails: a result, not a crash
        row["error"] = f"{stage}: {error_text(exc)}"
    row["seconds"] = round(time.perf_counter() - t0, 3)
    row["cpu_seconds"] = round(time.process_time() - cpu0, 3)
    return row


def _agent_columns() -> list[str]:
    return [c for m in AGENT_METRICS
            for c in ((f"{m}_low", f"{m}_high") if m == "success_ci95" else (m,))]


def _agent_row(name: str, metrics: Mapping[str, Any]) -> dict[str, Any]:
    out = {}
    for m in AGENT_METRICS:
        if m == "success_ci95":
            out[f"{name}.{m}_low"], out[f"{name}.{m}_high"] = metrics[m]
        else:
            out[f"{name}.{m}"] = metrics[m]
    return out


def stable(row: Mapping[str, Any]) -> dict[str, Any]:
    """``row`` without the columns that differ between two runs of the same point."""
    return {k: v for k, v in row.items() if k not in VOLATILE and not k.endswith(".decision_ms")}


# ---------------------------------------------------------------------------- the sweep
@dataclass
class SweepResult:
    """What :func:`run_sweep` did: every row (spec order), how many were computed now."""

    rows: list[dict[str, Any]]
    computed: int
    files: dict[str, str]


def run_sweep(spec: Spec, out_dir: str | Path, *, workers: int | None = None,
              address: str | None = None, progress: bool = True) -> SweepResult:
    """Every point of ``spec`` not yet stored under ``out_dir/points``, then the table
    (``rows.csv``, ``rows.json``) and the heat map (``heatmap.png``) over all of them."""
    out = Path(out_dir)
    store = ResultStore(out / "points", what="a sweep point")
    payloads = {p.key: p for p in spec.points}
    computed: list[str] = []
    rows = list(run_tasks(evaluate_point, payloads, store, workers=workers, address=address,
                          progress=progress, desc="sweep",
                          on_result=lambda key, _: computed.append(key)).values())
    files = write_table(rows, out)
    if spec.heatmap is not None:
        files["heatmap"] = plot_heatmaps(rows, spec, out / "heatmap.png")
    return SweepResult(rows=rows, computed=len(computed), files=files)


def write_table(rows: Sequence[Mapping[str, Any]], out: Path) -> dict[str, str]:
    """``rows.json`` and ``rows.csv`` (columns: the union, in first-seen order)."""
    columns = list(dict.fromkeys(k for r in rows for k in r))
    (out / "rows.json").write_text(json.dumps(list(rows), indent=1))
    with (out / "rows.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        for r in rows:
            writer.writerow({k: "" if r.get(k) is None else r.get(k) for k in columns})
    return {"json": str(out / "rows.json"), "csv": str(out / "rows.csv")}


def plot_heatmaps(rows: Sequence[Mapping[str, Any]], spec: Spec, path: Path) -> str:
    """Largest-SCC share and each agent's success over the spec's two heat-map parameters:
    one row of panels per combination of the other varying parameters (e.g. the radius);
    a point with an error is grey and marked ×."""
    import numpy as np

    from experiments.drawing import plt, save

    assert spec.heatmap is not None
    xk, yk = spec.heatmap
    others = [k for k in dict.fromkeys(k for p in spec.points for k in p.label)
              if k not in (xk, yk) and len({json.dumps(p.label.get(k)) for p in spec.points}) > 1]
    facet = lambda r: tuple(r.get(k) for k in others)  # noqa: E731
    facets = list(dict.fromkeys(facet(r) for r in rows))
    metrics = [("largest_scc_fraction", "largest-SCC share of nodes")] + [
        (f"{a}.success_rate", f"{a} success") for a in spec.agents]
    xs = sorted({r[xk] for r in rows if r.get(xk) is not None})
    ys = sorted({r[yk] for r in rows if r.get(yk) is not None})
    fig, axes = plt.subplots(len(facets), len(metrics), squeeze=False, layout="constrained",
                             figsize=(1.0 + 3.6 * len(metrics), 0.6 + 2.8 * len(facets)))
    # Success rates on [0, 1]; the SCC share from 0 to its largest value, so shares of a few
    # per cent stay readable.
    top = {m: 1.0 for m, _ in metrics}
    top["largest_scc_fraction"] = max([r["largest_scc_fraction"] for r in rows if isinstance(
        r.get("largest_scc_fraction"), int | float)] + [1e-9])
    for i, f in enumerate(facets):
        for j, (metric, title) in enumerate(metrics):
            ax = axes[i][j]
            grid = np.full((len(ys), len(xs)), np.nan)
            for r in rows:
                if facet(r) == f and r.get(xk) in xs and r.get(yk) in ys:
                    v = r.get(metric)
                    grid[ys.index(r[yk]), xs.index(r[xk])] = np.nan if v is None else v
                    if r.get("error") and v is None:
                        ax.text(xs.index(r[xk]), ys.index(r[yk]), "×", ha="center",
                                va="center", color="0.3")
            cmap = plt.get_cmap("viridis").with_extremes(bad="0.85")
            im = ax.imshow(np.ma.masked_invalid(grid), origin="lower", cmap=cmap, vmin=0,
                           vmax=top[metric], aspect="auto")
            for (a, b), v in np.ndenumerate(grid):
                if np.isfinite(v):
                    ax.text(b, a, f"{v:.2f}", ha="center", va="center", fontsize=7,
                            color="w" if v < 0.6 * top[metric] else "k")
            ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
            ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
            ax.set_xlabel(xk)
            if j == 0:
                ax.set_ylabel(yk)
            where = ", ".join(f"{k} = {v:g}" if isinstance(v, int | float) else f"{k} = {v}"
                              for k, v in zip(others, f, strict=True))
            ax.set_title(f"{title}" + (f"\n{where}" if where else ""), fontsize=8)
            fig.colorbar(im, ax=ax, shrink=0.9)
    return save(fig, path)
