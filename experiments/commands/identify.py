"""``t42 identify`` (fit the hand to the real recordings) and ``t42 fidelity`` (score it on the
held-out ones), plus ``t42 plot fidelity``."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from experiments.inputs import int_range, output_dir, output_file, radius_mm

if TYPE_CHECKING:
    from t42_env import HandParams
    from t42_env.recordings import Recording

HANDS = ("t42", "parallel")
"""Named hands: the identified T42 and the pre-data parallel-finger estimate."""


def _hand(name: str) -> HandParams:
    from t42_env import HandParams

    return HandParams.t42() if name == "t42" else HandParams.t42_parallel_estimate()


def _recordings(args: argparse.Namespace):  # -> (train, held_out)
    from t42_env.fidelity import usable
    from t42_env.recordings import DEFAULT_HELD_OUT, load_recordings, split_recordings

    recs = load_recordings(args.data)
    held = args.held_out
    if not held:
        names = {r.name for r in recs}
        # A directory holding none of the default held-out runs (another split of the data)
        # is scored whole: every run in it is held out from the fit that made HandParams.t42().
        held = DEFAULT_HELD_OUT if names & set(DEFAULT_HELD_OUT) else sorted(names)
    train, test = split_recordings(recs, held)
    return usable(train), usable(test)


def _writable(path: str | None, flag: str, *, image: bool = False) -> Path | None:
    """Fail before the work, not after it, if ``path`` cannot be written (its directory is
    created if missing)."""
    if path is None:
        return None
    output_dir(Path(path).parent, flag)
    return output_file(path, flag, image=image)


IDENTIFY_OUTPUT = "out/identification.json"
"""``t42 identify``'s default report."""
TWIN_OUTPUT = "out/twin_identification.json"
"""``t42 identify --twin``'s default report."""


def _cmd_identify(args: argparse.Namespace) -> int:
    if args.twin:
        return _cmd_identify_twin(args)
    if args.every is not None:
        raise ValueError("--every sets the twin fit's windows: it applies with --twin only")
    from tqdm.auto import tqdm

    from t42_env.identification import identify

    out = _writable(args.output or IDENTIFY_OUTPUT, "-o/--output")
    train, _ = _recordings(args)
    progress = None if args.no_progress else (
        lambda it: tqdm(it, desc="compliance candidates", unit="hand"))
    result = identify(train, compliance=not args.no_compliance, replay_fit=not args.no_replay,
                      progress=progress,
                      status=None if args.no_progress else (lambda m: print(m, file=sys.stderr)))
    text = json.dumps(result.report, indent=1)
    if out is not None:
        out.write_text(text + "\n")
    if args.json:
        print(text)
    else:
        geo, tr = result.report["geometry"], result.report["transmission"]
        print(f"identified on {len(train)} recordings"
              + (f" → {out}" if out is not None else ""))
        sessions = ", ".join(f"{v * 1e3:.2f}"
                             for v in geo["base_half_separation_by_session_m"].values())
        print(f"  base half-separation b = {geo['base_half_separation_m'] * 1e3:.2f} mm "
              f"(sessions: {sessions})")
        print(f"  proximal outward limit = {math.degrees(geo['proximal_min_angle_rad']):.1f}°")
        for name, t in tr.items():
            print(f"  {name}: r1/r_s = {t['proximal_pulley_over_spool']:.3f}, "
                  f"r2/r_s = {t['distal_pulley_over_spool']:.3f}, "
                  f"rms {t['residual_rms_rad']:.3f} rad over {t['n_rows']} rows")
        if "compliance" in result.report:
            print(f"  compliance: {result.report['compliance']['best']}")
        if "replay" in result.report:
            fit = result.report["replay"]
            best = fit["best"]
            print(f"  by open-loop replay: servo stiffness K = {best['servo_stiffness']:.3f} "
                  f"N·m/rad (load-based {fit['load_based_servo_stiffness']:.3f}), back-drive "
                  f"{best['backdrive_rad_per_count']:.3g} rad per load count (regressed "
                  f"{fit['regressed_backdrive_rad_per_count']:.3g}); replay objective "
                  f"{best['objective']:.3f}")
    return 0


