"""``diffik run``: the controller in a MuJoCo loop, with its summary, figures and video.

Planar scenes run the seed's levels: level 1 moves the ``tip`` site to the target (x, y),
level 2 asks the joints for ``q_des`` under ``--mask``. Other scenes run a standard
stack (``--stack``, default chosen from the model: a free joint and two foot sites make
a humanoid, two grippers on different arms a dual arm, else an arm; see
diffik.robots.stacks), every task a mink task, from the model's home keyframe:

- arm: level 1 the end effector's pose (``--frame``, default e.g. attachment_site),
  level 2 posture; default goal the start pose moved by (0, 0.2, -0.1) m, orientation
  held (``--target`` / ``--trajectory`` move it instead);
- dual: level 1 the first gripper's pose, level 2 the other's, level 3 posture, a
  collision limit between the arms; default goals: each gripper 5 cm toward the other
  and 5 cm up, orientations held;
- humanoid: level 1 both feet and the centre of mass held, level 2 the hands'
  positions, level 3 posture; default goals: each hand 8 cm forward (+x) and 6 cm up
  (10 cm). The summary reports how far the feet and CoM drifted.

The goals use the feedback rate ``--rate`` [1/s] (per-step gain ``rate * dt``; the seed's
levels too); ``--target`` and ``--trajectory`` move the first goal (a stack's goals are
mink FrameTasks: a moving target's feed-forward is led into their target). Hard limits:
joint ranges and velocity limits (the scene's, or 3 rad/s).

Examples::

    diffik run                                    # planar3, the seed's target (3, 3)
    diffik run --mode actuated --out out/run      # servos + physics; log and figures
    diffik run --trajectory circle --center 6,0 --radius 2 --period 4 --duration 8
    diffik run --trajectory line --waypoints "3,3;6,-2;9,3" --speed 2
    diffik run --scene arm7 --target 0.5,0.2,0.6 --json
    diffik run --video out/run.mp4
    diffik run --scene unitree_g1 --dt 0.01 --duration 2 --out out/g1 --video out/g1.mp4
    diffik run --scene aloha --frame right/gripper,left/gripper --json

Exit status: 0 converged, 1 ran but did not converge, 2 bad arguments or an error.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from ..exceptions import import_extra
from .common import CLIError, output_dir, parse_vector

MODES = ("kinematic", "actuated")
TRAJECTORIES = ("fixed", "circle", "line")
#: The seed's target (planar scenes).
SEED_TARGET = (3.0, 3.0)
#: Default target offset from the start tip on non-planar scenes [m].
SPATIAL_OFFSET = (0.0, 0.2, -0.1)
#: Dual arm: each gripper's default goal moves this far toward the other and up [m].
DUAL_TOWARD, DUAL_UP = 0.05, 0.05
#: Humanoid: each hand's default goal offset from its start position [m] (10 cm).
HAND_OFFSET = (0.08, 0.0, 0.06)
STACKS = ("arm", "dual", "humanoid")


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
    p.add_argument(
        "--stack",
        choices=STACKS,
        help="standard stack (default: the seed's levels on planar scenes, else chosen "
        "from the model)",
    )
    p.add_argument(
        "--frame",
        help="the end-effector site or body (dual arm, humanoid: two, 'a,b'; default "
        "chosen from the model)",
    )
    p.add_argument("--solver", default="hdaqp", help="backend (diffik solvers lists them)")
    p.add_argument("--mode", choices=MODES, default="kinematic", help="default kinematic")
    p.add_argument("--duration", type=float, default=3.0, help="simulated time [s] (default 3)")
    p.add_argument("--dt", type=float, default=1e-3, help="control period [s] (default 0.001)")
    p.add_argument("--rate", type=float, default=10.0, help="feedback rate [1/s] (default 10)")
    p.add_argument(
        "--q0", help="start q (default: keyframe home, stand or neutral_pose, else qpos0)"
    )
    p.add_argument(
        "--allow-outside-range",
        action="store_true",
        help="accept a --q0 outside the joint ranges (the controller brings it back)",
    )
    p.add_argument(
        "--q-des", help="level-2 joint targets, a stack's posture (default: 0 planar, q0 else)"
    )
    p.add_argument("--mask", help="level-2 mask of 0/1 per joint (default all 1; seed levels)")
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
    from ..robots.stacks import home_qpos

    q0 = _vec(args.q0, "--q0", model.nq)
    return q0 if q0 is not None else home_qpos(model)


def _trajectory(
    args: argparse.Namespace,
    planar: bool,
    tip0: np.ndarray,
    rot0: Any,
    offset: Sequence[float] | np.ndarray = SPATIAL_OFFSET,
) -> Any:
    from ..loop.trajectories import CircleTrajectory, FixedTarget, LineTrajectory

    n = 2 if planar else 3
    pad = (lambda v: np.append(v, 0.0)) if planar else (lambda v: v)
    target = _vec(args.target, "--target", n)
    if target is None:
        target = np.array(SEED_TARGET) if planar else tip0 + np.array(offset)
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


@dataclass
class Setup:
    """What :func:`build` made: the controller, start ``q0`` (nq,), and either the seed's
    joint target or a stack with its goals ``(name, task, trajectory)``."""

    controller: Any
    q0: np.ndarray
    joint_target: Any = None
    stack: Any = None
    goals: list[tuple[str, Any, Any]] = field(default_factory=list)


def _check_numbers(args: argparse.Namespace) -> None:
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


def stack_choice(model: mujoco.MjModel, args: argparse.Namespace) -> str | None:
    """The stack ``run`` uses: ``--stack``, else None (seed levels) on planar scenes,
    else :func:`diffik.stack_kind`."""
    from ..robots.stacks import stack_kind
    from ..scenes import is_planar

    if args.stack is not None:
        return str(args.stack)
    return None if is_planar(model) else stack_kind(model)


def build(model: mujoco.MjModel, args: argparse.Namespace) -> Setup:
    """The controller (levels and targets bound) and the start joints."""
    _check_numbers(args)
    q0 = _start(model, args)
    if not args.allow_outside_range:
        from ..loop.simulation import check_in_range

        check_in_range(model, q0, "--q0", "add --allow-outside-range to let the loop bring it back")
    kind = stack_choice(model, args)
    if kind is None:
        return _build_seed(model, args, q0)
    return _build_stack(model, args, q0, kind)


def _build_seed(model: mujoco.MjModel, args: argparse.Namespace, q0: np.ndarray) -> Setup:
    from ..loop.controller import Controller, seed_levels
    from ..loop.trajectories import JointTarget
    from ..scenes import default_limits, is_planar

    planar = is_planar(model)
    frame = args.frame or "tip"
    tip, joints = seed_levels(model, args.dt, args.rate, frame, formulation=args.formulation)
    limits = default_limits(model)
    if args.no_velocity_limit:
        limits = [lim for lim in limits if type(lim).__name__ != "VelocityLimit"]
    controller = Controller(model, [[tip], [joints]], args.dt, args.solver, limits, frame)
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
    return Setup(controller, q0, joint_target=joint_target)


def _offsets(kind: str, starts: list[np.ndarray]) -> list[np.ndarray]:
    """Each goal's default offset from its start position [m] (see the module doc)."""
    if kind == "humanoid":
        return [np.array(HAND_OFFSET) for _ in starts]
    if kind == "dual" and len(starts) == 2:
        out = []
        for mine, other in (starts, starts[::-1]):
            toward = other - mine
            norm = float(np.linalg.norm(toward))
            step = DUAL_TOWARD * toward / norm if norm > 0 else np.zeros(3)
            out.append(step + np.array([0.0, 0.0, DUAL_UP]))
        return out
    return [np.array(SPATIAL_OFFSET) for _ in starts]


