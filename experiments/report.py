"""``t42 report``: every figure and table of the comparison in one Markdown file, from one command.

:func:`write_report` builds the library, graph and planner per radius, a fixed reachable and an
unrestricted task set per radius, evaluates every agent on them (graph planner, its flow-graph
variant, greedy, random, and DQN / DQN+HER / PPO trained at the same budget, loaded when a model
already exists), sweeps the graph policy's sensitivity to noise and to ε, m, η, and writes
``report.md``, ``results.json`` and the figures into one directory. :data:`QUICK` is the
default (minutes), :data:`BIG` the ``--big`` version, :data:`TINY` the test configuration.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from agents.evaluation import TaskSet, evaluate, format_table, make_task_set
from agents.graph import DEFAULT_EPSILON, DEFAULT_NODE_STEP
from agents.planner import DEFAULT_ETA, DEFAULT_M, GraphPlanner
from agents.policies import GraphPlannerPolicy
from agents.registry import BASELINES, make_agent
from experiments.inputs import load_library
from experiments.stamp import stamp, stamp_text
from experiments.status import Status
from experiments.worlds import WORLDS, world_case
from t42_env.dynamics import DEFAULT_OBSERVATION_NOISE, DEFAULT_PROCESS_NOISE, FlowParams
from t42_env.env import DEFAULT_GOAL_TOLERANCE
from t42_env.maps import DEFAULT_GRID_SPACING, EnergyMapLibrary

if TYPE_CHECKING:
    from experiments.parallel import ResultStore


@dataclass(frozen=True)
class ReportConfig:
    """What the report runs. Radii in mm, budgets in episodes and env steps."""

    radii_mm: tuple[float, ...] = (18.0, 22.0, 27.0)
    episodes: int = 100
    """Tasks per task set (:data:`TASK_SETS`), per radius."""
    rl_timesteps: int = 20_000
    rl_seeds: tuple[int, ...] = (0,)
    rl_radii_mm: tuple[float, ...] = (18.0,)
    """Radii RL agents are trained for (training dominates the run time)."""
    sensitivity_episodes: int = 100
    process_noise: tuple[float, ...] = (0.0, 0.1, 0.2, 0.4)
    observation_noise_mm: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0)
    epsilon_deg: tuple[float, ...] = (10.0, 15.0, 22.5, 30.0, 45.0)
    m: tuple[int, ...] = (1, 2, 4, 8)
    eta_mm: tuple[float, ...] = (2.0, 3.0, 5.0)
    control_period_s: tuple[float, ...] = (0.05, 0.1, 0.2)
    """The env's control period: how far one action moves the object (≤ v_max·T)."""
    grid_mm: float = DEFAULT_GRID_SPACING * 1e3
    task_seed: int = 0
    eval_points: int = 10
    eval_episodes: int = 20
    example_search: int = 60
    """Tasks searched for the Fig. 5 example."""
    twin_worlds: tuple[str, ...] = ("mujoco-frictionless", "mujoco")
    """MuJoCo twin worlds (:data:`WORLDS`) every agent also runs in, on the first radius's
    reachable tasks: no friction, and the default twin (its contact parameters identified by
    replay, ``docs/twin_identification.json``; the twin as sourced before that is the
    ``mujoco-sourced`` world)."""
    twin_episodes: int = 25
    """Tasks of the twin tables: the first of the reachable set. A twin step costs ≈ 8 ms and
    the RL agents mostly time out there (100 steps): 50 tasks add ≈ 5 min to the quick report."""
    robustness_worlds: tuple[str, ...] = ("noise-x2", "radius+2mm", "radius-2mm")
    """Simulated worlds the agents were not built from (:data:`ROBUSTNESS_WORLDS`), every agent
    on the first radius's world-reachable tasks: doubled noise, an object 2 mm larger or
    smaller."""
    robustness_episodes: int = 50
    """Tasks of the robustness tables: the first of the world-reachable set (those the world's
    object can be caged at, for the radius worlds)."""

    @property
    def worlds(self) -> dict[str, int]:
        """Every non-default world of the first radius → the tasks it runs."""
        return {**{w: self.twin_episodes for w in self.twin_worlds},
                **{w: self.robustness_episodes for w in self.robustness_worlds}}


QUICK = ReportConfig()
BIG = ReportConfig(episodes=500, rl_timesteps=300_000, rl_seeds=(0, 1, 2),
                   rl_radii_mm=(18.0, 22.0, 27.0), sensitivity_episodes=300, eval_episodes=50,
                   twin_episodes=200, robustness_episodes=200)
TINY = ReportConfig(radii_mm=(18.0,), episodes=4, rl_timesteps=256, sensitivity_episodes=3,
                    twin_worlds=("mujoco",), twin_episodes=2, robustness_episodes=2,
                    process_noise=(0.0, 0.1), observation_noise_mm=(0.5,), epsilon_deg=(22.5,),
                    m=(4,), eta_mm=(3.0,), control_period_s=(0.2,), grid_mm=4.0,
                    eval_points=1, eval_episodes=2, example_search=4)


@dataclass
class RadiusSetup:
    """Everything per radius: the library, the paper's graph policy, the two task sets."""

    radius_mm: float
    library: EnergyMapLibrary
    graph_policy: GraphPlannerPolicy
    reachable: TaskSet
    unrestricted: TaskSet
    agents: dict[str, Any] = field(default_factory=dict)


def setup_radius(radius_mm: float, episodes: int, *, grid_mm: float = DEFAULT_GRID_SPACING * 1e3,
                 task_seed: int = 0, progress: bool | Status = False) -> RadiusSetup:
    """Library, paper graph policy (node step = max(2 mm, grid)) and the two task sets
    (``progress``: a build bar and status lines on stderr; a :class:`Status` to continue a
    run's own clock)."""
    status = progress if isinstance(progress, Status) else Status(bool(progress))
    status(f"R = {radius_mm:g} mm: energy maps (built once, then cached)")
    lib = load_library(radius_mm, grid_mm, progress=status.enabled)
    status(f"R = {radius_mm:g} mm: graph, planner and {episodes} + {episodes} tasks")
    policy = GraphPlannerPolicy.from_library(
        lib, node_step=max(DEFAULT_NODE_STEP, lib.grid_spacing))
    reach = make_task_set(lib, episodes, seed=task_seed, planner=policy.planner)
    free = make_task_set(lib, episodes, seed=task_seed, reachable=False)
    return RadiusSetup(radius_mm, lib, policy, reach, free)


WORLD_TASKS_SAMPLES = 4
"""Samples per row of the servo MDP whose candidates :func:`world_reachable_tasks` draws from
(pinned, not the planner's default: the set stays the same when the planner changes)."""
WORLD_TASKS_VERSION = 2
"""Bump when how :func:`world_reachable_tasks` draws changes (cached task sets are redrawn).
2: the servo MDP simulates one row of each mirror pair and mirrors the other, so its noise
draws — and with them the candidates and the whole seeded set — differ from version 1's."""


def world_reachable_tasks(setup: RadiusSetup, episodes: int, *, seed: int = 0,
                          confirm: bool = True, cache: bool = True) -> TaskSet:
    """:func:`world_reachable_task_set` of a radius's library, on its graph's node step."""
    return world_reachable_task_set(setup.library, episodes,
                                    node_step=setup.graph_policy.planner.graph.node_step,
                                    seed=seed, confirm=confirm, cache=cache)