def _cmd_identify_twin(args: argparse.Namespace) -> int:
    """``t42 identify --twin``: the twin's contact parameters by open-loop replay of the
    training runs (:func:`t42_env.twin.identification.fit_twin_by_replay`), compared on the
    held-out ones."""
    for flag, used in (("--no-compliance", args.no_compliance), ("--no-replay", args.no_replay)):
        if used:
            raise ValueError(f"{flag} skips a part of the hand's fit; with --twin the hand is "
                             "HandParams.t42() as identified, and only the twin is fitted")
    from t42_env import HandParams
    from t42_env.twin.identification import TWIN_FIT_EVERY, fit_twin_by_replay
    from t42_env.twin.model import servo_actuator

    out = _writable(args.output or TWIN_OUTPUT, "-o/--output")
    hand = HandParams.t42()
    servo_actuator(hand)
    train, held = _recordings(args)
    report = fit_twin_by_replay(
        hand, train, every=args.every if args.every is not None else TWIN_FIT_EVERY,
        held_out=held or None,
        progress=None if args.no_progress else (lambda m: print(m, file=sys.stderr,
                                                                flush=True)))
    text = json.dumps(report, indent=1)
    if out is not None:
        out.write_text(text + "\n")
    if args.json:
        print(text)
        return 0
    best = report["best"]
    print(f"twin identified by replay on {len(train)} recordings ({report['every_rows']}-row "
          f"windows, {len(report['evaluations'])} evaluations, {report['seconds'] / 60:.1f} "
          f"min) → {out}")
    print(f"  best: pad μ {best['finger_friction']:g}, table μ {best['table_friction']:g}, "
          f"object mass {best['object_mass'] * 1e3:g} g, servo stiffness "
          f"{best['servo_stiffness']:.3f} N·m/rad: replay objective {best['objective']:.3f}"
          + (f" (sourced twin {report['base']['objective']:.3f})" if report["base"] else ""))
    free = report["best_not_at_rest"]
    if free is not None:
        print(f"  lower, but not at rest (refused): pad μ {free['finger_friction']:g}, table μ "
              f"{free['table_friction']:g}, object mass {free['object_mass'] * 1e3:g} g, servo "
              f"stiffness {free['servo_stiffness']:.3f} N·m/rad: replay objective "
              f"{free['objective']:.3f}; {free['at_rest']['moving_share']:.0%} of held starts "
              "still moving")
    if "held_out" in report:
        print_replay(report["held_out"]["scores"], ("persistence", "action_drift", "knn",
                                                    "world", "twin", "twin_base",
                                                    "twin_not_at_rest"))
    return 0


REPLAY_PREDICTORS = ("persistence", "constant_velocity", "action_drift", "knn", "world",
                     "frictionless", "twin")
"""The replay table's rows, in order: the trivial rules, the learned reference, the identified
world (sticking pads), the paper's frictionless flow and (``--twin``) the MuJoCo twin."""


def replay_report(hand: HandParams, train: Sequence[Recording], held: Sequence[Recording], *,
                  twin: bool = False) -> tuple[dict[str, object], list, dict]:
    """Open-loop replay of the held-out runs (:mod:`t42_env.replay`) by every predictor of
    :data:`REPLAY_PREDICTORS` (the rules and the learned reference fitted on ``train``).
    Returns the scores (JSON-ready), the windows and the predictions (for the figure)."""
    from t42_env.dynamics import FlowParams
    from t42_env.replay import (
        ActionDrift,
        NearestNeighbours,
        WorldReplay,
        constant_velocity,
        replay,
        scores_by_start_load,
    )

    drift = ActionDrift(train)
    predictors = {"constant_velocity": constant_velocity, "action_drift": drift,
                  "knn": NearestNeighbours(hand, train), "world": WorldReplay(hand),
                  "frictionless": WorldReplay(hand, FlowParams.frictionless())}
    if twin:
        from t42_env.twin.fidelity import TwinReplay
        from t42_env.twin.model import servo_actuator

        try:
            servo_actuator(hand)
            predictors["twin"] = TwinReplay(hand)
        except ValueError:
            pass  # this hand has no twin (a rigid servo): the table says so by its absence
    windows, predictions, scores = replay(hand, held, predictors)
    scores["by_start_load"] = scores_by_start_load(windows, predictions)
    scores["action_drift_rule_m_per_row"] = drift.as_dict()
    scores["world_params"] = dataclasses.asdict(FlowParams())
    return scores, windows, predictions


