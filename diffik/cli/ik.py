"""``diffik ik``: position-level IK of a planar arm (the seed's first experiment).

Iterates ``dq = alpha J+ dx + beta P (M (q_des - q))`` from ``--start`` until the tip
is within ``tip_tol`` of ``--target`` and the step is small (the seed's rule), with
an iteration cap and stall detection; an unreachable target returns the closest
reachable point and says so.

Examples::

    diffik ik                                     # the seed's experiment 1, planar3
    diffik ik --target 20,0 --json                # unreachable: the closest point
    diffik ik --q-des 0,2,0 --mask 0,1,0 --preset tight --out out/ik

Exit status: 0 converged, 1 ran but did not converge, 2 bad arguments or an error.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import InvalidInput, RobotUnavailable, UnknownScene
from ..scenes import load_scene, planar_links
from ..seed.position_ik import SEED_SETTINGS, TIGHT_SETTINGS, PositionIKSettings, solve_position_ik
from .common import CLIError, output_dir, parse_vector

PRESETS = {"seed": SEED_SETTINGS, "tight": TIGHT_SETTINGS}


def planar_scene_links(scene: str) -> np.ndarray:
    """The link lengths [m] of a planar-arm scene, or a one-line :class:`CLIError`."""
    try:
        model = load_scene(scene)
    except (UnknownScene, RobotUnavailable) as exc:
        raise CLIError(f"--scene: {exc}") from None
    except ValueError as exc:  # MuJoCo's parse errors
        detail = " ".join(str(exc).split())[:300]
        raise CLIError(f"--scene {scene!r}: could not load it: {detail}") from None
    try:
        return planar_links(model)
    except InvalidInput:
        raise CLIError(
            f"--scene {scene!r}: not a planar arm (expected a scene made by "
            "diffik.scenes.planar_arm_xml, e.g. planar3 or planar7)"
        ) from None


def mask_vector(text: str | None, n: int) -> np.ndarray | None:
    """``--mask``: n weights >= 0 (0 or 1 per joint)."""
    if text is None:
        return None
    mask = parse_vector(text, "--mask", n)
    if np.any(mask < 0):
        raise CLIError(f"--mask: expected weights >= 0 (0 or 1 per joint), got {text!r}")
    return mask


def add_settings_arguments(p: argparse.ArgumentParser) -> None:
    """The solver options shared by ``ik`` and ``manifold``."""
    p.add_argument("--preset", choices=tuple(PRESETS), default="seed", help="default seed")
    p.add_argument("--secondary", choices=("seed", "masked"), help="level 2 (default seed)")
    p.add_argument("--max-iterations", type=int, help="iteration cap (seed preset: 1000)")
    p.add_argument("--damping", type=float, help="damping of the tip step [m] (default 0)")


def settings_from(args: argparse.Namespace) -> PositionIKSettings:
    """The preset with the overrides given on the command line."""
    overrides: dict[str, Any] = {}
    if args.secondary is not None:
        overrides["secondary"] = args.secondary
    if args.max_iterations is not None:
        if args.max_iterations < 1:
            raise CLIError(
                f"--max-iterations: expected a positive integer, got {args.max_iterations}"
            )
        overrides["max_iterations"] = args.max_iterations
    if args.damping is not None:
        if not (math.isfinite(args.damping) and args.damping >= 0):
            raise CLIError(f"--damping: expected a finite number >= 0, got {args.damping!r}")
        overrides["damping"] = args.damping
    return dataclasses.replace(PRESETS[args.preset], **overrides)


def register(subparsers: Any) -> None:
    """Add the ``ik`` subcommand."""
    p = subparsers.add_parser(
        "ik",
        help="position-level IK of a planar arm (the seed's first experiment)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scene", default="planar3", help="a planar-arm scene (default planar3)")
    p.add_argument("--target", default="3,3", help="tip target x,y [m] (default 3,3)")
    p.add_argument("--q-des", help="desired joints [rad], comma-separated (default 0)")
    p.add_argument("--mask", help="joints that track --q-des, 0 or 1 each (default all 1)")
    p.add_argument("--start", help="initial joints [rad] (default 0)")
    add_settings_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", type=Path, help="write pose.png and error_trace.png here")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    links = planar_scene_links(args.scene)
    n = links.size
    target = parse_vector(args.target, "--target", 2)
    q_des = None if args.q_des is None else parse_vector(args.q_des, "--q-des", n)
    mask = mask_vector(args.mask, n)
    start = None if args.start is None else parse_vector(args.start, "--start", n)
    settings = settings_from(args)
    if args.out is not None:
        output_dir(args.out, "--out")
    result = solve_position_ik(links, target, q_des, mask, start, settings)
    files: list[str] = []
    if args.out is not None:
        from ..viz.seed_figures import save_ik_figures

        paths = save_ik_figures(result, links, target, args.out, tol=settings.tip_tol)
        files = [str(path) for path in paths]
    if args.json:
        out = {"scene": args.scene, "target": target.tolist(), **result.to_dict(), "files": files}
        print(json.dumps(out))
    else:
        status = f"converged in {result.iterations}" if result.converged else "did not converge in"
        if not result.converged:
            status += f" {result.iterations}"
        print(f"{args.scene}: target ({target[0]:g}, {target[1]:g}), {status} iterations")
        print(f"q     = [{', '.join(f'{x:.9f}' for x in result.q)}] rad")
        print(f"tip   = ({result.tip[0]:.9f}, {result.tip[1]:.9f}) m, error {result.error:.3g} m")
        print(f"reason: {result.reason}")
        for path in files:
            print(f"wrote {path}")
    return 0 if result.converged else 1
