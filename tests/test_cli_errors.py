"""Every ``t42`` command's bad-input path: one line on stderr naming the argument (in the unit
the user typed), exit status 2, no traceback, nothing written — and Ctrl-C, a hardware fault
and an unusable cache directory handled the same way."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

import experiments.inputs
from experiments.cli import main
from t42_env import EnergyMapLibrary, HandParams

R_MAX_MM = HandParams.t42().max_object_radius() * 1e3
"""The largest object that fits the T42, mm (the radius flags' bound)."""
HIL = ["hil", "--emulated", "--synthetic"]
CAL = ["calibrate", "--emulated", "--synthetic"]

# (argv, substrings the one error line must contain); "{tmp}" is the test's tmp_path.
BAD_INPUTS = [
    (["maps", "--radius-mm", "500"], ["argument --radius-mm", f"(0, {R_MAX_MM:g}) mm",
                                      "got 500 mm"]),
    (["maps", "--radius-mm", "-3"], ["--radius-mm", "got -3 mm"]),
    (["maps", "--radius-mm", "nan"], ["--radius-mm", "finite"]),
    (["maps", "--grid-mm", "0"], ["--grid-mm", "[0.1, 10] mm"]),
    (["maps", "--actuator-model", "x"], ["--actuator-model", "torque_limited"]),
    (["plot", "energy-map", "--actuation", "0.45", "0.4", "--grid-mm", "2"],
     ["argument --actuation", "one of 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0",
      "got 0.45"]),
    (["plot", "energy-map", "-o", "{tmp}/missing/x.png"], ["-o", "missing", "does not exist"]),
    (["plot", "energy-map", "-o", "{tmp}/x.foo"], ["-o", "'.foo' is not an image format"]),
    (["plot", "energy-map", "-o", "{tmp}"], ["-o", "is a directory"]),
    (["plot", "energy-map", "--object-mm", "500", "500", "--grid-mm", "2", "--no-progress"],
     ["--object-mm 500 500", "must lie in x ∈ [", "] mm"]),
    (["demo", "-o", "/proc/nope"], ["-o /proc/nope", "cannot write"]),
    (["report", "-o", "/proc/nope"], ["-o /proc/nope", "cannot write"]),
    (["env", "--frames", "/proc/nope"], ["--frames /proc/nope", "cannot write"]),
    (["env", "--seed", "-1"], ["argument --seed", "[0, 4294967295]", "got -1"]),
    (["env", "--episodes", "0"], ["argument --episodes", "≥ 1"]),
    (["env", "--max-steps", "0"], ["argument --max-steps", "≥ 1"]),
    (["env", "--policy", "foo"], ["argument --policy", "random", "constant"]),
    (["env", "--policy", "constant", "--action", "100"], ["argument --action", "[0, 99]"]),
    (["env", "--radius-mm", "500"], ["argument --radius-mm", "mm"]),
    (["graph", "--epsilon-deg", "0"], ["argument --epsilon-deg", "(0, 180] degrees"]),
    (["graph", "--node-mm", "0"], ["argument --node-mm", "[1, 10] mm"]),
    (["graph", "--radius-mm", "-1"], ["argument --radius-mm"]),
    (["plot", "path", "--start", "500", "500", "--goal", "0", "50"],
     ["--start 500 500", "must lie in x ∈ [", "] mm"]),
    (["plot", "components", "-o", "{tmp}/missing/c.png"], ["-o", "does not exist"]),
    (["compare", "--seed", "-1"], ["argument --seed"]),
    (["compare", "--episodes", "0"], ["argument --episodes"]),
    (["compare", "--radius-mm", "-3", "--no-rl"], ["argument --radius-mm"]),
    (["compare", "--models", "/proc/nope", "--grid-mm", "2"], ["--models /proc/nope"]),
    (["train", "sac", "--grid-mm", "2", "--models", "{tmp}"], ["'dqn', 'dqn-her', 'ppo'"]),
    (["train", "dqn", "--hyperparams", "{tmp}/none.yml", "--grid-mm", "2"],
     ["cannot read hyperparameter file", "none.yml"]),
    (["plot", "trajectory", "-o", "{tmp}/missing/t.png"], ["-o", "does not exist"]),
    (["plot", "learning-curves", "--models", "{tmp}/none"], ["run `t42 train` first"]),
    (["calibrate"], ["--port is required"]),
    (["calibrate", "--port", "{tmp}/ttyUSB9", "--camera", "0"], ["ttyUSB9", "does not exist"]),
    (["calibrate", "--port", "{tmp}/ttyUSB9", "--camera", "-1"],
     ["argument --camera", "≥ 0, got -1"]),
    ([*CAL, "-o", "/proc/nope/c.json"], ["-o /proc/nope/c.json", "does not exist"]),
    ([*CAL, "--step", "0"], ["argument --step", "[1, 512]"]),
    ([*CAL, "--step", "-32"], ["argument --step", "got -32"]),
    ([*CAL, "--closing", "1", "2"], ["argument --closing", "invalid choice"]),
    (["hil"], ["--emulated"]),
    ([*HIL, "--tolerance-mm", "-3"], ["argument --tolerance-mm", "(0, 100) mm", "got -3 mm"]),
    ([*HIL, "--max-steps", "0"], ["argument --max-steps"]),
    ([*HIL, "--fault-at", "5", "1"], ["--fault-at 5 1", "[0, 3)", "--episodes 3"]),
    ([*HIL, "--fault-at", "0", "80"], ["--fault-at 0 80", "[0, 80)", "--max-steps 80"]),
    ([*HIL, "--episodes", "0"], ["argument --episodes"]),
    ([*HIL, "--drop-rate", "0.9"], ["argument --drop-rate", "[0, 0.5)"]),
    ([*HIL, "--noise", "-1"], ["argument --noise"]),
    (["identify", "--data", "{tmp}/none", "--no-compliance"], ["none", "does not exist"]),
    (["identify", "--data", "{tmp}", "--no-compliance"], ["no recording files"]),
    (["identify", "--held-out", "nope", "--no-compliance", "-o", "{tmp}/i.json"],
     ["held-out recordings not found", "nope"]),
    (["identify", "-o", "/proc/nope/i.json", "--no-compliance"], ["-o/--output", "cannot write"]),
    (["fidelity", "--data", "{tmp}/none"], ["none", "does not exist"]),
    (["fidelity", "--every", "0"], ["argument --every", "≥ 1"]),
    (["fidelity", "--radii-mm", "500"], ["argument --radii-mm", "mm"]),
    (["plot", "fidelity", "-o", "{tmp}/x.foo"], ["-o/--output", "'.foo' is not an image format"]),
    (["nosuchcommand"], ["invalid choice"]),
]


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def _one_error_line(err: str, command: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith(f"t42{command}") and ": error: " in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize(("argv", "expect"), BAD_INPUTS, ids=[" ".join(a) for a, _ in BAD_INPUTS])
def test_bad_input_is_one_clear_line_and_status_2(argv, expect, tmp_path, capsys):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    before = sorted(tmp_path.rglob("*"))
    code, out, err = _run(argv, capsys)
    assert code == 2
    command = "" if argv[0] == "nosuchcommand" else " " + " ".join(
        argv[:2] if argv[0] == "plot" else argv[:1])
    line = _one_error_line(err, command)
    for text in expect:
        assert text.replace("{tmp}", str(tmp_path)) in line, line
    assert out == ""
    assert sorted(tmp_path.rglob("*")) == before  # nothing written, not even a test file


def test_too_fine_a_grid_is_refused_with_its_memory_cost(monkeypatch, capsys):
    # A 16 GB machine: the 0.1 mm library (≈ 17 GB at its peak) must not even start.
    need = experiments.inputs.library_cells(18.0, 0.1) * experiments.inputs.BYTES_PER_MAP_CELL
    assert need > 8 * 2**30
    monkeypatch.setattr(experiments.inputs, "physical_memory", lambda: 16 * 2**30)
    monkeypatch.setattr(EnergyMapLibrary, "build", _no_build)
    code, _, err = _run(["maps", "--grid-mm", "0.1"], capsys)
    assert code == 2
    line = _one_error_line(err, " maps")
    assert "--grid-mm 0.1" in line and f"≈ {need / 2**30:.1f} GB" in line
    assert "this machine's 16.0 GB" in line


def _no_build(*args: object, **kwargs: object) -> None:
    raise AssertionError("the library must not be built")


def test_cache_dir_that_is_a_file_fails_before_the_build(tmp_path, monkeypatch, capsys):
    not_a_dir = tmp_path / "cache"
    not_a_dir.write_text("x\n")
    monkeypatch.setenv("T42_CACHE_DIR", str(not_a_dir))
    monkeypatch.setattr(EnergyMapLibrary, "build", _no_build)
    code, _, err = _run(["maps", "--grid-mm", "2", "--no-progress"], capsys)
    assert code == 2
    line = _one_error_line(err, " maps")
    assert str(not_a_dir) in line and "not a writable directory" in line
    assert "T42_CACHE_DIR" in line


def test_figure_without_suffix_prints_the_file_it_wrote(tmp_path, capsys):
    code, out, _ = _run(["plot", "energy-map", "--grid-mm", "2", "-o", str(tmp_path / "e11")],
                        capsys)
    assert code == 0
    assert out.strip() == str(tmp_path / "e11.png")
    assert [p.name for p in tmp_path.iterdir()] == ["e11.png"]


def test_hil_exits_1_after_a_hardware_fault(capsys):
    code, out, err = _run([*HIL, "--episodes", "2", "--policy", "greedy", "--max-steps", "5",
                           "--fault-at", "1", "0", "--json"], capsys)
    assert code == 1
    report = json.loads(out)
    assert report["statuses"][1] == "fault" and report["status_counts"]["fault"] == 1
    assert "hardware fault in 1 episode(s)" in err and "overload" in err


def _cli(args: list[str], env: dict[str, str], **kwargs: object) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "experiments.cli", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kwargs)


@pytest.mark.subprocess
def test_ctrl_c_prints_one_line_and_leaves_no_temporary_file(tmp_path):
    env = {**os.environ, "T42_CACHE_DIR": str(tmp_path)}
    # A build of several seconds; Ctrl-C as soon as it reports progress. The child starts with
    # SIGINT at its default, so Python installs its KeyboardInterrupt handler even when the
    # suite itself runs as a background job (non-interactive shells start those with SIGINT
    # ignored, and an ignored signal is inherited: the build then ran to the end, exit 0).
    proc = _cli(["maps", "--grid-mm", "0.5"], env,
                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    first = os.read(proc.stderr.fileno(), 4096)
    proc.send_signal(signal.SIGINT)
    _, rest = proc.communicate(timeout=120)
    err = (first + rest).decode()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert err.splitlines()[-1] == "t42 maps: interrupted"
    assert not list(tmp_path.glob("*.npz*")), list(tmp_path.iterdir())


def _closed_port() -> int:
    """A local TCP port nothing listens on (the kernel's pick, released again)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


SPEC = {"points": [{"radius_mm": 18}, {"radius_mm": 22}], "fixed": {"grid_mm": 3},
        "agents": ["greedy"], "episodes": 1}


def _cli_run(args: list[str], tmp_path: Path, **env: str) -> subprocess.CompletedProcess:
    """The real CLI in its own process, without $RAY_ADDRESS unless given. The timeout only
    keeps a regression from hanging the suite (Ray retries an unreachable head for minutes)."""
    environ = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    environ.update(T42_CACHE_DIR=str(tmp_path / "cache"), **env)
    return subprocess.run([sys.executable, "-m", "experiments.cli", *args], env=environ,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.subprocess
@pytest.mark.parametrize("scheme", ["ray://", ""])
def test_unreachable_cluster_address_fails_at_once_naming_it(scheme, tmp_path):
    (tmp_path / "spec.json").write_text(json.dumps(SPEC))
    address = f"{scheme}127.0.0.1:{_closed_port()}"
    out = tmp_path / "out"
    proc = _cli_run(["sweep", str(tmp_path / "spec.json"), "-o", str(out), "--address",
                     address, "--no-progress"], tmp_path)
    assert proc.returncode == 2, proc.stderr
    line = _one_error_line(proc.stderr, " sweep")
    assert f"--address {address}: no Ray cluster reachable at 127.0.0.1:" in line, line
    assert "connection refused" in line and "ray start --head" in line
    assert not out.exists() and proc.stdout == ""  # nothing written, not even spec.json


@pytest.mark.subprocess
def test_unreachable_ray_address_from_the_environment_is_named(tmp_path):
    address = f"127.0.0.1:{_closed_port()}"
    models = tmp_path / "models"
    proc = _cli_run(["train", "dqn", "--seeds", "2", "--models", str(models)], tmp_path,
                    RAY_ADDRESS=address)
    assert proc.returncode == 2, proc.stderr
    line = _one_error_line(proc.stderr, " train")
    assert f"$RAY_ADDRESS {address}: no Ray cluster reachable at {address}" in line, line
    assert not models.exists()


@pytest.mark.subprocess
def test_negative_camera_index_is_refused_before_opencv_sees_it():
    # In a separate process: OpenCV 5.1's VideoCapture(-1) segfaults.
    proc = subprocess.run([sys.executable, "-c", "from hardware.backend import open_camera\n"
                           "open_camera(-1)"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert "CameraError: camera index must be ≥ 0, got -1" in proc.stderr


def test_usage_error_is_one_line_with_a_pointer_to_help(capsys):
    code, _, err = _run(["maps", "--bogus"], capsys)
    assert code == 2
    line = _one_error_line(err, " maps")
    assert "unrecognized arguments: --bogus" in line and "`t42 maps -h`" in line


def test_output_directory_is_created_when_missing(tmp_path, capsys):
    out = tmp_path / "new" / "frames"
    code, stdout, _ = _run(["env", "--episodes", "1", "--max-steps", "2", "--frames", str(out)],
                           capsys)
    assert code == 0
    summary = json.loads(stdout)
    assert summary["frames"] and all(Path(f).is_file() for f in summary["frames"])