def world_reachable_task_set(library: EnergyMapLibrary, episodes: int, *,
                             node_step: float | None = None, seed: int = 0,
                             confirm: bool = True, cache: bool = True) -> TaskSet:
    """``episodes`` seeded tasks whose goals are reachable *in the world the agents act in*:
    a goal the (node, servo pair) MDP of the env's own dynamics reaches from the state the env
    resets to with probability > 0 (on ``node_step`` m, default the paper graph's: 2 mm or the
    grid's spacing if coarser; the same build the mdp-servo agent plans on), confirmed by a
    search of the noise-free world itself from the true start (the MDP's snapped chains alone
    promise goals no command sequence reaches:
    :class:`agents.flow_search.FlowSearch`). ``confirm=False``: the MDP's candidates alone (the
    set the earlier variants in ``docs/log.md`` were measured on).

    Drawing a confirmed set takes minutes (an MDP build and a search per candidate), so with
    ``cache`` the set is stored as JSON in the energy-map cache directory (``tasks/``), keyed by
    the maps, the env's dynamics and these arguments and checksummed (:class:`experiments.
    parallel.ResultStore`); an unreadable, edited or damaged file is reported and redrawn."""
    import warnings

    from agents.flow_search import FlowSearch
    from agents.mdp import WorldGoalSampler
    from agents.servo_mdp import ServoMDP
    from experiments.parallel import ResultStore, parameter_key
    from t42_env.maps import default_cache_dir

    if node_step is None:
        node_step = max(DEFAULT_NODE_STEP, library.grid_spacing)
    params = {"version": WORLD_TASKS_VERSION, "maps": library.key,
              "dynamics": dataclasses.asdict(FlowParams()), "node_step": node_step,
              "episodes": int(episodes), "seed": int(seed), "confirm": bool(confirm)}
    key = f"world-reachable-{parameter_key(params)}"
    store = (ResultStore(default_cache_dir() / "tasks", what="world-reachable tasks") if cache
             else None)
    stored = store.get(key) if store is not None else None
    if stored is not None:
        try:
            return TaskSet.from_json(stored["tasks"])
        except (KeyError, TypeError, ValueError) as exc:
            warnings.warn(f"redrawing world-reachable tasks: cached {store.path(key)} "
                          f"unusable ({exc})", stacklevel=2)
    mdp = ServoMDP.cached(library, node_step=node_step, samples=WORLD_TASKS_SAMPLES)
    sampler = WorldGoalSampler(mdp, search=FlowSearch(library) if confirm else None)
    tasks = make_task_set(library, episodes, seed=seed, goal_sampler=sampler)
    if store is not None:
        try:
            store.put(key, {"parameters": params, "rejected": sampler.rejected,
                            "tasks": tasks.to_json()})
        except OSError as exc:
            warnings.warn(f"world-reachable tasks drawn but not cached ({exc})", stacklevel=2)
    return tasks


def baseline_agents(setup: RadiusSetup, *, seed: int = 0,
                    names: Sequence[str] = BASELINES) -> dict[str, Any]:
    """The non-learning agents ``names`` (default: graph (paper), graph-flow, mdp, greedy,
    random)."""
    return {n: make_agent(n, setup.graph_policy, seed=seed) for n in names}


