"""``t42 sweep SPEC``: a design study, one task per point, serial or on Ray (resumable)."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from experiments.inputs import output_dir, positive_int


def add_parallel_arguments(p: argparse.ArgumentParser, *,
                           default: str = "local Ray with all cores") -> None:
    """``--workers`` and ``--address``: where independent tasks run (experiments.parallel);
    ``default`` says what no ``--workers`` means for this command."""
    p.add_argument("--workers", type=positive_int, default=None,
                   help="1: serially in this process, without Ray; N: local Ray with N CPUs "
                        f"(default: {default})")
    p.add_argument("--address", default=None,
                   help="join this Ray cluster (HOST:PORT or ray://HOST:PORT, refused at "
                        "once if nothing listens there; auto, local: as Ray means them; "
                        "default $RAY_ADDRESS, else a new local Ray)")


def checked_address(args: argparse.Namespace, workers: int | None) -> str | None:
    """The cluster the command's tasks join (``--address``, else ``$RAY_ADDRESS``), checked
    reachable now, before the command writes anything (:func:`experiments.parallel.
    cluster_address`); ``None`` when they run serially (``workers`` 1) or on a new local Ray."""
    from experiments.parallel import cluster_address

    if workers == 1:
        if args.address:
            raise ValueError(f"--address {args.address} joins a cluster, --workers 1 runs "
                             "serially in this process: give one of them")
        return None
    return cluster_address(args.address)


def _cmd_sweep(args: argparse.Namespace) -> int:
    from experiments.sweep import load_spec_file, parse_spec, run_sweep
    from t42_env.maps import default_cache_dir

    spec_file = Path(args.spec)
    data = load_spec_file(spec_file)
    address = checked_address(args, args.workers)
    # Local workers share this machine's cache; on a cluster each worker uses its own default
    # unless --cache-dir names a directory they all see (a library is rebuilt
    # deterministically wherever it is missing: same key, same maps).
    joins = address not in (None, "local")
    cache = args.cache_dir or (None if joins else str(default_cache_dir()))
    if cache is not None and not (joins and args.cache_dir):  # a path of this machine
        output_dir(cache, "--cache-dir" if args.cache_dir else
                   "$T42_CACHE_DIR" if os.environ.get("T42_CACHE_DIR") else "the cache "
                   "directory", create=False)
    spec = parse_spec(data, source=f"spec {spec_file}", cache_dir=cache)
    out = output_dir(args.output or Path("out") / f"sweep-{spec_file.stem}", "-o")
    (out / "spec.json").write_text(json.dumps(data, indent=1))
    result = run_sweep(spec, out, workers=args.workers, address=address,
                       progress=not args.no_progress)
    errors = sum(1 for r in result.rows if r.get("error"))
    print(json.dumps({"points": len(result.rows), "computed": result.computed,
                      "reused": len(result.rows) - result.computed, "errors": errors,
                      **result.files}))
    return 0


def register(subparsers: argparse._SubParsersAction, plot_subparsers: argparse._SubParsersAction
             ) -> None:
    """Add ``t42 sweep``."""
    p = subparsers.add_parser(
        "sweep", help="a design sweep (hand parameters × radius × ε × node spacing × agents) "
                      "from a JSON/YAML spec; one task per point, resumable")
    p.add_argument("spec", help="the spec file (.json, .yaml; see experiments/sweep.py)")
    p.add_argument("-o", "--output", default=None,
                   help="output directory (out/sweep-SPECNAME): points/KEY.json per finished "
                        "point, rows.csv, rows.json, heatmap.png")
    add_parallel_arguments(p)
    p.add_argument("--cache-dir", default=None,
                   help="energy-map cache the workers use (default: this machine's; with a "
                        "cluster, each worker's own unless given)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_sweep)
