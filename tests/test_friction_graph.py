"""experiments.friction_graph: the same (node, action) pairs in every world, a resumable cache."""

from __future__ import annotations

import numpy as np
import pytest

from experiments import friction_graph as fg

pytestmark = pytest.mark.twin


def test_sampled_pairs_are_per_node_seeded_and_world_independent(rng):
    xy = np.repeat(rng.uniform(0.0, 0.1, (6, 2)), [1, 3, 5, 2, 7, 4], axis=0)
    maps = np.arange(xy.shape[0])
    keep = fg.sampled_pairs(maps, xy, 3, seed=5)
    _, node = np.unique(xy, axis=0, return_inverse=True)
    counts = np.bincount(node.ravel()[keep], minlength=6)
    available = np.bincount(node.ravel(), minlength=6)
    np.testing.assert_array_equal(counts, np.minimum(available, 3))
    np.testing.assert_array_equal(keep, fg.sampled_pairs(maps, xy, 3, seed=5))
    assert not np.array_equal(keep, fg.sampled_pairs(maps, xy, 3, seed=6))


def test_twin_transitions_resume_from_their_cache(lib18_coarse, monkeypatch, tmp_path):
    """The twin's transitions are saved chunk by chunk; a second run loads them (the same
    landings), and a torn chunk is run again rather than trusted or fatal."""
    monkeypatch.setenv("T42_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(fg, "CHUNK", 2)
    lib = lib18_coarse
    i, j = np.nonzero(lib.caged[55])
    xy = np.stack([lib.xs[i[:5]], lib.ys[j[:5]]], axis=-1)
    maps = np.full(5, 55)
    flow, record = fg.world_flow(lib, "mujoco-frictionless", per_node=1, seed=0, progress=False)
    first, held = flow(maps, xy)
    chunks = sorted(tmp_path.glob("friction_graph_*/*.npz"))
    assert [c.name for c in chunks] == ["0.npz", "2.npz", "4.npz"]
    assert held.any() and np.all(np.isfinite(first))
    chunks[1].write_bytes(b"not a chunk")
    saved = dict(np.load(chunks[2]))
    saved["landing"] = saved["landing"] + 0.001  # edited: the checksum no longer matches
    with open(chunks[2], "wb") as f:
        np.savez(f, **saved)
    with pytest.warns(UserWarning, match="rerunning twin transitions") as caught:
        again, held2 = fg.world_flow(lib, "mujoco-frictionless", per_node=1, seed=0,
                                     progress=False)[0](maps, xy)
    reasons = {str(w.message).split(" unusable ")[0][-5:]: str(w.message) for w in caught}
    assert sorted(reasons) == ["2.npz", "4.npz"] and "fails its checksum" in reasons["4.npz"]
    np.testing.assert_array_equal(again, first)
    np.testing.assert_array_equal(held2, held)
    assert np.load(chunks[1])["landing"].shape == (2, 2)  # rewritten
    np.testing.assert_array_equal(record["landing"], first)


def test_bad_worlds_and_counts_are_refused(lib18_coarse):
    with pytest.raises(ValueError, match="unknown world 'moon'"):
        fg.friction_graphs(lib18_coarse, ["moon"])
    with pytest.raises(ValueError, match="actions per node must be ≥ 1"):
        fg.friction_graphs(lib18_coarse, ["sim"], per_node=0)


def test_the_sim_graph_is_the_env_flow_graph_on_the_sampled_pairs(lib18_coarse):
    """With every action per node, the sim world's graph is the flow graph the planner uses
    with the env's reset rule (``held_actuation="loosest"``): the same edges."""
    from agents.graph import EnergyGradientGraph

    report = fg.friction_graphs(lib18_coarse, ["sim"], per_node=100, progress=False)
    reference = EnergyGradientGraph.from_flow(lib18_coarse, held_actuation="loosest")
    sim = report["worlds"]["sim"]
    assert sim["nodes"] == reference.n_nodes and sim["edges"] == reference.n_edges
    sizes = sorted((len(c) for c in reference.strongly_connected_components()), reverse=True)
    assert sim["largest_scc"] == sizes[0]