def _build_stack(
    model: mujoco.MjModel, args: argparse.Namespace, q0: np.ndarray, kind: str
) -> Setup:
    from ..loop.controller import Controller
    from ..loop.trajectories import FixedTarget
    from ..robots.stacks import make_stack
    from ..scenes import is_planar

    if args.mask is not None:
        raise CLIError(
            f"--mask: applies to the seed's levels (planar scenes), not the {kind} stack"
        )
    planar = is_planar(model)
    options: dict[str, Any] = {"gain": args.rate * args.dt}
    if planar and kind == "arm":
        options["orientation_cost"] = 0.0  # a planar arm cannot hold a full pose
    stack = make_stack(model, kind, args.frame, **options)
    limits = list(stack.limits)
    if args.no_velocity_limit:
        limits = [lim for lim in limits if type(lim).__name__ != "VelocityLimit"]
    first = next(iter(stack.goals.values()))
    controller = Controller(
        model,
        stack.levels,
        args.dt,
        args.solver,
        limits,
        str(first.frame_name),
        frame_type=first.frame_type,
    )
    configuration = controller.configuration
    configuration.update(q0)
    stack.hold(configuration)
    q_des = _vec(args.q_des, "--q-des", model.nq)
    if q_des is not None:
        stack.posture.set_target(q_des)
    poses = [
        configuration.get_transform_frame_to_world(t.frame_name, t.frame_type)
        for t in stack.goals.values()
    ]
    starts = [pose.translation().copy() for pose in poses]
    offsets = _offsets(kind, starts)
    goals = []
    for k, ((name, task), pose) in enumerate(zip(stack.goals.items(), poses, strict=True)):
        weighs_rotation = bool(np.any(np.asarray(task.cost)[3:] > 0))
        rot0 = pose.rotation().as_matrix() if weighs_rotation else None
        if k == 0:
            trajectory = _trajectory(args, planar, starts[k], rot0, offsets[k])
        else:
            trajectory = FixedTarget(starts[k] + offsets[k], rot0)
        controller.bind(task, trajectory)
        goals.append((name, task, trajectory))
    return Setup(controller, q0, stack=stack, goals=goals)


