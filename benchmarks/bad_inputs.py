"""Every bad input known to issue 10, tried as a new user would: one fresh process per case.

    python benchmarks/bad_inputs.py [--json] [--only SUBSTRING ...] [--timeout 90]

Each case runs ``python -m experiments.cli ...`` (or a short Python snippet for the library API)
in an empty working directory with its own ``TMPDIR`` and ``T42_CACHE_DIR``, and is classified:

* ``clear``: the expected exit status, no traceback, and the last line of stderr names what the
  case says it must (the flag, the unit the user typed, the allowed values);
* ``unclear``: the expected exit status and no traceback, but the message does not say it;
* ``accepted``: the meaningless input ran (exit 0) or a wrong exit status;
* ``traceback``, ``crash`` (killed by a signal, e.g. a segfault), ``hang`` (past the timeout,
  then killed).

``leftovers`` counts files left in the case's ``TMPDIR`` and ``*.tmp*`` files in its cache.
To measure another checkout, put it first on the path: ``PYTHONPATH=/path/to/checkout python
benchmarks/bad_inputs.py`` (the packages are imported from ``PYTHONPATH`` before the installed
ones). A library cache warmed once per run (18 mm at 1 and 2 mm) serves the cases that only
need to load one.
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
    regular file); ``exit``: the expected status; ``sigint``: send Ctrl-C once stderr shows
    output; ``check``: extra condition on (stdout, cwd) that must hold; ``limit_gb``: memory
    cap."""

    name: str
    argv: tuple[str, ...] = ()
    code: str = ""
    mention: tuple[str, ...] = ()
    cache: str = "warm"
    exit: int = 2
    sigint: bool = False
    check: str = ""
    limit_gb: float = 0.0
    """Cap the process's data segment (GB), for cases that would otherwise eat the machine."""
    fsize_mb: float = 0.0
    """Cap the size of files the (first) process writes, MB: a save fails part-way."""
    then: tuple[str, ...] = ()
    """A second ``t42`` command in the same cache, the one judged (the first one is the
    damage: e.g. killed mid-save by the file-size cap)."""


HIL = ("hil", "--emulated", "--synthetic", "--json")
CAL = ("calibrate", "--emulated", "--synthetic")

