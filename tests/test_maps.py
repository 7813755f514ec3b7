"""The energy-map library: interpolation, cache, errors."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from t42_env import EnergyMapLibrary, HandParams, actuation_pairs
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
