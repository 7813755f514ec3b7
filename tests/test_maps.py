"""The energy-map library: interpolation, cache, errors."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from t42_env import DEFAULT_ACTUATION_VALUES, EnergyMapLibrary, HandParams, actuation_pairs
from t42_env.files import exclusive_lock
from t42_env.maps import cache_key, default_cache_dir, workspace_axes


def linear_library(cx: float = 3.0, cy: float = -2.0) -> EnergyMapLibrary:
    """M_l(x, y) = (l + 1)·(cx·x + cy·y): γ_l = −(l + 1)·(cx, cy) exactly."""
    xs = np.linspace(-0.02, 0.02, 21)
    ys = np.linspace(0.02, 0.06, 21)

    def field(l, X, Y):
        return (l + 1.0) * (cx * X + cy * Y), np.ones_like(X, dtype=bool) & (l >= 0)

    return EnergyMapLibrary.from_field(field, xs=xs, ys=ys, actuations=actuation_pairs([0.5, 1]))


def test_shapes_of_physical_library(lib18_coarse: EnergyMapLibrary):
    lib = lib18_coarse
    nx, ny = lib.xs.size, lib.ys.size
    assert lib.actuations.shape == (100, 2)
    assert lib.energy.shape == (100, nx, ny)
    assert lib.gradient.shape == (100, 2, nx, ny)
    np.testing.assert_array_equal(np.isnan(lib.energy), ~lib.caged)
    np.testing.assert_array_equal(np.isnan(lib.gradient[:, 0]), ~lib.caged)
    # action l = 10 i + j ↔ (0.1 (i + 1), 0.1 (j + 1))
    np.testing.assert_allclose(lib.actuations[37], [0.4, 0.8])


def test_gamma_exact_on_linear_field():
    lib = linear_library()
    rng = np.random.default_rng(3)
    xy = np.column_stack([rng.uniform(-0.02, 0.02, 50), rng.uniform(0.02, 0.06, 50)])
    l = rng.integers(0, 4, 50)
    expected = -(l[:, None] + 1.0) * np.array([3.0, -2.0])
    np.testing.assert_allclose(lib.gamma(l, xy), expected, rtol=1e-9)
    # batched: one map index for a (5, 10, 2) block of positions
    np.testing.assert_allclose(
        lib.gamma(2, xy.reshape(5, 10, 2)),
        np.broadcast_to(-3.0 * np.array([3.0, -2.0]), (5, 10, 2)),
        rtol=1e-9,
    )


def test_gamma_skips_uncaged_nodes_and_is_nan_outside():
    xs = np.linspace(0.0, 0.01, 11)
    ys = np.linspace(0.0, 0.01, 11)

    def field(l, X, Y):
        return 2.0 * X + 0 * l, (X <= 0.005 + 1e-12) & (l >= 0)

    lib = EnergyMapLibrary.from_field(field, xs=xs, ys=ys, actuations=[[0.5, 0.5]])
    # Between a caged and an uncaged column, only the caged nodes count.
    np.testing.assert_allclose(lib.gamma(0, [0.0055, 0.003]), [-2.0, 0.0])
    assert np.all(np.isnan(lib.gamma(0, [0.008, 0.003])))
    assert lib.is_caged(0, [0.004, 0.004]) and not lib.is_caged(0, [0.008, 0.004])


def test_errors_name_what_is_allowed(lib18_coarse: EnergyMapLibrary, hand: HandParams):
    lib = lib18_coarse
    with pytest.raises(ValueError, match="outside the map grid"):
        lib.gamma(0, [0.5, 0.05])
    with pytest.raises(ValueError, match=r"integer in \[0, 100\)"):
        lib.gamma(100, [0.0, 0.05])
    with pytest.raises(ValueError, match="trailing dimension"):
        lib.is_caged(0, [0.0, 0.05, 0.1])
    with pytest.raises(ValueError, match="fit between the fingers"):
        EnergyMapLibrary.build(hand, 0.0)
    with pytest.raises(ValueError, match="fit between the fingers"):
        EnergyMapLibrary.build(hand, hand.max_object_radius() + 1e-3)
    # Fits between the splayed fingers, but no actuation closes them around it.
    with pytest.raises(ValueError, match="cages an object of radius 100 mm nowhere"):
        EnergyMapLibrary.build(hand, 0.1, grid_spacing=0.004)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        EnergyMapLibrary.build(hand, 0.018, actuation_values=[0.5, 1.5])
    with pytest.raises(ValueError, match="grid_spacing"):
        workspace_axes(hand, 0.018, grid_spacing=0.0)
    with pytest.raises(ValueError, match="not in the library"):
        lib.map_index([0.15, 0.2])


def test_cache_round_trip_and_key(tmp_path, hand: HandParams):
    kw = {"grid_spacing": 0.004, "cache_dir": tmp_path}
    first, hit1 = EnergyMapLibrary.cached(hand, 0.022, **kw)
    second, hit2 = EnergyMapLibrary.cached(hand, 0.022, **kw)
    assert (hit1, hit2) == (False, True)
    for name in ("energy", "gradient", "caged", "q_left", "actuations", "xs", "ys"):
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name))
    assert second.hand == hand
    # Any parameter change is a different key, hence a different file and a rebuild.
    other = hand.replace(distal_spring=0.5)
    assert cache_key(other, 0.022, 0.004, first.actuation_values) != first.key
    _, hit3 = EnergyMapLibrary.cached(other, 0.022, **kw)
    assert hit3 is False
    assert len(list(tmp_path.glob("maps-*.npz"))) == 2


@pytest.mark.parametrize("damage", ["truncate", "garbage", "tamper"])
def test_corrupt_cache_is_rebuilt(tmp_path, hand: HandParams, damage: str):
    kw = {"grid_spacing": 0.004, "cache_dir": tmp_path}
    good, _ = EnergyMapLibrary.cached(hand, 0.022, **kw)
    (file,) = tmp_path.glob("maps-*.npz")
    raw = file.read_bytes()
    if damage == "truncate":
        file.write_bytes(raw[: len(raw) // 2])
    elif damage == "garbage":
        file.write_bytes(b"not an npz file at all")
    else:  # a valid archive whose arrays do not match its checksum
        tampered = EnergyMapLibrary.load(file)
        tampered.energy[0, 0, 0] = 123.0
        meta_ok = tampered.save(tmp_path / "other.npz")
        data = dict(np.load(meta_ok))
        data["meta"] = np.load(file)["meta"]
        with open(file, "wb") as fh:
            np.savez(fh, **data)
        (tmp_path / "other.npz").unlink()
    with pytest.warns(UserWarning, match="rebuilding energy maps"):
        rebuilt, hit = EnergyMapLibrary.cached(hand, 0.022, **kw)
    assert hit is False
    np.testing.assert_array_equal(rebuilt.energy, good.energy)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, hit_again = EnergyMapLibrary.cached(hand, 0.022, **kw)
    assert hit_again is True


def test_load_missing_file_is_clear(tmp_path):
    with pytest.raises(FileNotFoundError, match="no energy-map library"):
        EnergyMapLibrary.load(tmp_path / "nope.npz")


def test_cache_dir_env_override(monkeypatch, tmp_path):
    monkeypatch.setenv("T42_CACHE_DIR", str(tmp_path / "here"))
    assert default_cache_dir() == tmp_path / "here"


# ---------------------------------------------------------------------------- one input, one result
_ARRAY_NAMES = ("xs", "ys", "actuations", "energy", "gradient", "caged", "q_left", "q_right")


def _assert_same_maps(a: EnergyMapLibrary, b: EnergyMapLibrary) -> None:
    assert a.object_radius == b.object_radius and a.key == b.key
    for name in _ARRAY_NAMES:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_one_radius_is_one_library_whichever_float_spells_it(tmp_path, hand: HandParams):
    """`t42 demo` passes 18 · 1e-3 = 0.018000000000000002, `t42 maps` 0.018: one cache key,
    so they must also be one set of maps, bit for bit, whichever of them built the file."""
    cli_radius = 18 * 1e-3
    assert cli_radius != 0.018
    kw = {"grid_spacing": 4 * 1e-3}
    # Cache A built by the demo's float, cache B by the exact one: the same maps, and the
    # file A holds is the one the exact float loads.
    a, hit_a = EnergyMapLibrary.cached(hand, cli_radius, cache_dir=tmp_path / "A", **kw)
    b, hit_b = EnergyMapLibrary.cached(hand, 0.018, cache_dir=tmp_path / "B", **kw)
    again, hit_again = EnergyMapLibrary.cached(hand, 0.018, cache_dir=tmp_path / "A", **kw)
    assert (hit_a, hit_b, hit_again) == (False, False, True)
    assert a.object_radius == 0.018
    _assert_same_maps(a, b)
    _assert_same_maps(again, b)


def test_non_numbers_are_refused(hand: HandParams):
    with pytest.raises(ValueError, match="object_radius must be a number"):
        EnergyMapLibrary.build(hand, "0.018")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="grid_spacing must be a number"):
        EnergyMapLibrary.cached(hand, 0.018, grid_spacing=True)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- nothing left behind
def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    return int(proc.stdout)


@pytest.mark.subprocess
def test_stale_temporary_files_of_dead_writers_are_swept(tmp_path, hand: HandParams):
    dead = tmp_path / f"maps-0123456789abcdef.npz.tmp{_dead_pid()}"
    live = tmp_path / f"maps-fedcba9876543210.npz.tmp{os.getpid()}"
    other = tmp_path / "notes.txt.tmp1"
    for f in (dead, live, other):
        f.write_bytes(b"half a library")
    EnergyMapLibrary.cached(hand, 0.022, grid_spacing=0.004, cache_dir=tmp_path)
    assert not dead.exists()
    assert live.exists() and other.exists()  # a live writer's file, and not ours


_FAILING_SAVE = """
import resource, signal, sys
from t42_env import EnergyMapLibrary, HandParams
lib = EnergyMapLibrary.build(HandParams.t42(), 0.018, grid_spacing=0.004)
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG instead
resource.setrlimit(resource.RLIMIT_FSIZE, (2**16, 2**16))
try:
    lib.save(sys.argv[1])