def fidelity_report(args: argparse.Namespace) -> dict[str, object]:
    """Scores of each asked-for hand on the held-out recordings, its open-loop replay beside
    the trivial rules, and its graphs' structure."""
    from agents.graph import EnergyGradientGraph
    from t42_env import EnergyMapLibrary
    from t42_env.fidelity import score

    train, held = _recordings(args)
    hands = HANDS if args.hand == "both" else (args.hand,)
    report: dict[str, object] = {"held_out": [r.name for r in held], "hands": {}}
    for name in hands:
        hand = _hand(name)
        if getattr(args, "no_finger_contact", False):
            hand = dataclasses.replace(hand, finger_contact=False)
        s = score(hand, held, every=args.every).as_dict()
        heights = _heights(hand, held)
        graphs = {}
        for r_mm in args.radii_mm:
            lib, _ = EnergyMapLibrary.cached(hand, r_mm * 1e-3, progress=False)
            g = EnergyGradientGraph.from_library(lib)
            sizes = sorted((len(c) for c in g.strongly_connected_components()), reverse=True)
            second = sizes[1] if len(sizes) > 1 else 0
            graphs[f"{r_mm:g}"] = {
                "nodes": g.n_nodes, "edges": g.n_edges, "largest_scc": sizes[0] if sizes else 0,
                "largest_scc_share": sizes[0] / g.n_nodes if g.n_nodes else 0.0,
                "next_scc": second, "ratio_to_next": sizes[0] / second if second else None,
                "top_sccs": sizes[:5],
                "world_state_graphs": world_state_graphs(lib, heights.get("recorded_y_m")),
            }
        replayed, _, _ = replay_report(hand, train, held, twin=getattr(args, "twin", False))
        report["hands"][name] = {"scores": s, "replay": replayed, "graphs": graphs,
                                 "where_the_object_lives": heights}
        if getattr(args, "twin", False):
            report["hands"][name]["twin"] = _twin_scores(hand, held)
    return report


def world_state_graphs(library, band: Sequence[float] | None) -> dict[str, object]:
    """What each world itself can connect: the strongly connected components of its state
    graph over (node, servo pair) — every command within one period's reach, one noise-free
    period each (:meth:`agents.servo_mdp.ServoMDP.components`) — in the identified world
    (sticking pads) and the paper's frictionless flow, with the share of the nodes in ``band``
    (y_min, y_max m: where the recorded object lives) that the largest one visits."""
    from agents.servo_mdp import ServoMDP
    from t42_env.dynamics import FlowParams

    quiet = {"process_noise": 0.0, "observation_noise": 0.0}
    out: dict[str, object] = {}
    for name, params in (("sticking_pads", FlowParams(**quiet)),
                         ("frictionless", FlowParams.frictionless(**quiet))):
        mdp = ServoMDP.build(library, samples=1, params=params)
        out[name] = mdp.components(band=tuple(band) if band else None)
    return out


def _twin_scores(hand: HandParams, held: Sequence[Recording]) -> dict[str, object]:
    """The MuJoCo twin's replay of the held-out motion windows (t42_env.twin.fidelity), or why
    this hand has no twin."""
    from t42_env.twin.model import servo_actuator

    try:
        servo_actuator(hand)
    except ValueError as exc:
        return {"skipped": str(exc)}
    from t42_env.twin.fidelity import twin_motion_scores

    return twin_motion_scores(hand, held)