def goal_targets(setup: Setup, log: Any) -> np.ndarray:
    """(N, goals, 3) every goal's target position at each logged time [m] (the video)."""
    return np.array(
        [[trajectory.sample(float(t)).position for _, _, trajectory in setup.goals] for t in log.t]
    )


def stack_report(setup: Setup, log: Any) -> tuple[dict[str, Any], np.ndarray | None]:
    """The stack's goals and held tasks over the run, and the goals' error columns.

    Replays ``log.q`` (the targets at each step's time) through :meth:`Stack.errors`.

    Returns:
        ``(report, errors)``: the JSON part (``goals``: initial and final position error
        [m] and final orientation error [rad] per goal; ``held``: the largest drift of
        each held task [m, rad]; ``max_held_drift`` [m]); ``errors`` (N, m) every goal's
        position and weighed orientation errors, for convergence.
    """
    import mink

    stack = setup.stack
    configuration = mink.Configuration(setup.controller.model)
    names = [*stack.held, *stack.goals]
    pos = np.zeros((log.steps, len(names)))
    rot = np.full((log.steps, len(names)), np.nan)
    for k in range(log.steps):
        configuration.update(log.q[k])
        for _, task, trajectory in setup.goals:
            trajectory.apply(task, float(log.t[k]))
        for j, (p, r) in enumerate(stack.errors(configuration)[n] for n in names):
            pos[k, j] = p
            rot[k, j] = np.nan if r is None else r
    for _, task, trajectory in setup.goals:  # leave the targets as the run ended
        trajectory.apply(task, float(log.t[-1]))

    def angle(column: np.ndarray) -> float | None:
        return None if np.all(np.isnan(column)) else float(np.nanmax(column))

    held: dict[str, dict[str, float | None]] = {
        n: {"max_drift": float(pos[:, j].max()), "max_orientation_drift": angle(rot[:, j])}
        for j, n in enumerate(names)
        if n in stack.held
    }
    goals = {}
    columns = []
    for j, n in enumerate(names):
        if n not in stack.goals:
            continue
        last = rot[-1, j]
        goals[n] = {
            "initial_error": float(pos[0, j]),
            "final_error": float(pos[-1, j]),
            "final_orientation_error": None if np.isnan(last) else float(last),
        }
        columns.append(pos[:, j])
        if not np.all(np.isnan(rot[:, j])):
            columns.append(rot[:, j])
    report = {
        "stack": stack.kind,
        "level_names": stack.level_names,
        "goals": goals,
        "held": held,
        "max_held_drift": max(
            (float(pos[:, j].max()) for j, n in enumerate(names) if n in held), default=None
        ),
    }
    return report, (np.column_stack(columns) if columns else None)


