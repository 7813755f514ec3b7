"""Run the benchmarks and write ``docs/benchmarks.md`` from their JSON.

    .venv/bin/python benchmarks/record.py                      # every benchmark
    .venv/bin/python benchmarks/record.py bench_env bench_graph   # these; the others' stay
    .venv/bin/python benchmarks/record.py --render             # only rewrite the page

Each benchmark prints one JSON object. This runs it in its own process (each starts the way a
user's run does, its numba kernels loaded from their cache), keeps the JSON with a stamp — the
commit, the machine, the date, the load before and after (:mod:`experiments.stamp`) — in
``docs/benchmarks/<name>.json``, and renders ``docs/benchmarks.md``: per benchmark what it
measures (its docstring's first paragraph), the command, the stamp and every number of its JSON.
The machine is shared, so the load is part of every record: a number measured under load is
slower than the same code on idle cores.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))

from experiments.stamp import stamp, stamp_text  # noqa: E402

BENCHMARKS: dict[str, list[str]] = {
    "bench_first_run": [],
    "bench_maps": [],
    "bench_env": [],
    "bench_graph": ["--queries", "40"],
    "bench_twin": [],
    "bench_sweep": [],
    "contact_sensitivity": [],
}
"""Each benchmark (a script in ``benchmarks/``) and the arguments it is recorded with."""
RECORDS = REPO / "docs" / "benchmarks"
PAGE = REPO / "docs" / "benchmarks.md"


def run(name: str) -> dict[str, Any]:
    """Run benchmark ``name`` and return its record: the stamp and the JSON it printed."""
    cmd = [sys.executable, str(HERE / f"{name}.py"), *BENCHMARKS[name]]
    before = stamp()
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"{name} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    out = done.stdout.strip()
    try:  # the whole output is one JSON object (some print it indented) …
        result = json.loads(out)
    except json.JSONDecodeError:  # … or its last line is, after other output
        result = json.loads(out.splitlines()[-1])
    return {"benchmark": name, "command": " ".join(["python", f"benchmarks/{name}.py",
                                                     *BENCHMARKS[name]]),
            "stamp": {**before, "seconds": round(time.perf_counter() - t0, 1),
                      "load_after": stamp()["load_average"]},
            "result": result}


def _leaves(value: Any, path: str = "") -> list[tuple[str, str]]:
    """(key path, text) for every number, string or short list in ``value``."""
    if isinstance(value, dict):
        return [row for k, v in value.items() for row in _leaves(v, f"{path}.{k}" if path
                                                                  else str(k))]
    if isinstance(value, list):
        if all(not isinstance(v, dict | list) for v in value):
            shown = ", ".join(_text(v) for v in value[:12])
            return [(path, f"[{shown}{', …' if len(value) > 12 else ''}]")]
        return [row for i, v in enumerate(value) for row in _leaves(v, f"{path}[{i}]")]
    return [(path, _text(value))]


def _text(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _summary(name: str) -> str:
    """The first paragraph of the benchmark's docstring, on one line."""
    import ast

    doc = ast.get_docstring(ast.parse((HERE / f"{name}.py").read_text())) or ""
    return " ".join(doc.split("\n\n")[0].split())


def render(records: dict[str, dict[str, Any]]) -> str:
    """``docs/benchmarks.md`` from the records."""
    lines = ["# Benchmarks", "",
             "Written by `python benchmarks/record.py` from each benchmark's JSON "
             "(`docs/benchmarks/<name>.json`); do not edit by hand. Every record names the commit, "
             "the machine, the date and the load average (1 / 5 / 15 min) it was measured at: "
             "the project machine is shared, and a number measured under load is slower than "
             "the same code on idle cores.", ""]
    for name in BENCHMARKS:
        rec = records.get(name)
        lines += [f"## {name}", "", _summary(name), ""]
        if rec is None:
            lines += ["Not recorded yet: `python benchmarks/record.py " + name + "`.", ""]
            continue
        s = rec["stamp"]
        after = s.get("load_after")
        lines += [f"`{rec['command']}` — {stamp_text(s)}"
                  + (f" (after: {after[0]:g})" if after else "")
                  + f"; {s['seconds']:g} s.", "", "| key | value |", "|---|---|"]
        lines += [f"| `{k}` | {v} |" for k, v in _leaves(rec["result"])]
        lines.append("")
    return "\n".join(lines)


def load_records() -> dict[str, dict[str, Any]]:
    return {f.stem: json.loads(f.read_text()) for f in sorted(RECORDS.glob("*.json"))
            if f.stem in BENCHMARKS}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help=f"benchmarks to run (default: all of "
                                             f"{', '.join(BENCHMARKS)})")
    ap.add_argument("--render", action="store_true", help="only rewrite docs/benchmarks.md")
    args = ap.parse_args(argv)
    unknown = [n for n in args.names if n not in BENCHMARKS]
    if unknown:
        ap.error(f"unknown benchmark(s) {unknown}; benchmarks are {', '.join(BENCHMARKS)}")
    RECORDS.mkdir(parents=True, exist_ok=True)
    if not args.render:
        for name in args.names or list(BENCHMARKS):
            print(f"running {name} …", file=sys.stderr, flush=True)
            rec = run(name)
            (RECORDS / f"{name}.json").write_text(json.dumps(rec, indent=1) + "\n")
    PAGE.write_text(render(load_records()) + "\n")
    print(PAGE)
    return 0


if __name__ == "__main__":
    sys.exit(main())