except OSError as exc:
    print(exc.errno)
"""


@pytest.mark.subprocess
def test_a_failed_save_leaves_no_temporary_file(tmp_path):
    target = tmp_path / "maps-x.npz"
    proc = subprocess.run([sys.executable, "-c", _FAILING_SAVE, str(target)],
                          capture_output=True, text=True, check=True, timeout=120)
    assert proc.stdout.strip() == str(errno.EFBIG), proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_unwritable_cache_dir_fails_before_building(tmp_path, hand: HandParams, monkeypatch):
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("x")

    def no_build(*args: object, **kwargs: object) -> None:
        raise AssertionError("built although the result could not be cached")

    monkeypatch.setattr(EnergyMapLibrary, "build", no_build)
    with pytest.raises(OSError, match=r"\(cache_dir\) .*not a writable directory.*cache_dir="):
        EnergyMapLibrary.cached(hand, 0.018, grid_spacing=0.004, cache_dir=not_a_dir)
    monkeypatch.setenv("T42_CACHE_DIR", str(not_a_dir))  # named as the user gave it
    with pytest.raises(OSError, match=r"\(T42_CACHE_DIR\) .*set T42_CACHE_DIR"):
        EnergyMapLibrary.cached(hand, 0.018, grid_spacing=0.004)


# ---------------------------------------------------------------------------- concurrent builds
_CACHED = """
import json, sys
from t42_env import EnergyMapLibrary, HandParams
print("started", flush=True)
lib, hit = EnergyMapLibrary.cached(HandParams.t42(), 0.018, grid_spacing=0.004,
                                   cache_dir=sys.argv[1])
