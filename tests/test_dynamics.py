"""EnergyFlowDynamics and flow_step: closed forms, friction, dropping, interpolation, seeds."""

from __future__ import annotations

import dataclasses
import math
import sys
import textwrap

import numpy as np
import pytest
from env_fixtures import STIFFNESS, bowl_centres, bowl_library, real_library, uniform_library

from t42_env import EnergyMapLibrary, HandParams
from t42_env import dynamics as dyn
from t42_env.dynamics import (
    BACKENDS,
    CONTACT_MODELS,
    Dynamics,
    EnergyFlowDynamics,
    FlowParams,
    NormalPairs,
    NormalStream,
    flow_step,
    flow_track,
    make_dynamics,
    register_backend,
    start_action,
)

QUIET = FlowParams(process_noise=0.0, observation_noise=0.0, friction_force=0.0)
PAPER = FlowParams.frictionless(process_noise=0.0, observation_noise=0.0)


@pytest.fixture(scope="module")
def bowl():
    return bowl_library()


def test_uniform_field_closed_form():
    """Constant γ = F: the object moves μ(F − f)T, or v_max·T once the cap binds."""
    lib = uniform_library(4.0)
    p0 = np.array([[-0.010, 0.030]])
    params = FlowParams(mobility=0.005, friction_force=1.0, max_speed=1.0, process_noise=0.0)
    out, caged = flow_step(lib, p0, np.array([7]), params)
    assert caged[0]
    np.testing.assert_allclose(out[0] - p0[0], [0.005 * (4.0 - 1.0) * params.control_period, 0],
                               rtol=1e-12, atol=1e-15)
    capped = FlowParams(mobility=0.005, friction_force=1.0, max_speed=0.01, process_noise=0.0)
    out, _ = flow_step(lib, p0, np.array([7]), capped)
    np.testing.assert_allclose(out[0] - p0[0], [0.01 * capped.control_period, 0], atol=1e-15)


def test_palm_is_a_wall_the_object_slides_along():
    """γ = (F_x, −F_y) at the palm: the palm cancels F_y, the object slides μ(F_x − f)T along
    it and never sinks below y = R; away from the palm it moves diagonally until it lands."""
    from env_fixtures import RADIUS

    lib = uniform_library(3.0, force_y=-8.0)
    params = FlowParams(mobility=0.005, friction_force=1.0, max_speed=1.0, process_noise=0.5)
    p0 = np.array([[-0.010, RADIUS], [-0.010, RADIUS + 0.02]])
    out, caged = flow_step(lib, p0, np.array([0, 0]), params, rng=np.random.default_rng(3))
    assert caged.all()
    assert out[0, 1] == RADIUS and np.all(out[:, 1] >= RADIUS)
    quiet = FlowParams(mobility=0.005, friction_force=1.0, max_speed=1.0, process_noise=0.0)
    out, _ = flow_step(lib, p0, np.array([0, 0]), quiet)
    assert out[0, 0] - p0[0, 0] == pytest.approx(0.005 * 2.0 * 0.2, rel=1e-12)
    np.testing.assert_allclose(out[0, 1], RADIUS, atol=0)
    # Landing within the period: straight flight to the palm, then sliding (closed form).
    start = np.array([[-0.010, RADIUS + 0.003]])
    out, _ = flow_step(lib, start, np.array([0]), quiet)
    g = np.array([3.0, -8.0])
    v1 = 0.005 * (np.linalg.norm(g) - 1.0) * g / np.linalg.norm(g)
    tau = 0.003 / -v1[1]
    assert 0 < tau < 0.2
    np.testing.assert_allclose(out[0], [-0.010 + tau * v1[0] + (0.2 - tau) * 0.005 * 2.0, RADIUS],
                               rtol=0, atol=1e-12)
    # Pressed into the palm harder than friction allows to slide: no motion at all.
    out, _ = flow_step(uniform_library(0.5, force_y=-30.0), p0[:1], np.array([0]), quiet)
    np.testing.assert_array_equal(out, p0[:1])


def test_no_motion_below_friction_threshold():
    """|γ| ≤ f: not a single nanometre of motion, even with process noise on."""
    lib = uniform_library(0.05)
    p0 = np.array([[-0.005, 0.030], [0.002, 0.050]])
    params = FlowParams(friction_force=0.06, process_noise=0.5)
    out, caged = flow_step(lib, p0, np.array([0, 99]), params, rng=np.random.default_rng(0))
    assert caged.all()
    np.testing.assert_array_equal(out, p0)
    # Just above the threshold the object does move.
    out, _ = flow_step(uniform_library(0.07), p0, np.array([0, 99]), params.__class__(
        friction_force=0.06, process_noise=0.0))
    assert np.all(out[:, 0] > p0[:, 0])


