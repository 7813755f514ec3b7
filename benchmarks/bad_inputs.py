"""The one table of bad inputs, tried as a new user would: one fresh process per case.

    python benchmarks/bad_inputs.py [--json] [--only SUBSTRING ...] [--timeout 120] [--jobs 2]

The same table is what ``tests/test_bad_inputs.py`` asserts, case by case. Each case runs
``python -m experiments.cli ...`` (or a short Python snippet for the library API) in an empty
working directory with its own ``TMPDIR`` (and its own ``T42_CACHE_DIR`` unless it reads the
warm one), ``--jobs`` cases at a time, and is classified:

* ``clear``: the expected exit status, no traceback, and the last line of stderr names what the
  case says it must (the flag, the unit the user typed, the allowed values) — for a ``t42``
  error also ``t42 CMD: error: …`` with nothing on stdout; a case that must succeed, its check;
* ``unclear``: the expected exit status and no traceback, but the message does not say it;
* ``silent``: a case that planted a damaged cache file, and it was not reported;
* ``accepted``: the meaningless input ran (exit 0) or a wrong exit status;
* ``traceback``, ``crash`` (killed by a signal, e.g. a segfault), ``hang`` (past the timeout,
  then killed).

``leftovers``, whatever the outcome: files left in the case's ``TMPDIR``; ``*.tmp*`` and
``*.lock`` files and empty directories in its own cache (not in the shared warm one, where
other processes may hold live ones); empty directories under its working directory; and, for a
case that fails, any file it wrote in its working directory (bad input writes nothing).

The warm cache is ``$T42_CACHE_DIR`` (else the user's cache), filled once per run with the
18 mm libraries at 1 and 2 mm (keyed and locked, so sharing it is safe). To measure another
checkout, put it first on the path: ``PYTHONPATH=/path/to/checkout python
benchmarks/bad_inputs.py``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

PY = sys.executable

SNIPPET = """
import sys
try:
{body}
except Exception as exc:
    print(f"{{type(exc).__name__}}: {{exc}}".splitlines()[0], file=sys.stderr)
    sys.exit(2)
"""


@dataclass(frozen=True)
class Case:
    """One bad input: ``argv`` for ``t42`` or Python ``code``; ``mention``: substrings the error
    line must contain; ``cache``: "warm" (shared, pre-built), "fresh" (empty) or "file" (a
    regular file); ``exit``: the expected status; ``files``: written into the working directory
    first (name → text); ``sigint``: send Ctrl-C once stderr shows output; ``check``: extra
    condition on (stdout, cwd) that must hold; ``stdout_has`` / ``stderr_has``: substrings a
    successful case must print; ``corrupt``: the case damages a cache file, which must be
    reported (``stderr_has``) or the outcome is ``silent``; ``stdout_ok``: a failing ``t42``
    case may print (a report) before its error line."""

    name: str
    argv: tuple[str, ...] = ()
    code: str = ""
    mention: tuple[str, ...] = ()
    cache: str = "warm"
    exit: int = 2
    files: tuple[tuple[str, str], ...] = ()
    sigint: bool = False
    check: str = ""
    stdout_has: tuple[str, ...] = ()
    stderr_has: tuple[str, ...] = ()
    corrupt: bool = False
    stdout_ok: bool = False
    limit_gb: float = 0.0
    """Cap the process's data segment (GB), for cases that would otherwise eat the machine."""
    fsize_mb: float = 0.0
    """Cap the size of files the (first) process writes, MB: a save fails part-way."""
    then: tuple[str, ...] = ()
    """A second ``t42`` command in the same cache, the one judged (the first one is the
    damage: e.g. killed mid-save by the file-size cap)."""


# ---------------------------------------------------------------------------- inputs
HIL = ("hil", "--emulated", "--synthetic", "--json")
CAL = ("calibrate", "--emulated", "--synthetic")
R_MAX = "112.565"
"""The T42's largest object radius, mm, as the radius flags print it."""
SPEC = json.dumps({"points": [{"radius_mm": 18}], "fixed": {"grid_mm": 3},
                   "agents": ["greedy"], "episodes": 1})
"""A sweep of one cheap point (3 mm grid, one episode)."""
SWEEP = ("sweep", "s.json", "-o", "out", "--no-progress")
COMPARE_MODELS = ("compare", "--grid-mm", "2", "--episodes", "2", "--timesteps", "64",
                  "--models", "models", "--no-progress")
"""``t42 compare`` loading the RL models of a 64-step budget from ``models/``."""


def _hyperparams(old: str, new: str) -> tuple[tuple[str, str], ...]:
    """``agents/hyperparams.yml`` with ``old`` replaced by ``new``, as the case's ``hp.yml``."""
    text = (Path(__file__).resolve().parents[1] / "agents" / "hyperparams.yml").read_text()
    assert old in text, old
    return (("hp.yml", text.replace(old, new)),)


def _attractor(spacing: float) -> str:
    """A snippet's prelude: the synthetic library on a ``spacing`` m grid (no energy model:
    milliseconds)."""
    return ("from t42_env.testing import attractor_library\n"
            f"lib = attractor_library(spacing={spacing})\n")


ATTRACTOR = _attractor(0.004)
ENV = ("import gymnasium as gym, t42_env\n" + ATTRACTOR
       + "env = gym.make('T42Caging-v0', library=lib)\n")
