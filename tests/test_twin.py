"""The MuJoCo twin (t42_env.twin) against the energy model it must agree with where both apply.

The cross-checks (issue 12, item 4) run the twin without finger–finger contact where they
compare with the energy model's separable maps, which have none (the twin's fingers do meet:
measured in ``docs/design/twin.md``, not hidden here).
"""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from t42_env import HandParams, actuation_pairs
from t42_env.dynamics import BACKENDS, Dynamics, FlowParams, make_dynamics, start_action
from t42_env.energy import finger_equilibrium, hand_force
from t42_env.hand import LEFT
from t42_env.twin.backend import MujocoDynamics, TwinHand
from t42_env.twin.checks import (
    FAR_AWAY,
    close_from_open,
    finger_overlap,
    force_check,
    sample_caged,
)
from t42_env.twin.model import TwinParams, tendon_offset, twin_mjcf

pytestmark = pytest.mark.twin

RADIUS = 0.018
"""m: the paper's smallest object."""
NO_FINGER_CONTACT = TwinParams(finger_contacts=False)
"""The twin as the energy model sees the hand: fingers that do not collide with each other."""


# ---------------------------------------------------------------------------- the model
def test_model_is_built_from_hand_params(hand: HandParams) -> None:
    """Tendon length, servo force and joint spring torques of the compiled model are the energy
    model's θ(q), dU/dΔθ and −∂E_spring/∂q at random states (the MJCF and HandParams are one
    source of truth)."""
    twin = TwinHand(hand, RADIUS, NO_FINGER_CONTACT)
    m, d = twin.model, twin.data
    rng = np.random.default_rng(5)
    act = hand.actuator
    for _ in range(20):
        q = np.column_stack([rng.uniform(hand.proximal_min_angle, hand.proximal_max_angle, 2),
                             rng.uniform(hand.distal_min_angle, hand.distal_max_angle, 2)])
        a = rng.uniform(0, 1, 2)
        twin.set_state(q[0], q[1], a, FAR_AWAY)
        theta = hand.tendon_angle(q[:, 0], q[:, 1])
        np.testing.assert_allclose(d.ten_length - tendon_offset(hand), theta, atol=1e-12)
        backdrive = hand.actuator_angle(a) - theta
        h = 1e-7
        torque = (act.energy(backdrive + h) - act.energy(backdrive - h)) / (2 * h)
        np.testing.assert_allclose(d.actuator_force, torque, atol=1e-5)
        for k, (q1, q2) in enumerate(q):
            dof = twin._finger_v[2 * k: 2 * k + 2]
            grad = np.array([
                (hand.spring_energy(q1 + h, q2) - hand.spring_energy(q1 - h, q2)) / (2 * h),
                (hand.spring_energy(q1, q2 + h) - hand.spring_energy(q1, q2 - h)) / (2 * h)])
            np.testing.assert_allclose(d.qfrc_spring[dof], -grad, atol=1e-6)
    # Joint ranges are the hand's limits.
    for name, (lo, hi) in {
        "left_proximal": (hand.proximal_min_angle, hand.proximal_max_angle),
        "right_distal": (hand.distal_min_angle, hand.distal_max_angle),
    }.items():
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        np.testing.assert_allclose(m.jnt_range[j], (lo, hi))


def test_finger_geometry_matches_kinematics(hand: HandParams) -> None:
    """The capsules' end points in MuJoCo are the planar kinematics' base, joint and tip."""
    from t42_env.hand import RIGHT, finger_points

    twin = TwinHand(hand, RADIUS)
    q_l, q_r = np.array([0.3, 0.5]), np.array([-0.4, 1.1])
    twin.set_state(q_l, q_r, (0.2, 0.2), FAR_AWAY)
    m, d = twin.model, twin.data
    for side, q, name in ((LEFT, q_l, "left"), (RIGHT, q_r, "right")):
        base, joint, tip = finger_points(hand, side, q[0], q[1])
        for geom, (start, end) in ((f"{name}_proximal", (base, joint)),
                                   (f"{name}_distal", (joint, tip))):
            g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, geom)
            axis = d.geom_xmat[g].reshape(3, 3)[:, 2]  # a capsule's axis is its local z
            ends = d.geom_xpos[g] + np.outer([-1.0, 1.0], m.geom_size[g, 1] * axis)
            # Which end is which depends on the frame fromto builds; the segment is the same.
            if np.linalg.norm(ends[0, :2] - start) > np.linalg.norm(ends[1, :2] - start):
                ends = ends[::-1]
            np.testing.assert_allclose(ends[:, :2], [start, end], atol=1e-12)
            assert m.geom_size[g, 0] == hand.link_half_thickness