def _heights(hand: HandParams, recordings: Sequence[Recording], radius: float = 0.0175
             ) -> dict[str, object]:
    """Why the graph connects where it does: the recorded object's heights (m) against the
    heights of the 100 maps' energy minima, and how many maps push the object away from the
    palm (γ_y > 0) at the recorded positions, for the recordings' object closest to 18 mm."""
    import numpy as np

    from t42_env import EnergyMapLibrary

    pts = [r.object_xy for r in recordings if abs(r.object_radius - radius) < 1e-6]
    if not pts:
        return {}
    real = np.concatenate(pts)
    lib, _ = EnergyMapLibrary.cached(hand, radius)
    energy = np.where(np.isfinite(lib.energy), lib.energy, np.inf).reshape(lib.n_maps, -1)
    k = np.argmin(energy, axis=1)
    has = np.isfinite(energy[np.arange(lib.n_maps), k])
    minima_y = np.repeat(lib.ys[None], lib.xs.size, axis=0).ravel()[k[has]]
    inside = lib.contains(real)
    sample = real[inside][:: max(1, int(inside.sum()) // 500)]
    up = [float(np.mean(lib.gamma_all(p)[:, 1] > 0)) for p in sample]
    return {
        "object_radius_m": radius,
        "recorded_y_m": [float(np.percentile(real[:, 1], 1)), float(np.percentile(real[:, 1], 99))],
        "map_minima_y_m": [float(minima_y.min()), float(minima_y.max())] if has.any() else None,
        "maps_pushing_away_from_palm_median_share": float(np.median(up)) if up else None,
        "maps_pushing_away_from_palm_p90_share": float(np.percentile(up, 90)) if up else None,
    }


def _cmd_fidelity(args: argparse.Namespace) -> int:
    out = _writable(args.output, "-o/--output")
    report = fidelity_report(args)
    if out is not None:
        out.write_text(json.dumps(report, indent=1) + "\n")
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"held out: {', '.join(report['held_out'])}")
    for name, r in report["hands"].items():
        s = r["scores"]
        ae = s["motion"].get("action_effect", {}).get("all", {})
        fl = s["motion"].get("flow", {}).get("all", {})
        print(f"{name}: caged {s['caged_share']:.3f} of {s['n_positions']} positions; finger "
              f"angles median {s['finger_angle_median_all_deg']:.1f}°; direction x/y: "
              f"action effect {ae.get('x')}/{ae.get('y')}, flow {fl.get('x')}/{fl.get('y')}")
        for r_mm, g in r["graphs"].items():
            print(f"   {r_mm} mm graph: {g['nodes']} nodes, largest SCC {g['largest_scc']} "
                  f"({g['largest_scc_share']:.2f}), next {g['next_scc']}")
            for world, w in g["world_state_graphs"].items():
                band = w.get("band_node_share_in_largest_scc")
                print(f"     {world} state graph: largest SCC {w['largest_scc_states']} of "
                      f"{w['states']} (node, pair) states, {w['largest_scc_node_share']:.2f} of "
                      f"the nodes" + (f", {band:.2f} of the recorded band's" if band is not None
                                      else ""))
        print_replay(r["replay"])
        if "twin" in r and "direction" in r["twin"]:
            t, d = r["twin"], r["twin"]["direction"]["all"]
            print(f"   MuJoCo twin: direction x/y {d['x']}/{d['y']} over {t['n_windows']} "
                  f"windows; displacement error median {t['displacement_error_median_mm']} mm; "
                  f"caged at the end {t['caged_at_end_share']}")
    return 0


def print_replay(scores: dict[str, object], names: Sequence[str] = REPLAY_PREDICTORS) -> None:
    """The replay table: per horizon, each predictor's (of ``names``, those present) median /
    p90 error (mm), its ratio to persistence, the share of windows it beats persistence in,
    false drops, directions."""
    for h, row in scores["horizons"].items():
        rules = row["trivial_rules"]
        print(f"   open-loop replay, {h} s ({row['n_windows']} windows; trivial rules' "
              f"direction x / y {rules['x']:.2f} / {rules['y']:.2f}):")
        for name in names:
            if name not in row:
                continue
            p = row[name]
            d = p["direction"]
            print(f"     {name:18s} {p['median_mm']:6.2f} mm (p90 {p['p90_mm']:5.1f})  "
                  f"×{p['ratio_to_persistence']:.2f}  beats persistence "
                  f"{p['beats_persistence']:.2f}  false drops {p['false_drops']:.3f}  "
                  f"direction {d['x']:.2f} / {d['y']:.2f}")
    split = scores.get("by_start_load", {"bins": []})
    bins = split["bins"]
    if bins and "world" in bins[0]:
        print(f"   the world at {split['horizon_s']:g} s by the start's summed servo load:")
        for b in bins:
            lo, hi = b["load_counts"]
            print(f"     {lo:5.0f}–{hi:5.0f} counts ({b['n_windows']} windows): real moved "
                  f"{b['real_displacement_median_mm']:.2f} mm, world error "
                  f"{b['world']['median_mm']:.2f} mm, beats persistence "
                  f"{b['world']['beats_persistence']:.2f}")


def _cmd_plot_fidelity(args: argparse.Namespace) -> int:
    from experiments.fidelity_figure import plot_fidelity

    out = _writable(args.output, "-o/--output", image=True)
    train, held = _recordings(args)
    reference = None if args.hand == "parallel" else _hand("parallel")
    print(plot_fidelity(_hand(args.hand), train + held, out, radius=args.radius_mm * 1e-3,
                        reference=reference))
    return 0


def _cmd_plot_replay(args: argparse.Namespace) -> int:
    from experiments.fidelity_figure import plot_replay

    out = _writable(args.output, "-o/--output", image=True)
    train, held = _recordings(args)
    _, windows, predictions = replay_report(_hand(args.hand), train, held)
    print(plot_replay(windows, predictions, out))
    return 0


def _data_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", default=None,
                   help="directory of the recordings (default: $T42_DATA_DIR or "
                        "../shared/data/t42-real next to the repository)")
    p.add_argument("--held-out", nargs="+", default=None, metavar="NAME",
                   help="recordings kept out of the fit and scored (file stems; default: "
                        "t42_env.recordings.DEFAULT_HELD_OUT, or every recording of --data "
                        "if it holds none of those)")


