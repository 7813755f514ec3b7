"""The README's two commands as a new user meets them: a fresh clone, the bootstrap, ``t42 demo``
on an empty cache, then the full test suite; wall times and the load, as JSON.

    .venv/bin/python benchmarks/bench_first_run.py            # clone, bootstrap, demo, tests
    .venv/bin/python benchmarks/bench_first_run.py --no-tests # clone, bootstrap, demo

The clone is of this repository's committed HEAD into a temporary directory (removed after),
with its own ``.venv`` (the bootstrap installs from the local package index, as on the project
machines), an empty energy-map cache (``$T42_CACHE_DIR``) and an empty test cache. Reported:
each step's wall time, the CPU time of its processes, the load average before and after (the
machine is shared: the CPU times say what the steps cost on idle cores), and the demo's and the
suite's last lines. The real recordings are found where this checkout finds them
(``$T42_DATA_DIR`` is set for the clone: its ``../shared`` is elsewhere).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _step(cmd: list[str], cwd: Path, env: dict[str, str]) -> dict[str, object]:
    """Run ``cmd``; its wall and CPU seconds (children included), load before and after, exit
    status and the last lines of its output."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    tail = (done.stdout.strip().splitlines() or [""])[-3:]
    return {"command": " ".join(cmd), "exit_status": done.returncode,
            "wall_s": round(wall, 1), "cpu_s": round(cpu, 1),
            "load_before": [round(x, 2) for x in load0],
            "load_after": [round(x, 2) for x in os.getloadavg()], "last_lines": tail,
            **({"stderr_tail": done.stderr[-2000:]} if done.returncode else {})}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--no-tests", action="store_true", help="stop after the demo")
    args = ap.parse_args(argv)
    from t42_env.recordings import default_data_dir

    work = Path(tempfile.mkdtemp(prefix="t42-first-run-"))
    try:
        clone = work / "t42-caging"
        subprocess.run(["git", "clone", "-q", str(REPO), str(clone)], check=True)
        commit = subprocess.run(["git", "-C", str(clone), "rev-parse", "--short=12", "HEAD"],
                                capture_output=True, text=True, check=True).stdout.strip()
        env = {**os.environ, "T42_CACHE_DIR": str(work / "cache"),
               "T42_TEST_CACHE_DIR": str(work / "test-cache"),
               "T42_DATA_DIR": str(default_data_dir())}
        env.pop("VIRTUAL_ENV", None)
        steps = {"bootstrap": _step(["bash", "scripts/bootstrap.sh"], clone, env)}
        steps["demo"] = _step([".venv/bin/t42", "demo", "--no-progress"], clone, env)
        if not args.no_tests:
            steps["tests"] = _step([".venv/bin/pytest", "-q"], clone, env)
        total = sum(s["wall_s"] for s in steps.values())
        print(json.dumps({"commit": commit, "steps": steps,
                          "bootstrap_and_demo_wall_s": round(steps["bootstrap"]["wall_s"]
                                                             + steps["demo"]["wall_s"], 1),
                          **({"bootstrap_and_tests_wall_s": round(
                              steps["bootstrap"]["wall_s"] + steps["tests"]["wall_s"], 1)}
                             if "tests" in steps else {}),
                          "total_wall_s": round(total, 1)}))
        return 0 if all(s["exit_status"] == 0 for s in steps.values()) else 1
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
