"""The (node, servo pair) MDP and its policy (agents/servo_mdp.py): value iteration against
brute force, the rows against the env's own ramping flow, the pair staying on the grid, and
closed-loop success on a world with known answers."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from env_fixtures import bowl_centres, bowl_library, lattice_tasks, real_library

import agents.servo_mdp as servo_mdp_module
from agents.evaluation import evaluate, make_task_set
from agents.mdp import WorldGoalSampler
from agents.servo_mdp import (
    CHUNK,
    DEFAULT_SERVO_NODE_STEP,
    DEFAULT_SERVO_SAMPLES,
    ServoMDP,
    ServoMDPPolicy,
    _evaluate_policy,
    _servo_policy_iteration,
    reach_mask,
    servo_node_step,
)
from t42_env.actions import mirror_action
from t42_env.dynamics import FlowParams, FlowPlan, flow_step, ramp_actuations

SEED = 5


@pytest.fixture(scope="module")
def bowl():
    return bowl_library()


@pytest.fixture(scope="module")
def servo_mdp(bowl):
    return ServoMDP.build(bowl, node_step=0.002, samples=3, seed=SEED)


COARSE = 0.004
"""Node step (m) of the builds whose tests are about the MDP's bookkeeping, not its fidelity:
a quarter of the 2 mm states."""


@pytest.fixture(scope="module")
def coarse_mdps(bowl):
    """Two builds of the same rows with independent noise draws (seeds SEED and SEED + 1)."""
    return tuple(ServoMDP.build(bowl, node_step=COARSE, samples=3, seed=SEED + k)
                 for k in (0, 1))


def _predecessors(row_start, nxt):
    """CSR t → s where a sample of a row of state s lands in t (built independently of
    ServoMDP._backward)."""
    from scipy import sparse

    n = row_start.size - 1
    src = np.repeat(np.repeat(np.arange(n), np.diff(row_start)), nxt.shape[1])
    dst = nxt.ravel()
    ok = dst >= 0
    return sparse.csr_matrix((np.ones(int(ok.sum())), (dst[ok], src[ok])), shape=(n, n))


def _hit_table(row_start, hit):
    """(hit_start, hit_row, hit_mask) of a (P, K) hit array, as ServoMDP.solve encodes it."""
    rows = np.flatnonzero(hit.any(axis=1))
    state = np.searchsorted(row_start, rows, side="right") - 1
    hit_start = np.searchsorted(state, np.arange(row_start.size)).astype(np.int64)
    return hit_start, rows.astype(np.int64), hit[rows]


def _solve(row_start, nxt, hit, gamma, tolerance, max_iterations, value, order):
    """_servo_policy_iteration on a (P, K) hit array, its predecessor graph built here."""
    back = _predecessors(row_start, nxt)
    return _servo_policy_iteration(row_start, nxt, *_hit_table(row_start, hit), gamma,
                                   tolerance, max_iterations, value, order, back.indptr,
                                   back.indices)


def _policy_value(row_start, nxt, hit, rows, gamma):
    """(I − γP_π)⁻¹ r_π of the policy playing ``rows`` (one per state), dense."""
    n, k = rows.size, nxt.shape[1]
    p = np.zeros((n, n))
    for s, r in enumerate(rows):
        for j, t in enumerate(nxt[r]):
            if t >= 0 and not hit[r, j]:
                p[s, t] += 1.0 / k
    return np.linalg.solve(np.eye(n) - gamma * p, hit[rows].mean(axis=1))


def test_policy_iteration_equals_the_best_of_all_policies():
    """The solve on the hit-table encoding = max over every deterministic policy π of
    (I − γP_π)⁻¹ r_π, enumerated exhaustively on small random MDPs (any sweep order)."""
    rng = np.random.default_rng(0)
    n, actions, k = 4, 3, 3
    for trial in range(20):
        row_start = np.arange(n + 1, dtype=np.int64) * actions
        nxt = rng.integers(-1, n, size=(n * actions, k)).astype(np.int32)
        hit = (rng.random(n * actions) < 0.3)[:, None] & (rng.random((n * actions, k)) < 0.5)
        gamma = 0.9 if trial % 2 else 1.0 - 1e-9
        value = np.zeros(n)
        _solve(row_start, nxt, hit, gamma, 1e-13, 100_000, value,
               rng.permutation(n).astype(np.int64))
        best = np.zeros(n)
        for pi in itertools.product(range(actions), repeat=n):
            rows = row_start[:-1] + np.array(pi)
            best = np.maximum(best, _policy_value(row_start, nxt, hit, rows, gamma))
        np.testing.assert_allclose(value, best, atol=1e-7)


def test_policy_evaluation_is_exact_on_graphs_with_cycles():
    """_evaluate_policy (Tarjan's components, sinks first) gives (I − γP_π)⁻¹ r_π of a fixed
    policy on random graphs with self-loops, cycles, drops, hits and states with no row,
    from V = 0; a state with no row keeps V = 0."""
    rng = np.random.default_rng(1)
    n, k = 60, 4
    for trial in range(10):
        row_start = np.arange(n + 1, dtype=np.int64)  # one row per state: the policy's
        # Mostly near neighbours (long cycles and self-loops), some drops.
        nxt = (np.arange(n)[:, None] + rng.integers(-2, 3, size=(n, k))) % n
        nxt = np.where(rng.random((n, k)) < 0.05, -1, nxt).astype(np.int32)
        hit = (rng.random(n) < 0.2)[:, None] & (rng.random((n, k)) < 0.5)
        choice = np.where(rng.random(n) < 0.1, -1, np.arange(n)).astype(np.int64)
        _, hit_row, hit_mask = _hit_table(row_start, hit)
        choice_hit = np.full(n, -1, dtype=np.int64)
        for j, r in enumerate(hit_row):
            choice_hit[r] = j
        gamma = 0.97 if trial % 2 else 0.999
        value = np.zeros(n)
        _evaluate_policy(nxt, hit_mask, gamma, 1e-14, 1_000_000, value,
                         rng.permutation(n).astype(np.int64), choice, choice_hit)
        # The reference: states without a row are absorbing with V = 0.
        go = np.where(choice[:, None] >= 0, nxt, -1)
        expected = _policy_value(row_start, go, hit & (choice[:, None] >= 0), np.arange(n),
                                 gamma)
        np.testing.assert_allclose(value, expected, atol=1e-10)
        assert np.all(value[choice < 0] == 0.0)


def test_a_near_closed_cycle_is_solved_in_two_sweeps():
    """Where the object circles between two states and rarely escapes to the goal — value
    iteration's slow case (≈ 0.7 per sweep here, 40 sweeps to 10⁻⁵) — the policy's exact
    evaluation finds the closed form after the first sweep and the second confirms it."""
    row_start = np.array([0, 1, 2], dtype=np.int64)
    nxt = np.array([[1, 1, 1, 0], [0, 0, 0, 0]], dtype=np.int32)  # A: 1 hit, 3 → B; B → A
    hit = np.array([[False, False, False, True], [False] * 4])
    gamma = 0.97
    value = np.zeros(2)
    sweeps = _solve(row_start, nxt, hit, gamma, 1e-12, 1000, value,
                    np.array([0, 1], dtype=np.int64))
    v_a = 0.25 / (1.0 - gamma**2 * 0.75)
    np.testing.assert_allclose(value, [v_a, gamma * v_a], rtol=1e-12)
    assert sweeps == 2


def test_rows_are_the_ramping_flow_within_one_period(bowl, servo_mdp):
    """Every row's command cages at its node and lies within one period's reach of its state's
    pair, so the servos end exactly at the command; its samples are flow_step from the node
    with the servos ramping from the state's pair under the build's noise; the next state is
    (landing's node, command)."""
    mdp = servo_mdp
    k = mdp.samples
    pairs = bowl.actuations
    near = reach_mask(pairs, mdp.reach)
    state = mdp.row_state.astype(np.int64)
    assert np.all(np.diff(state) >= 0)
    assert near[mdp.state_pair[state], mdp.row_action].all()
    node_xy = mdp.grid.positions[mdp.state_node[state]]
    assert bowl.is_caged(mdp.row_action, node_xy).all()
    assert bowl.is_caged(mdp.state_pair, mdp.grid.positions[mdp.state_node]).all()
    end = ramp_actuations(bowl, pairs[mdp.state_pair[state]], mdp.row_action)
    np.testing.assert_array_equal(end, pairs[mdp.row_action])
    # Replay the build's draws: one generator, one block of noise per chunk of rows.
    rng = np.random.default_rng(SEED)
    step = CHUNK // k
    noise = np.concatenate([rng.standard_normal((min(step, mdp.n_rows - lo), k, 2))
                            for lo in range(0, mdp.n_rows, step)])
    for r in (0, 11, mdp.n_rows // 3, mdp.n_rows - 1):
        out, held = flow_step(bowl, np.repeat(node_xy[r][None], k, 0),
                              np.full(k, mdp.row_action[r]), FlowParams(), rng=noise[r],
                              actuations=np.repeat(pairs[mdp.state_pair[state[r]]][None], k, 0))
        np.testing.assert_array_equal(mdp.landing[r], out.astype(np.float32))
        node, _ = mdp.grid.nearest(out)
        expect = np.where(held & (node >= 0),
                          mdp.state_index[np.maximum(node, 0), mdp.row_action[r]], -1)
        np.testing.assert_array_equal(mdp.landing_state[r], expect)


def test_solve_sweeps_only_what_can_reach_the_goal(servo_mdp):
    """The backward-breadth-first sweep gives the same values as sweeping every state (states
    it never visits cannot reach the goal and stay 0); near the goal V exceeds V far away."""
    mdp = servo_mdp
    c = bowl_centres()
    goal = c[56]
    sol = mdp.solve(goal, tolerance=1e-12)
    full = np.zeros(mdp.n_states)
    pos = mdp.landing.astype(np.float64) - goal
    hit = (np.hypot(pos[..., 0], pos[..., 1]) <= 0.003) & (mdp.landing_state >= 0)
    _solve(mdp.row_start, mdp.landing_state, hit, 0.97, 1e-12, 10_000, full,
           np.arange(mdp.n_states, dtype=np.int64))
    np.testing.assert_allclose(sol.value, full, atol=1e-9)
    # And plain value iteration, vectorised (Jacobi), run to its fixed point.
    nxt = mdp.landing_state
    state = np.repeat(np.arange(mdp.n_states), np.diff(mdp.row_start))
    reference = np.zeros(mdp.n_states)
    for _ in range(20_000):
        later = np.where(nxt >= 0, 0.97 * reference[np.maximum(nxt, 0)], 0.0)
        q = np.where(hit, 1.0, later).mean(axis=1)
        new = np.zeros(mdp.n_states)
        np.maximum.at(new, state, q)
        done = np.abs(new - reference).max() < 1e-14
        reference = new
        if done:
            break
    np.testing.assert_allclose(sol.value, reference, atol=1e-9)
    near = mdp.state_index[mdp.node_of(c[55])]
    far = mdp.state_index[mdp.node_of(c[0])]
    assert sol.value[near[near >= 0]].max() > sol.value[far[far >= 0]].max() > 0


def test_q_values_are_the_backup_of_the_solved_values(servo_mdp):
    """q_values gives each row's one-step backup of V (1 for a sample landing within η of the
    goal and held, γ·V of its next state otherwise, 0 dropped), and V is the best of them:
    V(s) = max(0, max_l Q(s, l)) at the fixed point."""
    mdp = servo_mdp
    goal = bowl_centres()[56]
    sol = mdp.solve(goal, tolerance=1e-12, discount=0.9, goal_tolerance=0.004)
    best = np.empty(mdp.n_states)
    for s in range(mdp.n_states):
        q = mdp.q_values(sol, mdp.rows(s))
        best[s] = max(0.0, q.max(initial=0.0))
        if s % 97 == 0:  # spelled out for a sample of states
            for r, qr in zip(range(mdp.rows(s).start, mdp.rows(s).stop), q, strict=True):
                terms = []
                for xy, t in zip(mdp.landing[r].astype(float), mdp.landing_state[r],
                                 strict=True):
                    near = np.hypot(*(xy - goal)) <= 0.004
                    terms.append(0.0 if t < 0 else 1.0 if near else 0.9 * sol.value[t])
                assert qr == pytest.approx(np.mean(terms), abs=1e-12)
    np.testing.assert_allclose(sol.value, best, atol=1e-10)
    assert sol.value.max() > 0.5


def test_a_policy_is_scored_on_any_build_of_the_same_rows(coarse_mdps):
    """greedy_rows + policy_values on the build a solution came from give back its V (the
    solve's V is its greedy policy's value); on an independent build of the same rows (other
    noise draws) the same policy is worth no more than that build's own optimum and differs
    from its own-sample value; rows that are not their states' are refused."""
    servo_mdp, other = coarse_mdps
    goal = bowl_centres()[56]
    sol = servo_mdp.solve(goal, tolerance=1e-12)
    rows = servo_mdp.greedy_rows(sol)
    np.testing.assert_array_equal(rows >= 0, sol.value > 0)
    assert np.all(servo_mdp.row_state[rows[rows >= 0]] == np.flatnonzero(rows >= 0))
    np.testing.assert_allclose(servo_mdp.policy_values(goal, rows), sol.value, atol=1e-9)
    np.testing.assert_array_equal(other.row_action, servo_mdp.row_action)
    fresh = other.policy_values(goal, rows)
    best = other.solve(goal, tolerance=1e-12).value
    assert np.all(fresh <= best + 1e-9)
    assert np.abs(fresh - sol.value).max() > 1e-3
    with pytest.raises(ValueError, match="one row per state"):
        other.policy_values(goal, rows[:-1])
    shifted = rows.copy()
    s = int(np.flatnonzero(rows >= 0)[0])
    shifted[s] = servo_mdp.row_start[s + 1]  # the next state's first row
    with pytest.raises(ValueError, match="not rows of their own states"):
        other.policy_values(goal, shifted)


def test_sample_optimism_refuses_a_bad_task_count():
    from experiments.sample_optimism import run

    for bad in (0, 101, 2.5):
        with pytest.raises(ValueError, match="tasks"):
            run(tasks=bad)


def test_row_travel_is_each_rows_farthest_landing(servo_mdp):
    """``row_travel`` bounds the hit check (rows whose node lies farther than it + η from the
    goal are not looked at; the solve above agrees with one that checks every row): it must
    be each row's farthest landing from its node."""
    mdp = servo_mdp
    node = mdp.grid.positions[mdp.state_node[mdp.row_state]]
    d = mdp.landing.astype(np.float64) - node[:, None, :]
    np.testing.assert_allclose(mdp.row_travel, np.hypot(d[..., 0], d[..., 1]).max(axis=1),
                               atol=1e-6)
    assert mdp.max_travel == pytest.approx(float(mdp.row_travel.max()))


def test_transition_graphs_list_every_held_landing_once(servo_mdp):
    """The forward CSR (s → each state its rows' samples land in, once, ascending) and the
    backward one (its transpose) equal scipy's from the raw samples, duplicates merged."""
    mdp = servo_mdp
    ref_back = _predecessors(mdp.row_start, mdp.landing_state)  # COO → CSR merges duplicates
    ref_back.sort_indices()
    ref_fwd = ref_back.T.tocsr()
    ref_fwd.sort_indices()
    for ours, ref in ((mdp._transitions, ref_fwd), (mdp._backward, ref_back)):
        np.testing.assert_array_equal(ours.indptr, ref.indptr)
        np.testing.assert_array_equal(ours.indices, ref.indices)
    assert ref_fwd.nnz < (mdp.landing_state >= 0).sum()  # there were duplicates to merge


def test_default_node_step_is_finer_than_the_graphs_but_not_the_maps(bowl, monkeypatch):
    """2 mm nodes on a map grid that is finer; on a coarser grid, the grid's spacing (nodes
    finer than the maps add nothing); the registry's mdp-servo agent asks for its MDP on that
    default and the default samples, not on the graph's node spacing."""
    from agents.policies import GraphPlannerPolicy
    from agents.registry import make_agent
    from t42_env import testing

    def grid_of(spacing_mm: float) -> object:
        k = np.arange(-round(30 / spacing_mm), round(30 / spacing_mm) + 1)
        return testing.bowl_library(bowl_centres(), xs=np.round(k * spacing_mm * 1e-3, 12),
                                    ys=np.round(0.018 + np.arange(k.size) * spacing_mm * 1e-3,
                                                12), actuations=bowl.actuations)

    assert bowl.grid_spacing == pytest.approx(0.001)
    assert servo_node_step(bowl) == DEFAULT_SERVO_NODE_STEP == 0.002
    assert servo_node_step(grid_of(2.5)) == pytest.approx(0.0025)
    asked = {}

    class Built(Exception):
        pass

    def record(cls, library, **kwargs):  # what the registry asks for; nothing is built
        asked.update(kwargs)
        raise Built

    monkeypatch.setattr(ServoMDP, "build", classmethod(record))
    monkeypatch.setattr(servo_mdp_module, "_LAST_BUILT", [])
    graph_policy = GraphPlannerPolicy.from_library(bowl, node_step=0.004)
    with pytest.raises(Built):
        make_agent("mdp-servo", graph_policy, seed=SEED)
    assert asked["node_step"] == DEFAULT_SERVO_NODE_STEP  # its own, not the graph's
    assert asked["samples"] == DEFAULT_SERVO_SAMPLES


@pytest.mark.slow
def test_mirror_symmetric_world_simulates_half_the_rows_and_mirrors_the_rest():
    """On the (mirror-symmetric) T42 maps each row is the exact mirror image of the row of the
    mirrored node, pairs and command (landings' x negated, landing states mirrored); and without
    noise every row agrees with the env's own flow of that row simulated directly (the world
    is symmetric up to rounding: ≤ 10⁻⁴ of the rows may differ, where a flow along the palm
    stops on a map cell's edge)."""
    lib = real_library()
    quiet = FlowParams(process_noise=0.0)
    for params in (FlowParams(), quiet):
        mdp = ServoMDP.build(lib, node_step=0.005, samples=2, params=params, seed=SEED)
        state = mdp.row_state.astype(np.int64)
        node_xy = mdp.grid.positions[mdp.state_node[state]]
        mirror_state = _mirror_states(mdp)
        key = state * lib.n_maps + mdp.row_action
        mirror_key = mirror_state[state] * lib.n_maps + mirror_action(mdp.row_action)
        mirror_row = np.searchsorted(key, mirror_key)
        np.testing.assert_array_equal(key[mirror_row], mirror_key)  # every mirror is a row
        assert np.all(mirror_row[mirror_row] == np.arange(mdp.n_rows))
        pair = mirror_row != np.arange(mdp.n_rows)  # not the centre line's own mirrors
        assert 0.9 < pair.mean() < 1.0
        np.testing.assert_array_equal(mdp.landing[mirror_row][pair], mdp.landing[pair] * [-1, 1])
        nxt = mdp.landing_state[pair]
        mirrored_nxt = np.where(nxt >= 0, mirror_state[np.maximum(nxt, 0)], -1)
        np.testing.assert_array_equal(mdp.landing_state[mirror_row][pair], mirrored_nxt)
    # ``mdp`` is the noise-free one: against every row flowed directly.
    plan = FlowPlan.build(lib, quiet, 0.0)
    out, held = plan.samples(np.ascontiguousarray(node_xy), mdp.row_action,
                             np.zeros((mdp.n_rows, 1, 2)),
                             np.ascontiguousarray(lib.actuations[mdp.state_pair[state]]))
    node, _ = mdp.grid.nearest(out[:, 0])
    expect = np.where(held[:, 0] & (node >= 0),
                      mdp.state_index[np.maximum(node, 0), mdp.row_action], -1)
    same = (expect == mdp.landing_state[:, 0]) & np.all(
        np.abs(out[:, 0] - mdp.landing[:, 0]) <= 1e-6, axis=1)
    assert 0 < (expect < 0).sum() < mdp.n_rows  # drops and holds: both branches checked
    assert same.mean() >= 1 - 1e-4


def _mirror_states(mdp: ServoMDP) -> np.ndarray:
    """Each state's mirror image (node at −x by the grid's own snap, pair swapped)."""
    node, _ = mdp.grid.nearest(mdp.grid.positions[mdp.state_node] * [-1.0, 1.0])
    return mdp.state_index[node, mirror_action(mdp.state_pair)]


def test_build_checks_and_determinism(bowl, coarse_mdps):
    """Same seed, same MDP; the instant-switch world is refused (the node MDP is exact there);
    bad sample counts are refused."""
    again = ServoMDP.build(bowl, node_step=COARSE, samples=3, seed=SEED)
    np.testing.assert_array_equal(again.landing, coarse_mdps[0].landing)
    np.testing.assert_array_equal(again.landing_state, coarse_mdps[0].landing_state)
    with pytest.raises(ValueError, match="actuation_ramp"):
        ServoMDP.build(bowl, node_step=COARSE, params=FlowParams(actuation_ramp=False))
    with pytest.raises(ValueError, match="samples"):
        ServoMDP.build(bowl, node_step=COARSE, samples=0)


def test_policy_reaches_lattice_goals_in_closed_loop(bowl, servo_mdp):
    """On goals at bowl minima the closed-loop policy succeeds on every task of a seeded set,
    following the servos itself from the env's reset rule — and with the actuation observed."""
    tasks = lattice_tasks(bowl)
    for kwargs in ({}, {"observe_actuation": True}):
        metrics, episodes = evaluate(ServoMDPPolicy(servo_mdp), tasks, bowl, env_kwargs=kwargs)
        assert metrics.success_rate == 1.0, (kwargs, [e.status for e in episodes])
        # Every command is within one period's reach of the previous one.
        near = reach_mask(bowl.actuations, servo_mdp.reach)
        for e in episodes:
            assert near[e.actions[:-1], e.actions[1:]].all()


def test_world_goal_sampler_on_servo_states(bowl, servo_mdp):
    """WorldGoalSampler on the servo MDP draws goals reachable from the state the env resets
    to (V > 0 there with γ = 1); the rim, where no bowl rests the object, is unreachable."""
    tasks = make_task_set(bowl, 5, seed=2, goal_sampler=WorldGoalSampler(servo_mdp))
    for s, g in zip(tasks.starts, tasks.goals, strict=True):
        sol = servo_mdp.solve(g, discount=1.0, max_iterations=servo_mdp.n_states)
        assert sol.value[servo_mdp.start_state(s)] > 0
    c = bowl_centres()
    reach = servo_mdp.reachable_nodes(c[0])
    assert reach[servo_mdp.node_of(c[55])]
    assert not reach[servo_mdp.node_of(c[99] + [0.008, 0.008])]


def test_cached_reuses_the_last_build_only_for_the_same_inputs(bowl):
    """ServoMDP.cached returns the same object for the same maps and arguments, and a new
    build (with the asked-for seed) for any other."""
    a = ServoMDP.cached(bowl, node_step=2 * COARSE, samples=2, seed=7)
    assert ServoMDP.cached(bowl, node_step=2 * COARSE, samples=2, seed=7) is a
    b = ServoMDP.cached(bowl, node_step=2 * COARSE, samples=2, seed=8)
    assert b is not a and b.seed == 8
    assert not np.array_equal(a.landing, b.landing)


def test_noise_margin_scales_the_planners_noise_only(bowl):
    """from_library plans for noise_margin × the env's process and observation noise; the
    rest of the dynamics stays the env's; a margin below 1 is refused."""
    from agents.servo_mdp import planning_params

    base = FlowParams()
    policy = ServoMDPPolicy.from_library(bowl, node_step=COARSE, samples=1, noise_margin=2.5)
    p = policy.mdp.params
    assert p.process_noise == pytest.approx(2.5 * base.process_noise)
    assert p.observation_noise == pytest.approx(2.5 * base.observation_noise)
    assert p.control_period == base.control_period and p.mobility == base.mobility
    with pytest.raises(ValueError, match="noise_margin"):
        planning_params(base, 0.5)


def test_components_are_the_state_graphs_sccs(servo_mdp):
    """ServoMDP.components summarises the strongly connected components of the state graph
    (s → t when a sample lands held in t): the same as networkx finds on the same edges, and
    the band's share counts the nodes of the largest one."""
    import networkx as nx

    mdp = servo_mdp
    summary = mdp.components(band=(0.03, 0.05))
    g = nx.DiGraph()
    g.add_nodes_from(range(mdp.n_states))
    for r in range(mdp.n_rows):
        s = int(mdp.row_state[r])
        g.add_edges_from((s, int(t)) for t in mdp.landing_state[r] if t >= 0)
    comps = sorted(nx.strongly_connected_components(g), key=len, reverse=True)
    assert summary["states"] == mdp.n_states
    assert summary["components"] == len(comps)
    assert summary["top_sccs_states"] == [len(c) for c in comps[:5]]
    big_nodes = set(mdp.state_node[sorted(comps[0])].tolist())
    assert summary["largest_scc_nodes"] == len(big_nodes)
    nodes = np.unique(mdp.state_node)
    y = mdp.grid.positions[nodes, 1]
    band = nodes[(y >= 0.03) & (y <= 0.05)]
    assert summary["band_nodes"] == band.size > 0
    assert summary["band_node_share_in_largest_scc"] == pytest.approx(
        np.isin(band, list(big_nodes)).mean())
