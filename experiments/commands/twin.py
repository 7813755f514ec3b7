"""``t42 twin-gap``: where the MuJoCo twin and the energy model agree, and where they do not.

Pinned-object force checks at random caged (position, actuation) pairs, friction off — once
with the fingers passing through each other in both (the energy model without its finger–finger
contact), once with them colliding in both — and the share of the separable energy model's
caged equilibria whose fingers pass through each other (what its contact model resolves).
The success gap of the agents is ``t42 compare --backend sim mujoco mujoco-frictionless``.
"""

from __future__ import annotations

import argparse
import json

from experiments.inputs import grid_mm, positive_int, radius_mm, random_seed


def _stats(checks: list) -> dict[str, object]:
    import numpy as np

    if not checks:
        return {"n": 0}
    ang = np.abs([c.angle_deg for c in checks])
    rel = np.abs([c.ratio - 1.0 for c in checks])
    dq = np.array([c.q_error_deg for c in checks])
    return {"n": len(checks), "angle_deg_median": float(np.median(ang)),
            "angle_deg_max": float(ang.max()), "force_rel_error_median": float(np.median(rel)),
            "force_rel_error_max": float(rel.max()), "finger_angle_deg_max": float(dq.max())}


def _cmd_twin_gap(args: argparse.Namespace) -> int:
    import numpy as np

    from t42_env import EnergyMapLibrary, HandParams, actuation_pairs
    from t42_env.twin.checks import finger_overlap, force_check, sample_caged
    from t42_env.twin.model import TwinParams

    hand = HandParams.t42()
    # The fingers passing through each other, in both: the energy model without its contact.
    separable = hand.replace(finger_contact=False)
    r = args.radius_mm * 1e-3
    rng = np.random.default_rng(args.seed)
    samples = [sample_caged(separable, r, rng, actuation_pairs()) for _ in range(args.samples)]
    apart = [force_check(separable, r, p, a, TwinParams(finger_contacts=False).frictionless())
             for p, a in samples]
    touching = [force_check(hand, r, p, a, TwinParams().frictionless()) for p, a in samples]
    meet = [c for c in touching if c.fingers_touch]
    lib, _ = EnergyMapLibrary.cached(separable, r, grid_spacing=args.grid_mm * 1e-3,
                                     progress=False)
    report = {
        "radius_mm": args.radius_mm, "grid_mm": args.grid_mm, "samples": args.samples,
        "seed": args.seed,
        "no_finger_contact": _stats(apart),
        "with_finger_contact": {
            "fingers_touch_share": len(meet) / len(touching) if touching else 0.0,
            "where_they_touch": _stats(meet),
            "where_they_do_not": _stats([c for c in touching if not c.fingers_touch]),
        },
        "energy_model_finger_overlap": finger_overlap(lib),
    }
    if args.json:
        print(json.dumps(report))
        return 0
    a, w = report["no_finger_contact"], report["with_finger_contact"]
    print(f"no finger contact: γ angle ≤ {a['angle_deg_max']:.2f}°, |F|/|γ| − 1 ≤ "
          f"{a['force_rel_error_max']:.3f}, finger angles ≤ {a['finger_angle_deg_max']:.2f}° "
          f"({a['n']} samples)")
    t = w["where_they_touch"]
    print(f"fingers colliding: they touch in {w['fingers_touch_share']:.0%} of the samples; "
          + (f"there γ angle up to {t['angle_deg_max']:.1f}°, |F|/|γ| − 1 up to "
             f"{t['force_rel_error_max']:.2f}" if t["n"] else "no sample touches"))
    o = report["energy_model_finger_overlap"]
    print(f"energy model: fingers overlap in {o['overlapping_share']:.1%} of "
          f"{o['caged_pairs']} caged (map, node) pairs (deepest "
          f"{1e3 * o['deepest_overlap_m']:.1f} mm)")
    return 0


def register(subparsers: argparse._SubParsersAction, plot_subparsers: argparse._SubParsersAction
             ) -> None:
    """Add ``t42 twin-gap`` (mujoco is imported only when it runs)."""
    p = subparsers.add_parser("twin-gap", help="MuJoCo twin vs energy model: forces on a "
                                               "pinned object, finger overlap")
    p.add_argument("--radius-mm", type=radius_mm, default=18.0, help="object radius, mm (18)")
    p.add_argument("--grid-mm", type=grid_mm, default=1.0,
                   help="grid of the library whose finger overlap is counted, mm (1)")
    p.add_argument("--samples", type=positive_int, default=25,
                   help="random caged (position, actuation) pairs (25)")
    p.add_argument("--seed", type=random_seed, default=0)
    p.add_argument("--json", action="store_true", help="one JSON object")
    p.set_defaults(func=_cmd_twin_gap)