def test_exponential_relaxation_matches_closed_form(bowl):
    """Bowl, no friction, no cap: p(T) = c + (p0 − c)·exp(−μkT) (midpoint rule, O(h²))."""
    params = FlowParams(mobility=0.005, max_speed=10.0, friction_force=0.0, process_noise=0.0,
                        max_substep=0.0005)
    c = bowl_centres()
    actions = np.array([0, 45, 99])
    p0 = np.array([[0.004, 0.045], [-0.006, 0.030], [0.010, 0.035]])
    out, caged = flow_step(bowl, p0, actions, params)
    assert caged.all()
    exact = c[actions] + (p0 - c[actions]) * math.exp(-0.005 * STIFFNESS * params.control_period)
    np.testing.assert_allclose(out, exact, atol=2e-6)


def test_constant_action_converges_to_the_minimum(bowl):
    """Repeating one action drives the object to that map's minimum (within f/k with friction)."""
    c = bowl_centres()
    for friction in (0.0, 0.5):
        params = FlowParams(friction_force=friction, process_noise=0.0, observation_noise=0.0)
        d = EnergyFlowDynamics(bowl, params)
        d.reset(np.array([0.012, 0.055]), np.random.default_rng(1))
        for _ in range(60):
            obs = d.apply(12)
        assert obs.caged
        err = np.linalg.norm(d.position - c[12])
        assert err <= friction / STIFFNESS + 1e-6
        if friction > 0:  # friction stops it short of the exact minimum, at |γ| ≤ f
            assert err > 0.5 * friction / STIFFNESS