WORLD_TASKS = """import glob, json, os, numpy as np
import experiments.report as report
from agents.evaluation import make_task_set
from agents.policies import GraphPlannerPolicy
""" + _attractor(0.006) + """policy = GraphPlannerPolicy.from_library(lib, node_step=0.006)
tasks = make_task_set(lib, 3, seed=0, planner=policy.planner)
setup = report.RadiusSetup(18.0, lib, policy, tasks, tasks)
first = report.world_reachable_tasks(setup, 2, seed=4)
[f] = glob.glob(os.environ["T42_CACHE_DIR"] + "/tasks/world-reachable-*.json")
"""
"""A snippet's prelude: a world-reachable task set drawn and cached (``f`` its file); on a 6 mm
grid, since these cases are about the cache file (the MDP and the searches: seconds, not half a
minute as on 4 mm)."""
WORLD_TASKS_AGAIN = """again = report.world_reachable_tasks(setup, 2, seed=4)
assert np.array_equal(again.goals, first.goals), again.goals
print("the same tasks, redrawn")"""
MAPS = """import glob, os, numpy as np
from t42_env import EnergyMapLibrary, HandParams
lib, _ = EnergyMapLibrary.cached(HandParams.t42(), 0.018, grid_spacing=0.004)
[f] = glob.glob(os.environ["T42_CACHE_DIR"] + "/maps-*.npz")
"""
MAPS_AGAIN = """again, hit = EnergyMapLibrary.cached(HandParams.t42(), 0.018, grid_spacing=0.004)
assert not hit and np.array_equal(again.energy, lib.energy, equal_nan=True)
print("rebuilt")"""
NOT_RAY = """import socket, sys
from experiments.cli import main
# Listening: the kernel accepts the connection, nothing ever answers (not a Ray head).
server = socket.create_server(("127.0.0.1", 0))
port = server.getsockname()[1]
sys.exit(main([{argv}, "--address", f"{scheme}127.0.0.1:{{port}}"]))"""
DROP = """import warnings, numpy as np, gymnasium as gym, t42_env
from t42_env.actions import actuation_pairs
from t42_env.testing import bowl_library
# Every map's minimum lies outside the cage: the object leaves it within a few steps.
xs, ys = np.arange(-15, 16) * 0.002, 0.03 + np.arange(31) * 0.002
lib = bowl_library([[0.1, 0.06]] * 100, xs=xs, ys=ys, actuations=actuation_pairs(),
                   cage=((0.0, 0.06), 0.02))
env = gym.make("T42Caging-v0", library=lib)
env.reset(seed=0, options={"start": [0.0, 0.06], "goal": [-0.01, 0.06]})
for _ in range(50):
    _, r, terminated, _, info = env.step(0)
    if terminated:
        break
assert info["dropped"] and r < 0, info
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    _, r2, terminated2, _, info2 = env.step(0)
assert r2 == 0.0 and terminated2 and info2["reward_drop"] == 0.0, (r2, info2)
assert any("after this episode terminated" in str(w.message) for w in caught)
print("warned, no second drop penalty")"""
RENDER = """import numpy as np, gymnasium as gym, t42_env
from t42_env import EnergyMapLibrary, HandParams
from t42_env.hand import LEFT, RIGHT, finger_points
from t42_env.rendering import world_to_pixel
lib, _ = EnergyMapLibrary.cached(HandParams.t42(), 0.018, grid_spacing=0.002)
env = gym.make("T42Caging-v0", library=lib, render_mode="rgb_array")
env.reset(seed=0, options={"start": [0.064, 0.06]})
h, w, _ = env.render().shape
i, j = np.nonzero(lib.caged_any)
r, hand = lib.object_radius, lib.hand
edge = [(x + dx, y + dy) for x, y in zip(lib.xs[i], lib.ys[j])
        for dx, dy in ((-r, 0), (r, 0), (0, r))]
for side in (LEFT, RIGHT):  # splayed to the outward limit, distal straight
    edge += [tuple(p) for p in finger_points(hand, side, hand.proximal_min_angle, 0.0)]
rows, cols = zip(*(world_to_pixel(lib, env.unwrapped.render_size, p) for p in edge))
assert 0 <= min(rows) and max(rows) < h and 0 <= min(cols) and max(cols) < w, (rows, cols)
print("caged workspace and splayed fingers in frame")"""

