"""``diffik run``: the controller in a MuJoCo loop, with its summary, figures and video.

Level 1 moves the ``tip`` site to the target (planar scenes: x, y; other scenes: the
full pose, the orientation held at the start pose's); level 2 asks the joints for
``q_des`` under ``--mask`` (the seed's levels). Both levels use the feedback rate
``--rate`` [1/s] (per-step gain ``rate * dt``); hard limits: joint ranges and the scene's
velocity limits.

Examples::

    diffik run                                    # planar3, the seed's target (3, 3)
    diffik run --mode actuated --out out/run      # servos + physics; log and figures
    diffik run --trajectory circle --center 6,0 --radius 2 --period 4 --duration 8
    diffik run --trajectory line --waypoints "3,3;6,-2;9,3" --speed 2
    diffik run --scene arm7 --target 0.5,0.2,0.6 --json
    diffik run --video out/run.mp4

Exit status: 0 converged, 1 ran but did not converge, 2 bad arguments or an error.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from .common import CLIError, parse_vector

MODES = ("kinematic", "actuated")
TRAJECTORIES = ("fixed", "circle", "line")
#: The seed's target (planar scenes).
SEED_TARGET = (3.0, 3.0)
#: Default target offset from the start tip on non-planar scenes [m].
SPATIAL_OFFSET = (0.0, 0.2, -0.1)


def register(subparsers: Any) -> None:
    """Add the ``run`` subcommand."""
    p = subparsers.add_parser(
        "run",
        help="run the controller in a MuJoCo loop (the main job)",
        description=(__doc__ or "").replace("``", ""),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scene", default="planar3", help="scene name or MJCF path (default planar3)")
    p.add_argument(
        "--target",
        help="fixed target x,y (planar) or x,y,z [m]; default 3,3 on planar scenes, the start "
        f"tip + {SPATIAL_OFFSET} otherwise; also the end of the default line",
    )
    p.add_argument("--trajectory", choices=TRAJECTORIES, default="fixed", help="default fixed")
    p.add_argument("--center", help="circle center [m] (default: 6,0 planar, start tip otherwise)")
    p.add_argument("--radius", type=float, help="circle radius [m] (default 2 planar, 0.1 else)")
    p.add_argument("--period", type=float, default=4.0, help="circle period [s] (default 4)")
    p.add_argument(
        "--waypoints", help='line waypoints "x,y;x,y;..." [m] (default: the start tip, --target)'
    )
    p.add_argument("--speed", type=float, help="line peak speed [m/s] (default 2 planar, 0.2)")
    p.add_argument("--solver", default="hdaqp", help="backend (diffik solvers lists them)")
    p.add_argument("--mode", choices=MODES, default="kinematic", help="default kinematic")
    p.add_argument("--duration", type=float, default=3.0, help="simulated time [s] (default 3)")
    p.add_argument("--dt", type=float, default=1e-3, help="control period [s] (default 0.001)")
    p.add_argument("--rate", type=float, default=10.0, help="feedback rate [1/s] (default 10)")
    p.add_argument("--q0", help="start joints [rad] (default: keyframe 'home' if any, else 0)")
    p.add_argument(
        "--allow-outside-range",
        action="store_true",
        help="accept a --q0 outside the joint ranges (the controller brings it back)",
    )
    p.add_argument("--q-des", help="level-2 joint targets [rad] (default: 0 planar, q0 else)")
    p.add_argument("--mask", help="level-2 mask of 0/1 per joint (default all 1)")
    p.add_argument(
        "--formulation", choices=("seed", "masked"), default="seed", help="level 2 (default seed)"
    )
    p.add_argument(
        "--no-velocity-limit", action="store_true", help="drop the velocity limit (the pitfall)"
    )
    p.add_argument("--tol", type=float, default=1e-3, help="converged: tip error [m] (1e-3)")
    p.add_argument("--vtol", type=float, default=1e-3, help="converged: |v| [rad/s] (1e-3)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead")
    p.add_argument("--out", type=Path, help="write log.npz, log.csv, summary.json, figures")
    p.add_argument("--video", type=Path, help="render the run to FILE (.mp4 or .gif)")
    p.add_argument("--viewer", action="store_true", help="replay in MuJoCo's passive viewer")
    p.set_defaults(func=run)


def _vec(text: str | None, name: str, n: int) -> np.ndarray | None:
    return None if text is None else parse_vector(text, name, n)


def _positive(value: float | None, name: str) -> None:
    if value is not None and not (np.isfinite(value) and value > 0):
        raise CLIError(f"{name}: expected a positive number, got {value!r}")


def _start(model: mujoco.MjModel, args: argparse.Namespace) -> np.ndarray:
    q0 = _vec(args.q0, "--q0", model.nq)
    if q0 is not None:
        return q0
    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "home")
    return model.key_qpos[key].copy() if key >= 0 else np.zeros(model.nq)


def _trajectory(args: argparse.Namespace, planar: bool, tip0: np.ndarray, rot0: Any) -> Any:
    from ..trajectories import CircleTrajectory, FixedTarget, LineTrajectory

    n = 2 if planar else 3
    pad = (lambda v: np.append(v, 0.0)) if planar else (lambda v: v)
    target = _vec(args.target, "--target", n)
    if target is None:
        target = np.array(SEED_TARGET) if planar else tip0 + np.array(SPATIAL_OFFSET)
    target = pad(target)
    if args.trajectory == "fixed":
        return FixedTarget(target, rot0)
    if args.trajectory == "circle":
        center = _vec(args.center, "--center", n)
        center = pad(center) if center is not None else (np.array([6.0, 0, 0]) if planar else tip0)
        radius = args.radius if args.radius is not None else (2.0 if planar else 0.1)
        return CircleTrajectory(center, radius, args.period, orientation=rot0)
    if args.waypoints is None:
        points = [tip0, target]
    else:
        parts = [s for s in args.waypoints.split(";") if s.strip()]
        points = [pad(parse_vector(s, "--waypoints", n)) for s in parts]
        if len(points) < 2:
            raise CLIError(f"--waypoints: expected at least 2 points, got {args.waypoints!r}")
    speed = args.speed if args.speed is not None else (2.0 if planar else 0.2)
    return LineTrajectory(points, speed, orientation=rot0)


def build(model: mujoco.MjModel, args: argparse.Namespace) -> tuple[Any, np.ndarray, Any]:
    """The controller (levels and targets bound), start joints ``q0``, joint target."""
    from ..controller import Controller, default_limits, is_planar, seed_levels
    from ..trajectories import JointTarget

    for value, name in ((args.period, "--period"), (args.radius, "--radius")):
        _positive(value, name)
    for value, name in ((args.speed, "--speed"), (args.duration, "--duration")):
        _positive(value, name)
    _positive(args.tol, "--tol")
    _positive(args.vtol, "--vtol")
    _positive(args.dt, "--dt")
    _positive(args.rate, "--rate")
    if args.rate * args.dt > 1.0:
        raise CLIError(
            f"--rate: rate * dt must be at most 1 (a per-step gain), got {args.rate!r} * "
            f"{args.dt!r} = {args.rate * args.dt:g}"
        )
    planar = is_planar(model)
    q0 = _start(model, args)
    if not args.allow_outside_range:
        from ..simulation import check_in_range

        check_in_range(model, q0, "--q0", "add --allow-outside-range to let the loop bring it back")
    tip, joints = seed_levels(model, args.dt, args.rate, formulation=args.formulation)
    limits = default_limits(model)
    if args.no_velocity_limit:
        limits = [lim for lim in limits if type(lim).__name__ != "VelocityLimit"]
    controller = Controller(model, [[tip], [joints]], args.dt, args.solver, limits)
    data = controller.configuration.data
    controller.configuration.update(q0)
    tip0 = data.site_xpos[controller.site_id].copy()
    rot0 = None if planar else data.site_xmat[controller.site_id].reshape(3, 3).copy()
    controller.bind(tip, _trajectory(args, planar, tip0, rot0))
    q_des = _vec(args.q_des, "--q-des", model.nq)
    q_des = q_des if q_des is not None else (np.zeros(model.nq) if planar else q0)
    mask = _vec(args.mask, "--mask", model.nv)
    if mask is not None and not np.all((mask == 0.0) | (mask == 1.0)):
        raise CLIError(f"--mask: mask must be {model.nv} values, each 0 or 1, got {args.mask!r}")
    joint_target = JointTarget(q_des, np.ones(model.nv) if mask is None else mask)
    controller.bind(joints, joint_target)
    return controller, q0, joint_target


def run(args: argparse.Namespace) -> int:
    """Run, print the summary (or JSON), write the requested files."""
    from ..run_log import summarize
    from ..scenes import load_scene
    from ..simulation import simulate
    from ..video import has_display

    if args.viewer and not has_display():
        raise CLIError("--viewer needs a display: neither DISPLAY nor WAYLAND_DISPLAY is set")
    if args.video is not None and args.video.suffix.lower() not in (".mp4", ".gif"):
        raise CLIError(f"--video: expected a .mp4 or .gif file, got {str(args.video)!r}")
    model = load_scene(args.scene)
    controller, q0, joint_target = build(model, args)
    traj = controller.target_trajectory
    meta = {
        "scene": str(args.scene),
        "rate": args.rate,
        "duration": args.duration,
        "q0": q0.tolist(),
        "trajectory": traj.describe() if traj is not None else None,
        "levels": [[type(t).__name__ for t in level] for level in controller.levels],
        "limits": list(controller.limit_names),
        "formulation": args.formulation,
        "q_des": joint_target.q_des.tolist(),
        "mask": joint_target.mask.tolist(),
    }
    log = simulate(controller, args.duration, args.mode, q0, meta, args.allow_outside_range)
    summary = summarize(log, model, args.tol, args.vtol, moving=traj is not None and traj.moving)
    result = summary.to_dict()
    result.update(
        scene=str(args.scene),
        mode=args.mode,
        final_q=log.q[-1].tolist(),
        controller_time_per_1000_steps=1000.0 * summary.controller_time / summary.steps,
    )
    result["files"] = [str(f) for f in _write(args, model, log, result)]
    if args.json:
        print(json.dumps(result))
    else:
        print(_text(result, controller))
    if args.viewer:
        _replay(model, log)
    return 0 if summary.converged else 1


def _write(
    args: argparse.Namespace, model: mujoco.MjModel, log: Any, result: dict[str, Any]
) -> list[Path]:
    files: list[Path] = []
    if args.out is not None:
        from ..run_figures import write_run_figures

        args.out.mkdir(parents=True, exist_ok=True)
        files += [log.save(args.out / "log.npz"), log.save(args.out / "log.csv")]
        (args.out / "summary.json").write_text(json.dumps(result, indent=2) + "\n")
        files.append(args.out / "summary.json")
        names = [f"level {k + 1}" for k in range(log.level_residuals.shape[1])]
        files += write_run_figures(log, model, args.out, names)
    if args.video is not None:
        from ..video import write_video

        args.video.parent.mkdir(parents=True, exist_ok=True)
        files.append(write_video(model, log, args.video))
    return files


def _fmt(x: float | None, unit: str = "") -> str:
    return "n/a" if x is None else f"{x:.3g}{unit}"


def _text(r: dict[str, Any], controller: Any) -> str:
    crit = r["criterion"]
    conv = (
        f"yes, at t = {r['time_to_converge']:.3f} s"
        if r["converged"]
        else f"no (within {r['duration']:.3f} s)"
    )
    still = "" if crit["moving"] else f", |v| < {crit['vtol']:g} rad/s"
    rule = f"tip error < {crit['tol']:g} m{still}"
    levels = ", ".join(
        f"level {k + 1} ({'+'.join(type(t).__name__ for t in lv)}) {_fmt(x)}"
        for k, (lv, x) in enumerate(zip(controller.levels, r["level_residuals"], strict=True))
    )
    units = {"joint_range": "rad", "ctrl_range": "rad"}
    viol = ", ".join(
        f"{k.replace('_', ' ')} {v:.2g} {units.get(k, 'rad/s')}"
        for k, v in r["limit_violations"].items()
    )
    st = r["step_time_us"]
    lines = [
        f"diffik run: {r['scene']}, {r['mode']} mode, solver {r['solver']} "
        f"(backend {r['backend']}), {r['steps']} steps of {controller.dt * 1e3:g} ms",
        f"  final tip error    {_fmt(r['final_error'], ' m')}"
        + (
            f", orientation {_fmt(r['final_orientation_error'], ' rad')}"
            if r["final_orientation_error"] is not None
            else ""
        ),
        f"  converged          {conv} ({rule}, held to the end)",
        f"  level residuals    {levels}",
        f"  limit violations   {viol} (largest {r['max_limit_violation']:.2g})",
        f"  step time          median {st['median']:.0f} us, p99 {st['p99']:.0f} us; "
        f"{r['controller_time_per_1000_steps']:.3f} s of controller time per 1000 steps",
        f"  final q [rad]      {np.array2string(np.array(r['final_q']), precision=6)}",
    ]
    if r["fallbacks"]:
        lines.append(f"  fallbacks          {r['fallbacks']} steps")
    if r["files"]:
        lines.append("  wrote              " + "\n                     ".join(r["files"]))
    return "\n".join(lines)


def _replay(model: mujoco.MjModel, log: Any) -> None:  # pragma: no cover - needs a display
    import mujoco.viewer

    data = mujoco.MjData(model)
    with mujoco.viewer.launch_passive(model, data) as viewer:
        start = time.perf_counter()
        for k in range(log.steps):
            if not viewer.is_running():
                break
            data.qpos[:] = log.q[k]
            mujoco.mj_forward(model, data)
            viewer.sync()
            lag = log.t[k] - (time.perf_counter() - start)
            if lag > 0:
                time.sleep(lag)