def test_rigid_servo_model_is_refused() -> None:
    """The twin builds the compliant servo only; the paper's rigid servo fails clearly."""
    with pytest.raises(ValueError, match="servo_spring"):
        twin_mjcf(HandParams.t42_parallel_estimate(), RADIUS)


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="timestep"):
        TwinParams(timestep=0.002, contact_timeconst=0.001)
    with pytest.raises(ValueError, match="finger_friction"):
        TwinParams(finger_friction=-1.0)
    assert TwinParams().frictionless().finger_friction == 0.0


# ---------------------------------------------------------------------------- cross-checks
def test_free_finger_settles_at_closed_form(hand: HandParams) -> None:
    """A finger touching nothing settles at HandParams.free_finger_configuration within 0.5°
    where that lies inside the joint limits, and at the energy model's constrained equilibrium
    (an object far away) where a limit binds."""
    twin = TwinHand(hand, RADIUS, NO_FINGER_CONTACT)
    far = np.array([FAR_AWAY])
    lo = np.array([hand.proximal_min_angle, hand.distal_min_angle])
    hi = np.array([hand.proximal_max_angle, hand.distal_max_angle])
    inside = 0
    for a in np.linspace(0.1, 1.0, 10):
        close_from_open(twin, np.array([a, a]), hold=1.5)
        closed = hand.free_finger_configuration(a)
        if np.all((closed > lo) & (closed < hi)):
            inside += 1
            expected = closed
        else:
            expected = finger_equilibrium(hand, LEFT, RADIUS, far, [a]).q[0, 0]
        np.testing.assert_allclose(np.degrees(twin.q_left), np.degrees(expected), atol=0.5)
        np.testing.assert_allclose(twin.q_right, twin.q_left, atol=1e-9)  # mirror symmetry
    assert 3 <= inside < 10  # both cases were exercised


def test_pinned_object_feels_energy_gradient(hand: HandParams) -> None:
    """Friction off, object pinned, no finger–finger contact: the fingers, closed from open,
    push the object with the energy model's γ = −∇M within 1° and 2 %, and settle in its
    equilibrium configuration within 0.5° (random caged positions and actuations)."""
    rng = np.random.default_rng(12)
    params = NO_FINGER_CONTACT.frictionless()
    hand = hand.replace(finger_contact=False)  # the energy model's fingers pass through too
    for _ in range(6):
        p, a = sample_caged(hand, RADIUS, rng, actuation_pairs())
        check = force_check(hand, RADIUS, p, a, params)
        assert abs(check.angle_deg) < 1.0, check
        assert check.ratio == pytest.approx(1.0, abs=0.02), check
        assert check.q_error_deg < 0.5, check
        assert not check.fingers_touch


