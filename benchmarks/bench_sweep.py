"""Benchmark of ``t42 sweep``: the same 16-point sweep serially and on local Ray, printed as JSON.

The points are 4 base separations × 4 outward-lean limits, so every point builds its own
library; each run starts from its own empty energy-map cache (both build all 16). Reported:
wall times (Ray with and without starting the local cluster), the speed-up (target ≥ 1.7× on
2 cores, Ray's start excluded: it is paid once per sweep, not per task), the overhead per task
implied by the two runs, and the round trip of an empty task. The rows of both runs are checked
equal (volatile columns aside). The cores may be shared with other work: the load average and
the share of the cores the tasks' processes actually got (their CPU time over wall time ×
workers) are printed, with the speed-up those CPU times imply for unshared cores.

    .venv/bin/python benchmarks/bench_sweep.py [--workers 2] [--grid-mm 1.5] [--episodes 20]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path


def _noop(x: int) -> int:
    return x


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--grid-mm", type=float, default=1.5)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--noop-tasks", type=int, default=200)
    args = ap.parse_args()

    import ray

    from experiments.sweep import parse_spec, run_sweep, stable

    data = {"grid": {"base_half_separation_mm": [23, 25, 27, 29],
                     "proximal_min_angle_deg": [-67, -63, -59, -55]},
            "fixed": {"grid_mm": args.grid_mm, "radius_mm": 18},
            "agents": ["graph"], "episodes": args.episodes}
    load = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        base = Path(tmp)
        timings = {}
        rows = {}
        for mode in ("serial", "ray"):
            spec = parse_spec(data, cache_dir=str(base / f"cache-{mode}"))
            t0 = time.perf_counter()
            if mode == "ray":
                ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False)
            t1 = time.perf_counter()
            result = run_sweep(spec, base / mode, workers=1 if mode == "serial" else
                               args.workers, progress=False)
            t2 = time.perf_counter()
            timings[mode] = {"start_s": t1 - t0, "tasks_s": t2 - t1,
                             "task_cpu_s": sum(r["cpu_seconds"] for r in result.rows)}
            rows[mode] = [stable(r) for r in result.rows]
        remote = ray.remote(_noop)
        ray.get([remote.remote(0) for _ in range(10)])  # warm
        t0 = time.perf_counter()
        for k in range(args.noop_tasks):
            ray.get(remote.remote(k))
        roundtrip = (time.perf_counter() - t0) / args.noop_tasks
        ray.shutdown()
    n = len(rows["serial"])
    serial, on_ray = timings["serial"]["tasks_s"], timings["ray"]["tasks_s"]
    print(json.dumps({
        "points": n, "workers": args.workers, "grid_mm": args.grid_mm,
        "episodes": args.episodes, "cpu_count": os.cpu_count(),
        "load_average_before": [round(v, 2) for v in load],
        "serial_wall_s": round(serial, 2),
        "ray_wall_s": round(on_ray, 2),
        "ray_start_s": round(timings["ray"]["start_s"], 2),
        "ray_wall_with_start_s": round(on_ray + timings["ray"]["start_s"], 2),
        "speedup": round(serial / on_ray, 3),
        "speedup_with_start": round(serial / (on_ray + timings["ray"]["start_s"]), 3),
        "target_speedup": 1.7,
        "serial_s_per_point": round(serial / n, 3),
        "overhead_per_task_s": round((args.workers * on_ray - serial) / n, 3),
        "empty_task_roundtrip_ms": round(roundtrip * 1e3, 3),
        # How much of the cores the tasks got: 1.0 = every worker busy all the time. Below
        # that, other processes shared the cores (see the load average).
        "serial_cpu_share": round(timings["serial"]["task_cpu_s"] / serial, 3),
        "ray_cpu_share": round(timings["ray"]["task_cpu_s"] / (args.workers * on_ray), 3),
        # The speed-up the same tasks would give with the cores to themselves: serial task
        # CPU time over the Ray tasks' CPU time per worker (an estimate: it leaves out
        # Ray's idle gaps, which the empty-task round trip bounds).
        "speedup_cpu_bound_estimate": round(timings["serial"]["task_cpu_s"] / (
            timings["ray"]["task_cpu_s"] / args.workers), 3),
        "rows_equal": rows["serial"] == rows["ray"],
    }, indent=1))


if __name__ == "__main__":
    main()