def test_interpolated_gamma_matches_library(bowl):
    """The kernel's field = EnergyMapLibrary.gamma (incl. renormalised cage-edge cells)."""
    rng = np.random.default_rng(2)
    ang = rng.uniform(0, 2 * np.pi, 400)
    rad = 0.0249 * np.sqrt(rng.uniform(0, 1, 400))
    p0 = np.stack([rad * np.cos(ang), 0.040 + rad * np.sin(ang)], axis=-1)
    actions = rng.integers(0, 100, 400)
    keep = bowl.is_caged(actions, p0)
    p0, actions = p0[keep], actions[keep]
    T = 1e-9  # short enough that the midpoint offset (≈ k·|γ|·T/2) is negligible
    params = FlowParams(control_period=T, mobility=1.0, max_speed=1e9, friction_force=0.0,
                        process_noise=0.0)
    out, caged = flow_step(bowl, p0, actions, params)
    assert caged.all()
    np.testing.assert_allclose((out - p0) / T, bowl.gamma(actions, p0), rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("contact_model", CONTACT_MODELS)
def test_physical_flow_is_mirror_symmetric(contact_model):
    """M_(a,b)(x, y) = M_(b,a)(−x, y) and the mirrored carry ⇒ the flow of the mirrored start
    under the mirrored action, from the mirrored servo pair, is the mirrored flow (noise-free),
    including which objects are dropped — in both contact models."""
    from t42_env.actions import mirror_action

    lib = real_library()
    rng = np.random.default_rng(8)
    nodes = np.argwhere(lib.caged_any)
    pick = nodes[rng.choice(len(nodes), 300, replace=False)]
    p = np.stack([lib.xs[pick[:, 0]], lib.ys[pick[:, 1]]], axis=-1)
    p += rng.uniform(-0.3, 0.3, p.shape) * lib.grid_spacing
    p[:, 1] = np.maximum(p[:, 1], lib.ys[0])
    a = rng.integers(0, 100, 300)
    start = lib.actuations[rng.integers(0, 100, 300)] + rng.uniform(-0.04, 0.04, (300, 2))
    start = np.clip(start, 0.1, 1.0)
    quiet = FlowParams(process_noise=0.0, contact_model=contact_model)
    out, caged = flow_step(lib, p, a, quiet, actuations=start)
    out_m, caged_m = flow_step(lib, p * [-1, 1], mirror_action(a), quiet,
                               actuations=start[:, ::-1])
    assert 0 < caged.sum() < 300  # some objects kept, some dropped: both branches checked
    agree = caged == caged_m
    assert agree.mean() > 0.99  # a start exactly on a cage edge may round either way
    moved = np.linalg.norm(out - p, axis=1) > 1e-4
    assert moved[agree & caged].mean() > 0.3  # not a symmetry of objects that stay put
    np.testing.assert_allclose(out_m[agree & caged] * [-1, 1], out[agree & caged], atol=1e-9)


def _flow_to_rest(lib: EnergyMapLibrary, l: int, steps: int = 60):
    """Every node caged under map l, flowed (no noise) for ``steps`` control periods."""
    nodes = np.argwhere(lib.caged[l])
    p = np.stack([lib.xs[nodes[:, 0]], lib.ys[nodes[:, 1]]], axis=-1)
    alive = np.ones(len(p), dtype=bool)
    quiet = FlowParams.frictionless(process_noise=0.0)
    for _ in range(steps):
        new, held = flow_step(lib, p, np.full(len(p), l), quiet)
        alive &= held
        p = np.where(alive[:, None], new, p)
    return p[alive], alive.mean()


@pytest.mark.slow
def test_symmetric_closing_holds_the_object_on_the_centre_line():
    """Fingers that touch only the object (``finger_contact=False``), the frictionless flow:
    under a symmetric actuation (a, a) every kept object flows to one rest point on the centre
    line, above the
    palm (the fingers lean outward under it and push it up), and closing harder holds it no
    farther from the palm."""
    lib, _ = EnergyMapLibrary.cached(HandParams.t42().replace(finger_contact=False), 0.018)
    heights = []
    # (0.4, 0.4), (0.5, 0.5), (0.6, 0.6), (1, 1): below ≈ 0.3 the T42's tendons are slack
    # (taut only at the fully open finger at a = 0) and the fingers cage nothing.
    assert not lib.caged[0].any()
    for l in (33, 44, 55, 99):
        rest, kept = _flow_to_rest(lib, l)
        assert kept > 0.9
        np.testing.assert_allclose(rest[:, 0], 0.0, atol=lib.grid_spacing)
        assert np.ptp(rest[:, 1]) <= lib.grid_spacing
        heights.append(float(np.median(rest[:, 1])))
    assert heights[0] > lib.object_radius + 0.01  # off the palm
    assert all(np.diff(heights) <= 1e-9)
    assert heights[0] > heights[-1]


@pytest.mark.slow
def test_touching_fingers_break_the_symmetry_of_a_symmetric_closing():
    """The frictionless flow with finger–finger contact (the default), closing fingers that
    meet over the object do
    not form a symmetric arch: one stops against the other's distal link, a choice between two
    mirror-image minima. Under (a, a) the kept objects therefore rest at pairs of mirror points
    off the centre line — as many on each side, at mirrored positions — above the palm."""
    lib = real_library()
    assert lib.hand.finger_contact
    for l in (33, 44, 55, 99):
        rest, kept = _flow_to_rest(lib, l)
        assert kept > 0.9
        # The starts (the caged nodes) and the maps are mirror symmetric, so are the two sides'
        # rest points, up to the flow's nearest-node look-ups (ties round to even).
        s = lib.grid_spacing
        right, left = rest[rest[:, 0] > 2 * s], rest[rest[:, 0] < -2 * s]
        # Off the centre line, both ways (the arch is shallowest at (0.4, 0.4), where its two
        # rest points lie ≈ 2.5 mm to either side and a fifth of the objects end beyond 2 mm).
        assert min(len(right), len(left)) > 0.15 * len(rest)
        assert np.median(right[:, 0]) > 2 * s
        assert abs(len(right) - len(left)) < 0.05 * len(rest)
        np.testing.assert_allclose(np.median(right, axis=0) * [1, 1],
                                   np.median(left, axis=0) * [-1, 1], atol=s)
        assert np.median(rest[:, 1]) > lib.object_radius + 0.005  # off the palm


def test_outward_leaning_fingers_push_the_object_away_from_the_palm():
    """The recordings' fingers lean outward and push the object up (γ_y > 0); fingers that
    never open past parallel cannot (a link's inner normal then never points away from the
    palm): the preset of the first estimate keeps its largest upward push below 1 N."""
    lib = real_library()
    up = np.nanmax(lib.gradient[:, 1][lib.caged])
    assert up > 20.0
    parallel = EnergyMapLibrary.build(HandParams.t42_parallel_estimate(), 0.018,
                                      grid_spacing=0.002)
    assert np.nanmax(parallel.gradient[:, 1][parallel.caged]) < 1.0


def test_object_pushed_out_of_the_cage_is_dropped():
    lib = uniform_library(20.0, cage_everywhere=False)  # caged only for x ≤ 10 mm, push +x
    out, caged = flow_step(lib, np.array([[0.008, 0.03], [-0.02, 0.03]]), np.array([5, 5]),
                           FlowParams(process_noise=0.0))
    assert not caged[0] and out[0, 0] > 0.0105  # left the caged nodes
    assert caged[1] and out[1, 0] == pytest.approx(-0.02 + 0.05 * 0.2)
    d = EnergyFlowDynamics(lib, FlowParams(observation_noise=0.0))
    d.reset(np.array([0.008, 0.03]), np.random.default_rng(0))
    obs = d.apply(5)
    assert not obs.caged and not d.caged
    again = d.apply(5)  # a dropped object stays dropped and does not move
    np.testing.assert_array_equal(again.position, obs.position)


def test_uncaged_start_counts_as_dropped(bowl):
    out, caged = flow_step(bowl, np.array([[0.029, 0.011]]), np.array([0]), QUIET)
    assert not caged[0]
    np.testing.assert_array_equal(out[0], [0.029, 0.011])


def test_same_seed_same_trajectory_and_noise_statistics(bowl):
    def run(seed):
        d = EnergyFlowDynamics(bowl)
        traj = [d.reset(np.array([0.01, 0.05]), np.random.default_rng(seed)).position]
        for a in (3, 3, 77, 50, 50, 9):
            traj.append(d.apply(a).position)
        return np.array(traj)

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))
    # Observation noise has the documented per-axis standard deviation.
    d = EnergyFlowDynamics(bowl, FlowParams(observation_noise=0.001))
    rng = np.random.default_rng(9)
    errs = [d.reset(np.array([0.0, 0.04]), rng).position - [0.0, 0.04] for _ in range(4000)]
    assert np.std(errs, axis=0) == pytest.approx([0.001, 0.001], rel=0.06)


