"""Benchmark: building the 100-map library vs a brute-force per-point reference (JSON out).

    python benchmarks/bench_maps.py [--radius-mm 18] [--grid-mm 1] [--reference-points 24]

The library build (``EnergyMapLibrary.build``) of the identified hand — with finger–finger
contact, its default, and without, side by side — is timed end to end (the separable one's peak
traced memory from a second build), after the numba kernels are loaded (compiled on a first
run) on a tiny grid, with the share of (node, pair) cells where the fingers touch each other
and the machine's load (the machine is shared: CPU seconds over all threads are reported next
to wall seconds).
The reference evaluates the definition directly: per object position and actuator value, a
flood fill of the finger's configuration space on a 1° grid and a minimum over the admissible
component (``t42_env.reference.finger_energy_bruteforce``), plus a raster flood fill for each
map's caged test; it is timed on a few random positions and scaled to the full grid (the
separable model's: the reference has no finger–finger contact).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
import tracemalloc

import numpy as np

from t42_env import EnergyMapLibrary, HandParams
from t42_env.energy import hand_equilibrium, worker_threads
from t42_env.hand import LEFT
from t42_env.maps import workspace_axes
from t42_env.reference import caged_flood_fill, finger_energy_bruteforce


def time_build(hand: HandParams, radius: float, spacing: float, *, trace_memory: bool) -> dict:
    """One cold build, timed untraced; with ``trace_memory`` a second one under tracemalloc
    gives the peak traced memory (tracing sees every small array the compiled contact solver
    allocates, which slows it ≈ 3×: so never in the timed build)."""
    t0, c0 = time.perf_counter(), time.process_time()
    lib = EnergyMapLibrary.build(hand, radius, grid_spacing=spacing)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak = None
    if trace_memory:
        tracemalloc.start()
        EnergyMapLibrary.build(hand, radius, grid_spacing=spacing)
        peak = round(tracemalloc.get_traced_memory()[1] / 2**20, 1)
        tracemalloc.stop()
    feasible = np.broadcast_to(lib.feasible, lib.caged.shape)
    return {
        "seconds": round(seconds, 3),
        "cpu_seconds_all_threads": round(cpu, 3),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "peak_traced_memory_mb": peak,
        "grid_shape": [int(lib.xs.size), int(lib.ys.size)],
        "n_maps": lib.n_maps,
        "caged_nodes": int(lib.caged.sum()),
        # Finger–finger contact: (node, pair) cells where the fingers touch each other.
        "finger_contact_share_of_feasible_cells": round(
            float(lib.finger_contact.sum() / max(feasible.sum(), 1)), 4),
        "finger_contact_share_of_caged_cells": round(
            float((lib.finger_contact & lib.caged).sum() / max(lib.caged.sum(), 1)), 4),
    }


def warm_up(hand: HandParams, radius: float) -> float:
    """Load (or compile, on a first run) the numba kernels on a tiny grid; returns seconds."""
    t0 = time.perf_counter()
    EnergyMapLibrary.build(hand, radius, grid_spacing=0.008)
    return time.perf_counter() - t0


def time_reference(hand: HandParams, radius: float, spacing: float, n_points: int) -> dict:
    xs, ys = workspace_axes(hand, radius, spacing)
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.choice(xs, n_points), rng.choice(ys, n_points)])
    values = np.linspace(0.1, 1.0, 10)
    t0 = time.perf_counter()
    for p in pts:
        for a in values:
            finger_energy_bruteforce(hand, LEFT, radius, p, a, step=np.radians(1.0))
    per_finger_solve = (time.perf_counter() - t0) / (n_points * values.size)
    eq = hand_equilibrium(hand, radius, pts, (0.5, 0.5))
    t0 = time.perf_counter()
    n_ff = 0
    for k, p in enumerate(pts):
        if eq.feasible[k]:
            caged_flood_fill(hand, radius, p, eq.q_left[k], eq.q_right[k], cell=1e-3)
            n_ff += 1
    per_flood_fill = (time.perf_counter() - t0) / max(n_ff, 1)
    n_grid = xs.size * ys.size
    # 10 left-finger solves per point (the right finger is its mirror), 100 caged tests.
    estimate = n_grid * (10 * per_finger_solve + 100 * per_flood_fill)
    return {
        "per_finger_solve_ms": round(per_finger_solve * 1e3, 3),
        "per_caged_flood_fill_ms": round(per_flood_fill * 1e3, 3),
        "sampled_points": n_points,
        "estimated_full_grid_seconds": round(estimate, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius-mm", type=float, default=18.0)
    ap.add_argument("--grid-mm", type=float, default=1.0)
    ap.add_argument("--reference-points", type=int, default=24)
    args = ap.parse_args()
    hand = HandParams.t42()  # with finger–finger contact, its default
    separable = hand.replace(finger_contact=False)
    radius, spacing = args.radius_mm / 1000, args.grid_mm / 1000
    kernels = warm_up(hand, radius)
    build = time_build(hand, radius, spacing, trace_memory=False)
    build_separable = time_build(separable, radius, spacing, trace_memory=True)
    ref = time_reference(separable, radius, spacing, args.reference_points)
    print(
        json.dumps(
            {
                "benchmark": "energy_map_library_build",
                "radius_mm": args.radius_mm,
                "grid_mm": args.grid_mm,
                "machine": {"python": platform.python_version(), "cpus": worker_threads()},
                "kernel_warm_up_seconds": round(kernels, 2),
                "library_build": build,
                # The same hand with the fingers touching only the object, in the same run.
                "library_build_without_finger_contact": build_separable,
                "bruteforce_reference": ref,
                "speedup_vs_reference_without_finger_contact": round(
                    ref["estimated_full_grid_seconds"] / build_separable["seconds"]
                ),
                "target_seconds": 20.0,
                "aim_seconds": 5.0,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
