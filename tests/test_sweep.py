"""``t42 sweep``: the spec's checks, the same rows serially and on Ray, a killed worker's task
retried, a resumed sweep recomputing nothing. Tiny points (3 mm map grid, 3 tasks)."""

from __future__ import annotations

import json
import math
import os
import re
import socket
import sys
from pathlib import Path

import pytest

from experiments import parallel
from experiments.cli import main
from experiments.parallel import ResultStore, run_tasks
from experiments.sweep import defined_hand, evaluate_point, parse_spec, run_sweep, stable
from t42_env import HandParams
from t42_env.maps import default_cache_dir

TINY = {
    "grid": {"base_half_separation_mm": [24, 26], "proximal_min_angle_deg": [-65, -55]},
    "fixed": {"grid_mm": 3, "radius_mm": 18},
    "agents": ["graph", "greedy"],
    "episodes": 3,
}


@pytest.fixture(scope="module")
def ray_local():
    """One local Ray (2 CPUs) for the module: starting Ray costs seconds."""
    import ray

    # The killed-task wrapper below lives in this test module, which Ray's workers cannot
    # import: ship it by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             object_store_memory=10**8)
    yield ray
    ray.shutdown()


def _spec(**changes):
    return parse_spec({**TINY, **changes}, cache_dir=str(default_cache_dir()))


# ---------------------------------------------------------------------------- the spec
BAD_SPECS = [
    ({"grid": {"radius_mm": [18]}, "foo": 1}, ["unknown key 'foo'"]),
    ({"grid": {"base_separation_mm": [20]}}, ["unknown parameter 'base_separation_mm'",
                                              "base_half_separation"]),
    ({"grid": {"proximal_min_angle_mm": [20]}}, ["unknown parameter 'proximal_min_angle_mm'"]),
    ({"grid": {"base_half_separation_mm": [20, -1]}},
     ["grid point {'base_half_separation_mm': -1}", "HandParams.base_half_separation"]),
    ({"grid": {"grid_mm": [0.01]}}, ["grid_mm", "[0.1, 10] mm"]),
    ({"grid": {"epsilon_deg": ["wide"]}}, ["epsilon_deg must be a finite number"]),
    ({"points": [{"radius_mm": 18}], "agents": ["dqn"]}, ["agents", "graph, graph-flow"]),
    ({"points": [{"radius_mm": 18}], "episodes": 0}, ["episodes", "≥ 1"]),
    ({"points": [{"radius_mm": 18}, {"radius_mm": 18.0}]}, ["appears more than once"]),
    ({"grid": {"radius_mm": []}}, ["radius_mm needs a non-empty list"]),
    ({}, ["no points"]),
    ({"grid": {"radius_mm": [18, 22]}, "heatmap": {"x": "radius_mm", "y": "grid_mm"}},
     ["heatmap.y", "'grid_mm' is not a parameter that varies"]),
    ({"points": [{"joint_springs": 1}]}, ["joint_springs must be true or false"]),
]


@pytest.mark.parametrize(("data", "needles"), BAD_SPECS)
def test_bad_spec_names_the_entry(data, needles):
    with pytest.raises(ValueError) as info:
        parse_spec(data, source="spec s.json")
    message = str(info.value)
    assert message.startswith("spec s.json")
    for needle in needles:
        assert needle in message


def test_cli_bad_spec_files(tmp_path, capsys):
    """Unreadable, malformed and wrongly-suffixed spec files: exit 2, one line, no output."""
    (tmp_path / "bad.yaml").write_text("grid: [1, 2\n")
    (tmp_path / "bad.json").write_text("{")
    (tmp_path / "spec.txt").write_text("{}")
    (tmp_path / "unknown.json").write_text(json.dumps({"grid": {"finger_mm": [1]}}))
    cases = [("missing.json", "cannot read it"), ("bad.yaml", "not valid YAML"),
             ("bad.json", "not valid JSON"), ("spec.txt", "expected a .json, .yaml"),
             ("unknown.json", "unknown parameter 'finger_mm'")]
    for name, needle in cases:
        out = tmp_path / f"out-{name}"
        assert main(["sweep", str(tmp_path / name), "-o", str(out), "--workers", "1"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("t42 sweep: error: spec ") and needle in err
        assert "\n" not in err and not out.exists()


def test_defined_fields_follow_the_outward_limit():
    t42 = HandParams.t42()
    assert defined_hand({}) == t42
    lean = defined_hand({"proximal_min_angle": math.radians(-50)})
    assert lean.proximal_tendon_zero == lean.proximal_min_angle
    # a = 1 still takes the tendon up to both joint limits.
    assert lean.actuator_travel == pytest.approx(float(
        lean.tendon_angle(lean.proximal_max_angle, lean.distal_max_angle)))
    given = defined_hand({"proximal_min_angle": math.radians(-50), "actuator_travel": 2.0,
                          "proximal_tendon_zero": math.radians(-40)})
    assert (given.actuator_travel, given.proximal_tendon_zero) == (2.0, math.radians(-40))


def test_points_units_and_failed_physics_row(tmp_path):
    """mm/degree spellings resolve to SI; a point whose object does not fit is an error row."""
    spec = parse_spec({"points": [{"base_half_separation_mm": 24, "radius_mm": 200,
                                   "grid_mm": 3}], "episodes": 2})
    (point,) = spec.points
    assert point.hand.base_half_separation == pytest.approx(0.024)
    assert point.node_step == pytest.approx(0.003)  # max(2 mm, the map grid)
    row = evaluate_point(point)
    assert row["error"].startswith("library: ") and row["graph.success_rate"] is None


# ---------------------------------------------------------------------------- running
@pytest.mark.slow
def test_serial_sweep_resumes_and_recomputes_nothing(tmp_path):
    spec = _spec()
    first = run_sweep(spec, tmp_path, workers=1, progress=False)
    assert first.computed == 4 and all(r["error"] is None for r in first.rows)
    assert [r["key"] for r in first.rows] == [p.key for p in spec.points]
    assert {r["graph.success_rate"] is not None for r in first.rows} == {True}
    assert (tmp_path / "heatmap.png").stat().st_size > 0
    assert len((tmp_path / "rows.csv").read_text().splitlines()) == 1 + 4
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "points").iterdir()}
    again = run_sweep(spec, tmp_path, workers=1, progress=False)
    assert again.computed == 0 and again.rows == first.rows
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "points").iterdir()} == stamps