def test_hand_force_is_the_library_gradient(lib18_coarse) -> None:
    """The central difference the cross-checks use is the library's grid gradient: at the
    grid's own step they are the same numbers, and at the fine 0.1 mm step they agree where
    the map is smooth over a grid cell (interior caged nodes) — in most cells within a few per
    cent, since ∇M varies on the scale of a finger's contact point moving (a cell where a
    contact or the servo's saturation switches is not smooth)."""
    lib = lib18_coarse
    rng = np.random.default_rng(2)
    l_idx, i_idx, j_idx = np.nonzero(lib.caged[:, 2:-2, 2:-2])
    close, compared = 0, 0
    for k in rng.permutation(l_idx.size):
        l, i, j = int(l_idx[k]), int(i_idx[k]) + 2, int(j_idx[k]) + 2
        if not lib.caged[l, i - 2:i + 3, j - 2:j + 3].all():
            continue
        p = np.array([lib.xs[i], lib.ys[j]])
        coarse = lib.gradient[l, :, i, j]
        same_step = hand_force(lib.hand, lib.object_radius, p, lib.actuations[l],
                               step=lib.grid_spacing)
        np.testing.assert_allclose(same_step, coarse, rtol=1e-9, atol=1e-9)
        fine = hand_force(lib.hand, lib.object_radius, p, lib.actuations[l])
        if np.linalg.norm(fine) > 1.0:
            close += np.linalg.norm(fine - coarse) < 0.1 * np.linalg.norm(fine) + 0.1
            compared += 1
        if compared == 20:
            break
    assert compared == 20
    assert close >= 17


def test_finger_contact_is_a_measured_difference(hand: HandParams, lib18_coarse) -> None:
    """With finger–finger contact on (the default twin), wherever the twin's fingers do not
    touch, the force is the energy model's; the energy model's equilibria that overlap the
    fingers exist and are counted (``docs/design/twin.md`` reports the share)."""
    rng = np.random.default_rng(4)
    params = TwinParams().frictionless()
    for _ in range(4):
        p, a = sample_caged(hand, RADIUS, rng, actuation_pairs())
        check = force_check(hand, RADIUS, p, a, params)
        if not check.fingers_touch:
            assert abs(check.angle_deg) < 1.0 and check.ratio == pytest.approx(1.0, abs=0.02)
    overlap = finger_overlap(lib18_coarse)
    assert 0.0 < overlap["overlapping_share"] < 1.0
    assert overlap["deepest_overlap_m"] > 0.0


def test_untouched_object_feels_no_force(hand: HandParams) -> None:
    """Where no finger reaches the pinned object, its net finger force is exactly zero (as the
    energy model's γ there)."""
    twin = TwinHand(hand, RADIUS, NO_FINGER_CONTACT.frictionless(), pinned_at=(0.0, 0.1))
    close_from_open(twin, np.array([0.2, 0.2]))
    assert np.all(twin.finger_force() == 0.0)


# ---------------------------------------------------------------------------- the backend
@pytest.fixture(scope="module")
def library():
    from env_fixtures import real_library

    return real_library()


def test_backend_is_registered_and_is_dynamics(library) -> None:
    assert "mujoco" in BACKENDS
    dyn = make_dynamics("mujoco", library, FlowParams(), finger_friction=0.5)
    assert isinstance(dyn, Dynamics)
    assert isinstance(dyn, MujocoDynamics)
    assert dyn.twin.params.finger_friction == 0.5
    frictionless = make_dynamics("mujoco", library, FlowParams(), frictionless=True)
    assert frictionless.twin.params.table_friction == 0.0


def test_servos_ramp_at_servo_speed(library) -> None:
    """Each servo moves toward its command at HandParams.actuation_rate, independently; a jump
    longer than a period goes on from where it stopped with the next action."""
    dyn = MujocoDynamics(library)
    rng = np.random.default_rng(0)
    start = np.array([0.0, 0.05])
    dyn.reset(start, rng)
    a0 = dyn.actuation
    np.testing.assert_allclose(a0, library.actuations[start_action(library, start)])
    rate = library.hand.actuation_rate
    step = rate * dyn.control_period
    target = library.actuations[library.map_index((1.0, a0[1] + 0.1))]
    expected = a0.copy()
    for _ in range(4):
        dyn.apply(library.map_index(target))
        expected = expected + np.clip(target - expected, -step, step)
        np.testing.assert_allclose(dyn.actuation, expected, atol=1e-9)
    assert np.allclose(dyn.actuation, target)


