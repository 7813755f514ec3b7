"""The noise-free flow search (agents/flow_search.py): its plans are what the env does, it
agrees with brute-force enumeration, says "unreachable" only where nothing reaches, and the
world-reachable sampler keeps only goals it confirms."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from env_fixtures import bowl_centres, bowl_library

from agents.evaluation import make_eval_env, make_task_set
from agents.flow_search import FlowSearch
from agents.mdp import SampledMDP, WorldGoalSampler
from agents.servo_mdp import reach_mask
from t42_env.dynamics import FlowParams, FlowPlan, start_actions


@pytest.fixture(scope="module")
def bowl():
    return bowl_library()


def _replay(library, start, goal, actions):
    """The env (noise off) from ``start`` under ``actions``: the infos of every step."""
    env = make_eval_env(library, process_noise=0.0, observation_noise=0.0)
    env.reset(seed=0, options={"start": start, "goal": goal})
    infos = []
    for a in actions:
        _, _, terminated, truncated, info = env.step(int(a))
        infos.append(info)
        if terminated or truncated:
            break
    env.close()
    return infos


def test_a_found_plan_reaches_the_goal_in_the_env_at_its_last_step(bowl):
    """Replayed through ``gym.make`` with the noise off, the plan ends the episode in success
    at exactly its last command (its earlier landings were kept states, none within η)."""
    c = bowl_centres()
    search = FlowSearch(bowl)
    for start, goal in ((c[0], c[99]), (c[12] + 0.0007, c[57] - 0.0004), (c[90], c[9])):
        result = search.search(start, goal)
        assert result.reached and result.depth == len(result.actions) >= 2
        infos = _replay(bowl, start, goal, result.actions)
        assert len(infos) == result.depth
        assert infos[-1]["is_success"] and not any(i["is_success"] for i in infos[:-1])


def _brute_force_reaches(library, start, goal, depth, tol):
    """Every sequence of ≤ ``depth`` commands within one period's reach, noise off."""
    params = FlowParams(process_noise=0.0, observation_noise=0.0)
    plan = FlowPlan.build(library, params, 0.0)
    near = reach_mask(library.actuations, library.hand.actuation_rate * params.control_period)
    states = [(np.asarray(start, float), int(start_actions(library, np.reshape(start, (1, 2)))[0]))]
    for _ in range(depth):
        nxt = []
        for p, pair in states:
            acts = np.flatnonzero(near[pair]).astype(np.int64)
            out, held = plan.samples(np.repeat(p[None], acts.size, axis=0), acts,
                                     np.zeros((acts.size, 1, 2)),
                                     np.repeat(library.actuations[pair][None], acts.size, axis=0))
            for q, h, a in zip(out[:, 0], held[:, 0], acts, strict=True):
                if h and np.hypot(*(q - goal)) <= tol:
                    return True
                if h:
                    nxt.append((q, int(a)))
        states = nxt
    return False


def test_it_agrees_with_brute_force_enumeration_of_short_command_sequences(bowl):
    """With a cell so small that only identical landings merge, a depth-2 search reaches a
    goal exactly when some sequence of ≤ 2 commands does (enumerated one by one)."""
    rng = np.random.default_rng(4)
    c = bowl_centres()
    search = FlowSearch(bowl, cell=1e-7, max_depth=2)
    answers = []
    for _ in range(8):
        start = c[rng.integers(100)] + rng.uniform(-0.002, 0.002, 2)
        goal = start + rng.uniform(-0.012, 0.012, 2)
        expect = _brute_force_reaches(bowl, start, goal, 2, search.goal_tolerance)
        assert search.search(start, goal).reached == expect
        answers.append(expect)
    assert any(answers) and not all(answers)  # both answers were exercised


def test_a_goal_nothing_reaches_is_exhausted_not_found(bowl):
    """The bowls never carry the object past their lattice: a goal at the cage's rim is
    unreachable, and the search says so after running out of new states (not of budget)."""
    c = bowl_centres()
    result = FlowSearch(bowl).search(c[0], c[99] + [0.008, 0.008])
    assert not result.reached and result.exhausted and result.actions == ()
    assert result.states > 100  # it covered the reachable lattice first
    capped = FlowSearch(bowl, max_depth=1).search(c[0], c[99])
    assert not capped.reached and not capped.exhausted


def test_bad_arguments_are_refused(bowl):
    with pytest.raises(ValueError, match="cell"):
        FlowSearch(bowl, cell=0.0)
    with pytest.raises(ValueError, match="max_depth"):
        FlowSearch(bowl, max_depth=0)
    with pytest.raises(ValueError, match="goal_tolerance"):
        FlowSearch(bowl, goal_tolerance=-1.0)


def test_the_world_sampler_keeps_only_goals_the_search_confirms(bowl):
    """With a search, every drawn goal is reached by the noise-free world; a search that can
    reach nothing (one period, goals ≥ 2 mm beyond any one-period landing) makes the sampler
    give up on the start after ``max_tries`` candidates, each counted as rejected."""
    mdp = SampledMDP.build(bowl, node_step=0.002, samples=2, seed=1)
    search = FlowSearch(bowl)
    tasks = make_task_set(bowl, 5, seed=3, goal_sampler=WorldGoalSampler(mdp, search=search))
    for s, g in zip(tasks.starts, tasks.goals, strict=True):
        assert search.reaches(s, g)
    never = WorldGoalSampler(mdp, search=FlowSearch(bowl, max_depth=1, goal_tolerance=1e-9),
                             max_tries=3)
    assert never(np.random.default_rng(0), bowl_centres()[0]) is None
    assert never.rejected == 3
    for bad in (0, 1.5):
        with pytest.raises(ValueError, match="max_tries"):
            WorldGoalSampler(mdp, max_tries=bad)


def test_cell_merges_bound_the_search_but_keep_its_answers(bowl):
    """Coarser cells keep fewer states; the bowls' reachable goals stay reachable."""
    c = bowl_centres()
    pairs = list(itertools.islice(zip(c[::7], c[::-11], strict=False), 4))
    fine, coarse = FlowSearch(bowl, cell=1e-3), FlowSearch(bowl, cell=3e-3)
    for s, g in pairs:
        a, b = fine.search(s, g), coarse.search(s, g)
        assert a.reached and b.reached
    far = c[99] + [0.008, 0.008]
    assert fine.search(c[0], far).states > coarse.search(c[0], far).states
