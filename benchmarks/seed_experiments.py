"""Time the seed's two experiments in diffik (issue 2's speed targets).

Experiment 1: the position-level IK of planar3 to (3, 3) from q = 0 (the seed's
code: about 160 ms, nearly all in sympy). Experiment 2: the seed's sweep of the
third joint over 100 values, warm-started from experiment 1's result (the seed's:
about 6.5 s). Targets on this 2-core machine: at most 2 ms and 150 ms.

Also timed, for scale: the tight sweep, the continuation tracer (100 points),
the unreachable target (20, 0), and, as an in-process reference, the seed's loop
as written with its sympy Jacobian replaced by the same derivative in Python
loops (so the ratio shows what the rest of diffik's arithmetic saves). Blocks are
interleaved and the medians of the per-call times are reported. Usage::

    python benchmarks/seed_experiments.py [--repeats 7] [--markdown out/seed.md]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import scipy.linalg

import diffik

LINKS = [5.0, 4.0, 3.0]
TARGET = [3.0, 3.0]
#: Issue 2's targets [s] and the seed's own times [s] (diffik.seed.reference holds its figures).
TARGETS = {"experiment 1": 2e-3, "experiment 2 (sweep)": 150e-3}
SEED_SECONDS = {"experiment 1": 0.16, "experiment 2 (sweep)": 6.5}


def seed_loop(target: np.ndarray, joints: np.ndarray, q_des: np.ndarray, mask: np.ndarray) -> int:
    """The seed's ``i_kine_null`` with a Python-loop Jacobian; returns its iterations."""

    def f_kine(q: np.ndarray) -> np.ndarray:
        x = y = total = 0.0
        for length, angle in zip(LINKS, q.flatten().tolist(), strict=True):
            total += angle
            x += length * np.cos(total)
            y += length * np.sin(total)
        return np.array([[x], [y]])

    def jacobian(q: np.ndarray) -> np.ndarray:
        angles = np.cumsum(q.flatten())
        jac = np.zeros((2, 3))
        for i in range(3):
            jac[0, i] = -sum(LINKS[k] * np.sin(angles[k]) for k in range(i, 3))
            jac[1, i] = sum(LINKS[k] * np.cos(angles[k]) for k in range(i, 3))
        return jac

    for count in range(1, 10_000):
        delta_x = target - f_kine(joints)
        norm = np.linalg.norm(delta_x)
        if norm > 2:
            delta_x /= norm / 2
        jac = jacobian(joints)
        null = scipy.linalg.null_space(jac)
        project = null @ np.linalg.inv(null.T @ null) @ null.T
        delta_q = 0.8 * np.linalg.pinv(jac) @ delta_x + 0.8 * (project @ ((q_des - joints) * mask))
        joints += delta_q
        if norm < 0.001 and np.linalg.norm(delta_q) < 0.001:
            return count
    raise RuntimeError("the seed's loop did not converge")


def seed_experiment_one() -> None:
    seed_loop(np.array([[3.0], [3.0]]), np.zeros((3, 1)), np.zeros((3, 1)), np.ones((3, 1)))


def seed_experiment_two(start: np.ndarray) -> None:
    joints = start.reshape(3, 1).copy()
    for value in np.linspace(-np.pi, np.pi, 100):
        q_des = np.array([[0.0], [0.0], [value]])
        seed_loop(np.array([[3.0], [3.0]]), joints, q_des, np.array([[0.0], [0.0], [1.0]]))


def cases(start: np.ndarray) -> dict[str, tuple[Callable[[], object], int]]:
    """Name -> (call, calls per block)."""
    tight = diffik.TIGHT_SETTINGS
    return {
        "experiment 1": (lambda: diffik.solve_position_ik(LINKS, TARGET), 50),
        "experiment 2 (sweep)": (lambda: diffik.sweep_manifold(LINKS, TARGET, start=start), 1),
        "experiment 1, tight": (
            lambda: diffik.solve_position_ik(LINKS, TARGET, settings=tight),
            20,
        ),
        "sweep, tight": (
            lambda: diffik.sweep_manifold(LINKS, TARGET, start=start, settings=tight),
            1,
        ),
        "continuation, 100 points": (lambda: diffik.trace_manifold(LINKS, TARGET, points=100), 1),
        "unreachable (20, 0)": (lambda: diffik.solve_position_ik(LINKS, [20.0, 0.0]), 20),
        "reference: seed loop, experiment 1": (seed_experiment_one, 10),
        "reference: seed loop, experiment 2": (lambda: seed_experiment_two(start), 1),
    }


def measure(repeats: int) -> dict[str, float]:
    """Median seconds per call of each case, over ``repeats`` interleaved blocks."""
    start = diffik.solve_position_ik(LINKS, TARGET).q
    table = cases(start)
    samples: dict[str, list[float]] = {name: [] for name in table}
    for call, _ in table.values():  # warm up
        call()
    for _ in range(repeats):
        for name, (call, count) in table.items():
            begin = time.perf_counter()
            for _ in range(count):
                call()
            samples[name].append((time.perf_counter() - begin) / count)
    return {name: statistics.median(values) for name, values in samples.items()}


def rows(medians: dict[str, float]) -> list[list[str]]:
    reference = {
        "experiment 1": medians["reference: seed loop, experiment 1"],
        "experiment 2 (sweep)": medians["reference: seed loop, experiment 2"],
    }
    out = []
    for name, seconds in medians.items():
        target = TARGETS.get(name)
        verdict = "" if target is None else ("met" if seconds <= target else "MISSED")
        out.append(
            [
                name,
                f"{seconds * 1e3:.3f}",
                "" if target is None else f"{target * 1e3:g}",
                verdict,
                "" if name not in SEED_SECONDS else f"{SEED_SECONDS[name] / seconds:.0f}x",
                "" if name not in reference else f"{reference[name] / seconds:.1f}x",
            ]
        )
    return out


HEADER = ["case", "median [ms]", "target [ms]", "", "vs seed (sympy)", "vs seed loop, numpy J"]


def cpu_name() -> str:
    """The CPU model from /proc/cpuinfo, or what platform knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def markdown(table: list[list[str]], repeats: int) -> str:
    lines = [
        "# The seed's experiments: timings",
        "",
        f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC; Python {platform.python_version()}, "
        f"numpy {np.__version__}, scipy {scipy.__version__}, diffik {diffik.__version__}; "
        f"{platform.machine()}, {cpu_name()}; "
        f"medians of {repeats} interleaved blocks.",
        "",
        "| " + " | ".join(HEADER) + " |",
        "|" + "---|" * len(HEADER),
    ]
    lines += ["| " + " | ".join(row) + " |" for row in table]
    lines += [
        "",
        "'vs seed (sympy)' divides the seed's published times (160 ms, 6.5 s) by ours;",
        "'vs seed loop' divides the seed's loop timed here, sympy replaced by Python loops.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="interleaved blocks (7)")
    parser.add_argument("--markdown", type=Path, help="also write the table as markdown here")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats: expected a positive integer, got {args.repeats}")
    table = rows(measure(args.repeats))
    widths = [max(len(row[i]) for row in [HEADER, *table]) for i in range(len(HEADER))]
    for row in [HEADER, *table]:
        print("  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True)))
    if args.markdown is not None:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(markdown(table, args.repeats))
        print(f"wrote {args.markdown}")
    missed = [row[0] for row in table if row[3] == "MISSED"]
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
