"""Compile every numba kernel once, into numba's on-disk cache, so that no command pays for it.

The kernels (finger–finger contact in :mod:`t42_env.contact`, the flow in
:mod:`t42_env.dynamics`, the MDP solvers in :mod:`agents`) are compiled on their first call
and cached next to their sources (``__pycache__/*.nbi``, ``*.nbc``, keyed by the source file,
the argument types and this CPU); a fresh clone has none, and compiling them costs a minute or
two of CPU — more than everything else ``t42 demo`` does. ``scripts/bootstrap.sh`` runs
``python -m experiments.warmup`` after installing, which calls each kernel on a small problem
with the argument types the real runs use, in two processes at once (the contact kernels in
one, the rest in the other: numba compiles with the GIL held, so one process compiles on one
core). A kernel whose source changed is recompiled at its next call, as without the warm-up.

``python -m experiments.warmup [PART]``: both parts in parallel, or only ``PART``
(:data:`PARTS`) in this process.
"""

from __future__ import annotations

import subprocess
import sys
import time


def _contact() -> None:
    """The contact build: a 4 mm library of the identified hand (its fingers touch)."""
    from t42_env import EnergyMapLibrary, HandParams

    EnergyMapLibrary.build(HandParams.t42(), 0.018, grid_spacing=0.004)


def _flow() -> None:
    """Everything downstream of a library, on a separable 4 mm one (no contact kernels): the
    env and its vector env, the MDP agents (build, solve, act) and the flow search."""
    import gymnasium as gym
    import numpy as np

    import t42_env  # noqa: F401  (registers T42Caging-v0)
    from agents.evaluation import evaluate, make_task_set
    from agents.flow_search import FlowSearch
    from agents.policies import GraphPlannerPolicy
    from agents.registry import make_agent
    from t42_env import EnergyMapLibrary, HandParams
    from t42_env.contact import free_fingers
    from t42_env.dynamics import _ramp, flow_track

    lib = EnergyMapLibrary.build(HandParams.t42().replace(finger_contact=False), 0.018,
                                 grid_spacing=0.004)
    policy = GraphPlannerPolicy.from_library(lib, node_step=0.004)
    tasks = make_task_set(lib, 2, seed=0, planner=policy.planner)
    for name in ("mdp-servo", "mdp", "graph-flow", "greedy"):
        agent = make_agent(name, policy)
        evaluate(agent, tasks, lib, max_episode_steps=5)
        if name == "mdp-servo":  # a fixed policy's exact values (experiments.sample_optimism)
            mdp = agent.mdp
            mdp.policy_values(tasks.goals[0], mdp.greedy_rows(mdp.solve(tasks.goals[0])))
    venv = gym.make_vec("T42Caging-v0", num_envs=4, library=lib)
    venv.reset(seed=0)
    for _ in range(3):
        venv.step(venv.action_space.sample())
    venv.close()
    FlowSearch(lib, max_states=2000).search(tasks.starts[0], tasks.goals[0])
    # The replay judge (t42 fidelity, t42 identify): recorded command paths through the world.
    flow_track(lib, tasks.starts[:1], lib.actuations[:1], np.repeat(lib.actuations[None, :3], 1, 0))
    # Called from Python only on rarer paths: the servos ramping on after a drop, and the free
    # fingers of a closed hand meeting each other (drawing a frame without a library's angles).
    _ramp(0.1, 0.5, 0.3)
    free_fingers(HandParams.t42(), np.array([1.0, 1.0]))


PARTS = {"contact": _contact, "flow": _flow}
"""The parts, each run in its own process: name → what it calls."""


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args:
        unknown = [a for a in args if a not in PARTS]
        if unknown:
            print(f"warmup: unknown part(s) {unknown}; parts are {', '.join(PARTS)}",
                  file=sys.stderr)
            return 2
        for name in args:
            PARTS[name]()
        return 0
    t0 = time.perf_counter()
    procs = {name: subprocess.Popen([sys.executable, "-m", "experiments.warmup", name])
             for name in PARTS}
    codes = {name: p.wait() for name, p in procs.items()}
    failed = [name for name, code in codes.items() if code != 0]
    print(f"numba kernels compiled and cached in {time.perf_counter() - t0:.0f} s"
          + (f"; failed: {', '.join(failed)}" if failed else ""), file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