print(json.dumps({"hit": hit, "build_seconds": lib.build_seconds}), flush=True)
"""


def _cached_in_subprocess(cache: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", _CACHED, str(cache)], text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _result(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


def _lock_waiters(lock: Path) -> int:
    """Processes blocked on an flock of ``lock`` (Linux: "->" lines of /proc/locks)."""
    inode = os.stat(lock).st_ino
    lines = Path("/proc/locks").read_text().splitlines()
    return sum("->" in ln and ln.split()[-3].endswith(f":{inode}") for ln in lines)


@pytest.mark.subprocess
def test_a_second_builder_waits_for_the_first_and_loads(tmp_path, hand: HandParams):
    """While one process holds the build lock, another asks for the same library: it must
    wait (seen blocked on the lock), then load what the first one saved instead of building."""
    key = cache_key(hand, 0.018, 0.004, DEFAULT_ACTUATION_VALUES)
    file = tmp_path / f"maps-{key[:16]}.npz"
    with exclusive_lock(file.with_suffix(".lock")):
        proc = _cached_in_subprocess(tmp_path)
        deadline = time.monotonic() + 120
        while _lock_waiters(file.with_suffix(".lock")) == 0:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the second process never waited on the lock"
            time.sleep(0.05)
        EnergyMapLibrary.build(hand, 0.018, grid_spacing=0.004).save(file)
    assert _result(proc)["hit"] is True


@pytest.mark.slow
@pytest.mark.subprocess
def test_two_processes_on_one_empty_cache_build_once(tmp_path):
    procs = [_cached_in_subprocess(tmp_path) for _ in range(2)]
    hits = sorted(_result(p)["hit"] for p in procs)
    assert hits == [False, True]
    assert len(list(tmp_path.glob("maps-*.npz"))) == 1
    assert not list(tmp_path.glob("*.tmp*"))