def test_normal_stream_single_and_batched_agree():
    """N streams read together give what N streams read one by one give."""
    batched = NormalStream([np.random.default_rng(s) for s in range(3)], block=4)
    singles = [NormalStream([np.random.default_rng(s)], block=4) for s in range(3)]
    idx = np.arange(3)
    zero = np.zeros(1, dtype=np.int64)
    for step in range(10):
        sel = idx if step % 3 else idx[[0, 2]]
        rows = batched.take(sel)
        for r, k in zip(rows, sel, strict=True):
            np.testing.assert_array_equal(r, singles[k].take(zero)[0])


def test_normal_pairs_serve_the_normal_streams_rows():
    """The single object's float stream gives NormalStream's rows, across blocks and reseeds."""
    pairs = NormalPairs(np.random.default_rng(4), block=3)
    stream = NormalStream([np.random.default_rng(4)], block=3)
    for step in range(10):
        if step == 5:  # a reseed mid-block discards the rest of the block in both
            pairs.set_rng(np.random.default_rng(8))
            stream.set_rng(0, np.random.default_rng(8))
        row = pairs.take()
        assert all(type(z) is float for z in row)
        np.testing.assert_array_equal(row, stream.take_one(0))


def test_start_action_is_the_loosest_caging_one(bowl):
    assert start_action(bowl, [0.0, 0.04]) == 0  # every map cages there; (0.1, 0.1) is loosest
    with pytest.raises(ValueError, match="not caged"):
        start_action(bowl, [0.029, 0.011])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"control_period": 0.0}, "control_period"),
        ({"mobility": -1.0}, "mobility"),
        ({"max_speed": float("nan")}, "max_speed"),
        ({"friction_force": -0.1}, "friction_force"),
        ({"process_noise": -1}, "process_noise"),
        ({"observation_noise": float("inf")}, "observation_noise"),
        ({"max_substep": 0.0}, "max_substep"),
        ({"mobility": True}, "mobility"),
    ],
)
def test_bad_parameters_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FlowParams(**kwargs)


def test_bad_inputs_raise(bowl):
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        flow_step(bowl, np.zeros(2), np.array([0]))
    with pytest.raises(ValueError, match=r"\[0, 100\)"):
        flow_step(bowl, np.zeros((1, 2)), np.array([100]))
    with pytest.raises(ValueError, match="integer"):
        flow_step(bowl, np.zeros((1, 2)), np.array([1.5]))
    d = EnergyFlowDynamics(bowl)
    with pytest.raises(RuntimeError, match="reset"):
        d.apply(0)
    d.reset(np.array([0.0, 0.04]), np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"\[0, 100\)"):
        d.apply(-1)


