"""``t42 train``, ``t42 compare``, ``t42 report`` and the figures ``t42 plot trajectory``,
``t42 plot learning-curves``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from experiments.commands.sweep import add_parallel_arguments, checked_address
from experiments.inputs import (
    check_library_size,
    grid_mm,
    output_dir,
    output_file,
    positive_int,
    radius_mm,
    random_seed,
)
from experiments.worlds import WORLDS, world_case
from t42_env.memory import check_memory

DEFAULT_MODELS = "models"


def _budget(args: argparse.Namespace) -> int:
    from agents.rl import BIG_TIMESTEPS, QUICK_TIMESTEPS

    if args.timesteps is not None:
        return int(args.timesteps)
    return BIG_TIMESTEPS if args.big else QUICK_TIMESTEPS


def _seeds(args: argparse.Namespace) -> list[int]:
    """``--seed S --seeds N``: S, S + 1, …, S + N − 1."""
    return [args.seed + k for k in range(args.seeds)]


def _cmd_train(args: argparse.Namespace) -> int:
    from agents.rl import (
        check_hyperparameters,
        hyperparameters,
        load_hyperparameters,
        model_dir,
        train,
    )
    from experiments.report import setup_radius, train_seeds

    hyperparameters(args.algo)  # a clear error for an unknown algorithm before any work
    # ... and for a bad hyperparameter file: its layout, then its settings against SB3's
    # constructor (on a small synthetic env: seconds, before the library and any file).
    hp = load_hyperparameters(args.hyperparams)[args.algo] if args.hyperparams else None
    if args.seeds > 1:
        if args.hyperparams:
            raise ValueError("--hyperparams trains one model; with --seeds the models use "
                             "agents/hyperparams.yml")
        if args.output:
            raise ValueError("-o names one model directory; with --seeds the models go to "
                             "--models MODELS/r{R}mm/{algo}/seed{S}")
        address = checked_address(args, args.workers)
        output_dir(args.models, "--models")
        check_library_size(args.radius_mm, args.grid_mm)
        runs = train_seeds([args.algo], [args.radius_mm], _seeds(args), args.models,
                           timesteps=_budget(args), grid_mm=args.grid_mm, workers=args.workers,
                           address=address, progress=not args.no_progress)
        print(json.dumps({"algo": args.algo, "seeds": _seeds(args), "trained": runs}))
        return 0
    if hp is not None:
        check_hyperparameters(args.algo, hp, where=f"{args.hyperparams}: {args.algo}")
    # Created by train() once the model is built: a refused run leaves no empty directory.
    out = output_dir(args.output, "-o", create=False) if args.output else output_dir(
        model_dir(args.models, args.algo, args.radius_mm, args.seed), "--models", create=False)
    check_library_size(args.radius_mm, args.grid_mm)
    setup = setup_radius(args.radius_mm, 1, grid_mm=args.grid_mm,
                         progress=not args.no_progress)
    result = train(args.algo, setup.library, setup.graph_policy.planner, out,
                   timesteps=_budget(args), seed=args.seed, progress_bar=not args.no_progress,
                   hyperparams=hp)
    print(json.dumps({"algo": args.algo, "model": str(result.model_path),
                      "curve": str(result.curve_path), "timesteps": result.timesteps,
                      "train_seconds": round(result.seconds, 2),
                      "final_success_rate": (result.curve["success_rate"] or [None])[-1]}))
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from agents.evaluation import TASK_BYTES, evaluate, format_table
    from experiments.report import (
        baseline_agents,
        rl_agents,
        seed_rows,
        setup_radius,
        stored_rl_agents,
        train_seeds,
        world_reachable_tasks,
    )

    seeds = _seeds(args)
    parallel = not args.no_rl and len(seeds) > 1  # the seeds' training runs are tasks
    address = checked_address(args, args.workers) if parallel or args.address else None
    if not args.no_rl:
        output_dir(args.models, "--models")  # missing models are trained and saved there
    check_library_size(args.radius_mm, args.grid_mm)
    check_memory(args.episodes * TASK_BYTES * 2,
                 f"--episodes {args.episodes} (two task sets and their episodes)",
                 advice="use fewer episodes")
    # The stored models are read before the library: a damaged file is refused before any work.
    stored = (stored_rl_agents(args.models, args.radius_mm, timesteps=_budget(args),
                               seed=args.seed) if not args.no_rl and not parallel else None)
    show = not (args.no_progress or args.json)
    setup = setup_radius(args.radius_mm, args.episodes, grid_mm=args.grid_mm,
                         task_seed=args.seed, progress=show)
    agents = baseline_agents(setup, seed=args.seed)
    if parallel:
        from agents.rl import ALGOS

        train_seeds(ALGOS, [args.radius_mm], seeds, args.models, timesteps=_budget(args),
                    grid_mm=args.grid_mm, workers=args.workers, address=address,
                    progress=show)
        for s in seeds:
            models, _ = rl_agents(setup, args.models, timesteps=_budget(args), seed=s,
                                  train_missing=False)
            agents.update({f"{algo}-s{s}": m for algo, m in models.items()})
    elif not args.no_rl:
        models, _ = rl_agents(setup, args.models, timesteps=_budget(args), seed=args.seed,
                              progress_bar=show, stored=stored)
        agents.update(models)
    task_set = ("unrestricted" if args.unrestricted
                else "world-reachable" if args.world_reachable else "reachable")
    tasks = setup.unrestricted if args.unrestricted else setup.reachable
    if args.world_reachable:
        tasks = world_reachable_tasks(setup, args.episodes, seed=args.seed)
    worlds = list(dict.fromkeys(args.backend))
    rows, per_seed = [], []
    for world in worlds:  # the same agents on the same tasks in each world
        lib, world_tasks, env_kwargs = world_case(world, setup.library, tasks)
        world_rows = [{**evaluate(a, world_tasks, lib, name=n, progress=show,
                                  env_kwargs=env_kwargs)[0].row(), "world": world}
                      for n, a in agents.items()]
        per_seed += world_rows
        if len(seeds) > 1:  # each RL algorithm's seeds as one row: mean, interval across seeds
            world_rows = seed_rows(world_rows, seeds)
        rows += [{**r, "agent": r["agent"] if worlds == ["sim"] else f"{r['agent']} @ {world}"}
                 for r in world_rows]
    if args.json:
        extra = {"rl_seeds": seeds, "per_seed_rows": per_seed} if len(seeds) > 1 else {}
        print(json.dumps({"radius_mm": args.radius_mm, "episodes": args.episodes,
                          "task_set": task_set,
                          "seed": args.seed, "worlds": worlds, "rows": rows, **extra}))
    else:
        print(format_table(rows))
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from experiments.report import BIG, QUICK, publish, results_tables, update_readme, write_report

    workers = args.workers or (None if args.big or args.address else 1)
    address = checked_address(args, workers)
    out = output_dir(args.output, "-o")
    if args.models is not None:
        output_dir(args.models, "--models")
    docs = output_dir(args.publish, "--publish") if args.publish is not None else None
    report = write_report(out, BIG if args.big else QUICK, models_root=args.models,
                          progress_bar=not args.no_progress, workers=workers, address=address)
    results = json.loads((report.parent / "results.json").read_text())
    print(results_tables(results))
    print(f"\n{report} ({len(list(report.parent.glob('*.png')))} figures, results.json) "
          f"in {results['seconds'] / 60:.1f} min")
    if docs is not None:
        publish(out, docs)
        readme = Path("README.md")
        updated = readme.is_file() and update_readme(readme, docs / "summary.md")
        print(f"published into {docs}/" + ("; README.md's results block updated" if updated
                                           else " (no README.md results block here)"))
    return 0


def _cmd_trajectory(args: argparse.Namespace) -> int:
    from experiments.report import setup_radius
    from experiments.trajectory import find_example, plot_trajectory

    out = output_file(args.output, "-o", image=True)
    setup = setup_radius(args.radius_mm, args.search, task_seed=args.seed,
                         progress=not args.no_progress)
    example = find_example(setup.graph_policy, setup.reachable, limit=args.search)
    if example is None:
        raise ValueError(f"no successful graph-policy episode among {args.search} tasks "
                         "(--search)")
    print(plot_trajectory(example, setup.library, out))
    return 0


def _cmd_curves(args: argparse.Namespace) -> int:
    from agents.evaluation import evaluate
    from agents.rl import ALGOS, model_dir
    from experiments.report import plot_learning_curves, setup_radius

    out = output_file(args.output, "-o", image=True)
    curves = {}
    for algo in ALGOS:
        for seed in args.seeds:
            f = model_dir(args.models, algo, args.radius_mm, seed) / "curve.json"
            if f.exists():
                curves.setdefault(algo, []).append(json.loads(f.read_text()))
    if not curves:
        raise ValueError(f"no learning curves under {args.models} for {args.radius_mm:g} mm; "
                         "run `t42 train` first")
    setup = setup_radius(args.radius_mm, args.episodes, progress=not args.no_progress)
    ref, _ = evaluate(setup.graph_policy, setup.reachable, setup.library, name="graph",
                      progress=not args.no_progress)
    print(plot_learning_curves(curves, out, reference=ref.success_rate,
                               title=f"R = {args.radius_mm:g} mm"))
    return 0


def register(subparsers: argparse._SubParsersAction, plot_subparsers: argparse._SubParsersAction
             ) -> None:
    """Add the agent commands and figures (agents.rl, i.e. torch, is imported only when a
    command runs)."""
    def common(p: argparse.ArgumentParser, budget: bool = True) -> None:
        p.add_argument("--radius-mm", type=radius_mm, default=18.0,
                       help="object radius, mm (18)")
        p.add_argument("--grid-mm", type=grid_mm, default=1.0, help="energy-map grid, mm (1)")
        p.add_argument("--models", default=DEFAULT_MODELS,
                       help=f"directory of trained models ({DEFAULT_MODELS}/)")
        if budget:
            p.add_argument("--timesteps", type=positive_int, default=None,
                           help="RL budget in env steps (default 20000, --big 300000)")
            p.add_argument("--big", action="store_true", help="the big RL budget")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")

    def seeds(p: argparse.ArgumentParser, what: str) -> None:
        p.add_argument("--seeds", type=positive_int, default=1,
                       help=f"{what} N seeds, --seed … --seed + N − 1, one task each (in "
                            "parallel; a model with this budget already there is kept)")
        add_parallel_arguments(p)

    p = subparsers.add_parser("train", help="train DQN, DQN+HER or PPO; writes model + curve")
    p.add_argument("algo", help="dqn, dqn-her or ppo")
    common(p)
    p.add_argument("--seed", type=random_seed, default=0)
    seeds(p, "train")
    p.add_argument("-o", "--output", default=None,
                   help="model directory (default MODELS/r{R}mm/{algo}/seed{S})")
    p.add_argument("--hyperparams", default=None, metavar="FILE",
                   help="RL-Zoo style YAML of the layout of agents/hyperparams.yml (default "
                        "that file)")
    p.set_defaults(func=_cmd_train)

    p = subparsers.add_parser("compare", help="every agent on the same seeded task set")
    common(p)
    p.add_argument("--episodes", type=positive_int, default=200, help="tasks (200)")
    p.add_argument("--seed", type=random_seed, default=0, help="task-set and RL seed (0)")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--unrestricted", action="store_true",
                       help="any caged goal instead of graph-reachable goals")
    which.add_argument("--world-reachable", action="store_true",
                       help="goals reachable in the world the agents act in (the (node, servo "
                            "pair) MDP of the env's own dynamics proposes, a search of the "
                            "noise-free world confirms) instead of in the paper's graph")
    p.add_argument("--no-rl", action="store_true", help="skip the RL agents")
    p.add_argument("--json", action="store_true", help="one JSON object with a row per agent")
    p.add_argument("--backend", nargs="+", choices=list(WORLDS), default=["sim"],
                   help="world(s) to run the agents in: the energy-flow simulator (sim), the "
                        "MuJoCo twin (mujoco), the twin without friction and/or without "
                        "finger–finger contact; rows per agent and world (sim)")
    seeds(p, "RL agents: train or load")
    p.set_defaults(func=_cmd_compare)

    p = subparsers.add_parser("report", help="Markdown report with every figure and table")
    p.add_argument("-o", "--output", default="out/report", help="directory (out/report)")
    p.add_argument("--models", default=None, help="models directory (OUTPUT/models)")
    p.add_argument("--big", action="store_true",
                   help="500 tasks per set, 300k RL steps, 3 seeds, all radii (hours)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--publish", nargs="?", const="docs/results", default=None, metavar="DIR",
                   help="also copy the report into DIR (docs/results), stamped with the commit, "
                        "machine and date, and rewrite README.md's results block")
    add_parallel_arguments(p, default="serial; with --big local Ray with all cores")
    p.set_defaults(func=_cmd_report)

    p = plot_subparsers.add_parser("trajectory", help="an executed trajectory with re-planning "
                                                      "(Fig. 5)")
    p.add_argument("--radius-mm", type=radius_mm, default=18.0, help="object radius, mm (18)")
    p.add_argument("--seed", type=random_seed, default=0, help="task-set seed (0)")
    p.add_argument("--search", type=positive_int, default=60, help="tasks searched (60)")
    p.add_argument("-o", "--output", default="trajectory.png", help="PNG path")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_trajectory)

    p = plot_subparsers.add_parser("learning-curves", help="RL success rate vs steps, with the "
                                                           "graph policy as reference")
    p.add_argument("--radius-mm", type=radius_mm, default=18.0, help="object radius, mm (18)")
    p.add_argument("--models", default=DEFAULT_MODELS, help="models directory")
    p.add_argument("--seeds", type=random_seed, nargs="+", default=[0],
                   help="seeds to draw ([0])")
    p.add_argument("--episodes", type=positive_int, default=200,
                   help="tasks for the graph reference line (200)")
    p.add_argument("-o", "--output", default="learning_curves.png", help="PNG path")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_curves)
