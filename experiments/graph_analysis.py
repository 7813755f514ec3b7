"""Connectivity analysis of the energy-gradient graph (paper Sec. IV-A) on the physical maps.

Prints JSON: SCC statistics for the 18, 22 and 27 mm objects (paper graph and flow graph), the
sensitivity of connectivity to ε and node spacing, and the evidence that explains the result
(gradient direction coverage per node, where each map's minimum lies, how edges move the object
in y, how many distinct pushes the 100 actions offer, which links touch the object and which way
they push it), plus the same statistics for model variants: the energy model's switches
(servo-spring actuators, no joint springs), narrower finger bases, an actuator that never
saturates, an actuation range that ends at the joint limits. Small defaults; ``--full`` sweeps
ε and node spacing for every radius.
"""

from __future__ import annotations

import math

import numpy as np

from agents.graph import (
    DEFAULT_EPSILON,
    DEFAULT_MIN_GRADIENT,
    DEFAULT_NODE_STEP,
    NEIGHBOUR_DIRECTIONS,
    EnergyGradientGraph,
    angle_between,
    node_gradients,
)
from experiments.inputs import load_library
from experiments.status import Status
from t42_env.hand import LEFT, HandParams, finger_points
from t42_env.maps import EnergyMapLibrary

RADII_MM = (18.0, 22.0, 27.0)
EPSILONS_DEG = (10.0, 15.0, 22.5, 30.0, 45.0)
NODE_MM = (1.0, 2.0, 3.0, 4.0)
_KEYS = ("n_nodes", "n_edges", "n_scc", "scc_sizes", "largest_scc_fraction",
         "reachable_pair_fraction")


def _take_up(hand: HandParams) -> float:
    """Spool angle (rad) that takes up the tendon of a finger at both joint limits."""
    return float(hand.tendon_angle(hand.proximal_max_angle, hand.distal_max_angle))


def _brief(graph: EnergyGradientGraph) -> dict[str, object]:
    s = graph.statistics(top=5)
    return {k: s[k] for k in _KEYS}


def evidence(library: EnergyMapLibrary, graph: EnergyGradientGraph) -> dict[str, object]:
    """Why the graph is (or is not) strongly connected.

    ``direction_coverage``: for each of the 8 neighbour directions (counter-clockwise from +x),
    the fraction of candidate nodes where at least one map's |γ| ≥ threshold lies within 22.5°
    of it. ``upward_gradient_fraction``: share of (map, caged node) gradients with γ_y > 0.
    ``map_minima``: where each map's energy minimum lies. ``edge_dy``: how edges move the object
    in y (a graph whose edges never go up has no cycle with vertical motion).
    """
    gx, gy = graph.axes
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel()], axis=-1)
    gam, caged = node_gradients(library, pts)
    mag = np.linalg.norm(gam, axis=-1)
    strong = caged & np.isfinite(mag) & (mag >= graph.min_gradient)
    nodes = strong.any(axis=0)
    ang = angle_between(gam[:, :, None, :], NEIGHBOUR_DIRECTIONS[None, None])
    within = strong[:, :, None] & (ang <= math.radians(22.5) + 1e-9)
    coverage = within.any(axis=0)[nodes].mean(axis=0)
    e = library.energy
    flat = np.where(np.isfinite(e), e, np.inf).reshape(e.shape[0], -1)
    has = np.isfinite(flat).any(axis=1)
    k = np.argmin(flat, axis=1)
    i, j = np.unravel_index(k, e.shape[1:])
    mx, my = library.xs[i][has] * 1e3, library.ys[j][has] * 1e3
    dy = graph.positions[graph.dst, 1] - graph.positions[graph.src, 1]
    # Distinct γ (to 0.01 N) among the maps at each node caged under all of them: how many
    # different pushes the 100 actions really offer.
    all_caged = caged.all(axis=0)
    z = np.round(gam[:, all_caged, 0], 2) + 1j * np.round(gam[:, all_caged, 1], 2)
    z = np.sort(z, axis=0)
    distinct = 1 + np.count_nonzero(np.diff(z, axis=0), axis=0)
    hand = library.hand
    take_up = _take_up(hand)
    gyv = gam[..., 1][strong]
    return {
        "direction_labels": ["+x", "+x+y", "+y", "-x+y", "-x", "-x-y", "-y", "+x-y"],
        "direction_coverage": np.round(coverage, 4).tolist(),
        "mean_directions_per_node": float(within.any(axis=0)[nodes].sum(axis=1).mean()),
        "upward_gradient_fraction": float(np.mean(gyv > 0)) if gyv.size else 0.0,
        "gradient_norm_percentiles_N": dict(zip(
            ("p1", "p10", "p50", "p90", "p99"),
            np.round(np.percentile(mag[strong], [1, 10, 50, 90, 99]), 3).tolist(), strict=True,
        )) if strong.any() else {},
        "map_minima": {
            "y_mm_min": float(my.min()), "y_mm_max": float(my.max()),
            "x_mm_min": float(mx.min()), "x_mm_max": float(mx.max()),
            "fraction_at_lowest_row": float(np.mean(np.isclose(my, library.ys[0] * 1e3))),
        },
        "caged_nodes_per_map": {
            "min": int(library.caged.sum(axis=(1, 2)).min()),
            "max": int(library.caged.sum(axis=(1, 2)).max()),
        },
        "distinct_gradients_per_node": {
            "mean": float(distinct.mean()) if distinct.size else 0.0,
            "max": int(distinct.max()) if distinct.size else 0,
            "n_maps": int(library.n_maps),
        },
        # Above this actuation the command closes the tendon further than the joint limits allow
        # (θ_A > θ(q_max)): a blocked finger then pushes with the same τ whatever the command.
        "actuation_beyond_joint_limits": float(take_up / hand.actuator_travel),
        "edge_dy": {
            "up": int(np.sum(dy > 1e-12)), "level": int(np.sum(np.abs(dy) <= 1e-12)),
            "down": int(np.sum(dy < -1e-12)),
        },
    }