def test_numpy_scalars_are_accepted():
    assert FlowParams(control_period=np.float32(0.25)).control_period == np.float32(0.25)


def test_substeps_follow_the_grid(bowl):
    # v_max·T = 1 cm at half-a-millimetre pieces → 20 sub-steps.
    assert FlowParams().n_substeps(bowl) == 20
    assert FlowParams(max_substep=0.002, actuation_ramp=False).n_substeps(bowl) == 5
    # While the servos ramp, the actuation moves ≤ half a value spacing (0.05) per sub-step:
    # 1.745 /s × 0.2 s / 0.05 → 7.
    rate = bowl.hand.actuation_rate
    assert FlowParams(max_substep=0.002).n_substeps(bowl) == math.ceil(rate * 0.2 / 0.05)


def test_backends_resolve_lazily(bowl, tmp_path, monkeypatch):
    import hardware  # noqa: F401  (the hardware package registers backend="hardware")

    assert isinstance(make_dynamics("sim", bowl, FlowParams()), Dynamics)
    with pytest.raises(ValueError, match="'sim', 'hardware'"):
        make_dynamics("nope", bowl, FlowParams())
    with pytest.raises(ValueError, match="no extra arguments"):
        make_dynamics("sim", bowl, FlowParams(), port="/dev/null")
    (tmp_path / "fake_backend.py").write_text(textwrap.dedent("""
        from t42_env.dynamics import EnergyFlowDynamics, FlowParams
        CALLS = []
        def factory(*, library, params, port):
            CALLS.append((params, port))
            return EnergyFlowDynamics(library, params)
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(BACKENDS, "fake", "fake_backend:factory")
    assert "fake_backend" not in sys.modules
    d = make_dynamics("fake", bowl, FlowParams(control_period=0.3), port="/dev/ttyUSB0")
    assert d.control_period == 0.3
    # The backend gets the env's whole FlowParams, not only its period.
    calls = sys.modules["fake_backend"].CALLS
    assert calls == [(FlowParams(control_period=0.3), "/dev/ttyUSB0")]
    monkeypatch.delitem(sys.modules, "fake_backend")


def test_a_package_registers_its_backend(bowl, monkeypatch):
    """register_backend takes a factory or its "module:attr" path; bad entries are refused."""
    import hardware  # noqa: F401

    assert BACKENDS["hardware"] == "hardware.factory:make_hardware_dynamics"
    calls = []

    def factory(*, library, params):
        calls.append(params.control_period)
        return EnergyFlowDynamics(library, params)

    monkeypatch.setitem(BACKENDS, "callable", None)  # restored after the test
    register_backend("callable", factory)
    assert make_dynamics("callable", bowl, FlowParams(control_period=0.4)).control_period == 0.4
    assert calls == [0.4]
    for name, bad in (("sim", factory), ("", factory), ("x", "no_colon")):
        with pytest.raises(ValueError):
            register_backend(name, bad)


def test_numba_kernel_equals_its_python_source(bowl):
    """The compiled kernel and the plain-Python function it is compiled from agree."""
    kernel = dyn._flow_kernel
    if not hasattr(kernel, "py_func"):
        pytest.fail("numba is not installed: the kernel runs un-compiled")
    rng = np.random.default_rng(4)
    p = np.array([[0.01, 0.05], [-0.02, 0.035], [0.0, 0.04]])
    a = np.array([3, 60, 99])
    z = rng.standard_normal(p.shape)
    plan = dyn.FlowPlan.build(bowl, FlowParams(), 0.1)
    start = bowl.actuations[[99, 0, 44]]  # every hand ramps from afar: the blended landscape
    fast = plan.run(p, a, z, start)
    out = np.empty_like(p)
    held = np.empty(3, dtype=bool)
    act_out = np.empty_like(start)
    # py_func calls the compiled helpers, which accept the same arguments.
    kernel.py_func(*plan.kernel_args, p, start, a, z, out, held, act_out)
    np.testing.assert_allclose(out, fast[0], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(held, fast[1])
    np.testing.assert_array_equal(act_out, fast[2])


def _push_left_library(wall: bool) -> EnergyMapLibrary:
    """Uniform push toward −x (γ = (−20, 0) N); left of x = 5 mm the object is not caged: there
    is a wall there (an open finger: infeasible) or nothing (an escape)."""
    xs = np.linspace(0.0, 0.02, 21)
    ys = np.linspace(0.02, 0.06, 41)

    def field(l, X, Y):
        return 20.0 * X + 0.0 * l, (X >= 0.005 - 1e-12) & (l >= 0)

    lib = EnergyMapLibrary.from_field(field, xs=xs, ys=ys, actuations=[[0.5, 0.5]])
    if wall:
        q = lib.q_left.copy()
        q[:, xs < 0.005 - 1e-12] = np.nan  # the object cannot be there at all
        lib = dataclasses.replace(lib, q_left=q)
    return lib


def test_wall_stops_the_object_but_an_open_edge_drops_it():
    """The caged region ends in two ways: against an open finger (a wall: the object is pressed
    against it and stays held) or at an opening (the object escapes: dropped)."""
    start = np.array([[0.013, 0.04], [0.012, 0.03]])  # 1 cm of travel would cross x = 5 mm
    walled, held_w = flow_step(_push_left_library(True), start, np.array([0, 0]))
    assert held_w.all()
    np.testing.assert_allclose(walled[:, 1], start[:, 1])  # the push is along x only
    assert np.all(walled[:, 0] < 0.0056) and np.all(walled[:, 0] >= 0.0045)
    _, held_open = flow_step(_push_left_library(False), start, np.array([0, 0]))
    assert not held_open.any()


# ---------------------------------------------------------------------------- actuation ramps
def _axis_ramp_closed_form(p0: float, c0: float, speed: float, arrive: float, lam: float,
                           period: float) -> float:
    """dp/dt = −λ(p − c(t)), c(t) = c0 + speed·min(t, arrive): p at t = period."""
    t1 = min(arrive, period)
    e = (p0 - c0 + speed / lam) * math.exp(-lam * t1) - speed / lam  # e = p − c while ramping
    e *= math.exp(-lam * (period - t1))  # then the bowl stands still
    return c0 + speed * t1 + e


def test_ramp_follows_the_moving_bowl_closed_form(bowl):
    """Bowl maps whose minimum moves linearly with each finger's command (x with the left, y
    with the right): while the servos ramp, the object chases a minimum moving at the servo's
    speed — the blended landscape is exact here, so p(T) has a closed form. One finger
    arrives within the period, the other does not."""
    params = FlowParams(mobility=0.005, max_speed=10.0, friction_force=0.0, process_noise=0.0,
                        max_substep=0.0005)
    rate = bowl.hand.actuation_rate
    lam = 0.005 * STIFFNESS
    start = np.array([[0.3, 0.9]])  # map 28 → command map 40 = (0.5, 0.1)
    action = 40
    p0 = bowl_centres()[28] + [0.002, -0.001]
    out, caged = flow_step(bowl, p0[None], np.array([action]), params, actuations=start)
    assert caged[0]
    du = 0.024 / 9 / 0.1  # bowl centre metres per unit of actuation
    expect = []
    for axis, (a0, a1) in enumerate(zip(start[0], bowl.actuations[action], strict=True)):
        c0 = bowl_centres()[28][axis]
        speed = math.copysign(rate * du, a1 - a0)
        expect.append(_axis_ramp_closed_form(p0[axis], c0, speed, abs(a1 - a0) / rate, lam,
                                             params.control_period))
    assert 0.2 / rate < 0.2 < 0.8 / rate  # the left finger arrives, the right one does not
    np.testing.assert_allclose(out[0], expect, rtol=0, atol=3e-6)
    # The servos' own law: the left finger arrives, the right one is still on its way.
    end = dyn.ramp_actuations(bowl, start, [action], params)
    np.testing.assert_allclose(end, [[0.5, 0.9 - rate * 0.2]], rtol=0, atol=1e-12)


def test_ramp_off_and_no_start_actuation_are_the_jump(bowl):
    """``actuation_ramp=False`` is the paper's instant switch, identical to a hand already at
    the commanded pair; with the ramp on, starting far away changes where the object goes."""
    rng = np.random.default_rng(5)
    p = bowl_centres()[rng.integers(100, size=8)] + rng.uniform(-0.003, 0.003, (8, 2))
    a = rng.integers(100, size=8)
    start = bowl.actuations[rng.integers(100, size=8)]
    jump, held_j = flow_step(bowl, p, a, QUIET)
    off, held_o = flow_step(bowl, p, a, dataclasses.replace(QUIET, actuation_ramp=False),
                            actuations=start)
    np.testing.assert_array_equal(off, jump)
    np.testing.assert_array_equal(held_o, held_j)
    ramped, _ = flow_step(bowl, p, a, QUIET, actuations=start)
    moved = np.any(start != bowl.actuations[a], axis=1)
    assert np.all(np.linalg.norm(ramped - jump, axis=1)[moved] > 1e-5)
    np.testing.assert_array_equal(ramped[~moved], jump[~moved])


def test_an_opening_on_the_way_drops_the_object():
    """Start and goal actuations both cage the object, but the map the servos pass on the way
    does not: the ramp drops it, the instant switch would not."""
    from env_fixtures import CENTRE, XS, YS

    from t42_env import actuation_pairs

    gap = 2 * 10 + 0  # map (0.3, 0.1): on the way from (0.1, 0.1) to (0.5, 0.1)

    def field(idx, X, Y):
        energy = np.broadcast_to(0.0 * X, (idx.shape[0], *X.shape[1:]))
        return energy, np.broadcast_to(idx != gap, energy.shape)

    lib = EnergyMapLibrary.from_field(field, xs=XS, ys=YS, actuations=actuation_pairs(),
                                      object_radius=0.010)
    p = CENTRE[None]
    _, held = flow_step(lib, p, np.array([40]), QUIET, actuations=[[0.1, 0.1]])
    assert not held[0]
    _, held = flow_step(lib, p, np.array([40]), dataclasses.replace(QUIET, actuation_ramp=False),
                        actuations=[[0.1, 0.1]])
    assert held[0]
    _, held = flow_step(lib, p, np.array([4]), QUIET, actuations=[[0.1, 0.1]])  # right finger
    assert held[0]


def test_dynamics_keeps_the_actuation_across_steps(bowl):
    """EnergyFlowDynamics: reset holds the start map's pair; each apply moves the servos by at
    most rate × T, a dropped object's hand still moves, and the actuation reaches the command."""
    d = EnergyFlowDynamics(bowl, QUIET)
    d.reset(np.array([0.0, 0.04]), np.random.default_rng(0))
    a = d.actuation
    np.testing.assert_array_equal(a, bowl.actuations[d.action])
    reach = bowl.hand.actuation_rate * QUIET.control_period
    for _ in range(5):
        d.apply(99)
        assert np.all(np.abs(d.actuation - a) <= reach + 1e-12)
        a = d.actuation
    np.testing.assert_array_equal(d.actuation, [1.0, 1.0])
    with pytest.raises(ValueError, match="actuations must lie within"):
        flow_step(bowl, np.array([[0.0, 0.04]]), np.array([0]), actuations=[[0.0, 0.5]])


def test_samples_integrate_once_and_perturb_each(bowl):
    """FlowPlan.samples (K noisy outcomes per object from one integration) is exactly run() of
    each (object, noise row), ramping hands included."""
    rng = np.random.default_rng(8)
    plan = dyn.FlowPlan.build(bowl, FlowParams(process_noise=0.3), 0.3)
    n, k = 5, 4
    p = bowl_centres()[rng.integers(100, size=n)] + rng.uniform(-0.004, 0.004, (n, 2))
    a = rng.integers(100, size=n).astype(np.int64)
    start = bowl.actuations[rng.integers(100, size=n)]
    z = rng.standard_normal((n, k, 2))
    out, held = plan.samples(p, a, z, start)
    for s in range(k):
        ref, ref_held, _ = plan.run(p, a, np.ascontiguousarray(z[:, s]), start)
        np.testing.assert_array_equal(out[:, s], ref)
        np.testing.assert_array_equal(held[:, s], ref_held)
    assert np.ptp(out[:, :, 0], axis=1).max() > 0  # the noise rows do differ


# ---------------------------------------------------------------------------- sticking pads
def _gripped_starts(lib: EnergyMapLibrary, l: int, n: int, seed: int) -> np.ndarray:
    """``n`` grid nodes where map l grips the object with every neighbour gripped too."""
    g = lib.gripped[l]
    inner = g[1:-1, 1:-1] & g[:-2, 1:-1] & g[2:, 1:-1] & g[1:-1, :-2] & g[1:-1, 2:]
    nodes = np.argwhere(inner) + 1
    pick = nodes[np.random.default_rng(seed).choice(len(nodes), n, replace=False)]
    return np.stack([lib.xs[pick[:, 0]], lib.ys[pick[:, 1]]], axis=-1)


def test_sticking_pads_hold_still_between_commands():
    """Rate independence: with the servos at the commanded pair the pads hold the object where
    it is, for period after period; the frictionless flow moves the same objects."""
    lib = real_library()
    l = lib.map_index((0.5, 0.4))
    p = _gripped_starts(lib, l, 40, seed=1)
    act = np.full(len(p), l)
    quiet = FlowParams(process_noise=0.0)
    q = p
    for _ in range(5):
        q, held = flow_step(lib, q, act, quiet)
        assert held.all()
    np.testing.assert_array_equal(q, p)
    slid, _ = flow_step(lib, p, act, FlowParams.frictionless(process_noise=0.0))
    assert np.mean(np.linalg.norm(slid - p, axis=1) > 1e-3) > 0.5


def test_sticking_pads_carry_the_object_by_the_stored_carry():
    """A small actuation change moves a gripped object by the library's carry times the change
    (the kernel integrates what the library stores), linearly in the change and in either
    finger's direction."""
    lib = real_library()
    l = lib.map_index((0.5, 0.4))
    p = _gripped_starts(lib, l, 30, seed=2)
    i, j = lib.node_index(p)
    carry = lib.carry[l, i, j]  # (N, 2, 2), at the nodes themselves
    a0 = np.tile(lib.actuations[l], (len(p), 1))
    params = FlowParams(control_period=0.1, process_noise=0.0)
    for step in ([0.004, 0.0], [0.0, -0.004], [0.003, -0.003]):
        da = np.array(step)
        out, held = flow_track(lib, p, a0, (a0 + da)[:, None], params)
        assert held.all()
        moved = out[:, 0] - p
        expect = carry @ da
        assert np.median(np.linalg.norm(expect, axis=1)) > 2e-4  # a real carry, > 0.2 mm
        np.testing.assert_allclose(moved, expect, atol=0.05 * np.abs(expect).max() + 1e-6)


def test_flow_track_is_the_step_period_by_period():
    """Commanding map pairs along a track is flow_step period after period, the servos carried
    over from one period to the next."""
    lib = real_library()
    rng = np.random.default_rng(4)
    p = _gripped_starts(lib, lib.map_index((0.4, 0.4)), 12, seed=4)
    maps = rng.integers(0, 100, (12, 5))
    a = np.tile([0.4, 0.4], (12, 1))
    params = FlowParams(process_noise=0.0)
    track, held = flow_track(lib, p, a, lib.actuations[maps], params)
    q, alive = p.copy(), np.ones(12, dtype=bool)
    for k in range(5):
        q_next, h = flow_step(lib, q, maps[:, k], params, actuations=a)
        a = dyn.ramp_actuations(lib, a, maps[:, k], params)
        alive &= h
        np.testing.assert_array_equal(held[:, k], alive)
        np.testing.assert_allclose(track[alive, k], q_next[alive], atol=1e-12)
        q = np.where(alive[:, None], q_next, q)


def test_an_instant_switch_carries_the_whole_jump():
    """Without the servo ramp the pads still carry the object through the commanded jump: at
    once, the limit of servos a thousand times faster than the T42's."""
    lib = real_library()
    l0, l1 = lib.map_index((0.5, 0.4)), lib.map_index((0.6, 0.3))
    p = _gripped_starts(lib, l0, 20, seed=5)
    start = np.tile(lib.actuations[l0], (len(p), 1))
    jump = dataclasses.replace(FlowParams(process_noise=0.0), actuation_ramp=False)
    out, held = flow_step(lib, p, np.full(len(p), l1), jump, actuations=start)
    fast_hand = lib.hand.replace(servo_speed=lib.hand.servo_speed * 1000)
    fast = dataclasses.replace(lib, hand=fast_hand)
    ramped, held_r = flow_step(fast, p, np.full(len(p), l1), FlowParams(process_noise=0.0),
                               actuations=start)
    # Where the pads hold the object all the way (gripped where it ends, under the new pair).
    i, j = lib.node_index(out)
    keep = held & held_r & lib.gripped[l1, i, j]
    assert keep.mean() > 0.3 and np.median(np.linalg.norm(out - p, axis=1)[keep]) > 1e-3
    np.testing.assert_allclose(out[keep], ramped[keep], atol=2e-4)