def stored_rl_agents(
    models_root: str | Path, radius_mm: float, *, timesteps: int, seed: int = 0,
) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The DQN, DQN+HER and PPO models under ``models_root`` trained for this radius with this
    budget and seed, and their learning curves (the others are missing: not trained, or with
    another budget). Needs no library, so a damaged ``curve.json`` or ``model.zip`` is refused
    (``ValueError`` naming the file) before any work."""
    from agents.rl import ALGOS, load_model, model_dir

    models: dict[str, Any] = {}
    curves: dict[str, dict[str, Any]] = {}
    for algo in ALGOS:
        d = model_dir(models_root, algo, radius_mm, seed)
        curve_file = d / "curve.json"
        try:
            curve = json.loads(curve_file.read_text()) if curve_file.exists() else None
        except ValueError as exc:  # a damaged learning curve: say which, keep the model
            raise ValueError(f"{curve_file}: not a learning curve ({exc}); delete it to train "
                             f"{algo} again") from None
        if curve is not None and not isinstance(curve, dict):
            raise ValueError(f"{curve_file}: not a learning curve; delete it to train {algo} "
                             "again")
        if curve is not None and curve.get("timesteps_budget") == timesteps:
            models[algo] = load_model(algo, d / "model.zip")
            curves[algo] = curve
    return models, curves


def rl_agents(
    setup: RadiusSetup, models_root: str | Path, *, timesteps: int, seed: int = 0,
    train_missing: bool = True, eval_points: int = 10, eval_episodes: int = 20,
    progress_bar: bool = False,
    stored: tuple[dict[str, Any], dict[str, dict[str, Any]]] | None = None,
) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """DQN, DQN+HER and PPO for this radius: loaded from ``models_root`` when a model trained
    with this budget and seed exists (``stored``: what :func:`stored_rl_agents` already read
    there), else trained (``train_missing``). Returns the models and their learning curves."""
    from agents.rl import ALGOS, load_model, model_dir, train

    found, found_curves = stored if stored is not None else stored_rl_agents(
        models_root, setup.radius_mm, timesteps=timesteps, seed=seed)
    models: dict[str, Any] = {}
    curves: dict[str, dict[str, Any]] = {}
    for algo in ALGOS:
        if algo in found:
            models[algo], curves[algo] = found[algo], found_curves[algo]
        elif train_missing:
            d = model_dir(models_root, algo, setup.radius_mm, seed)
            curves[algo] = train(algo, setup.library, setup.graph_policy.planner, d,
                                 timesteps=timesteps, seed=seed, eval_points=eval_points,
                                 eval_episodes=eval_episodes, progress_bar=progress_bar).curve
            models[algo] = load_model(algo, d / "model.zip")
    return models, curves


def train_task(run: dict[str, Any]) -> dict[str, Any]:
    """One RL training run as an independent task (``t42 train --seeds``, ``compare
    --seeds``, the report's seeds): the radius's library from the cache, :func:`agents.rl.train`
    into ``run["out"]``; a JSON summary."""
    from agents.rl import train

    setup = setup_radius(run["radius_mm"], 1, grid_mm=run["grid_mm"])
    result = train(run["algo"], setup.library, setup.graph_policy.planner, run["out"],
                   timesteps=run["timesteps"], seed=run["seed"],
                   eval_points=run["eval_points"], eval_episodes=run["eval_episodes"])
    return {"algo": run["algo"], "seed": run["seed"], "model": str(result.model_path),
            "curve": str(result.curve_path), "timesteps": result.timesteps,
            "train_seconds": round(result.seconds, 2),
            "final_success_rate": (result.curve["success_rate"] or [None])[-1]}


def train_seeds(
    algos: Sequence[str], radii_mm: Sequence[float], seeds: Sequence[int],
    models_root: str | Path, *,
    timesteps: int, grid_mm: float = DEFAULT_GRID_SPACING * 1e3, eval_points: int = 10,
    eval_episodes: int = 20, workers: int | None = None, address: str | None = None,
    progress: bool = False,
) -> list[dict[str, Any]]:
    """Train every (algorithm, radius, seed) whose model under ``models_root`` is missing or has
    another budget, one task each (:func:`experiments.parallel.run_tasks`: serial with
    ``workers=1``, else on Ray); returns the new runs' summaries. A run's ``curve.json``
    (written after its model) is its record: an interrupted call trains only what is left."""
    from agents.rl import hyperparameters, model_dir
    from experiments.parallel import parameter_key, run_tasks

    runs = {}
    for algo, radius_mm, seed in itertools.product(algos, radii_mm, seeds):
        hyperparameters(algo)  # an unknown name fails before any work
        d = model_dir(models_root, algo, radius_mm, seed)
        curve_file = d / "curve.json"
        if (curve_file.exists()
                and json.loads(curve_file.read_text()).get("timesteps_budget") == timesteps):
            continue
        run = {"algo": algo, "radius_mm": radius_mm, "grid_mm": grid_mm, "seed": int(seed),
               "timesteps": int(timesteps), "eval_points": eval_points,
               "eval_episodes": eval_episodes, "out": str(d)}
        runs[parameter_key(run)] = run
    done = run_tasks(train_task, runs, None, workers=workers, address=address,
                     progress=progress, desc="training")
    return list(done.values())


def across_seeds(rows: Sequence[dict[str, Any]], agent: str,
                 seeds: Sequence[int]) -> dict[str, Any]:
    """One row for ``agent`` from its per-seed rows (same task set): every rate the mean over
    seeds; ``success_ci95`` the 95 % t-interval of the mean across seeds (what another seed
    would change; a single seed keeps its Wilson interval over tasks); ``seeds`` and
    ``success_per_seed`` for the record."""
    from scipy import stats

    n = len(rows)
    if n == 1:
        return {**rows[0], "agent": agent, "seeds": list(seeds),
                "success_per_seed": [rows[0]["success_rate"]]}
    success = np.array([r["success_rate"] for r in rows])
    half = stats.t.ppf(0.975, n - 1) * success.std(ddof=1) / math.sqrt(n)
    out: dict[str, Any] = {"agent": agent}
    for key, value in rows[0].items():
        if key in ("agent", "success_ci95"):
            continue
        values = [r[key] for r in rows if isinstance(r.get(key), int | float)]
        out[key] = float(np.mean(values)) if values and not isinstance(value, bool) else value
    out["episodes"] = rows[0]["episodes"]
    out["success_ci95"] = [max(0.0, float(success.mean() - half)),
                           min(1.0, float(success.mean() + half))]
    out["seeds"] = list(seeds)
    out["success_per_seed"] = success.tolist()
    return out


def seed_rows(rows: Sequence[dict[str, Any]], seeds: Sequence[int]) -> list[dict[str, Any]]:
    """``rows`` with each RL algorithm's per-seed rows (named ``ALGO-sSEED``) replaced, at the
    first one's place, by their :func:`across_seeds` row named ``ALGO``."""
    out: list[dict[str, Any]] = []
    groups: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        algo, _, seed = row["agent"].rpartition("-s")
        if algo and seed.isdigit() and int(seed) in seeds:
            if algo not in groups:
                out.append({"agent": algo})  # placeholder, filled below
            groups.setdefault(algo, []).append(row)
        else:
            out.append(row)
    return [across_seeds(groups[r["agent"]], r["agent"], seeds) if r["agent"] in groups
            and len(r) == 1 else r for r in out]


REPORT_TASK_VERSION = 3
"""Bump when what a report task computes changes (stored results are then recomputed)."""
TASK_SETS = ("reachable", "unrestricted", "world-reachable")
"""The report's task sets: goals the paper's graph reaches, any caged goal, and (first radius
only: drawing it takes minutes) goals the world itself reaches (:func:`world_reachable_tasks`)."""
WORLD_TASK_SETS = {"twin": "reachable", "robustness": "world-reachable"}
"""The task set the other worlds' tables run on: the twin keeps the paper's reachable goals;
the robustness worlds, whose targets are about the deployable planner, the world-reachable
ones."""


def radius_parameters(config: ReportConfig, r: float) -> dict[str, Any]:
    """What every task of radius ``r`` mm starts from (:func:`task_setup`): the library, graph
    and task sets' parameters, with the report's and the energy model's versions and the
    world's defaults (the identified hand and the env's dynamics), so that a stored task is
    not reused once any of them changes."""
    from t42_env.hand import HandParams
    from t42_env.maps import MODEL_VERSION

    return {"version": REPORT_TASK_VERSION, "model_version": MODEL_VERSION, "radius_mm": r,
            "grid_mm": config.grid_mm, "episodes": config.episodes,
            "task_seed": config.task_seed,
            "world_defaults": {"hand": dataclasses.asdict(HandParams.t42()),
                               "flow": dataclasses.asdict(FlowParams())}}


def task_setup(run: dict[str, Any]) -> RadiusSetup:
    """The :class:`RadiusSetup` a task's :func:`radius_parameters` describe; the last two are
    kept in this process, since consecutive tasks mostly share one (a serial report runs
    ≈ 10² tasks on three setups, and a setup costs its graph and task sets)."""
    return _setup(run["radius_mm"], run["episodes"], run["grid_mm"], run["task_seed"])


@functools.lru_cache(maxsize=2)
def _setup(radius_mm: float, episodes: int, grid_mm: float, task_seed: int) -> RadiusSetup:
    return setup_radius(radius_mm, episodes, grid_mm=grid_mm, task_seed=task_seed)


def evaluation_runs(config: ReportConfig, models_root: str | Path) -> dict[str, dict[str, Any]]:
    """Every (radius, task set, agent) evaluation of the report as an independent task,
    keyed by its parameters (the energy model's version and, for an RL agent, its budget
    included); agents in the report's order: the baselines, then per seed each algorithm."""
    from agents.rl import ALGOS, model_dir
    from experiments.parallel import parameter_key

    runs: dict[str, dict[str, Any]] = {}
    for r in config.radii_mm:
        rl = [(algo, seed) for seed in config.rl_seeds for algo in ALGOS
              if r in config.rl_radii_mm]
        for task_set in TASK_SETS:
            if task_set == "world-reachable" and r != config.radii_mm[0]:
                continue
            base = {**radius_parameters(config, r), "part": "evaluation",
                    "task_set": task_set}
            agents = [{"agent": name} for name in BASELINES] + [
                {"agent": algo if len(config.rl_seeds) == 1 else f"{algo}-s{seed}",
                 "algo": algo, "timesteps": config.rl_timesteps,
                 "model": str(model_dir(models_root, algo, r, seed) / "model.zip")}
                for algo, seed in rl]
            for agent in agents:
                run = {**base, **agent}
                runs[parameter_key(run)] = run
            if r == config.radii_mm[0]:
                for world, episodes in config.worlds.items():
                    kind = "twin" if world in config.twin_worlds else "robustness"
                    if WORLD_TASK_SETS[kind] != task_set:
                        continue
                    for agent in agents:
                        run = {**base, **agent, "world": world, "episodes_used": episodes,
                               **_world_parameters(world)}
                        runs[parameter_key(run)] = run
    return runs


def _world_parameters(world: str) -> dict[str, Any]:
    """What a world's rows depend on beyond its name (part of their keys, so a stored row is
    not reused once the world's defaults change): a twin world's default :class:`TwinParams`."""
    from t42_env.twin.model import TwinParams

    if WORLDS[world].get("backend") != "mujoco":
        return {}
    return {"twin_defaults": dataclasses.asdict(TwinParams())}


def task_set_of(setup: RadiusSetup, name: str, *, seed: int = 0) -> TaskSet:
    """The task set ``name`` (:data:`TASK_SETS`) of ``setup``, as many tasks as its others."""
    if name == "world-reachable":
        return world_reachable_tasks(setup, len(setup.reachable), seed=seed)
    if name not in ("reachable", "unrestricted"):
        raise ValueError(f"unknown task set {name!r}; task sets are {', '.join(TASK_SETS)}")
    return setup.reachable if name == "reachable" else setup.unrestricted


def evaluation_task(run: dict[str, Any]) -> dict[str, Any]:
    """One agent on one task set of one radius (see :func:`evaluation_runs`): the comparison
    row, exactly as evaluated in-process (same library, graph, task sets and seeds)."""
    setup = task_setup(run)
    if "algo" in run:
        from agents.rl import load_model

        agent = load_model(run["algo"], run["model"])
    else:
        agent = make_agent(run["agent"], setup.graph_policy, seed=run["task_seed"])
    tasks = task_set_of(setup, run["task_set"], seed=run["task_seed"])
    world = run.get("world", "sim")
    if world != "sim":  # another world: the first tasks of the same set
        tasks = tasks.head(run["episodes_used"])
    library, tasks, env_kwargs = world_case(world, setup.library, tasks)
    return {**evaluate(agent, tasks, library, name=run["agent"],
                       env_kwargs=env_kwargs)[0].row(), "world": world}


# ---------------------------------------------------------------------------- sensitivity
SENSITIVITY_KNOBS = ("process_noise", "observation_noise_mm", "control_period_s",
                     "epsilon_deg", "m", "eta_mm")
"""The knobs of the sensitivity tables, each a :class:`ReportConfig` field listing its values:
process noise, observation noise, control period (env), ε (graph), m, η (planner; η also the
env's success radius)."""


def sensitivity_runs(config: ReportConfig) -> dict[str, dict[str, Any]]:
    """The graph policy on the first ``sensitivity_episodes`` reachable tasks of the first
    radius while one knob changes: one task per (knob, value), keyed by its parameters. The
    task set stays fixed: reachability is always the default graph's."""
    from experiments.parallel import parameter_key

    base = {**radius_parameters(config, config.radii_mm[0]), "part": "sensitivity",
            "sensitivity_episodes": config.sensitivity_episodes}
    runs = [{**base, "knob": knob, "value": value}
            for knob in SENSITIVITY_KNOBS for value in getattr(config, knob)]
    return {parameter_key(run): run for run in runs}


def sensitivity_task(run: dict[str, Any]) -> dict[str, Any]:
    """One setting of :func:`sensitivity_runs`: the graph policy's row (``value`` first)."""
    setup = task_setup(run)
    lib, graph = setup.library, setup.graph_policy.planner.graph
    knob, v = run["knob"], run["value"]
    policy, env_kwargs = setup.graph_policy, {}
    if knob == "process_noise":
        env_kwargs = {"process_noise": v}
    elif knob == "observation_noise_mm":
        env_kwargs = {"observation_noise": v * 1e-3}
    elif knob == "control_period_s":
        env_kwargs = {"control_period": v}
    elif knob == "epsilon_deg":
        policy = GraphPlannerPolicy.from_library(lib, node_step=graph.node_step,
                                                 epsilon=math.radians(v))
    elif knob == "m":
        policy = GraphPlannerPolicy(GraphPlanner(graph, lib, m=int(v)))
    elif knob == "eta_mm":
        policy = GraphPlannerPolicy(GraphPlanner(graph, lib, eta=v * 1e-3))
        env_kwargs = {"goal_tolerance": v * 1e-3}
    else:
        raise ValueError(f"unknown sensitivity knob {knob!r}; knobs are {SENSITIVITY_KNOBS}")
    tasks = setup.reachable.head(run["sensitivity_episodes"])
    if knob == "eta_mm":  # a wider η has no episode where the start already reaches the goal
        tasks = tasks.farther_than(v * 1e-3)
    m, _ = evaluate(policy, tasks, lib, name="graph", env_kwargs=env_kwargs)
    return {"value": v, **{k: x for k, x in m.row().items() if k != "agent"}}


def radius_task(run: dict[str, Any]) -> dict[str, Any]:
    """The radius's graph statistics, how closely noise-free episodes follow the first plan
    (over the first ``sensitivity_episodes`` reachable tasks), and the share of reachable goals
    toward the palm."""
    from experiments.trajectory import plan_following

    setup = task_setup(run)
    graph = setup.graph_policy.planner.graph.statistics()
    graph.pop("scc_sizes", None)
    dy = setup.reachable.goals[:, 1] - setup.reachable.starts[:, 1]
    return {"graph": graph,
            "plan_following": plan_following(setup.graph_policy, setup.reachable,
                                             limit=run["sensitivity_episodes"]),
            "reachable_goals_toward_palm": float(np.mean(dy < 0))}


# ---------------------------------------------------------------------------- figures
def plot_learning_curves(curves: dict[str, list[dict[str, Any]]], out: str | Path, *,
                         reference: float | None = None, title: str = "") -> str:
    """Success rate vs env steps per algorithm (mean over seeds with its 95 % band across
    seeds, each seed thin), with the graph policy's success rate as a dashed reference
    line."""
    from experiments.drawing import plt, save

    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    for k, (algo, runs) in enumerate(sorted(curves.items())):
        color = f"C{k}"
        for r in runs:
            ax.plot(r["timesteps"], r["success_rate"], color=color, alpha=0.3, lw=0.8)
        if runs and all(len(r["timesteps"]) == len(runs[0]["timesteps"]) for r in runs):
            rates = np.array([r["success_rate"] for r in runs])
            mean = rates.mean(axis=0)
            ax.plot(runs[0]["timesteps"], mean, color=color, lw=2,
                    label=f"{algo} ({len(runs)} seed{'s' if len(runs) > 1 else ''})")
            if len(runs) > 1:  # the 95 % t-interval of the mean across seeds
                from scipy import stats

                half = (stats.t.ppf(0.975, len(runs) - 1) * rates.std(axis=0, ddof=1)
                        / math.sqrt(len(runs)))
                ax.fill_between(runs[0]["timesteps"], np.clip(mean - half, 0, 1),
                                np.clip(mean + half, 0, 1), color=color, alpha=0.2, lw=0)
    if reference is not None:
        ax.axhline(reference, color="k", ls="--", lw=1.2, label=f"graph planner ({reference:.2f})")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("success rate (reachable goals)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    return save(fig, str(out))


def curved_paths(
    setup: RadiusSetup, k: int = 2, min_edges: int = 5
) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Up to ``k`` (start, goal) pairs of the reachable task set whose planned path is the
    least straight (path length / straight-line distance), for Fig. 7."""
    scored = []
    planner = setup.graph_policy.planner
    for s, g in zip(setup.reachable.starts, setup.reachable.goals, strict=True):
        plan = planner.plan(s, g)
        if plan is None or plan.n_edges < min_edges:
            continue
        length = np.linalg.norm(np.diff(plan.positions, axis=0), axis=1).sum()
        straight = np.linalg.norm(plan.positions[-1] - plan.positions[0])
        scored.append((length / max(straight, 1e-12), s, g))
    scored.sort(key=lambda t: -t[0])
    return [(s, g) for _, s, g in scored[:k]]



FIGURES = ("fig1", "fig4", "fig6", "fig7", "fig5")
"""The report's figures drawn from a radius's setup, in the report's order (Fig. 1 for the first
radius only); the learning curves follow, once the comparison has the graph policy's row."""


def figure_runs(config: ReportConfig, out: str | Path) -> dict[str, dict[str, Any]]:
    """Every figure of :data:`FIGURES` per radius as a task keyed by its parameters; ``out``
    (where it is drawn) is in the payload, not the key."""
    from experiments.parallel import parameter_key

    runs: dict[str, dict[str, Any]] = {}
    for r in config.radii_mm:
        for name in FIGURES:
            if name == "fig1" and r != config.radii_mm[0]:
                continue
            run = {**radius_parameters(config, r), "part": "figure", "figure": name}
            if name == "fig5":
                run["example_search"] = config.example_search
            runs[parameter_key(run)] = {**run, "out": str(out)}
    return runs


def learning_curve_runs(config: ReportConfig, models: str | Path, out: str | Path,
                        references: dict[float, float]) -> dict[str, dict[str, Any]]:
    """The learning-curve figure of each RL radius as a task keyed by its parameters: the
    budget, the seeds, the models' directory and ``references[r]``, the graph policy's success
    on the reachable tasks (the dashed line)."""
    from experiments.parallel import parameter_key

    runs: dict[str, dict[str, Any]] = {}
    for r, reference in references.items():
        run = {**radius_parameters(config, r), "part": "figure", "figure": "learning_curves",
               "rl_timesteps": config.rl_timesteps, "rl_seeds": list(config.rl_seeds),
               "models": str(models), "reference": reference}
        runs[parameter_key(run)] = {**run, "out": str(out)}
    return runs


def figure_task(run: dict[str, Any]) -> dict[str, Any]:
    """One figure of :func:`figure_runs` or :func:`learning_curve_runs`, drawn into
    ``run["out"]``: ``{"figures": [[caption, file name], …]}`` (Fig. 7 draws up to two, Fig. 5
    none when no episode of its search succeeds)."""
    figures = (_curve_figure(run) if run["figure"] == "learning_curves"
               else _setup_figure(run))
    return {"figures": [[caption, Path(f).name] for caption, f in figures]}


def _curve_figure(run: dict[str, Any]) -> list[tuple[str, str]]:
    """The learning curves of one radius with the graph policy's success as the reference."""
    r = run["radius_mm"]
    curves = learning_curves(run["models"], r, run["rl_seeds"])
    return [(f"Learning curves, {r:g} mm", plot_learning_curves(
        curves, Path(run["out"]) / f"learning_curves_r{r:g}.png", reference=run["reference"],
        title=f"R = {r:g} mm, {run['rl_timesteps']} steps"))]


def _setup_figure(run: dict[str, Any]) -> list[tuple[str, str]]:
    """A figure of :data:`FIGURES`, drawn from the radius's setup: (caption, file) each."""
    from experiments.energy_figures import plot_energy_map
    from experiments.graph_figures import plot_components, plot_path, plot_path_lengths
    from experiments.trajectory import find_example, plot_trajectory

    name, out, r = run["figure"], Path(run["out"]), run["radius_mm"]
    tag = f"r{r:g}"
    figures: list[tuple[str, str]] = []
    setup = task_setup(run)
    lib, planner = setup.library, setup.graph_policy.planner
    if name == "fig1":
        figures.append(("Fig. 1: energy map a = (0.4, 0.4)",
                        plot_energy_map(lib, (0.4, 0.4), str(out / f"fig1_{tag}.png"))))
    elif name == "fig4":
        figures.append((f"Fig. 4: strongly connected components, {r:g} mm",
                        str(plot_components(planner.graph, lib, out / f"fig4_{tag}.png"))))
    elif name == "fig6":
        figures.append((f"Fig. 6: summed shortest-path length, {r:g} mm",
                        str(plot_path_lengths(planner.graph, lib, out / f"fig6_{tag}.png"))))
    elif name == "fig7":
        for k, (s, g) in enumerate(curved_paths(setup)):
            figures.append((f"Fig. 7: a non-straight shortest path, {r:g} mm",
                            str(plot_path(planner.graph, lib, s, g, out / f"fig7_{tag}_{k}.png",
                                          planner=planner))))
    elif name == "fig5":
        example = find_example(setup.graph_policy, setup.reachable,
                               limit=run["example_search"])
        if example is not None:
            figures.append((f"Fig. 5: executed trajectory with re-planning, {r:g} mm",
                            plot_trajectory(example, lib, out / f"fig5_{tag}.png")))
    else:
        raise ValueError(f"unknown figure {name!r}; figures are {FIGURES}")
    return figures


REPORT_PARTS: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] = {
    "evaluation": evaluation_task, "sensitivity": sensitivity_task, "radius": radius_task,
    "figure": figure_task,
}
"""Every kind of report task, by the ``part`` its payload names."""