def register(sub: argparse._SubParsersAction, plot_sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify", help="fit the hand model to the real recordings (JSON)")
    _data_options(p)
    p.add_argument("-o", "--output", default=None,
                   help=f"where to write the report (JSON; default {IDENTIFY_OUTPUT}, with "
                        f"--twin {TWIN_OUTPUT})")
    p.add_argument("--twin", action="store_true",
                   help="fit the MuJoCo twin's pad and table friction, object mass and servo "
                        "stiffness by open-loop replay instead (≈ 30 min), and compare it on "
                        "the held-out runs")
    p.add_argument("--every", type=int_range(1), default=None, metavar="ROWS",
                   help="with --twin: recorder rows between the training windows' starts "
                        "(default 150, 15 s)")
    p.add_argument("--no-compliance", action="store_true",
                   help="skip the (minutes-long) spring search")
    p.add_argument("--no-replay", action="store_true",
                   help="skip the (minutes-long) servo-stiffness fit by open-loop replay")
    p.add_argument("--json", action="store_true", help="print the whole report")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_identify)

    p = sub.add_parser("fidelity", help="how well the model predicts the held-out recordings")
    _data_options(p)
    p.add_argument("--hand", choices=(*HANDS, "both"), default="both",
                   help="the identified T42, the pre-data parallel estimate, or both (default)")
    p.add_argument("--radii-mm", type=radius_mm, nargs="+", default=[18.0, 22.0, 27.0],
                   help="object radii whose gradient graphs are analysed (mm)")
    p.add_argument("--every", type=int_range(1), default=1, help="score every k-th row (1)")
    p.add_argument("--twin", action="store_true",
                   help="also replay the motion windows on the MuJoCo twin (≈ 1 min)")
    p.add_argument("--no-finger-contact", action="store_true",
                   help="the hands without finger-finger contact (the separable model: "
                        "HandParams.finger_contact=False; the identified hand has it, the "
                        "parallel estimate does not)")
    p.add_argument("-o", "--output", default=None, help="also write the report here (JSON)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_fidelity)

    p = plot_sub.add_parser("fidelity", help="real positions over the model's caged workspace "
                                             "and its largest SCCs")
    _data_options(p)
    p.add_argument("--hand", choices=HANDS, default="t42")
    p.add_argument("--radius-mm", type=radius_mm, default=17.5,
                   help="object radius of the drawn workspace, mm (cyl35: 17.5)")
    p.add_argument("-o", "--output", default="out/fidelity.png")
    p.set_defaults(func=_cmd_plot_fidelity)

    p = plot_sub.add_parser("replay", help="recorded vs open-loop replayed object tracks of the "
                                           "held-out runs")
    _data_options(p)
    p.add_argument("--hand", choices=HANDS, default="t42")
    p.add_argument("-o", "--output", default="out/replay.png")
    p.set_defaults(func=_cmd_plot_replay)
