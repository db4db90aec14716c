"""One scenario in one process: blocks of consecutive steps, order rotated between rounds.

:func:`run_scenario` is the unit of work of the sweep (one worker, one
scenario, every method of it), so every timing ratio it reports compares
numbers measured in the same process; :func:`run_group` measures a group of
scenarios in one process, their rounds and passes interleaved. Each round ``r``
(= run ``r``) runs one block per method: a fresh episode of ``steps``
consecutive control steps. The method order is rotated by one between rounds,
so no method always runs first (cold caches) or last. Before round 0 every
method runs a short untimed warm-up block.

Timed, per step: ``episode.begin_step(k)`` + ``method.step(episode)`` (wall
time, ``time.perf_counter``). Untimed: the evaluation of the step on the
scenario's rows, level 1 solved alone at the same state (leakage), the primary
error, the integration.

**Timing passes.** After the rounds, every block is timed again
``Job.passes - 1`` times (:func:`retime_block`), the passes interleaved
across methods and runs with the order rotated as the rounds': a fresh
episode and method replaying the same steps, only the timed part and what
the method's state depends on. The episode and the methods are
deterministic, so a pass makes the same steps: each of its answers must equal
the first pass's to :data:`REPLAY_TOL` (bit for bit but for ProxQP, whose
answers differ in the last bits between calls), else the pass is dropped and
the row's note says so; the pass moves on with the first pass's answer, so its
states are the first pass's. A step's time is its fastest pass (``timeit``'s
rule). The shared machine's slow phases last seconds, longer than a block:
with one pass, one method's median on a unitree_g1 run moved by up to 80 %
between two sweeps of the same code, and the ratio of two blocks measured in
different phases read 0.91 in one sweep and 1.37 in the other for the same run.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import math
import os
import socket
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .protocol import Method, Scenario
from .records import Block, MethodKey, block_row

#: Default wall-time budget of one block [s].
BLOCK_BUDGET = 20.0
#: The breakdown (build and solve again) runs on every this many steps.
BREAKDOWN_EVERY = 4
#: Timed passes of every block (module notes): the first with the untimed evaluation,
#: the others replaying its steps.
TIMING_PASSES = 3
#: Largest difference [rad] of a replayed step from the first pass's: far below any
#: step, far above round-off.
REPLAY_TOL = 1e-9


@dataclass(frozen=True)
class Job:
    """One scenario to measure, as plain picklable data.

    Attributes:
        catalogue: module providing ``get_scenario(name)`` and ``make_method(method, solver)``.
        scenario: the scenario's name.
        methods: ``(method, solver)`` pairs to run, the timing baseline first.
        runs: number of rounds (runs 0 .. runs - 1).
        steps: control steps per block.
        session: identifier of the sweep that made the job (goes into each row).
        skip: ``(method, solver, run)`` rows already measured: run but not reported.
        warmup: untimed steps per method before round 0.
        budget: wall-time budget of one block [s] (timed and untimed parts): a
            block that exceeds it stops early, and its row says so.
        passes: timed passes of every block (module notes; 1: the first only).
    """

    catalogue: str
    scenario: str
    methods: tuple[MethodKey, ...]
    runs: int
    steps: int
    session: str = ""
    skip: frozenset[tuple[str, str, int]] = frozenset()
    warmup: int = 3
    budget: float = BLOCK_BUDGET
    passes: int = TIMING_PASSES


@dataclass
class JobResult:
    """Rows (one per method and run) and the residual traces of run 0."""

    scenario: str
    rows: list[dict[str, Any]]
    traces: list[dict[str, Any]]
    worker: str


@contextlib.contextmanager
def quiet_output() -> Iterator[None]:
    """Silence warnings, Python's stdout and the C-level stdout of chatty solvers (osqp).

    File descriptor 1 goes to /dev/null for the duration, so a solver printing
    from C cannot break the progress bar or ``--json`` output.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            sys.stdout.flush()
            saved = os.dup(1)
        except (OSError, ValueError, AttributeError):  # no real fd 1 (embedded interpreters)
            yield
            return
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, 1)
            with contextlib.redirect_stdout(io.StringIO()):
                yield
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
            os.close(devnull)