CASES: list[Case] = [
    # ------------------------------------------------------------ t42 maps / plot energy-map
    Case("maps radius too large", ("maps", "--radius-mm", "500"),
         mention=("argument --radius-mm", f"(0, {R_MAX}) mm", "got 500 mm")),
    Case("maps radius caged nowhere (no lock left)", ("maps", "--radius-mm", "100", "--grid-mm",
                                                      "4", "--no-progress"),
         mention=("100 mm", "nowhere"), cache="fresh"),
    Case("maps radius negative", ("maps", "--radius-mm", "-3"),
         mention=("--radius-mm", "got -3 mm")),
    Case("maps radius nan", ("maps", "--radius-mm", "nan"), mention=("--radius-mm", "finite")),
    Case("maps grid 0", ("maps", "--grid-mm", "0"), mention=("--grid-mm", "[0.1, 10] mm")),
    Case("maps grid 0.1 (≈ 51 GB)", ("maps", "--grid-mm", "0.1"),
         mention=("--grid-mm 0.1", "GB"), cache="fresh", limit_gb=4.0),
    Case("maps actuator model x", ("maps", "--actuator-model", "x"),
         mention=("--actuator-model", "torque_limited")),
    Case("maps unknown flag", ("maps", "--bogus"),
         mention=("unrecognized arguments: --bogus", "`t42 maps -h`")),
    Case("maps cache dir is a file", ("maps", "--grid-mm", "2", "--no-progress"),
         mention=("T42_CACHE_DIR", "not a writable directory"), cache="file"),
    Case("maps Ctrl-C during build", ("maps", "--radius-mm", "22", "--grid-mm", "0.5"),
         mention=("interrupted",), cache="fresh", exit=130, sigint=True),
    Case("maps killed mid-save, then run again",
         ("maps", "--radius-mm", "22", "--grid-mm", "4", "--no-progress"), cache="fresh",
         fsize_mb=1.0, then=("maps", "--grid-mm", "4", "--no-progress"), exit=0),
    Case("plot energy-map -o missing dir",
         ("plot", "energy-map", "-o", "missing/x.png", "--grid-mm", "2"),
         mention=("-o", "missing", "does not exist")),
    Case("plot energy-map -o /proc", ("plot", "energy-map", "-o", "/proc/nonexistent/x.png",
                                      "--grid-mm", "2"), mention=("-o", "/proc/nonexistent")),
    Case("plot energy-map -o .foo", ("plot", "energy-map", "-o", "x.foo"),
         mention=("-o", "'.foo' is not an image format")),
    Case("plot energy-map -o a directory", ("plot", "energy-map", "-o", "."),
         mention=("-o", "is a directory")),
    Case("plot energy-map unknown actuation",
         ("plot", "energy-map", "--actuation", "0.45", "0.4", "--grid-mm", "2"),
         mention=("argument --actuation", "one of 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, "
                  "0.9, 1.0", "got 0.45")),
    Case("plot energy-map object outside",
         ("plot", "energy-map", "--object-mm", "500", "500", "--grid-mm", "2", "--no-progress"),
         mention=("--object-mm 500 500", "must lie in x ∈ [", "] mm")),
    Case("plot energy-map grid 0.1", ("plot", "energy-map", "--grid-mm", "0.1"),
         mention=("--grid-mm 0.1", "GB"), cache="fresh", limit_gb=4.0),
    Case("plot energy-map -o without suffix", ("plot", "energy-map", "-o", "e11", "--grid-mm",
                                               "2"), exit=0, check="printed_path_exists"),
    Case("save fails part-way (file too large)",
         code="import signal, resource\nsignal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
              "from t42_env import EnergyMapLibrary, HandParams\n"
              "lib = EnergyMapLibrary.build(HandParams.t42(), 0.018, grid_spacing=0.004)\n"
              "resource.setrlimit(resource.RLIMIT_FSIZE, (2**20, 2**20))\n"
              "import os\nlib.save(os.environ['T42_CACHE_DIR'] + '/maps-x.npz')",
         cache="fresh", mention=("too large",)),
    # ------------------------------------------------------------ the library's own guard
    Case("API cached grid_spacing 1e-4", cache="fresh", limit_gb=4.0,
         code="from t42_env import EnergyMapLibrary, HandParams\n"
              "EnergyMapLibrary.cached(HandParams.t42(), 0.018, grid_spacing=1e-4)",
         mention=("MemoryBudgetError", "0.1 mm grid", "≈ 50.7 GB")),
    Case("API build grid_spacing 1e-4", cache="fresh", limit_gb=4.0,
         code="from t42_env import EnergyMapLibrary, HandParams\n"
              "EnergyMapLibrary.build(HandParams.t42(), 0.018, grid_spacing=1e-4)",
         mention=("MemoryBudgetError", "GB")),
    Case("API cached caged nowhere (no lock left)", cache="fresh",
         code="from t42_env import EnergyMapLibrary, HandParams\n"
              "EnergyMapLibrary.cached(HandParams.t42(), 0.1, grid_spacing=0.004)",
         mention=("nowhere",)),
    Case("API cache_dir not writable", cache="fresh",
         code="from t42_env import EnergyMapLibrary, HandParams\n"
              "EnergyMapLibrary.cached(HandParams.t42(), 0.018, grid_spacing=0.004, "
              "cache_dir='/proc/nope')",
         mention=("(cache_dir) /proc/nope", "pass cache_dir=")),
    Case("API cache_dir ''", cache="fresh",
         code="from t42_env import EnergyMapLibrary, HandParams\n"
              "EnergyMapLibrary.cached(HandParams.t42(), 0.018, grid_spacing=0.004, "
              "cache_dir='')", mention=("cache_dir must name a directory, got ''",)),
    Case("make_vec num_envs 10**9", limit_gb=4.0,
         code=ATTRACTOR + "import gymnasium as gym, t42_env\n"
              "gym.make_vec('T42Caging-v0', num_envs=10**9, library=lib).reset(seed=0)",
         mention=("num_envs=1000000000", "GB", "fewer sub-envs")),
    Case("make_vec num_envs 10**7", limit_gb=4.0,
         code=ATTRACTOR + "import gymnasium as gym, t42_env\n"
              "gym.make_vec('T42Caging-v0', num_envs=10**7, library=lib).reset(seed=0)",
         mention=("num_envs=10000000", "GB")),
    Case("make_vec num_envs 10**9, default library", limit_gb=4.0,
         code="import gymnasium as gym, t42_env\n"
              "gym.make_vec('T42Caging-v0', num_envs=10**9).reset(seed=0)",
         mention=("num_envs=1000000000", "GB")),
    Case("SB3 adapter 10**9 sub-envs", limit_gb=4.0,
         code=ATTRACTOR + "from agents.sb3_vec_env import T42SB3VecEnv\n"
              "T42SB3VecEnv(10**9, library=lib)", mention=("num_envs=1000000000", "GB")),
    Case("sweep point grid_mm 0.1", SWEEP, limit_gb=4.0,
         files=(("s.json", json.dumps({"points": [{"radius_mm": 18, "grid_mm": 0.1}]})),),
         mention=("points[0]", "grid_mm 0.1", "GB")),
    Case("sweep API grid_mm 0.1",
         code="from experiments.sweep import parse_spec\n"
              "parse_spec({'grid': {'radius_mm': [18], 'grid_mm': [2, 0.1]}})",
         mention=("grid point", "grid_mm 0.1", "GB")),
    Case("compare grid 0.1", ("compare", "--grid-mm", "0.1", "--no-rl"),
         mention=("--grid-mm 0.1", "GB"), cache="fresh", limit_gb=4.0),
    Case("train grid 0.1", ("train", "dqn", "--grid-mm", "0.1", "--models", "m"),
         mention=("--grid-mm 0.1", "GB"), cache="fresh", limit_gb=4.0),
    Case("hil --blur 1e6", (*HIL, "--blur", "1e6"), mention=("argument --blur", "[0, 20] px")),
    Case("hil --blur 1e9", (*HIL, "--blur", "1e9"), mention=("argument --blur", "px")),
    Case("hil --noise 1e9", (*HIL, "--noise", "1e9"),
         mention=("argument --noise", "grey levels")),
    Case("hil --jitter 1e9", (*HIL, "--jitter", "1e9"), mention=("argument --jitter", "px")),
    Case("SyntheticCamera blur 1e6 (API)", limit_gb=4.0,
         code="from hardware.synthetic_camera import SyntheticCamera\n"
              "SyntheticCamera(lambda: (None, ()), blur_sigma=1e6)",
         mention=("blur_sigma 1e+06 px", "GB")),
    Case("EmulatedHand blur 1e9 (API)", limit_gb=4.0,
         code=ATTRACTOR + "from hardware.emulated import EmulatedHand\n"
              "EmulatedHand(lib, blur_sigma=1e9)", mention=("blur_sigma 1e+09 px", "GB")),
    Case("hyperparameters buffer_size 1e11", limit_gb=4.0, argv=(
         "train", "dqn", "--hyperparams", "hp.yml", "--grid-mm", "2", "--models", "m"),
         files=_hyperparams("buffer_size: 100000", "buffer_size: 100000000000"),
         mention=("hp.yml: dqn.model.buffer_size 100000000000", "GB")),
    Case("hyperparameters dqn n_envs 10**7", limit_gb=4.0, argv=(
         "train", "dqn", "--hyperparams", "hp.yml", "--grid-mm", "2", "--models", "m"),
         files=_hyperparams("n_envs: 1\n", "n_envs: 10000000\n"),
         mention=("hp.yml: dqn.env.n_envs 10000000 needs", "GB")),
    # ------------------------------------------------------------ checked before writing
    Case("hyperparameters typo learning_rat",
         ("train", "dqn", "--hyperparams", "hp.yml", "--grid-mm", "2", "--models", "m"),
         files=_hyperparams("learning_rate: 5.0e-4", "learning_rat: 5.0e-4"),
         mention=("hp.yml: dqn.model.learning_rat", "did you mean 'learning_rate'")),
    Case("hyperparameters learning_rate -1",
         ("train", "dqn", "--hyperparams", "hp.yml", "--grid-mm", "2", "--models", "m"),
         files=_hyperparams("learning_rate: 5.0e-4", "learning_rate: -1"),
         mention=("hp.yml: dqn.model", "Invalid learning rate")),
    Case("hyperparameters -o and learning_rate -1",
         ("train", "dqn", "--hyperparams", "hp.yml", "--grid-mm", "2", "-o", "model"),
         files=_hyperparams("learning_rate: 5.0e-4", "learning_rate: -1"),
         mention=("Invalid learning rate",)),
    Case("hyperparameters ppo net_arch 'x'",
         ("train", "ppo", "--hyperparams", "hp.yml", "--grid-mm", "2", "--models", "m"),
         files=_hyperparams("net_arch: [128, 128]", "net_arch: x"),
         mention=("hp.yml: ppo.model", "refuses these settings")),
    Case("hyperparameters file missing",
         ("train", "dqn", "--hyperparams", "none.yml", "--grid-mm", "2"),
         mention=("cannot read hyperparameter file", "none.yml")),
    Case("API train learning_rate -1",
         code=ATTRACTOR + "from agents.policies import GraphPlannerPolicy\n"
              "from agents.rl import hyperparameters, train\n"
              "hp = hyperparameters('dqn'); hp['model']['learning_rate'] = -1\n"
              "planner = GraphPlannerPolicy.from_library(lib, node_step=0.004).planner\n"
              "train('dqn', lib, planner, 'model', timesteps=10, hyperparams=hp)",
         mention=("dqn.model", "Invalid learning rate")),
    Case("sweep --address port that is not Ray",
         code=NOT_RAY.format(argv='"sweep", "s.json", "-o", "out", "--no-progress"',
                             scheme=""),
         files=(("s.json", SPEC),), mention=("accepts connections but is not a Ray head",)),
    Case("sweep --address ray:// port that is not Ray",
         code=NOT_RAY.format(argv='"sweep", "s.json", "-o", "out", "--no-progress"',
                             scheme="ray://"),
         files=(("s.json", SPEC),), mention=("is not a Ray Client server",)),
    Case("train --seeds --address port that is not Ray",
         code=NOT_RAY.format(argv='"train", "dqn", "--seeds", "2", "--models", "m"', scheme=""),
         mention=("accepts connections but is not a Ray",)),
    *[Case(f"sweep --address {scheme}closed port",
           code="import socket, sys\nfrom experiments.cli import main\n"
                "with socket.socket() as s:  # a port nothing listens on\n"
                "    s.bind(('127.0.0.1', 0)); port = s.getsockname()[1]\n"
                f"sys.exit(main([*{SWEEP!r}, '--address', f'{scheme}127.0.0.1:{{port}}']))",
           files=(("s.json", SPEC),),
           mention=("no Ray cluster reachable at 127.0.0.1:", "connection refused",
                    "ray start --head")) for scheme in ("", "ray://")],
    Case("train --seeds, $RAY_ADDRESS closed port",
         code="import os, socket, sys\nfrom experiments.cli import main\n"
              "with socket.socket() as s:\n"
              "    s.bind(('127.0.0.1', 0)); port = s.getsockname()[1]\n"
              "os.environ['RAY_ADDRESS'] = f'127.0.0.1:{port}'\n"
              "sys.exit(main(['train', 'dqn', '--seeds', '2', '--models', 'm']))",
         mention=("$RAY_ADDRESS 127.0.0.1:", "no Ray cluster reachable")),
    Case("sweep --address http://foo", (*SWEEP, "--address", "http://foo"),
         files=(("s.json", SPEC),), mention=("--address http://foo", "dashboard")),
    Case("sweep --address nosuch://x", (*SWEEP, "--address", "nosuch://x"),
         files=(("s.json", SPEC),), mention=("--address nosuch://x", "no Ray client module")),
    Case("compare --address http://foo", ("compare", "--address", "http://foo", "--no-rl"),
         mention=("--address http://foo",)),
    Case("sweep --workers 1 --address", (*SWEEP, "--workers", "1", "--address", "h:1"),
         files=(("s.json", SPEC),), mention=("--address h:1", "--workers 1")),
    Case("sweep --cache-dir /proc/nope", (*SWEEP, "--workers", "1", "--cache-dir", "/proc/nope"),
         files=(("s.json", SPEC),), mention=("--cache-dir /proc/nope", "cannot write")),
    Case("sweep T42_CACHE_DIR a file", (*SWEEP, "--workers", "1"), cache="file",
         files=(("s.json", SPEC),), mention=("$T42_CACHE_DIR", "cannot write")),
    Case("sweep spec missing", ("sweep", "nope.yaml", "--workers", "1"),
         mention=("nope.yaml", "cannot read")),
    Case("sweep unknown field",
         code="from experiments.sweep import parse_spec\n"
              "parse_spec({'grid': {'finger_mm': [1, 2]}})",
         mention=("unknown parameter 'finger_mm'",)),
    Case("sweep negative base separation",
         code="from experiments.sweep import parse_spec\n"
              "parse_spec({'grid': {'base_half_separation_mm': [26, -1]}})",
         mention=("base_half_separation_mm': -1", "HandParams.base_half_separation")),
    # ------------------------------------------------------------ cache files checked
    Case("world-reachable task set edited (goal at 5 m)", cache="fresh", corrupt=True, exit=0,
         code=WORLD_TASKS + "d = json.load(open(f))\n"
              "d['payload']['tasks']['goals'][0] = [5.0, 5.0]\n"
              "json.dump(d, open(f, 'w'))\n" + WORLD_TASKS_AGAIN,
         stderr_has=("recomputing world-reachable tasks", "fails its checksum"),
         stdout_has=("the same tasks, redrawn",)),
    Case("world-reachable task set truncated", cache="fresh", corrupt=True, exit=0,
         code=WORLD_TASKS + "text = open(f).read()\nopen(f, 'w').write(text[:len(text) // 2])\n"
              + WORLD_TASKS_AGAIN,
         stderr_has=("recomputing world-reachable tasks",),
         stdout_has=("the same tasks, redrawn",)),
    Case("world-reachable task set of the old, unchecked form", cache="fresh", corrupt=True,
         exit=0, code=WORLD_TASKS + "d = json.load(open(f))\n"
                                    "json.dump(d['payload'], open(f, 'w'))\n" + WORLD_TASKS_AGAIN,
         stderr_has=("recomputing world-reachable tasks", "not a checksummed"),
         stdout_has=("the same tasks, redrawn",)),
    Case("sweep point file edited", cache="fresh", corrupt=True, exit=0,
         files=(("s.json", SPEC),),
         code="import glob, json, sys\nfrom experiments.cli import main\n"
              "argv = ['sweep', 's.json', '-o', 'out', '--workers', '1', '--no-progress']\n"
              "assert main(argv) == 0\n[f] = glob.glob('out/points/*.json')\n"
              "d = json.load(open(f)); d['payload']['greedy.success_rate'] = 7.0\n"
              "json.dump(d, open(f, 'w'))\nassert main(argv) == 0\n"
              "assert json.load(open('out/rows.json'))[0]['greedy.success_rate'] != 7.0\n"
              "print('recomputed')",
         stderr_has=("recomputing a sweep point", "fails its checksum"),
         stdout_has=("recomputed",)),
    Case("energy-map cache file truncated", cache="fresh", corrupt=True, exit=0,
         code=MAPS + "data = open(f, 'rb').read()\nopen(f, 'wb').write(data[:len(data) // 2])\n"
              + MAPS_AGAIN,
         stderr_has=("rebuilding energy maps", "unusable"), stdout_has=("rebuilt",)),
    Case("energy-map cache file edited", cache="fresh", corrupt=True, exit=0,
         code=MAPS + "d = dict(np.load(f))\nd['energy'] = d['energy'] * 2\n"
              "np.savez(open(f, 'wb'), **d)\n" + MAPS_AGAIN,
         stderr_has=("rebuilding energy maps", "fails its checksum"), stdout_has=("rebuilt",)),
    # ------------------------------------------------------------ t42 env, the env API
    Case("env --frames /proc/nope", ("env", "--frames", "/proc/nope", "--episodes", "1"),
         mention=("--frames /proc/nope", "cannot write")),
    Case("env --seed -1", ("env", "--seed", "-1", "--episodes", "1"),
         mention=("argument --seed", "[0, 4294967295]", "got -1")),
    Case("env --episodes 0", ("env", "--episodes", "0"), mention=("argument --episodes", "≥ 1")),
    Case("env --max-steps 0", ("env", "--max-steps", "0"),
         mention=("argument --max-steps", "≥ 1")),
    Case("env --policy foo", ("env", "--policy", "foo"),
         mention=("argument --policy", "random", "constant")),
    Case("env --action 100", ("env", "--policy", "constant", "--action", "100"),
         mention=("argument --action", "[0, 99]")),
    Case("env --radius-mm 500", ("env", "--radius-mm", "500"),
         mention=("argument --radius-mm", "mm")),
    *[Case(f"gym.make {kw}", code="import gymnasium as gym, t42_env\n"
           f"gym.make('T42Caging-v0', {kw})", mention=(kw.split("=")[0],))
      for kw in ("process_noise=5", "observation_noise=1.0", "control_period=1e6",
                 "hand='x'", "object_radius='0.018'")],
    Case("reset goal outside every caged region",
         code="import gymnasium as gym, t42_env\nenv = gym.make('T42Caging-v0')\n"
              "env.reset(seed=0, options={'goal': [0.045, 0.03]})",
         mention=("goal", "caged")),
    Case("reset goal 'center'", code=ENV + "env.reset(seed=0, options={'goal': 'center'})",
         mention=("options['goal']", "'center'")),
    Case("reset start 'left'", code=ENV + "env.reset(seed=0, options={'start': 'left'})",
         mention=("options['start']", "'left'")),
    Case("reset start == goal", code=ENV + "env.reset(seed=0, options={'start': [0.0, 0.06], "
                                           "'goal': [0.0, 0.06]})",
         mention=("within η = 3 mm", "won before its first step")),
    Case("vector reset goal 'center'",
         code="import gymnasium as gym, t42_env\n" + ATTRACTOR
              + "v = gym.make_vec('T42Caging-v0', 2, library=lib)\n"
                "v.reset(seed=0, options={'goal': 'center'})",
         mention=("options['goal']", "'center'")),
    Case("vector reset start == goal",
         code="import gymnasium as gym, t42_env\n" + ATTRACTOR
              + "v = gym.make_vec('T42Caging-v0', 2, library=lib)\n"
                "v.reset(seed=0, options={'start': [0.0, 0.06], 'goal': [0.001, 0.06]})",
         mention=("within η = 3 mm",)),
    Case("step after a drop", code=DROP, exit=0, stdout_has=("no second drop penalty",)),
    Case("render covers the caged workspace", code=RENDER, exit=0,
         stdout_has=("splayed fingers in frame",)),
    # ------------------------------------------------------------ t42 graph and its figures
    Case("graph --epsilon-deg 0", ("graph", "--epsilon-deg", "0"),
         mention=("argument --epsilon-deg", "(0, 180] degrees")),
    Case("graph --node-mm 0", ("graph", "--node-mm", "0"),
         mention=("argument --node-mm", "[1, 10] mm")),
    Case("graph --radius-mm -1", ("graph", "--radius-mm", "-1"), mention=("--radius-mm",)),
    Case("plot path start outside", ("plot", "path", "--start", "500", "500", "--goal", "0",
                                     "50"), mention=("--start 500 500", "must lie in x ∈ [")),
    Case("plot components -o missing dir", ("plot", "components", "-o", "missing/c.png"),
         mention=("-o", "does not exist")),
    # ------------------------------------------------------------ compare / train / report
    Case("compare --radius-mm -3", ("compare", "--radius-mm", "-3", "--no-rl"),
         mention=("argument --radius-mm",)),
    Case("compare --seed -1", ("compare", "--seed", "-1", "--no-rl", "--grid-mm", "2",
                               "--episodes", "2"), mention=("argument --seed",)),
    Case("compare --episodes 0", ("compare", "--episodes", "0"),
         mention=("argument --episodes",)),
    Case("compare --episodes 10**9", ("compare", "--episodes", "1000000000", "--no-rl",
                                      "--grid-mm", "2"),
         mention=("--episodes 1000000000 (two task sets", "GB"), limit_gb=4.0),
    Case("make_task_set 10**9 tasks (API)", limit_gb=4.0,
         code=ATTRACTOR + "from agents.evaluation import make_task_set\n"
              "make_task_set(lib, 10**9, reachable=False)",
         mention=("a set of 1000000000 tasks", "GB")),
    Case("compare --models /proc/nope", ("compare", "--models", "/proc/nope", "--grid-mm", "2"),
         mention=("--models /proc/nope",)),
    Case("compare with a damaged model.zip", COMPARE_MODELS,
         files=(("models/r18mm/dqn/seed0/curve.json", '{"timesteps_budget": 64}'),
                ("models/r18mm/dqn/seed0/model.zip", "not a zip\n")),
         mention=("models/r18mm/dqn/seed0/model.zip: not a dqn model", "delete it")),
    Case("compare with a damaged curve.json", COMPARE_MODELS,
         files=(("models/r18mm/dqn/seed0/curve.json", '{"timesteps_bu'),),
         mention=("models/r18mm/dqn/seed0/curve.json: not a learning curve", "delete it")),
    Case("train unknown algo", ("train", "sac", "--grid-mm", "2", "--models", "m"),
         mention=("'dqn', 'dqn-her', 'ppo'",)),
    Case("train --seeds with -o", ("train", "ppo", "--seeds", "2", "-o", "m"),
         mention=("--seeds",)),
    Case("plot trajectory -o missing dir", ("plot", "trajectory", "-o", "missing/t.png"),
         mention=("-o", "does not exist")),
    Case("plot learning-curves no models", ("plot", "learning-curves", "--models", "none"),
         mention=("run `t42 train` first",)),
    Case("demo -o /proc/nope", ("demo", "-o", "/proc/nope", "--no-progress"),
         mention=("-o /proc/nope", "cannot write")),
    Case("report -o /proc/nope", ("report", "-o", "/proc/nope", "--no-progress"),
         mention=("-o /proc/nope", "cannot write")),
    # ------------------------------------------------------------ t42 calibrate
    Case("calibrate no port", ("calibrate",), mention=("--port is required",)),
    Case("calibrate missing port + camera 0", ("calibrate", "--port", "./ttyUSB9",
                                               "--camera", "0"),
         mention=("ttyUSB9", "does not exist")),
    Case("calibrate --camera -1", ("calibrate", "--port", "./ttyUSB9", "--camera", "-1"),
         mention=("argument --camera", "≥ 0, got -1")),
    Case("calibrate -o unwritable", (*CAL, "-o", "/proc/nope/c.json"),
         mention=("-o /proc/nope/c.json", "does not exist")),
    Case("calibrate --step 0", (*CAL, "--step", "0", "-o", "c.json"),
         mention=("argument --step", "[1, 512]")),
    Case("calibrate --step -32", (*CAL, "--step", "-32", "-o", "c.json"),
         mention=("argument --step", "got -32")),
    Case("calibrate --closing 1 2", (*CAL, "--closing", "1", "2"),
         mention=("argument --closing", "invalid choice")),
    Case("open_camera(-1)", code="from hardware.backend import open_camera\nopen_camera(-1)",
         mention=("camera index must be ≥ 0, got -1",)),
    # ------------------------------------------------------------ t42 hil
    Case("hil without --emulated", ("hil",), mention=("--emulated",)),
    Case("hil --synthetic --plant mujoco", (*HIL, "--plant", "mujoco"),
         mention=("--plant mujoco with --synthetic", "--plant flow")),
    Case("hil --blur 8 (every frame lost)", (*HIL, "--episodes", "1", "--max-steps", "5",
                                             "--blur", "8", "--policy", "greedy",
                                             "--unrestricted"),
         mention=("every one of the", "frames was lost", "--blur 8"), stdout_ok=True),
    Case("hil --episodes 10**9", (*HIL, "--episodes", "1000000000"), limit_gb=4.0,
         mention=("a run of 1000000000 episodes needs", "GB")),
    Case("hil --tolerance-mm -3", (*HIL, "--tolerance-mm", "-3"),
         mention=("argument --tolerance-mm", "(0, 100) mm", "got -3 mm")),
    Case("hil --max-steps 0", (*HIL, "--max-steps", "0"), mention=("argument --max-steps",)),
    Case("hil --fault-at 5 1 (3 episodes)", (*HIL, "--fault-at", "5", "1"),
         mention=("--fault-at 5 1", "[0, 3)", "--episodes 3")),
    Case("hil --fault-at 0 80", (*HIL, "--fault-at", "0", "80"),
         mention=("--fault-at 0 80", "[0, 80)", "--max-steps 80")),
    Case("hil --episodes 0", (*HIL, "--episodes", "0"), mention=("argument --episodes",)),
    Case("hil --drop-rate 0.9", (*HIL, "--drop-rate", "0.9"),
         mention=("argument --drop-rate", "[0, 0.5)")),
    Case("hil --noise -1", (*HIL, "--noise", "-1"), mention=("argument --noise",)),
    Case("hil fault exits non-zero", (*HIL, "--episodes", "2", "--policy", "greedy",
                                      "--fault-at", "1", "0"), exit=1, check="fault_reported"),
    # ------------------------------------------------------------ identify / fidelity
    Case("identify --data missing", ("identify", "--data", "none", "--no-compliance"),
         mention=("none", "does not exist")),
    Case("identify --data empty dir", ("identify", "--data", ".", "--no-compliance"),
         mention=("no recording files",)),
    Case("identify --held-out nope", ("identify", "--held-out", "nope", "--no-compliance",
                                      "-o", "i.json"),
         mention=("held-out recordings not found", "nope")),
    Case("identify -o /proc/nope", ("identify", "-o", "/proc/nope/i.json", "--no-compliance"),
         mention=("-o/--output", "cannot write")),
    Case("identify --twin --every 0", ("identify", "--twin", "--every", "0"),
         mention=("argument --every", "≥ 1")),
    Case("identify --twin --no-replay", ("identify", "--twin", "--no-replay"),
         mention=("--no-replay", "--twin")),
    Case("identify --every without --twin", ("identify", "--every", "5", "--no-compliance"),
         mention=("--every", "--twin only")),
    Case("identify --twin -o /proc/nope", ("identify", "--twin", "-o", "/proc/nope/t.json"),
         mention=("-o/--output", "cannot write")),
    Case("fidelity --data missing", ("fidelity", "--data", "none"),
         mention=("none", "does not exist")),
    Case("fidelity --every 0", ("fidelity", "--every", "0"), mention=("argument --every", "≥ 1")),
    Case("fidelity --radii-mm 500", ("fidelity", "--radii-mm", "500"),
         mention=("argument --radii-mm", "mm")),
    Case("plot fidelity -o .foo", ("plot", "fidelity", "-o", "x.foo"),
         mention=("-o/--output", "'.foo' is not an image format")),
    Case("no such command", ("nosuchcommand",), mention=("invalid choice",)),
]