def test_same_seed_same_trajectory(library) -> None:
    """Two twins fed the same seed and actions observe the same positions, bit for bit."""
    actions = np.random.default_rng(1).integers(0, library.n_maps, 8)
    runs = []
    for _ in range(2):
        dyn = MujocoDynamics(library)
        obs = [dyn.reset(np.array([0.0, 0.05]), np.random.default_rng(7)).position]
        obs += [dyn.apply(int(a)).position for a in actions]
        runs.append(np.array(obs))
    np.testing.assert_array_equal(runs[0], runs[1])
    other = MujocoDynamics(library)
    o = other.reset(np.array([0.0, 0.05]), np.random.default_rng(8)).position
    assert not np.array_equal(o, runs[0][0])  # the noise does come from the rng


def test_object_stays_caged_at_rest(library) -> None:
    """Holding the start actuation (the loosest caging one), the object stays caged and the
    hand settles: it does not drift away (default friction)."""
    rng = np.random.default_rng(3)
    nodes = np.flatnonzero(library.caged_any.ravel())
    dyn = MujocoDynamics(library, observation_noise=0.0)
    xs, ys = np.meshgrid(library.xs, library.ys, indexing="ij")
    for k in rng.choice(nodes, 4, replace=False):
        p = np.array([xs.ravel()[k], ys.ravel()[k]])
        dyn.reset(p, rng)
        for _ in range(5):
            obs = dyn.apply(dyn.action)
            assert obs.caged, p
        before = dyn.position
        dyn.apply(dyn.action)
        assert np.linalg.norm(dyn.position - before) < 1e-4  # at rest after 1 s


def test_gym_env_runs_on_the_twin(library) -> None:
    """gym.make(..., backend="mujoco") runs the task: same spaces, finite observations, the
    twin's true position is what the env renders from."""
    env = gym.make("T42Caging-v0", library=library, backend="mujoco")
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for a in (0, 55, 99, 11):
        obs, _, terminated, _, info = env.step(a)
        assert env.observation_space.contains(obs)
        if terminated:
            break
    dyn = env.unwrapped.dynamics
    assert np.linalg.norm(dyn.position - obs["observation"]) < 0.01 or info["dropped"]
    # Gymnasium's checker (spaces, seeding determinism) passes without a warning.
    import warnings

    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def test_the_envs_period_and_observation_noise_reach_the_twin(library) -> None:
    """gym.make(..., backend="mujoco", observation_noise=0, control_period=0.1): the twin
    observes without noise at that period; a setting only the simulator has is refused."""
    env = gym.make("T42Caging-v0", library=library, backend="mujoco", observation_noise=0.0,
                   control_period=0.1)
    try:
        dyn = env.unwrapped.dynamics
        assert dyn.control_period == 0.1
        obs, _ = env.reset(seed=0)
        for a in (55, 55, 99):
            np.testing.assert_allclose(obs["observation"], dyn.position, atol=1e-6)
            obs, *_ = env.step(a)
        assert dyn.observe().timestamp == pytest.approx(0.3)
    finally:
        env.close()
    with pytest.raises(ValueError, match="backend 'mujoco' cannot apply actuation_ramp=False"):
        gym.make("T42Caging-v0", library=library, backend="mujoco", actuation_ramp=False)