def worker_id() -> str:
    """``host:pid``, or the Dask worker's address and pid inside a Dask worker."""
    if "distributed" in sys.modules:
        try:
            from distributed import get_worker

            return f"{get_worker().address}/{os.getpid()}"
        except (ImportError, ValueError):
            pass
    return f"{socket.gethostname()}:{os.getpid()}"


def _failure(block: Block, exc: BaseException) -> None:
    block.failures += 1
    if not block.note:
        block.note = f"{type(exc).__name__}: {exc}".replace("\n", " ")[:200]


def _timed_step(
    episode: Any, method: Method, k: int, update: bool
) -> tuple[np.ndarray, float, float]:
    """Step ``k``: ``(dq, its time, the part in begin_step)`` [s] (the module's timed part)."""
    clock = time.perf_counter
    t0 = clock()
    episode.begin_step(k, update)
    t1 = clock()
    dq = np.asarray(method.step(episode), dtype=float)
    return dq, clock() - t0, t1 - t0


def run_block(
    scenario: Scenario,
    method: Method,
    run: int,
    steps: int,
    budget: float = BLOCK_BUDGET,
    answers: list[np.ndarray] | None = None,
) -> Block:
    """Run ``steps`` consecutive control steps of a fresh episode with ``method``.

    A step that raises or returns a non-finite ``dq`` counts as a failure; the
    arm then holds still (``dq = 0``) and the run goes on. The benchmark must
    survive any solver, so any ``Exception`` is caught here and its first
    message kept in the row's note. A block that runs longer than ``budget``
    [s] stops after the step in progress (a solver can take seconds a step).
    ``answers``: each step's ``dq`` is appended to it (for :func:`retime_block`).
    """
    block = Block()
    episode = scenario.build(run)
    method.prepare(episode)
    clock = time.perf_counter
    update = bool(getattr(method, "uses_configuration", True))
    breakdown = getattr(method, "breakdown", None)
    start = clock()
    for k in range(steps):
        if clock() - start > budget:
            block.note = (block.note + "; " if block.note else "") + (
                f"stopped after {k} of {steps} steps: block budget {budget:g} s"
            )
            break
        block.steps += 1
        try:
            dq, elapsed, updating = _timed_step(episode, method, k, update)
            if not np.all(np.isfinite(dq)):
                raise FloatingPointError("the step is not finite")
        except Exception as exc:  # a benchmark reports failures, never dies of one
            _failure(block, exc)
            dq = np.zeros(0)
        else:
            block.times.append(elapsed)
            block.update_times.append(updating)
            if breakdown is not None and k % BREAKDOWN_EVERY == 0:
                try:
                    build, solve = breakdown(episode)
                except Exception:  # the breakdown is informative only
                    pass
                else:
                    block.build_times.append(build)
                    block.solve_times.append(solve)
        evaluation = episode.evaluate(dq) if dq.size else None
        if evaluation is not None:
            block.residuals.append(evaluation.residuals)
            block.violations.append(evaluation.violation)
            try:
                dq1 = np.asarray(method.step_primary(episode), dtype=float)
                alone = episode.evaluate(dq1).residuals[0] if np.all(np.isfinite(dq1)) else None
            except Exception:  # leakage is then unknown for this step
                alone = None
            block.alone.append(math.nan if alone is None else alone)
            score = getattr(episode, "score_step", None)
            if score is not None:  # the robots' check against the reference cascades
                score(dq)
        block.errors.append(episode.primary_error())
        block.step_norms.append(float(np.linalg.norm(dq)) if dq.size else math.inf)
        if answers is not None:
            answers.append(dq)
        if dq.size:
            episode.advance(dq)
    summary = getattr(episode, "summary", None)
    if summary is not None:
        block.extra = dict(summary())
    return block