def report_task(run: dict[str, Any]) -> dict[str, Any]:
    """Any report task (:data:`REPORT_PARTS`): one function, so one batch of tasks on one Ray
    session holds them all."""
    return REPORT_PARTS[run["part"]](run)


# ---------------------------------------------------------------------------- the report
def write_report(out_dir: str | Path, config: ReportConfig = QUICK, *,
                 models_root: str | Path | None = None, progress_bar: bool = False,
                 workers: int | None = 1, address: str | None = None) -> Path:
    """Run everything in ``config`` and write ``report.md``, ``results.json`` and the figures
    to ``out_dir``; returns the path of ``report.md``. Every run is an independent task
    (``workers``, ``address``: :func:`experiments.parallel.run_tasks`): the RL training runs
    first, then the evaluations, sensitivity settings, per-radius graph summaries and figures
    (:data:`REPORT_PARTS`), each stored in ``out_dir/tasks`` keyed by its parameters — a
    resumed report computes only what is missing — and last the learning-curve figures, which
    need the comparison's graph row. The rest assembles the stored results into the sections."""
    from experiments.parallel import ResultStore

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    models = Path(models_root) if models_root is not None else out / "models"
    t_start = time.perf_counter()
    status = Status(progress_bar)
    results: dict[str, Any] = {"config": dataclasses.asdict(config), "radii": {}, "tasks": {}}
    md = _setup_section(config)
    _train_rl(config, models, status, workers=workers, address=address, progress=progress_bar)
    store = ResultStore(out / "tasks", what="a report task")
    evaluations = evaluation_runs(config, models)
    runs = {**evaluations, **sensitivity_runs(config), **_radius_runs(config),
            **figure_runs(config, out)}
    _draw_world_tasks(config, runs, store, status)
    status(f"report tasks: {_count_parts(runs)}")
    done = _run_report_tasks(runs, store, out, results, workers=workers, address=address,
                             progress=progress_bar, desc="report tasks")
    references: dict[float, float] = {}
    for r in config.radii_mm:
        res = dict(next(done[k] for k, run in runs.items()
                        if run["part"] == "radius" and run["radius_mm"] == r))
        curves = (learning_curves(models, r, config.rl_seeds) if r in config.rl_radii_mm
                  else {})
        md += _comparison_section(config, r, evaluations, done, curves, res)
        if curves:
            references[r] = next(row["success_rate"] for row in res["comparison"]["reachable"]
                                 if row["agent"] == "graph")
        if r == config.radii_mm[0]:
            res["sensitivity"] = _sensitivity_results(runs, done)
            md += [f"### Sensitivity of the graph policy ({r:g} mm, reachable goals, "
                   f"{min(config.sensitivity_episodes, config.episodes)} tasks)", "",
                   *_sensitivity_tables(res["sensitivity"])]
        results["radii"][f"{r:g}"] = res
    # Plotting only, from files already there: starting Ray would cost more than drawing.
    curve_runs = learning_curve_runs(config, models, out, references)
    runs.update(curve_runs)
    done.update(_run_report_tasks(curve_runs, store, out, results, workers=1,
                                  progress=progress_bar, desc="learning curves"))
    figures = [(caption, name) for r in config.radii_mm for k, run in runs.items()
               if run["part"] == "figure" and run["radius_mm"] == r
               for caption, name in done[k]["figures"]]
    md += _figures_section(figures)
    md += ["## How to read the numbers", "", *_reading(results), ""]
    results["seconds"] = time.perf_counter() - t_start
    results["stamp"] = stamp(seconds=round(results["seconds"], 1),
                             computed=sum(t["computed"] for t in results["tasks"].values()))
    results["runs"] = [*_computing_runs(out / "results.json"), results["stamp"]]
    n_tasks = sum(t["tasks"] for t in results["tasks"].values())
    md[1:1] = ["", f"Run: {stamp_text(results['stamp'])}; {results['seconds'] / 60:.1f} min, "
               f"{results['stamp']['computed']} of {n_tasks} tasks computed in this run"
               + ("." if len(results["runs"]) == 1 else
                  f"; {len(results['runs'])} runs took {run_minutes(results):.1f} min in all.")]
    (out / "results.json").write_text(json.dumps(results, indent=1, default=json_default))
    report = out / "report.md"
    report.write_text("\n".join(md) + "\n")
    return report