def test_interrupted_run_resumes_with_only_the_missing_tasks(tmp_path):
    store = ResultStore(tmp_path)
    calls: list[int] = []

    def square(x: int) -> dict:
        if len(calls) == 2 and x == 2 and not (tmp_path / "resumed").exists():
            raise KeyboardInterrupt
        calls.append(x)
        return {"x": x, "y": x * x}

    payloads = {f"k{x}": x for x in range(5)}
    with pytest.raises(KeyboardInterrupt):
        run_tasks(square, payloads, store, workers=1, progress=False)
    assert calls == [0, 1] and sorted(p.name for p in tmp_path.iterdir()) == ["k0.json",
                                                                              "k1.json"]
    (tmp_path / "resumed").touch()
    out = run_tasks(square, payloads, store, workers=1, progress=False)
    assert calls == [0, 1, 2, 3, 4]  # 0 and 1 were not run again
    assert [r["y"] for r in out.values()] == [0, 1, 4, 9, 16]


@pytest.mark.parametrize("bad", ["ray://127.0.0.1", "headnode", "h:0", "h:70000", "h:port",
                                 "[::1]"])
def test_malformed_cluster_address_is_refused(bad, monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    with pytest.raises(ValueError, match=re.escape(
            f"--address {bad}: expected HOST:PORT, ray://HOST:PORT, auto or local")):
        parallel.cluster_address(bad)


def test_ray_own_addresses_and_no_address_pass_unchecked(monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert parallel.cluster_address(None) is None
    for address in ("auto", "local"):  # Ray's to interpret
        assert parallel.cluster_address(address) == address
    monkeypatch.setenv("RAY_ADDRESS", "auto")
    assert parallel.cluster_address(None) == "auto"
    assert parallel.cluster_address("local") == "local"  # the flag wins over the environment


@pytest.mark.parametrize(("address", "says"), [
    ("http://foo:8265", "an http:// address is a Ray dashboard's (job submission)"),
    ("https://foo", "an https:// address is a Ray dashboard's"),
    ("nosuchmodule://x", "no Ray client module 'nosuchmodule' is installed"),
])
def test_an_address_of_another_scheme_is_refused_naming_it(address, says, monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    with pytest.raises(ValueError, match=re.escape(f"--address {address}: {says}")):
        parallel.cluster_address(address)


@pytest.mark.parametrize("scheme", ["", "ray://"])
def test_a_port_that_accepts_but_is_not_ray_is_refused_at_once(scheme, monkeypatch):
    """Something listens (it reads and holds the connection, as many services do) but does not
    answer as a gRPC server: refused within the connect timeout, naming the address."""
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    with socket.create_server(("127.0.0.1", 0)) as other:
        address = f"{scheme}127.0.0.1:{other.getsockname()[1]}"
        with pytest.raises(ValueError, match=re.escape(
                f"--address {address}: 127.0.0.1:{other.getsockname()[1]} accepts connections "
                "but is not a Ray")):
            parallel.cluster_address(address)


def test_a_real_ray_head_passes_the_check(ray_local):
    gcs = ray_local.get_runtime_context().gcs_address
    assert parallel.cluster_address(gcs) == gcs


@pytest.mark.slow
@pytest.mark.ray
def test_ray_gives_the_serial_rows(tmp_path, ray_local):
    spec = _spec()
    serial = run_sweep(spec, tmp_path / "serial", workers=1, progress=False)
    on_ray = run_sweep(spec, tmp_path / "ray", workers=2, progress=False)
    assert on_ray.computed == 4
    assert [stable(r) for r in on_ray.rows] == [stable(r) for r in serial.rows]
    # Resumed on Ray: nothing is submitted again.
    assert run_sweep(spec, tmp_path / "ray", workers=2, progress=False).computed == 0


def _dies_once(payload: tuple[str, object]) -> dict:
    """Record the attempt; the first one kills its own worker process outright."""
    marker, point = payload
    with open(marker, "a") as f:
        f.write(f"{os.getpid()}\n")
    if len(Path(marker).read_text().split()) == 1:
        os._exit(1)
    return evaluate_point(point)


@pytest.mark.ray
def test_killed_worker_task_is_retried(tmp_path, ray_local):
    point = _spec().points[0]
    marker = tmp_path / "attempts"
    out = run_tasks(_dies_once, {point.key: (str(marker), point)}, ResultStore(tmp_path / "s"),
                    workers=2, progress=False)
    pids = marker.read_text().split()
    assert len(pids) == 2 and pids[0] != pids[1]  # a second attempt, in a new worker
    assert parallel.MAX_RETRIES >= 1
    assert stable(out[point.key]) == stable(evaluate_point(point))