# ---------------------------------------------------------------------------- running
@dataclass
class Result:
    """What one case did."""

    name: str
    outcome: str
    exit: int | None
    seconds: float
    last_line: str
    leftovers: list[str] = field(default_factory=list)


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def _empty_dirs(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*")
                  if p.is_dir() and not any(p.iterdir()))


def leftovers(case: Case, cwd: Path, tmp: Path, cache: Path, failed: bool,
              given: set[str], cache_before: set[str]) -> list[str]:
    """What the case left that it should not have (see the module docstring)."""
    left = [f"TMPDIR/{f}" for f in _files(tmp)]
    if cache.is_dir() and case.cache != "warm":  # the shared one may hold others' live locks
        left += [f"cache/{f}" for f in _files(cache) if f not in cache_before
                 and (".tmp" in Path(f).name or f.endswith(".lock"))]
        left += [f"cache/{d}/ (empty)" for d in _empty_dirs(cache)]
    left += [f"cwd/{d}/ (empty)" for d in _empty_dirs(cwd)]
    if failed:
        left += [f"cwd/{f}" for f in _files(cwd) if f not in given]
    return left


def run_case(case: Case, work: Path, warm_cache: Path, timeout: float) -> Result:
    """Run one case in a fresh directory under ``work``; classify it."""
    home = Path(tempfile.mkdtemp(prefix="case-", dir=work))
    cwd, tmp = home / "cwd", home / "tmp"
    cwd.mkdir()
    tmp.mkdir()
    for name, text in case.files:
        (cwd / name).parent.mkdir(parents=True, exist_ok=True)
        (cwd / name).write_text(text)
    given = {name for name, _ in case.files}
    if case.cache == "warm":
        cache = warm_cache
    elif case.cache == "file":
        cache = home / "cache-file"
        cache.write_text("x\n")
    else:
        cache = home / "cache"
    cache_before = set(_files(cache)) if cache.is_dir() else set()
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env.update(T42_CACHE_DIR=str(cache), TMPDIR=str(tmp), PYTHONUNBUFFERED="1",
               SB3_LOGDIR=str(tmp))
    if case.code:
        body = "\n".join("    " + line for line in case.code.splitlines())
        cmd = [PY, "-c", SNIPPET.format(body=body)]
    else:
        cmd = [PY, "-m", "experiments.cli", *case.argv]

    def limit() -> None:
        # SIGINT at its default: a case started from a background job inherits it ignored.
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if case.limit_gb:
            size = int(case.limit_gb * 2**30)
            resource.setrlimit(resource.RLIMIT_DATA, (size, size))
        if case.fsize_mb and case.then:
            size = int(case.fsize_mb * 2**20)
            resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))

    if case.then:  # the damage first, unjudged
        cache.mkdir(exist_ok=True)
        subprocess.run(cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, preexec_fn=limit, timeout=timeout)
        cmd = [PY, "-m", "experiments.cli", *case.then]
        case = dataclasses.replace(case, fsize_mb=0.0, then=())
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=limit)
    outcome = ""
    try:
        if case.sigint:
            # Ctrl-C once the command has started working (it printed something on stderr).
            ready, _, _ = select.select([proc.stderr], [], [], timeout)
            first = os.read(proc.stderr.fileno(), 4096).decode(errors="replace") if ready else ""
            os.killpg(proc.pid, signal.SIGINT)
            out, err = proc.communicate(timeout=timeout)
            err = first + err
        else:
            out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        outcome = "hang"
    seconds = time.perf_counter() - t0
    code = proc.returncode
    lines = [ln for ln in err.replace("\r", "\n").splitlines() if ln.strip()]
    last = lines[-1].strip() if lines else ""
    if outcome:
        pass
    elif code is not None and code < 0:
        outcome = "crash"
    elif "Traceback" in err:
        outcome = "traceback"
    elif case.corrupt and not all(m in err for m in case.stderr_has):
        outcome = "silent"
    elif code != case.exit:
        outcome = "accepted"
    elif case.check == "printed_path_exists":
        printed = out.strip().splitlines()[-1] if out.strip() else ""
        outcome = "clear" if printed and (cwd / printed).is_file() else "unclear"
        last = f"printed {printed!r}; files {_files(cwd)}"
    elif case.check == "fault_reported":
        outcome = "clear" if '"fault"' in out else "unclear"
        last = out.strip()[:160]
    elif case.exit == 0:
        ok = all(m in out for m in case.stdout_has) and all(m in err for m in case.stderr_has)
        outcome = "clear" if ok else "unclear"
        last = (out.strip().splitlines() or [""])[-1]
    else:
        ok = all(m in last for m in case.mention)
        if case.argv and case.argv[0] != "nosuchcommand" and case.exit == 2:
            # A t42 error: "t42 CMD: error: …" as its last line, nothing (else) on stdout.
            ok = ok and last.startswith(f"t42 {case.argv[0]}") and ": error: " in last
            ok = ok and (case.stdout_ok or not out.strip())
        outcome = "clear" if ok else "unclear"
    left = leftovers(case, cwd, tmp, cache, code != 0, given, cache_before)
    shutil.rmtree(home, ignore_errors=True)
    return Result(case.name, outcome, code, round(seconds, 2), last[:240], left)