def _computing_runs(previous: Path) -> list[dict[str, Any]]:
    """The stamps of the earlier runs into this directory that computed something (from its
    ``results.json``, if readable): a resumed report keeps the record of the runs its numbers
    come from, and their time."""
    try:
        runs = json.loads(previous.read_text()).get("runs", [])
    except (OSError, ValueError, AttributeError):
        return []
    return [r for r in runs if isinstance(r, dict) and r.get("computed")]


def run_minutes(results: dict[str, Any]) -> float:
    """The wall time of every run that made ``results``, min (the computing ones and the
    last)."""
    return sum(r.get("seconds", 0.0) for r in results.get("runs", [])) / 60


def _draw_world_tasks(config: ReportConfig, runs: dict[str, dict[str, Any]],
                      store: ResultStore, status: Status) -> None:
    """Draw (and cache) the world-reachable task set once, here, where evaluations of it are
    still to run: otherwise parallel workers would each spend minutes drawing the same set."""
    todo = [run for key, run in runs.items()
            if run.get("task_set") == "world-reachable" and store.get(key) is None]
    if todo:
        status(f"R = {config.radii_mm[0]:g} mm: world-reachable tasks (drawn once, then "
               "cached)")
        task_set_of(task_setup(todo[0]), "world-reachable", seed=todo[0]["task_seed"])


