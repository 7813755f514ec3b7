"""The ``t42`` error paths that need the process itself (a smaller machine, a build that must
not start): one line on stderr naming the argument, exit status 2, nothing done. Every other
bad input, in a fresh process each, is a case of the one table ``benchmarks/bad_inputs.py``
(``tests/test_bad_inputs.py``)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import t42_env.memory
from experiments.cli import main
from t42_env import EnergyMapLibrary, HandParams
from t42_env.maps import library_memory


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


def test_too_fine_a_grid_is_refused_with_its_memory_cost(monkeypatch, capsys):
    # A 16 GB machine: the 0.1 mm library must not even start (the library's own guard,
    # in the flag's terms).
    need = library_memory(HandParams.t42(), 0.018, 1e-4, 100)
    assert need > 8 * 2**30
    monkeypatch.setattr(t42_env.memory, "physical_memory", lambda: 16 * 2**30)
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


def test_output_directory_is_created_when_missing(tmp_path, capsys):
    out = tmp_path / "new" / "frames"
    code, stdout, _ = _run(["env", "--episodes", "1", "--max-steps", "2", "--frames", str(out)],
                           capsys)
    assert code == 0
    summary = json.loads(stdout)
    assert summary["frames"] and all(Path(f).is_file() for f in summary["frames"])