CASES: list[Case] = [
    # --- t42 maps / plot energy-map (items 2, 7, 9)
    Case("maps radius too large", ("maps", "--radius-mm", "120"), mention=("--radius-mm", "mm")),
    Case("maps radius caged nowhere", ("maps", "--radius-mm", "100", "--grid-mm", "4"),
         mention=("100 mm", "nowhere")),
    Case("maps radius negative", ("maps", "--radius-mm", "-3"), mention=("--radius-mm",)),
    Case("maps radius nan", ("maps", "--radius-mm", "nan"), mention=("--radius-mm",)),
    Case("maps grid 0", ("maps", "--grid-mm", "0"), mention=("--grid-mm", "mm")),
    Case("maps grid 0.1 (too big)", ("maps", "--grid-mm", "0.1"), mention=("--grid-mm", "GB"),
         cache="fresh", limit_gb=4.0),
    Case("maps cache dir is a file", ("maps", "--grid-mm", "2", "--no-progress"),
         mention=("T42_CACHE_DIR",), cache="file"),
    Case("maps Ctrl-C during build", ("maps", "--radius-mm", "22", "--grid-mm", "0.5"),
         mention=("interrupted",),
         cache="fresh", exit=130, sigint=True),
    Case("plot energy-map -o missing dir",
         ("plot", "energy-map", "-o", "/proc/nonexistent/x.png", "--grid-mm", "2"),
         mention=("-o", "/proc/nonexistent")),
    Case("plot energy-map unknown actuation",
         ("plot", "energy-map", "--actuation", "0.45", "0.4", "--grid-mm", "2"),
         mention=("--actuation", "0.1", "1.0")),
    Case("plot energy-map object outside",
         ("plot", "energy-map", "--object-mm", "500", "500", "--grid-mm", "2"),
         mention=("--object-mm", "mm")),
    Case("plot energy-map -o without suffix", ("plot", "energy-map", "-o", "e11", "--grid-mm",
                                               "2"), exit=0, check="printed_path_exists"),
    Case("maps killed mid-save, then run again",
         ("maps", "--radius-mm", "22", "--no-progress"), cache="fresh", fsize_mb=1.0,
         then=("maps", "--grid-mm", "2", "--no-progress"), exit=0),
    Case("save fails part-way (file too large)",
         code="import signal, resource\nsignal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
              "from t42_env import EnergyMapLibrary, HandParams\n"
              "lib = EnergyMapLibrary.build(HandParams.t42(), 0.018, grid_spacing=0.004)\n"
              "resource.setrlimit(resource.RLIMIT_FSIZE, (2**20, 2**20))\n"
              "import os\nlib.save(os.environ['T42_CACHE_DIR'] + '/maps-x.npz')",
         cache="fresh", mention=("too large",)),
    # --- t42 demo / report (items 2, 8)
    Case("demo -o /proc/nope", ("demo", "-o", "/proc/nope", "--no-progress"), mention=("-o",)),
    Case("report -o /proc/nope", ("report", "-o", "/proc/nope", "--no-progress"),
         mention=("-o",)),
    # --- t42 env (items 2, 9)
    Case("env --frames /proc/nope", ("env", "--frames", "/proc/nope", "--episodes", "1"),
         mention=("--frames",)),
    Case("env --seed -1", ("env", "--seed", "-1", "--episodes", "1"), mention=("--seed",)),
    Case("env --episodes 0", ("env", "--episodes", "0"), mention=("--episodes",)),
    Case("env --max-steps 0", ("env", "--max-steps", "0"), mention=("--max-steps",)),
    Case("env --policy foo", ("env", "--policy", "foo"), mention=("--policy", "random")),
    Case("env --radius-mm 120", ("env", "--radius-mm", "120"), mention=("--radius-mm", "mm")),
    # --- t42 graph and its figures
    Case("graph --epsilon-deg 0", ("graph", "--epsilon-deg", "0"), mention=("--epsilon-deg",)),
    Case("graph --node-mm 0", ("graph", "--node-mm", "0"), mention=("--node-mm",)),
    Case("graph --radius-mm -1", ("graph", "--radius-mm", "-1"), mention=("--radius-mm",)),
    Case("plot path start outside", ("plot", "path", "--start", "500", "500", "--goal", "0",
                                     "50"), mention=("--start", "mm")),
    Case("plot components -o missing dir",
         ("plot", "components", "-o", "/proc/nonexistent/c.png"),
         mention=("-o", "/proc/nonexistent")),
    # --- t42 compare / train / curves (item 9)
    Case("compare --radius-mm -3", ("compare", "--radius-mm", "-3", "--no-rl"),
         mention=("--radius-mm",)),
    Case("compare --seed -1", ("compare", "--seed", "-1", "--no-rl", "--grid-mm", "2",
                               "--episodes", "2"), mention=("--seed",)),
    Case("compare --episodes 0", ("compare", "--episodes", "0"), mention=("--episodes",)),
    Case("train unknown algo", ("train", "sac", "--grid-mm", "2"), mention=("dqn",)),
    Case("plot trajectory -o missing dir",
         ("plot", "trajectory", "-o", "/proc/nonexistent/t.png"),
         mention=("-o", "/proc/nonexistent")),
    Case("plot learning-curves no models", ("plot", "learning-curves", "--models",
                                            "/proc/nonexistent"), mention=("t42 train",)),
    # --- t42 calibrate (items 2, 3, 4)
    Case("calibrate missing port + camera 0", ("calibrate", "--port", "/dev/ttyUSB9",
                                               "--camera", "0"), mention=("/dev/ttyUSB9",)),
    Case("calibrate --camera -1", ("calibrate", "--port", "/dev/ttyUSB9", "--camera", "-1"),
         mention=("--camera",)),
    Case("calibrate no port", ("calibrate",), mention=("--port",)),
    Case("calibrate -o unwritable", (*CAL, "-o", "/proc/nope/c.json"), mention=("-o",)),
    Case("calibrate --step 0", (*CAL, "--step", "0", "-o", "c.json"), mention=("--step",)),
    Case("calibrate --step -32", (*CAL, "--step", "-32", "-o", "c.json"), mention=("--step",)),
    # --- t42 hil (item 6)
    Case("hil --tolerance-mm -3", (*HIL, "--tolerance-mm", "-3"), mention=("--tolerance-mm",)),
    Case("hil --max-steps 0", (*HIL, "--max-steps", "0"), mention=("--max-steps",)),
    Case("hil --fault-at 5 1 (3 episodes)", (*HIL, "--fault-at", "5", "1"),
         mention=("--fault-at", "3")),
    Case("hil --episodes 0", (*HIL, "--episodes", "0"), mention=("--episodes",)),
    Case("hil --drop-rate 0.9", (*HIL, "--drop-rate", "0.9"), mention=("--drop-rate",)),
    Case("hil fault exits non-zero", (*HIL, "--episodes", "2", "--policy", "greedy",
                                      "--fault-at", "1", "0"), exit=1, check="fault_reported"),
    # --- t42 sweep, RL seeds (issue 14)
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
    Case("train --seeds with -o", ("train", "ppo", "--seeds", "2", "-o", "m"),
         mention=("--seeds",)),
    # --- library API (items 4, 5, 6)
    Case("open_camera(-1)", code="from hardware.backend import open_camera\nopen_camera(-1)",
         mention=("camera",)),
    Case("SB3 adapter action 1.5",
         code="import numpy as np\nfrom agents.sb3_vec_env import T42SB3VecEnv\n"
              "v = T42SB3VecEnv(2)\nv.reset()\nv.step(np.array([1.5, 2.7]))",
         mention=("action",)),
    Case("SB3 adapter action -0.5",
         code="import numpy as np\nfrom agents.sb3_vec_env import T42SB3VecEnv\n"
              "v = T42SB3VecEnv(2)\nv.reset()\nv.step(np.array([-0.5, 0]))",
         mention=("action",)),
    *[Case(f"gym.make {kw}", code="import gymnasium as gym, t42_env\n"
           f"gym.make('T42Caging-v0', {kw})", mention=(kw.split("=")[0],))
      for kw in ("process_noise=5", "observation_noise=1.0", "control_period=1e6",
                 "hand='x'", "object_radius='0.018'")],
    Case("reset goal outside every caged region",
         code="import gymnasium as gym, t42_env\nenv = gym.make('T42Caging-v0')\n"
              "env.reset(seed=0, options={'goal': [0.045, 0.03]})",
         mention=("goal", "caged")),
]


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