def retime_block(
    scenario: Scenario,
    method: Method,
    run: int,
    answers: Sequence[np.ndarray],
    budget: float = BLOCK_BUDGET,
) -> tuple[list[float], list[float]] | str:
    """Time a block's steps once more (module notes): a fresh episode and method, the same
    ``answers`` (each step's ``dq`` of the first pass), the breakdown's untimed solves at
    the same steps (they update a kept solver's guesses). Only a block whose every step
    succeeded is replayed.

    Returns:
        ``(times, update_times)`` [s] per step, or why the pass was dropped: a step's
        answer differs from the first pass's by more than :data:`REPLAY_TOL`, a step
        failed, or the budget ran out.
    """
    episode = scenario.build(run)
    method.prepare(episode)
    clock = time.perf_counter
    update = bool(getattr(method, "uses_configuration", True))
    breakdown = getattr(method, "breakdown", None)
    times: list[float] = []
    update_times: list[float] = []
    start = clock()
    for k, expected in enumerate(answers):
        if clock() - start > budget:
            return f"stopped at step {k}: block budget {budget:g} s"
        try:
            dq, elapsed, updating = _timed_step(episode, method, k, update)
        except Exception as exc:  # as run_block's: the pass is dropped, never the sweep
            return f"step {k} failed: {type(exc).__name__}"
        gap = float(np.max(np.abs(dq - expected))) if dq.shape == expected.shape else math.inf
        if not gap <= REPLAY_TOL:
            return f"step {k} answered differently (by {gap:.1e})"
        times.append(elapsed)
        update_times.append(updating)
        if breakdown is not None and k % BREAKDOWN_EVERY == 0:
            with contextlib.suppress(Exception):
                breakdown(episode)
        episode.advance(expected)
    return times, update_times


def _fastest(block: Block, timed: tuple[list[float], list[float]] | str, index: int) -> None:
    """A pass's times into ``block``: each step's fastest (or the note of a dropped pass)."""
    if isinstance(timed, str):
        block.note = (block.note + "; " if block.note else "") + f"timing pass {index}: {timed}"
        return
    times, update_times = timed
    block.times = [min(a, b) for a, b in zip(block.times, times, strict=True)]
    block.update_times = [min(a, b) for a, b in zip(block.update_times, update_times, strict=True)]


def rotated(items: Sequence[Any], r: int) -> list[Any]:
    """``items`` rotated left by ``r`` (mod its length): round ``r``'s order of methods."""
    shift = r % len(items) if items else 0
    return list(items[shift:]) + list(items[:shift])


def time_blocks(
    steps: Mapping[str, Callable[[Any], Any]],
    inputs: Sequence[Any],
    rounds: int,
    warmup: int = 5,
) -> dict[str, np.ndarray]:
    """The protocol of :func:`run_scenario` for plain callables: per-step times [s].

    Each round runs one block per name, the block calling its step once per input, the
    order of the names :func:`rotated` by one between rounds; before round 0 each step
    runs on the first ``warmup`` inputs, untimed. Used by ``benchmarks/step_time.py``.

    Returns:
        ``{name: (rounds,) array}``, each entry a block's time over its length.
    """
    names = list(steps)
    for name in names:
        for x in inputs[:warmup]:
            steps[name](x)
    times: dict[str, list[float]] = {n: [] for n in names}
    for r in range(rounds):
        for name in rotated(names, r):
            step = steps[name]
            start = time.perf_counter()
            for x in inputs:
                step(x)
            times[name].append((time.perf_counter() - start) / len(inputs))
    return {n: np.array(t) for n, t in times.items()}


def run_scenario(job: Job, progress: Callable[[int], None] | None = None) -> JobResult:
    """Measure every method of one scenario in this process (the sweep's unit of work).

    Args:
        job: what to run; ``job.methods[0]`` is the timing baseline of the ratios.
        progress: called with 1 after each block, if given.

    Returns:
        One row per ``(method, solver, run)`` not in ``job.skip``, each with the
        baseline's median step time of the same run and the ratio to it, plus
        the residual traces of run 0 when the scenario asks for them.
    """
    return run_group([job], progress)[0]