def contact_evidence(library: EnergyMapLibrary, *, tol: float = 2e-4) -> dict[str, object]:
    """Which links touch the object at the equilibria of a physical library, and whether each
    contact pushes it away from the palm (+y) or toward it: the share of caged (map, position)
    pairs, left finger (the right one mirrors it). ``tol``: contact gap, m."""
    hand = library.hand
    X, Y = np.meshgrid(library.xs, library.ys, indexing="ij")
    p = np.stack([X, Y], axis=-1)[None]
    caged = library.caged
    total = max(int(caged.sum()), 1)
    base, joint, tip = finger_points(hand, LEFT, library.q_left[..., 0], library.q_left[..., 1])
    out: dict[str, object] = {}
    for name, (a, b) in (("proximal", (base, joint)), ("distal", (joint, tip))):
        ab = b - a
        t = np.clip(np.sum((p - a) * ab, axis=-1) / np.sum(ab * ab, axis=-1), 0.0, 1.0)
        normal = p - (a + t[..., None] * ab)  # contact point → object centre
        gap = np.linalg.norm(normal, axis=-1) - hand.link_half_thickness - library.object_radius
        touch = caged & (gap < tol)
        out[name] = {
            "touches": float(touch.sum() / total),
            "pushes_away_from_palm": float((touch & (normal[..., 1] > 1e-6)).sum() / total),
            "pushes_toward_palm": float((touch & (normal[..., 1] < -1e-6)).sum() / total),
        }
    return out


def analyse(*, full: bool = False, progress: bool = False) -> dict[str, object]:
    """The whole analysis as a JSON-ready dict (``progress``: status lines on stderr; the
    model variants each build a library the first time)."""
    status = Status(progress)
    out: dict[str, object] = {
        "defaults": {"node_mm": DEFAULT_NODE_STEP * 1e3,
                     "epsilon_deg": math.degrees(DEFAULT_EPSILON),
                     "min_gradient_N": DEFAULT_MIN_GRADIENT},
        "radii": {}, "sensitivity": {}, "model_variants": {},
    }
    for r in RADII_MM:
        status(f"R = {r:g} mm: library, gradient and flow graphs, evidence")
        lib = load_library(r)
        g = EnergyGradientGraph.from_library(lib)
        flow = EnergyGradientGraph.from_flow(lib)
        out["radii"][f"{r:g}"] = {
            "gradient_graph": g.statistics(),
            "flow_graph": flow.statistics(),
            "evidence": evidence(lib, g),
            "contacts_left_finger": contact_evidence(lib),
        }
    for r in RADII_MM if full else RADII_MM[:1]:
        status(f"R = {r:g} mm: ε and node-spacing sweeps")
        lib = load_library(r)
        out["sensitivity"][f"{r:g}"] = {
            "epsilon_deg": {f"{e:g}": _brief(EnergyGradientGraph.from_library(
                lib, epsilon=math.radians(e))) for e in EPSILONS_DEG},
            "node_mm": {f"{s:g}": _brief(EnergyGradientGraph.from_library(
                lib, node_step=s * 1e-3)) for s in NODE_MM},
        }
    variants = {
        "servo_spring_actuators": {"actuator_model": "servo_spring"},
        "no_joint_springs": {"joint_springs": False},
        # What the recordings changed: fingers that never lean outward, and the first estimate
        # of the base joints (100 mm apart) on top of that (HandParams.t42_parallel_estimate).
        "no_outward_lean": {"proximal_min_angle": 0.0},
        "parallel_estimate": {"proximal_min_angle": 0.0, "base_half_separation": 0.050},
        # Diagnostic, not a proposed value: the paper's "linear springs around their commanded
        # setpoints" with a torque limit so high (1 kN·m) that the servo never saturates.
        "servo_spring_never_saturating": {"actuator_model": "servo_spring",
                                          "actuator_torque": 1e3},
        # a = 1 commands exactly the tendon take-up of a finger at its joint limits.
        "travel_to_joint_limits": {"actuator_travel": _take_up(HandParams.t42())},
    }
    for k, (name, change) in enumerate(variants.items()):
        status(f"model variant {k + 1}/{len(variants)}: {name}")
        hand = HandParams.t42().replace(**change)
        lib = load_library(RADII_MM[0], hand=hand)
        g = EnergyGradientGraph.from_library(lib)
        ev = evidence(lib, g)
        out["model_variants"][name] = {
            "change": change, **_brief(g),
            "distinct_gradients_per_node": ev["distinct_gradients_per_node"],
            "upward_gradient_fraction": ev["upward_gradient_fraction"],
            "direction_coverage": ev["direction_coverage"],
            "map_minima": ev["map_minima"],
        }
    return out