def _radius_runs(config: ReportConfig) -> dict[str, dict[str, Any]]:
    """The per-radius summary (:func:`radius_task`) of every radius, keyed by its parameters."""
    from experiments.parallel import parameter_key

    runs = [{**radius_parameters(config, r), "part": "radius",
             "sensitivity_episodes": config.sensitivity_episodes} for r in config.radii_mm]
    return {parameter_key(run): run for run in runs}


def _count_parts(runs: dict[str, dict[str, Any]]) -> str:
    """"N evaluation, M sensitivity, …": the tasks per part."""
    counts: dict[str, int] = {}
    for run in runs.values():
        counts[run["part"]] = counts.get(run["part"], 0) + 1
    return ", ".join(f"{n} {part}" for part, n in counts.items())


def _run_report_tasks(runs: dict[str, dict[str, Any]], store: ResultStore, out: Path,
                      results: dict[str, Any], *, workers: int | None,
                      address: str | None = None, progress: bool, desc: str
                      ) -> dict[str, dict[str, Any]]:
    """:func:`report_task` for every run not yet in ``store`` (a stored figure whose file is
    gone is drawn again); counts each part's tasks and how many were computed in
    ``results["tasks"]``."""
    from experiments.parallel import run_tasks

    for key, run in runs.items():
        stored = store.get(key) if run["part"] == "figure" else None
        if stored is not None and not all((out / f).is_file() for _, f in stored["figures"]):
            store.path(key).unlink()
    computed: set[str] = set()
    done = run_tasks(report_task, runs, store, workers=workers, address=address,
                     progress=progress, desc=desc, on_result=lambda key, _: computed.add(key))
    for key, run in runs.items():
        tally = results["tasks"].setdefault(run["part"], {"tasks": 0, "computed": 0})
        tally["tasks"] += 1
        tally["computed"] += key in computed
    return done


def _sensitivity_results(runs: dict[str, dict[str, Any]], done: dict[str, dict[str, Any]]
                         ) -> dict[str, list[dict[str, Any]]]:
    """Knob → its rows in the configuration's order (from the sensitivity tasks)."""
    sens: dict[str, list[dict[str, Any]]] = {}
    for key, run in runs.items():
        if run["part"] == "sensitivity":
            sens.setdefault(run["knob"], []).append(done[key])
    return sens


def _setup_section(config: ReportConfig) -> list[str]:
    """The report's title and its "Setup" section."""
    return [
        "# T42 caging: graph planner vs baselines vs RL", "",
        "Generated by `t42 report` (experiments/report.py). Everything below is measured in "
        "this run; the configuration is in `results.json`.", "",
        "## Setup", "",
        f"- Graph: node step 2 mm, ε = {math.degrees(DEFAULT_EPSILON):g}°, m = {DEFAULT_M}, "
        f"η = {DEFAULT_ETA * 1e3:g} mm (env success radius {DEFAULT_GOAL_TOLERANCE * 1e3:g} mm).",
        f"- Dynamics (defaults): {_flow_text(FlowParams())}.",
        f"- Task sets per radius: {config.episodes} reachable (goal passes the paper's graph "
        f"validity check) and {config.episodes} unrestricted (any caged goal), seed "
        f"{config.task_seed}; identical for every agent, including the noise of each episode. "
        f"For {config.radii_mm[0]:g} mm also {config.episodes} world-reachable (a goal the "
        "noise-free world itself reaches from the start), the set the robustness tables use.",
        f"- RL: DQN, DQN+HER, PPO at {config.rl_timesteps} env steps, seeds "
        f"{list(config.rl_seeds)}, hyperparameters in `agents/hyperparams.yml` (read by "
        "`agents.rl.ALGORITHMS`).", "",
    ]