def run_case(case: Case, work: Path, warm_cache: Path, timeout: float) -> Result:
    """Run one case in a fresh directory under ``work``; classify it."""
    home = Path(tempfile.mkdtemp(prefix="case-", dir=work))
    cwd, tmp = home / "cwd", home / "tmp"
    cwd.mkdir()
    tmp.mkdir()
    if case.cache == "warm":
        cache = warm_cache
    elif case.cache == "file":
        cache = home / "cache-file"
        cache.write_text("x\n")
    else:
        cache = home / "cache"
    env = {**os.environ, "T42_CACHE_DIR": str(cache), "TMPDIR": str(tmp),
           "PYTHONUNBUFFERED": "1"}
    if case.code:
        body = "\n".join("    " + line for line in case.code.splitlines())
        cmd = [PY, "-c", SNIPPET.format(body=body)]
    else:
        cmd = [PY, "-m", "experiments.cli", *case.argv]
    tmp_before: set[Path] = set()

    def limit() -> None:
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
    elif code != case.exit:
        outcome = "accepted"
    elif case.check == "printed_path_exists":
        printed = out.strip().splitlines()[-1] if out.strip() else ""
        outcome = "clear" if printed and (cwd / printed).is_file() else "unclear"
        last = f"printed {printed!r}; files {_files(cwd)}"
    elif case.check == "fault_reported":
        outcome = "clear" if '"fault"' in out else "unclear"
        last = out.strip()[:160]
    else:
        outcome = "clear" if all(m in last for m in case.mention) else "unclear"
    leftovers = [f"TMPDIR/{f}" for f in _files(tmp)]
    if cache.is_dir():
        leftovers += [f"cache/{p.name}" for p in cache.glob("*.tmp*") if p not in tmp_before]
    shutil.rmtree(home, ignore_errors=True)
    return Result(case.name, outcome, code, round(seconds, 2), last[:240], leftovers)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="one JSON object")
    parser.add_argument("--only", nargs="*", default=None, help="cases whose name contains any")
    parser.add_argument("--timeout", type=float, default=90.0, help="seconds per case")
    args = parser.parse_args()
    cases = [c for c in CASES if not args.only or any(s in c.name for s in args.only)]
    with tempfile.TemporaryDirectory(prefix="t42-bad-inputs-") as d:
        work = Path(d)
        warm = work / "warm-cache"
        for grid in ("1", "2"):
            subprocess.run([PY, "-m", "experiments.cli", "maps", "--grid-mm", grid,
                            "--no-progress"], env={**os.environ, "T42_CACHE_DIR": str(warm)},
                           check=True, stdout=subprocess.DEVNULL)
        results = []
        for case in cases:
            r = run_case(case, work, warm, args.timeout)
            results.append(r)
            if not args.json:
                print(f"{r.outcome:>9}  exit {r.exit!s:>4}  {r.seconds:6.1f} s  {r.name}: "
                      f"{r.last_line}" + (f"  LEFT {r.leftovers}" if r.leftovers else ""),
                      flush=True)
    totals = {k: sum(r.outcome == k for r in results)
              for k in ("clear", "unclear", "accepted", "traceback", "crash", "hang")}
    totals["inputs"] = len(results)
    totals["with_leftovers"] = sum(bool(r.leftovers) for r in results)
    if args.json:
        print(json.dumps({"totals": totals, "cases": [r.__dict__ for r in results]}, indent=1))
    else:
        print(json.dumps(totals))


if __name__ == "__main__":
    main()
