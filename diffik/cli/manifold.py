"""``diffik manifold``: the self-motion manifold of a tip target (the seed's second experiment).

``--method sweep`` (the seed's): joint ``--joint`` asked for each of ``--points`` values
in ``[-pi, pi]``, each position-level solve warm-started from the last, the first
from the seed's experiment 1 (or ``--start``). ``--method continuation``: walk the
curve along the Jacobian's null-space direction with a corrector step (3-link arms),
resampled to ``--points`` points; it reports whether the curve closed on itself.

Examples::

    diffik manifold                               # the seed's sweep, planar3, (3, 3)
    diffik manifold --preset tight --json         # every point solved tightly
    diffik manifold --method continuation --out out/manifold

Exit status: 0, or 2 for bad arguments or an error.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from ..seed.continuation import trace_manifold
from ..seed.manifold import sweep_manifold
from ..seed.planar import planar_reach
from .common import CLIError, output_dir, parse_vector
from .ik import add_settings_arguments, planar_scene_links, settings_from

METHODS = ("sweep", "continuation")


def register(subparsers: Any) -> None:
    """Add the ``manifold`` subcommand."""
    p = subparsers.add_parser(
        "manifold",
        help="the self-motion manifold of a tip target (the seed's second experiment)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scene", default="planar3", help="a planar-arm scene (default planar3)")
    p.add_argument("--target", default="3,3", help="tip target x,y [m] (default 3,3)")
    p.add_argument("--method", choices=METHODS, default="sweep", help="default sweep")
    p.add_argument("--joint", type=int, default=3, help="swept joint, 1-based (default 3)")
    p.add_argument("--points", type=int, default=100, help="number of points (default 100)")
    p.add_argument("--start", help="initial joints [rad] (default: the seed's experiment 1)")
    p.add_argument("--step", type=float, default=0.02, help="continuation step [rad] (0.02)")
    add_settings_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", type=Path, help="write the figures and manifold.csv here")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    links = planar_scene_links(args.scene)
    n = links.size
    target = parse_vector(args.target, "--target", 2)
    r_min, r_max = planar_reach(links)
    distance = float(np.linalg.norm(target))
    if not r_min <= distance <= r_max:
        raise CLIError(
            f"--target: expected a reachable point, {r_min:g} <= |target| <= {r_max:g} m, "
            f"got {args.target!r} (|target| = {distance:.6g} m)"
        )
    start = None if args.start is None else parse_vector(args.start, "--start", n)
    if args.points < 2:
        raise CLIError(f"--points: expected an integer >= 2, got {args.points}")
    if args.out is not None:
        output_dir(args.out, "--out")
    if args.method == "sweep":
        if not 1 <= args.joint <= n:
            raise CLIError(f"--joint: expected a joint number in 1..{n}, got {args.joint}")
        settings = settings_from(args)
        result = sweep_manifold(links, target, args.joint - 1, args.points, start, settings)
    else:
        if n != 3:
            raise CLIError(
                f"--method continuation: expected a 3-link arm (a 1-D manifold), "
                f"{args.scene!r} has {n} links; use --method sweep"
            )
        if not (args.step > 0 and args.step < 1.0):
            raise CLIError(f"--step: expected an arc length in (0, 1) rad, got {args.step!r}")
        result = trace_manifold(links, target, start, step=args.step, points=args.points)
    files: list[str] = []
    if args.out is not None:
        from ..viz.seed_figures import save_manifold_figures

        files = [str(path) for path in save_manifold_figures(result, args.out)]
    if args.json:
        print(json.dumps({"scene": args.scene, **result.to_dict(), "files": files}))
    else:
        print(
            f"{args.scene}: target ({target[0]:g}, {target[1]:g}), {result.method}: "
            f"{len(result.points)} points, {'closed' if result.closed else 'open'} "
            f"(winding {result.winding.tolist()}), arc length {result.arc_length:.6g} rad"
        )
        print(f"max tip error {result.max_task_error:.3g} m; {result.reason}")
        if result.targets is not None:
            print(f"max swept-joint error {result.to_dict()['max_joint_error']:.3g} rad")
        for path in files:
            print(f"wrote {path}")
    return 0
