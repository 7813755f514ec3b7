"""``t42 calibrate`` and ``t42 hil``: the hardware layer from the command line.

``t42 calibrate --port /dev/ttyUSB0 --camera 0 -o t42_calibration.json`` finds the servo limits
(close until a current threshold) and checks the camera's marker layout, then saves the
calibration the backend loads. ``--emulated`` runs the same procedure on the emulated hand.
``t42 hil --emulated --episodes N [--json]`` runs a policy on the emulated hand through the real
Dynamixel SDK and ArUco tracking and prints success rate, tracking error and bus statistics;
it exits 1 if an episode ended in a hardware fault, and tells lost tracking
("lost_tracking") from a drop ("dropped") in the statuses.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys

from experiments.inputs import (
    camera,
    error_text,
    float_range,
    int_range,
    output_file,
    positive_int,
    radius_mm,
    random_seed,
)

MAX_BLUR_PX = 20.0  # ArUco already loses every frame of the synthetic camera at 6 px
"""``--blur`` bound, px: well past the blur at which no marker is found."""
MAX_JITTER_PX = 50.0
"""``--jitter`` bound, px (the object marker's side is ≈ 44 px)."""
EXIT_HARDWARE_FAULT = 1
"""``t42 hil``'s status when an episode ended in a servo or bus fault (the report is printed)."""


def _library(radius_mm: float, progress: bool, synthetic: bool = False):  # -> EnergyMapLibrary

    if synthetic:
        from t42_env.testing import attractor_library

        return attractor_library(object_radius=radius_mm / 1000.0)

    from experiments.inputs import load_library

    return load_library(radius_mm, progress=progress)


def _calibrate(args: argparse.Namespace) -> int:
    from hardware.calibration import Calibration, check_layout, find_servo_limits
    from hardware.servos import HardwareError, ServoLimits, T42Servos
    from hardware.tracker import ArucoTracker, MarkerLayout

    out = output_file(args.output, "-o")  # before the sweep, so a calibration is never lost
    if not args.emulated and args.port is None:
        raise ValueError("--port is required (e.g. /dev/ttyUSB0), or use --emulated")
    closing = tuple(args.closing)
    layout = MarkerLayout()
    with contextlib.ExitStack() as stack:
        try:
            if args.emulated:
                from hardware.emulated import EmulatedHand

                hand = stack.enter_context(EmulatedHand(_library(args.radius_mm, False,
                                                                 args.synthetic),
                                                        seed=args.seed))
                port, latency = hand.port_name, 50.0
            else:
                port, latency = args.port, 16.0
            wide = (ServoLimits(0, 4095), ServoLimits(0, 4095))
            # The port first: a missing bus is reported before the camera is touched.
            servos = stack.enter_context(T42Servos(
                port, ids=tuple(args.ids), baudrate=args.baud, model_number=args.model,
                limits=wide, current_limit=args.current_limit, latency_ms=latency))
            camera = None
            if args.emulated:
                camera = hand.camera
            elif args.camera is not None:
                from hardware.backend import open_camera

                camera = open_camera(args.camera)
                stack.callback(camera.release)
            left, right = find_servo_limits(servos, closing=closing, step=args.step,
                                            taut_current=args.taut_current,
                                            stall_current=args.stall_current)
            report: dict[str, object] = {
                "limits": {"left": vars(left.limits), "right": vars(right.limits)},
                "sweep_points": [int(left.positions.size), int(right.positions.size)],
            }
            if camera is not None:
                ok, frame = camera.read()
                if not ok:
                    raise ValueError(f"camera {args.camera!r} delivered no frame (--camera)")
                report["camera"] = check_layout(ArucoTracker(layout), frame)
        except HardwareError as exc:
            raise ValueError(str(exc)) from exc
    calib = Calibration(limits=(left.limits, right.limits), ids=tuple(args.ids),
                        baudrate=args.baud, model_number=args.model,
                        current_limit=args.current_limit, layout=layout,
                        notes="emulated rig" if args.emulated else f"port {port}")
    try:
        report["saved"] = str(calib.save(out))
    except OSError as exc:
        # The sweep is done: print what it found so nothing is lost, then fail.
        report["saved"] = None
        report["calibration"] = calib.to_dict()
        print(json.dumps(report, indent=1, default=str))
        raise ValueError(f"-o {args.output}: calibration not saved ({error_text(exc)}); it is "
                         "printed above") from exc
    print(json.dumps(report, indent=1, default=str))
    return 0


def _hil(args: argparse.Namespace) -> int:
    from experiments.hil import run_hil
    from hardware.servos import HardwareError

    if not args.emulated:
        raise ValueError("`t42 hil` runs on the emulated hand (--emulated); on a real rig use "
                         "`import hardware` and gym.make('T42Caging-v0', backend='hardware', "
                         "port=..., camera=...)")
    if args.fault_at is not None and not (0 <= args.fault_at[0] < args.episodes
                                          and 0 <= args.fault_at[1] < args.max_steps):
        raise ValueError(f"--fault-at {args.fault_at[0]} {args.fault_at[1]}: EPISODE must be in "
                         f"[0, {args.episodes}) (--episodes {args.episodes}) and STEP in "
                         f"[0, {args.max_steps}) (--max-steps {args.max_steps})")
    if args.synthetic and args.plant == "mujoco":
        raise ValueError("--plant mujoco with --synthetic: the MuJoCo twin simulates the "
                         "physical hand, which a synthetic library does not describe (every "
                         "frame would be lost); use --plant flow, or drop --synthetic")
    lib = _library(args.radius_mm, not args.json, args.synthetic)
    try:
        report = run_hil(
            lib, episodes=args.episodes, seed=args.seed, policy=args.policy,
            goal_tolerance=args.tolerance_mm / 1000.0, max_steps=args.max_steps,
            drop_rate=args.drop_rate, corrupt_rate=args.corrupt_rate, noise_sigma=args.noise,
            blur_sigma=args.blur, jitter_px=args.jitter,
            fault_at=tuple(args.fault_at) if args.fault_at else None,
            object_mode=args.object,
            # The twin is the default world: a world the planner was not built from. A synthetic
            # library has no physical hand for it, so it keeps the energy flow.
            plant=args.plant or ("flow" if args.synthetic else "mujoco"),
            unrestricted=args.unrestricted,
        )
    except HardwareError as exc:
        raise ValueError(str(exc)) from exc
    if args.json:
        print(json.dumps(_finite(report)))
    else:
        _print_hil(report)
    if report["frames"] and report["frames_lost"] == report["frames"]:
        # Nothing was tracked: the success rate above measures nothing (printed all the same).
        raise ValueError(f"every one of the {report['frames']} camera frames was lost: the "
                         f"tracker never saw the object (--noise {args.noise:g}, --blur "
                         f"{args.blur:g}, --jitter {args.jitter:g} px)")
    if report["faults"]:
        print(f"t42 hil: hardware fault in {len(report['faults'])} episode(s): "
              f"{report['faults'][0]}", file=sys.stderr)
        return EXIT_HARDWARE_FAULT
    return 0


def _print_hil(report: dict) -> None:
    bus = report["bus"]
    lines = [
        f"policy {report['policy']}, {report['episodes']} episodes (seed {report['seed']})",
        f"success rate {report['success_rate']:.2f} (same tasks in pure simulation: "
        f"{report['sim_success_rate']:.2f}); outcomes {report['statuses']}",
        f"tracking error median {report['tracking_error_mm']:.3f} mm, 95th percentile "
        f"{report['tracking_error_p95_mm']:.3f} mm over {report['frames']} frames "
        f"({report['frames_lost']} lost)",
        f"bus: {bus['transactions']} transactions, {bus['retries']} retries, "
        f"{bus['timeouts']} timeouts, {bus['corrupt']} corrupt, {bus['hardware_faults']} "
        f"hardware faults, {bus['failures']} failures; emulator dropped "
        f"{bus['emulator_dropped']}, corrupted {bus['emulator_corrupted']}",
    ]
    for fault in report["faults"]:
        lines.append(f"fault: {fault}")
    print("\n".join(lines))


def _finite(v: object) -> object:
    """The report with NaN replaced by None (JSON has no NaN)."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def register(sub: argparse._SubParsersAction, plot_sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser("calibrate", help="find servo limits and check the camera markers")
    c.add_argument("--port", help="serial port of the servo bus, e.g. /dev/ttyUSB0")
    c.add_argument("--camera", type=camera, default=None,
                   help="camera index (≥ 0) or path (omit: servos only)")
    c.add_argument("--emulated", action="store_true", help="calibrate the emulated hand")
    c.add_argument("-o", "--output", default="t42_calibration.json", help="calibration file")
    c.add_argument("--ids", type=int_range(0, 252), nargs=2, default=[1, 2],
                   metavar=("LEFT", "RIGHT"))
    c.add_argument("--closing", type=int, choices=(1, -1), nargs=2, default=[1, -1],
                   metavar=("LEFT", "RIGHT"),
                   help="+1 if a finger closes toward higher encoder ticks, else -1")
    c.add_argument("--baud", type=int, default=1_000_000, help="bus baud rate, bit/s")
    c.add_argument("--model", type=int, default=1020, help="expected model number (XM430-W350)")
    c.add_argument("--current-limit", type=int, default=350,
                   help="servo Current Limit, counts (XM430: 2.69 mA each)")
    c.add_argument("--step", type=int_range(1, 512), default=32,
                   help="sweep step, ticks (1–512; the direction comes from --closing)")
    c.add_argument("--taut-current", type=positive_int, default=8,
                   help="tendon-taut threshold, counts")
    c.add_argument("--stall-current", type=positive_int, default=250,
                   help="closed threshold, counts")
    c.add_argument("--radius-mm", type=radius_mm, default=18.0, help="object radius (emulated)")
    c.add_argument("--seed", type=random_seed, default=0)
    c.add_argument("--synthetic", action="store_true",
                   help="emulated hand on a synthetic attractor library (no energy model)")
    c.set_defaults(func=_calibrate)

    h = sub.add_parser("hil", help="hardware-in-the-loop episodes on the emulated hand "
                                   "(exit 1 after a hardware fault)")
    h.add_argument("--emulated", action="store_true", help="use the emulated hand (required)")
    h.add_argument("--episodes", type=positive_int, default=3, help="number of episodes")
    h.add_argument("--seed", type=random_seed, default=0)
    from agents.registry import BASELINES  # the agents t42 compare knows, by the same names

    h.add_argument("--policy", choices=BASELINES, default="mdp-servo",
                   help="agent (mdp-servo, the best planner; graph is the paper's); one "
                        "without an action of its own gives up")
    h.add_argument("--unrestricted", action="store_true",
                   help="any caged goal instead of goals reachable in the energy world (as "
                        "t42 compare --world-reachable draws them)")
    h.add_argument("--radius-mm", type=radius_mm, default=18.0, help="object radius (mm)")
    h.add_argument("--tolerance-mm", type=float_range(0.0, 100.0, unit="mm", high_open=True),
                   default=3.0, help="success radius (mm)")
    h.add_argument("--max-steps", type=positive_int, default=80, help="actions per episode")
    rate = float_range(0.0, 0.5, low_open=False, high_open=True)
    h.add_argument("--drop-rate", type=rate, default=0.0,
                   help="chance a servo reply is lost, [0, 0.5)")
    h.add_argument("--corrupt-rate", type=rate, default=0.0,
                   help="chance a servo reply is corrupted, [0, 0.5)")
    # Bounded to what a camera can mean: a grey level is 0–255, and the markers are lost long
    # before the blur or the jitter reaches the bound.
    h.add_argument("--noise", type=float_range(0.0, 255.0, unit="grey levels", low_open=False),
                   default=2.0, help="camera pixel noise σ, grey levels (0–255)")
    h.add_argument("--blur", type=float_range(0.0, MAX_BLUR_PX, unit="px", low_open=False),
                   default=0.6, help=f"camera blur σ, px (0–{MAX_BLUR_PX:g})")
    h.add_argument("--jitter", type=float_range(0.0, MAX_JITTER_PX, unit="px", low_open=False),
                   default=0.5, help=f"marker corner jitter σ, px (0–{MAX_JITTER_PX:g})")
    h.add_argument("--fault-at", type=int, nargs=2, metavar=("EPISODE", "STEP"),
                   help="inject a servo overload error at this episode and step (from 0)")
    h.add_argument("--object", choices=("marker", "circle"), default="marker",
                   help="track the object's ArUco marker or (circle) the bare cylinder")
    h.add_argument("--synthetic", action="store_true",
                   help="synthetic attractor library instead of the physical energy maps")
    h.add_argument("--plant", choices=("flow", "mujoco"), default=None,
                   help="object physics of the emulated hand: the MuJoCo twin (mujoco, the "
                        "default) or the energy flow the planner plans on (flow, the default "
                        "and the only one with --synthetic)")
    h.add_argument("--json", action="store_true", help="print one JSON object")
    h.set_defaults(func=_hil)