@pytest.mark.slow
def test_compare_runs_agents_in_each_world(capsys) -> None:
    """``t42 compare --backend sim mujoco`` evaluates the same agents on the same tasks in both
    worlds, one row per agent and world."""
    import json

    from experiments.cli import main

    assert main(["compare", "--radius-mm", "18", "--grid-mm", "2", "--episodes", "1",
                 "--no-rl", "--json", "--backend", "sim", "mujoco"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["worlds"] == ["sim", "mujoco"]
    rows = out["rows"]
    n = len(rows) // 2  # every baseline agent, once per world
    assert n >= 4 and [r["world"] for r in rows] == ["sim"] * n + ["mujoco"] * n
    names = [r["agent"].split(" @ ")[0] for r in rows]
    assert names[:n] == names[n:] and {"graph", "greedy", "random"} <= set(names)
    assert all(r["episodes"] == 1 for r in rows)


def test_emulated_hand_drives_the_twin(library) -> None:
    """``plant="mujoco"``: the real SDK on the pty and the ArUco tracker on frames rendered
    from the twin's state; the tracker sees where the twin put the object."""
    from experiments.hil import greedy_policy, run_episode
    from hardware.emulated import EmulatedHand

    start = np.array([0.0, 0.05])
    goal = np.array([0.004, 0.045])
    with EmulatedHand(library, plant="mujoco", seed=0) as hand:
        assert isinstance(hand.plant, MujocoDynamics)
        dyn = hand.dynamics()
        try:
            ep = run_episode(dyn, hand, greedy_policy(library), start, goal, max_steps=4)
        finally:
            dyn.close()
    assert ep.steps >= 1 and ep.status in ("success", "timeout", "dropped")
    assert ep.tracking_errors.size >= 1
    assert np.median(ep.tracking_errors) < 0.002  # m: the camera sees the twin's object


def test_twin_replays_recorded_motion_windows(hand: HandParams) -> None:
    """The twin replays real recorded windows (those of the energy model's direction scores):
    each starts from a placeable position, and its predicted displacement is finite and of the
    recorded order (mm to cm, not metres)."""
    from t42_env.actuation_calibration import actuation_estimate, command_scale
    from t42_env.fidelity import motion_windows
    from t42_env.recordings import DEFAULT_HELD_OUT, load_recordings, split_recordings
    from t42_env.twin.fidelity import twin_motion_scores

    _, held = split_recordings(load_recordings(), DEFAULT_HELD_OUT)
    rec = max(held, key=lambda r: r.n_steps)
    windows = motion_windows(rec, actuation_estimate(hand, rec), scale=command_scale(hand))
    out = twin_motion_scores(hand, [rec], max_windows=3)
    assert out["n_windows"] == min(3, windows.i0.size) > 0
    assert out["unplaceable"] == 0
    assert 0.0 <= out["caged_at_end_share"] <= 1.0
    assert 0.0 < out["displacement_error_median_mm"] < 50.0
    row = out["direction"]["all"]
    assert row["n_x"] + row["n_y"] <= 2 * out["n_windows"]


def test_twin_gap_command(capsys) -> None:
    """``t42 twin-gap --json``: the force check without finger contact agrees; the report
    carries the measured differences."""
    import json

    from experiments.cli import main

    assert main(["twin-gap", "--samples", "2", "--grid-mm", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    apart = out["no_finger_contact"]
    assert apart["n"] == 2 and apart["angle_deg_max"] < 1.0
    assert apart["force_rel_error_max"] < 0.02
    assert 0.0 <= out["with_finger_contact"]["fingers_touch_share"] <= 1.0
    assert 0.0 < out["energy_model_finger_overlap"]["overlapping_share"] < 1.0


def test_fidelity_twin_skips_a_hand_it_cannot_build() -> None:
    """``t42 fidelity --twin`` on the rigid-servo parallel estimate says why there is no twin."""
    from experiments.commands.identify import _twin_scores

    out = _twin_scores(HandParams.t42_parallel_estimate(), [])
    assert "servo_spring" in out["skipped"]


def test_sync_vector_env_runs_one_twin_per_sub_env(library) -> None:
    """``gym.make_vec(..., vectorization_mode="sync", backend="mujoco")``: one twin per sub-env,
    each with its own state."""
    envs = gym.make_vec("T42Caging-v0", num_envs=2, vectorization_mode="sync", library=library,
                        backend="mujoco")
    envs.reset(seed=3)
    twins = [e.unwrapped.dynamics.twin for e in envs.envs]
    assert twins[0] is not twins[1] and twins[0].model is not twins[1].model
    obs, *_ = envs.step(np.array([55, 11]))
    assert obs["observation"].shape == (2, 2) and np.all(np.isfinite(obs["observation"]))
    envs.close()