def run(args: argparse.Namespace) -> int:
    """Run, print the summary (or JSON), write the requested files."""
    from ..loop.run_log import summarize, velocity_bounds
    from ..loop.simulation import simulate
    from ..scenes import load_scene
    from ..viz.video import has_display

    if args.viewer and not has_display():
        raise CLIError("--viewer needs a display: neither DISPLAY nor WAYLAND_DISPLAY is set")
    if args.video is not None and args.video.suffix.lower() not in (".mp4", ".gif"):
        raise CLIError(f"--video: expected a .mp4 or .gif file, got {str(args.video)!r}")
    # The extras and folders of --out and --video, before the run rather than after it.
    if args.out is not None:
        import_extra("matplotlib", "viz", "--out's figures")
        output_dir(args.out, "--out")
    if args.video is not None:
        import_extra("imageio", "viz", "--video")
        if args.video.suffix.lower() == ".mp4":
            import_extra("imageio_ffmpeg", "viz", "--video's mp4")
        output_dir(args.video.parent, "--video")
    model = load_scene(args.scene)
    setup = build(model, args)
    controller, q0, joint_target, stack = (
        setup.controller,
        setup.q0,
        setup.joint_target,
        setup.stack,
    )
    traj = controller.target_trajectory
    meta: dict[str, Any] = {
        "scene": str(args.scene),
        "rate": args.rate,
        "duration": args.duration,
        "q0": q0.tolist(),
        "trajectory": traj.describe() if traj is not None else None,
        "levels": [[type(t).__name__ for t in level] for level in controller.levels],
        "limits": list(controller.limit_names),
    }
    if stack is None:
        meta.update(
            formulation=args.formulation,
            q_des=joint_target.q_des.tolist(),
            mask=joint_target.mask.tolist(),
        )
    else:
        meta.update(stack=stack.kind, level_names=stack.level_names, frame=controller.frame)
    log = simulate(controller, args.duration, args.mode, q0, meta, args.allow_outside_range)
    report, errors = stack_report(setup, log) if stack is not None else ({}, None)
    vmax = velocity_bounds(controller.limits, model.nv)
    moving = traj is not None and traj.moving
    summary = summarize(log, model, args.tol, args.vtol, moving=moving, errors=errors, vmax=vmax)
    result = summary.to_dict()
    result.update(
        scene=str(args.scene),
        mode=args.mode,
        final_q=log.q[-1].tolist(),
        controller_time_per_1000_steps=1000.0 * summary.controller_time / summary.steps,
        max_level_residuals=[float(x) for x in log.level_residuals.max(axis=0)],
    )
    result.update({"stack": None, **report})
    names = stack.level_names if stack is not None else None
    targets = goal_targets(setup, log) if stack is not None else None
    result["files"] = [str(f) for f in _write(args, model, log, result, names, vmax, targets)]
    if args.json:
        print(json.dumps(result))
    else:
        print(_text(result, controller))
    if args.viewer:
        _replay(model, log)
    return 0 if summary.converged else 1


def _write(
    args: argparse.Namespace,
    model: mujoco.MjModel,
    log: Any,
    result: dict[str, Any],
    level_names: Sequence[str] | None = None,
    vmax: np.ndarray | None = None,
    targets: np.ndarray | None = None,
) -> list[Path]:
    files: list[Path] = []
    if args.out is not None:
        from ..viz.run_figures import write_run_figures

        files += [log.save(args.out / "log.npz"), log.save(args.out / "log.csv")]
        (args.out / "summary.json").write_text(json.dumps(result, indent=2) + "\n")
        files.append(args.out / "summary.json")
        names = [
            f"level {k + 1}" + (f" ({level_names[k]})" if level_names else "")
            for k in range(log.level_residuals.shape[1])
        ]
        files += write_run_figures(log, model, args.out, names, vmax)
    if args.video is not None:
        from ..viz.video import write_video

        files.append(write_video(model, log, args.video, targets=targets))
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
    names = r.get("level_names") or [
        "+".join(type(t).__name__ for t in lv) for lv in controller.levels
    ]
    levels = ", ".join(
        f"level {k + 1} ({name}) {_fmt(x)}"
        for k, (name, x) in enumerate(zip(names, r["level_residuals"], strict=True))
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
    if r.get("stack"):
        goals = ", ".join(
            f"{n} {_fmt(g['initial_error'])} -> {_fmt(g['final_error'], ' m')}"
            for n, g in r["goals"].items()
        )
        lines.insert(1, f"  stack              {r['stack']}: {' > '.join(r['level_names'])}")
        lines.append(f"  goals              {goals}")
        if r["held"]:
            held = ", ".join(f"{n} {_fmt(h['max_drift'], ' m')}" for n, h in r["held"].items())
            lines.append(f"  held, worst drift  {held}")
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