def _train_rl(config: ReportConfig, models: Path, status: Status, *, workers: int | None,
              address: str | None, progress: bool) -> None:
    """Every (algorithm, radius, seed) run as an independent task, all trained in parallel
    first (the longest part of the report; resumable) and loaded per radius later."""
    rl_radii = [r for r in config.radii_mm if r in config.rl_radii_mm]
    if not rl_radii:
        return
    from agents.rl import ALGOS

    status(f"RL: {len(ALGOS)} algorithms × {len(rl_radii)} radii × {len(config.rl_seeds)} "
           f"seeds at {config.rl_timesteps} steps (trained once, then loaded from {models})")
    train_seeds(ALGOS, rl_radii, config.rl_seeds, models, timesteps=config.rl_timesteps,
                grid_mm=config.grid_mm, eval_points=config.eval_points,
                eval_episodes=config.eval_episodes, workers=workers, address=address,
                progress=progress)


def learning_curves(models: str | Path, r: float, seeds: Sequence[int]
                    ) -> dict[str, list[dict[str, Any]]]:
    """The RL learning curves of radius ``r`` mm under ``models``, per algorithm one per
    seed."""
    from agents.rl import ALGOS, model_dir

    curves: dict[str, list[dict[str, Any]]] = {}
    for seed in seeds:
        for algo in ALGOS:
            curve = model_dir(models, algo, r, seed) / "curve.json"
            curves.setdefault(algo, []).append(json.loads(curve.read_text()))
    return curves


WORLD_REACHABLE_TEXT = (
    "Goals the world itself reaches: the servo MDP of the env's dynamics proposes them, a "
    "search of the noise-free flow from the true start confirms them "
    "(`agents/flow_search.py`); the task set the deployable planner's targets are measured on.")
"""What the world-reachable table is."""
ROBUSTNESS_TEXT = {
    "noise-x2": "Doubled process noise (0.2 of the travel) and observation noise (1 mm).",
    "radius+2mm": "The object is 2 mm larger than the one the agents' maps are built for (the "
                  "tasks its maps can cage at).",
    "radius-2mm": "The object is 2 mm smaller than the one the agents' maps are built for (the "
                  "tasks its maps can cage at).",
}
"""One sentence per robustness world of the report."""


def _comparison_section(config: ReportConfig, r: float, runs: dict[str, dict[str, Any]],
                        evaluated: dict[str, Any], curves: dict[str, list[dict[str, Any]]],
                        res: dict[str, Any]) -> list[str]:
    """The "R = r mm" section: the graph, the comparison tables of both task sets and (first
    radius) the twin worlds; fills ``res``."""
    tables = {name: rows for name in TASK_SETS
              if (rows := [evaluated[k] for k, run in runs.items()
                           if run["radius_mm"] == r and run["task_set"] == name
                           and "world" not in run])}
    worlds = {w: [evaluated[k] for k, run in runs.items()
                  if run["radius_mm"] == r and run.get("world") == w]
              for w in config.worlds if r == config.radii_mm[0]}
    if len(config.rl_seeds) > 1:
        worlds = {w: seed_rows(rows, config.rl_seeds) for w, rows in worlds.items()}
    twin = {w: rows for w, rows in worlds.items() if w in config.twin_worlds}
    robust = {w: rows for w, rows in worlds.items() if w in config.robustness_worlds}
    if len(config.rl_seeds) > 1 and curves:
        res["comparison_per_seed"] = tables
        tables = {name: seed_rows(rows, config.rl_seeds) for name, rows in tables.items()}
    res["comparison"] = tables
    res["learning_curves"] = curves
    md = [f"## R = {r:g} mm", "",
          f"Graph: {res['graph']['n_nodes']} nodes, {res['graph']['n_edges']} edges, "
          f"{res['graph']['n_scc']} strongly connected components, largest "
          f"{res['graph']['largest_scc_fraction']:.3f} of V; "
          f"{res['graph']['reachable_pair_fraction']:.3f} of ordered node pairs are "
          "connected by a path.", ""]
    for name in tables:
        md += [f"### {name.capitalize()} goals ({config.episodes} tasks)", "",
               *([WORLD_REACHABLE_TEXT, ""] if name == "world-reachable" else []),
               format_table(tables[name], markdown=True), ""]
    if robust:
        res["robustness"] = robust
        for world, rows in robust.items():
            md += [f"### Robustness: `{world}` (the first {config.robustness_episodes} "
                   "world-reachable tasks)", "",
                   f"{ROBUSTNESS_TEXT[world]} The same agents (built for R = {r:g} mm and the "
                   "default noise), the same episode seeds.", "",
                   format_table(rows, markdown=True), ""]
    if twin:
        res["twin"] = twin
        for world, rows in twin.items():
            md += [f"### The MuJoCo twin: `{world}` (the first {config.twin_episodes} "
                   "reachable tasks)", "",
                   "A world the planners were not built from (`t42_env/twin`): the same "
                   "tasks and agents, the same episode seeds.", "",
                   format_table(rows, markdown=True), ""]
    return md


def _figures_section(figures: list[tuple[str, str]]) -> list[str]:
    """The "Figures" section: each figure with its caption."""
    return ["## Figures", "", *(f"![{cap}]({Path(p).name})\n\n*{cap}*\n" for cap, p in figures)]


def _flow_text(p: FlowParams) -> str:
    return (f"control period {p.control_period:g} s, v_max {p.max_speed:g} m/s "
            f"({p.max_speed * p.control_period * 1e3:g} mm per action), friction "
            f"{p.friction_force:g} N, process noise {DEFAULT_PROCESS_NOISE:g}·travel, observation "
            f"noise {DEFAULT_OBSERVATION_NOISE * 1e3:g} mm")


def _sensitivity_tables(sens: dict[str, list[dict[str, Any]]]) -> list[str]:
    lines: list[str] = []
    for knob, rows in sens.items():
        lines += [f"**{knob}**", "", "| value | success | 95% CI | drop | no path | timeout "
                  "| steps |", "|---|---|---|---|---|---|---|"]
        for row in rows:
            ci = row["success_ci95"]
            steps = "–" if row["mean_steps"] is None else f"{row['mean_steps']:.1f}"
            lines.append(f"| {row['value']:g} | {row['success_rate']:.3f} | [{ci[0]:.2f}, "
                         f"{ci[1]:.2f}] | {row['drop_rate']:.3f} | {row['no_path_rate']:.3f} | "
                         f"{row['timeout_rate']:.3f} | {steps} |")
        lines.append("")
    return lines