def run_group(
    jobs: Sequence[Job], progress: Callable[[int], None] | None = None
) -> list[JobResult]:
    """Measure several scenarios in this process (a group shares a worker), interleaved.

    Each scenario's blocks are :func:`run_scenario`'s, but the group runs them run by
    run: round ``r`` of every scenario (the scenarios' order rotated by one per round, as
    the methods' within each), then each timing pass the same way. A target that
    compares two scenarios (planar50 against planar3) then compares blocks measured
    seconds apart, not minutes: run one after the other, the same code read 1.61, 2.17
    and 2.90 in three sweeps on this shared machine, where one process alternating the
    two read 1.89 and 1.90. One job's blocks come in the order they always did.
    """
    measuring = [_Measuring.of(job) for job in jobs]
    runs = max((m.job.runs for m in measuring), default=0)
    passes = max((m.job.passes for m in measuring), default=1)
    with quiet_output():
        for m in measuring:
            m.warm_up()
        for run in range(runs):
            for m in rotated(measuring, run):
                if run < m.job.runs:
                    m.first_pass(run, progress)
        for index in range(1, passes):
            for run in range(runs):
                for m in rotated(measuring, run + index):
                    if run < m.job.runs and index < m.job.passes:
                        m.timing_pass(run, index)
    worker = worker_id()
    return [m.result(worker) for m in measuring]


@dataclass
class _Measuring:
    """One scenario of a group being measured: its methods, blocks and first answers."""

    job: Job
    scenario: Scenario
    methods: list[tuple[MethodKey, Method]]
    blocks: dict[tuple[MethodKey, int], Block]
    answers: dict[tuple[MethodKey, int], list[np.ndarray]]

    @classmethod
    def of(cls, job: Job) -> _Measuring:
        catalogue = importlib.import_module(job.catalogue)
        methods = [(key, catalogue.make_method(*key)) for key in job.methods]
        return cls(job, catalogue.get_scenario(job.scenario), methods, {}, {})

    def warm_up(self) -> None:
        """Every method's untimed warm-up block (run 0)."""
        if self.job.warmup > 0:
            for _, method in self.methods:
                run_block(self.scenario, method, 0, self.job.warmup, self.job.budget)

    def first_pass(self, run: int, progress: Callable[[int], None] | None) -> None:
        """Round ``run``: one block per method, their order :func:`rotated` by ``run``."""
        job = self.job
        for key, method in rotated(self.methods, run):
            self.answers[key, run] = []
            self.blocks[key, run] = run_block(
                self.scenario, method, run, job.steps, job.budget, self.answers[key, run]
            )
            if progress is not None:
                progress(1)

    def timing_pass(self, run: int, index: int) -> None:
        """Timing pass ``index`` of run ``run``'s blocks whose every step was timed."""
        job = self.job
        for key, method in rotated(self.methods, run + index):
            block = self.blocks[key, run]
            if block.failures == 0 and block.steps == job.steps:
                timed = retime_block(self.scenario, method, run, self.answers[key, run], job.budget)
                _fastest(block, timed, index)

    def result(self, worker: str) -> JobResult:
        """The rows (ratios to the baseline's block of the same run) and run 0's traces."""
        job, scenario = self.job, self.scenario
        baseline = job.methods[0]
        rows: list[dict[str, Any]] = []
        traces: list[dict[str, Any]] = []
        for (key, run), block in self.blocks.items():
            base = self.blocks[baseline, run]
            base_median = float(np.median(base.times)) * 1e6 if base.times else math.nan
            if (key[0], key[1], run) not in job.skip:
                row = block_row(scenario, key, run, block)
                row["baseline_median_us"] = base_median
                row["ratio_to_baseline"] = row["t_median_us"] / base_median
                row["worker"] = worker
                row["session"] = job.session
                rows.append(row)
            if scenario.trace and run == 0:
                traces.append(
                    {
                        "scenario": scenario.name,
                        "method": key[0],
                        "solver": key[1],
                        "residuals": [list(r) for r in block.residuals],
                        "alone": block.alone,
                        "errors": block.errors,
                    }
                )
        rows.sort(key=lambda r: (r["method"], r["solver"], r["run"]))
        return JobResult(scenario.name, rows, traces, worker)