def default_warm_cache() -> Path:
    """``$T42_CACHE_DIR``, else the user's cache directory (the library's default)."""
    from t42_env.maps import default_cache_dir

    return default_cache_dir()


def warm(cache: Path) -> None:
    """Build (or find) the libraries the "warm" cases load: 18 mm at 1 and 2 mm."""
    for grid in ("1", "2"):
        subprocess.run([PY, "-m", "experiments.cli", "maps", "--grid-mm", grid, "--no-progress"],
                       env={**os.environ, "T42_CACHE_DIR": str(cache)}, check=True,
                       stdout=subprocess.DEVNULL)


def totals(results: list[Result]) -> dict[str, int]:
    """How many cases ended in each outcome, and how many left something behind."""
    out = {k: sum(r.outcome == k for r in results)
           for k in ("clear", "unclear", "silent", "accepted", "traceback", "crash", "hang")}
    out["inputs"] = len(results)
    out["with_leftovers"] = sum(bool(r.leftovers) for r in results)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="one JSON object")
    parser.add_argument("--only", nargs="*", default=None, help="cases whose name contains any")
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds per case")
    parser.add_argument("--jobs", type=int, default=2, help="cases run at once (2)")
    args = parser.parse_args()
    cases = [c for c in CASES if not args.only or any(s in c.name for s in args.only)]
    t0 = time.perf_counter()
    cache = default_warm_cache()
    warm(cache)
    with tempfile.TemporaryDirectory(prefix="t42-bad-inputs-") as d, \
            ThreadPoolExecutor(max(1, args.jobs)) as pool:
        futures = [pool.submit(run_case, c, Path(d), cache, args.timeout) for c in cases]
        results = []
        for f in futures:
            r = f.result()
            results.append(r)
            if not args.json:
                print(f"{r.outcome:>9}  exit {r.exit!s:>4}  {r.seconds:6.1f} s  {r.name}: "
                      f"{r.last_line}" + (f"  LEFT {r.leftovers}" if r.leftovers else ""),
                      flush=True)
    summary = {**totals(results), "seconds": round(time.perf_counter() - t0, 1)}
    if args.json:
        print(json.dumps({"totals": summary, "cases": [r.__dict__ for r in results]}, indent=1))
    else:
        print(json.dumps(summary))


if __name__ == "__main__":
    main()