def _reading(results: dict[str, Any]) -> list[str]:
    """Sentences computed from the results: which agent wins, how the graph policy fails, and
    the measurements that explain it."""
    lines: list[str] = []
    for r, res in results["radii"].items():
        rows = res["comparison"]["reachable"]
        by = {x["agent"]: x for x in rows}
        best = max(rows, key=lambda x: x["success_rate"])
        g = by["graph"]
        pf = res.get("plan_following", {})
        lines.append(
            f"- **{r} mm, reachable goals**: best **{best['agent']}** "
            f"({best['success_rate']:.3f}); the paper's graph policy {g['success_rate']:.3f} "
            f"(95% CI {g['success_ci95'][0]:.2f}–{g['success_ci95'][1]:.2f}), failing by "
            f"no path {g['no_path_rate']:.3f}, drop {g['drop_rate']:.3f}, timeout "
            f"{g['timeout_rate']:.3f}. The graph has {res['graph']['n_scc']} SCCs over "
            f"{res['graph']['n_nodes']} nodes (largest {res['graph']['largest_scc_fraction']:.3f}"
            f" of V): its edges run one way, so a node off the planned path rarely leads back. "
            f"{res['reachable_goals_toward_palm']:.2f} of the reachable goals lie closer to the "
            "palm than their start.")
        if pf.get("actions"):
            lines.append(
                f"  Without any noise, {pf['landing_on_planned_path']:.2f} of the graph policy's "
                f"{pf['actions']} actions land on a node of the path planned before them: one "
                f"action moves the object {pf['travel_per_action_mm_mean']:.1f} mm on average "
                f"(one edge is {pf['edge_length_mm']:.0f}–{pf['edge_length_mm'] * 2**0.5:.1f} "
                f"mm) and the landing is {pf['deviation_from_path_mm_median']:.1f} mm (median) "
                "from the path's nodes. The graph assumes an action moves the object one edge "
                "along γ at the node; the dynamics integrate the flow for a whole control period "
                "at the continuous position.")
        sens = res.get("sensitivity", {})
        if sens.get("control_period_s"):
            cps = ", ".join(f"T = {row['value']:g} s: {row['success_rate']:.3f}"
                            for row in sens["control_period_s"])
            lines.append(f"  Shorter control periods (less travel per action) change the graph "
                         f"policy's success to {cps} (same tasks, same map library: only how "
                         "far one action carries the object changes).")
        for algo in ("dqn", "dqn-her", "ppo"):
            if algo in by:
                lines.append(f"  {algo}: {by[algo]['success_rate']:.3f} (random "
                             f"{by['random']['success_rate']:.3f}, greedy "
                             f"{by['greedy']['success_rate']:.3f}) at "
                             f"{results['config']['rl_timesteps']} training steps.")
    lines.append(
        "- `graph-flow` plans on edges made of the env's own noise-free one-period flow "
        "(EnergyGradientGraph.from_flow) and executes the edge's action, so plan and execution "
        "agree up to noise and off-node starts. `mdp` samples every (node, action) pair's "
        "noisy one-period outcomes (agents/mdp.py), solves each goal by value iteration for the "
        "probability of reaching it, and re-checks its best actions from the observed position "
        "and the servos' actuation at every step. `greedy` has no failure mode of its own: it "
        "keeps pushing toward the goal until it reaches it, drops the object or times out.")
    return lines


def json_default(obj: Any) -> Any:
    """JSON for numpy scalars and arrays, sequences and anything else as its text."""
    if isinstance(obj, np.integer | np.floating | np.bool_):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Sequence):
        return list(obj)
    return str(obj)


# ---------------------------------------------------------------------------- publishing
def results_tables(results: dict[str, Any]) -> str:
    """The reachable-goal comparison of every radius in a report's ``results.json``, as fixed
    width text (what ``t42 report`` prints at the end)."""
    parts = []
    for r, res in results["radii"].items():
        rows = res["comparison"]["reachable"]
        parts.append(f"R = {r} mm, {rows[0]['episodes']} reachable goals:\n{format_table(rows)}")
    return "\n\n".join(parts)


SUMMARY_COLUMNS = (("reachable", "reachable goals"), ("world-reachable", "world-reachable"),
                   ("noise-x2", "doubled noise"), ("mujoco", "MuJoCo twin"))
"""The summary table's columns: a task set of the first radius's comparison or another world
(:data:`ROBUSTNESS_TEXT`, the twin worlds) → its heading."""


def summary_markdown(results: dict[str, Any]) -> str:
    """The short results table (success per agent on the first radius's task sets and worlds)
    with one line saying what it is and where it was run: ``docs/results/summary.md``, and the
    README's results block. No links: the same text is read from both places."""
    r, res = next(iter(results["radii"].items()))
    tables = {**res["comparison"], **res.get("robustness", {}), **res.get("twin", {})}
    columns = [(key, head) for key, head in SUMMARY_COLUMNS if key in tables]
    agents = [row["agent"] for row in tables["reachable"]]
    cell = {key: {row["agent"]: row for row in tables[key]} for key, _ in columns}

    def rate(key: str, agent: str) -> str:
        row = cell[key].get(agent)
        return "–" if row is None else f"{row['success_rate']:.2f}"

    episodes = {key: tables[key][0]["episodes"] for key, _ in columns}
    lines = ["| agent | " + " | ".join(f"{head} ({episodes[key]})" for key, head in columns)
             + " |", "|---|" + "---|" * len(columns)]
    lines += [f"| {a} | " + " | ".join(rate(key, a) for key, _ in columns) + " |"
              for a in agents]
    s = results.get("stamp", {})
    runs = results.get("runs", [s])
    first = runs[0] if runs else s
    made = (f"{run_minutes(results):.0f} min" if len(runs) <= 1 else
            f"{len(runs)} runs, {run_minutes(results):.0f} min in all, the first "
            f"{stamp_text(first)}")
    return "\n".join([
        f"Success rate, R = {r} mm, seeded tasks shared by every agent (their number in "
        f"brackets). `t42 report`, {stamp_text(s)}; {made}.", "", *lines])


RESULTS_BEGIN = "<!-- results: written by `t42 report --publish` (docs/results/summary.md) -->"
RESULTS_END = "<!-- /results -->"
"""The markers around the README's results block, which :func:`update_readme` rewrites."""


def publish(report_dir: str | Path, docs_dir: str | Path = "docs/results") -> Path:
    """Copy a finished report (``report.md``, ``results.json``, its figures) into ``docs_dir``
    (what was there before is replaced) and write ``summary.md``
    (:func:`summary_markdown`); returns ``docs_dir``."""
    import shutil

    src, dst = Path(report_dir), Path(docs_dir)
    results = json.loads((src / "results.json").read_text())
    dst.mkdir(parents=True, exist_ok=True)
    for old in (*dst.glob("*.png"), *(dst / n for n in ("report.md", "results.json",
                                                         "summary.md"))):
        old.unlink(missing_ok=True)
    for f in (src / "report.md", src / "results.json", *sorted(src.glob("*.png"))):
        shutil.copy2(f, dst / f.name)
    (dst / "summary.md").write_text(summary_markdown(results) + "\n")
    return dst


def update_readme(readme: str | Path, summary: str | Path = "docs/results/summary.md") -> bool:
    """Replace the block between :data:`RESULTS_BEGIN` and :data:`RESULTS_END` in ``readme``
    with ``summary``'s text; ``False`` (nothing written) where the markers are missing."""
    path = Path(readme)
    text = path.read_text()
    begin, end = text.find(RESULTS_BEGIN), text.find(RESULTS_END)
    if begin < 0 or end < begin:
        return False
    body = Path(summary).read_text().strip()
    path.write_text(text[:begin + len(RESULTS_BEGIN)] + "\n" + body + "\n" + text[end:])
    return True


def readme_block(readme: str | Path) -> str | None:
    """The text between the README's results markers, or ``None`` without them."""
    text = Path(readme).read_text()
    begin, end = text.find(RESULTS_BEGIN), text.find(RESULTS_END)
    if begin < 0 or end < begin:
        return None
    return text[begin + len(RESULTS_BEGIN):end].strip()
