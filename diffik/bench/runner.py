"""The sweep: scenarios x methods x solvers, in one process, a process pool, or on Dask.

Scenarios are independent, so each one is a job (:class:`~diffik.bench.timing.Job`)
run whole in one worker: all its methods in one process, their timings
compared only with each other (each row records its worker). Scenarios of one
``group`` (the scaling arms, the 2/3/4-level hierarchies, the robots) run in the
same worker interleaved run by run (:func:`~diffik.bench.timing.run_group`), so they
can be compared too. Groups run

- in this process (``workers=1``, the default),
- in ``workers`` processes (``concurrent.futures.ProcessPoolExecutor``, spawned), or
- on a Dask distributed cluster at ``scheduler`` (``dask.distributed.Client``),
  for sweeps that outgrow one machine.

Rows already in the CSV (same scenario, method, solver and run) are not
measured again; rows are appended as each job finishes, so an interrupted
sweep resumes where it stopped. A progress bar (tqdm) counts blocks.
"""

from __future__ import annotations

import concurrent.futures
import importlib
import multiprocessing
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..exceptions import InvalidInput, UnknownSolver, import_extra
from . import store
from .timing import Job, JobResult, run_group

if TYPE_CHECKING:
    from tqdm import tqdm

#: The module that defines the real scenarios and methods.
DEFAULT_CATALOGUE = "diffik.bench.scenarios"
#: File names inside the output directory.
CSV_NAME = "results.csv"
TRACES_NAME = "traces.json"


@dataclass(frozen=True)
class SweepOptions:
    """What to run and where.

    Attributes:
        out: output directory (CSV, traces, report, figures).
        scenarios: scenario names to run, or None for all.
        solvers: keep only methods with these solver names (the timing baseline
            always runs), or None for all.
        quick: use each scenario's short settings (``quick_steps``, ``quick_runs``)
            and the catalogue's quick method list.
        workers: number of worker processes (1: this process).
        scheduler: address of a Dask scheduler (``tcp://host:port``), or None.
        catalogue: module with the scenarios and methods.
        progress: show a progress bar on stderr.
        report: write report.md, headline.md and the figures afterwards.
        notes: markdown for the report's closing note, or None.
        fresh: delete the output's CSV and traces first, so everything is measured again.
    """

    out: Path
    scenarios: tuple[str, ...] | None = None
    solvers: tuple[str, ...] | None = None
    quick: bool = False
    workers: int = 1
    scheduler: str | None = None
    catalogue: str = DEFAULT_CATALOGUE
    progress: bool = True
    report: bool = True
    notes: str | None = None
    fresh: bool = False


@dataclass
class SweepResult:
    """What a sweep did.

    Attributes:
        csv_path: the CSV holding every row (old and new).
        rows_written: rows measured and appended by this sweep.
        measured: scenarios measured (wholly or partly) by this sweep.
        skipped: scenarios whose rows were all in the CSV already.
        unavailable: scenarios not run because their scene cannot be loaded here (the
            Menagerie robots without ``mujoco_menagerie`` or ``MENAGERIE_ROOT``), with why.
        session: identifier written into this sweep's rows.
        report_path: report.md, if written.
    """

    csv_path: Path
    rows_written: int = 0
    measured: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    unavailable: dict[str, str] = field(default_factory=dict)
    session: str = ""
    report_path: Path | None = None


def _session() -> str:
    return f"{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}-{uuid.uuid4().hex[:6]}"


def plan(
    options: SweepOptions,
    done: set[store.Key],
    session: str = "",
    unavailable: dict[str, str] | None = None,
) -> tuple[list[Job], list[str]]:
    """The jobs still to run, and the scenarios skipped because they are fully measured.

    A scenario the catalogue's ``scenario_unavailable(name)`` gives a reason for is not
    run; the reason goes into ``unavailable`` (if given). A ``--quick`` sweep of every
    scenario leaves out the real-robot ones (tag ``"robot"``); naming them runs them.

    Raises:
        InvalidInput: an unknown scenario name (the message lists the known ones).
        UnknownSolver: an unknown solver name (the message lists the known ones).
    """
    catalogue = importlib.import_module(options.catalogue)
    names: list[str] = list(catalogue.scenario_names())
    chosen = names if options.scenarios is None else list(options.scenarios)
    for name in chosen:
        if name not in names:
            raise InvalidInput(f"unknown scenario {name!r}: expected one of {', '.join(names)}")
    if options.solvers is not None:
        known = list(catalogue.solver_names())
        for solver in options.solvers:
            if solver not in known:
                raise UnknownSolver(solver, known)
    jobs: list[Job] = []
    skipped: list[str] = []
    why_not = getattr(catalogue, "scenario_unavailable", None)
    for name in chosen:
        scenario = catalogue.get_scenario(name)
        if options.quick and options.scenarios is None and "robot" in scenario.tags:
            continue
        reason = why_not(name) if why_not is not None else None
        if reason is not None:
            if unavailable is not None:
                unavailable[name] = reason
            continue
        keys = list(catalogue.method_keys(scenario, quick=options.quick and not options.solvers))
        baseline, rest = keys[0], keys[1:]
        if options.solvers is not None:
            rest = [k for k in rest if k[1] in options.solvers]
        runs = scenario.quick_runs if options.quick else scenario.runs
        steps = scenario.quick_steps if options.quick else scenario.steps
        wanted = [baseline, *rest]
        todo = [k for k in wanted if any((name, *k, r) not in done for r in range(runs))]
        if not todo:
            skipped.append(name)
            continue
        methods = (baseline, *[k for k in todo if k != baseline])
        skip = frozenset(
            (m, s, r) for m, s in methods for r in range(runs) if (name, m, s, r) in done
        )
        jobs.append(Job(options.catalogue, name, methods, runs, steps, session, skip))
    return jobs, skipped


Group = tuple[Job, ...]


def _blocks(group: Group) -> int:
    return sum(len(job.methods) * job.runs for job in group)


def groups(jobs: Sequence[Job], group_of: dict[str, str]) -> list[Group]:
    """Jobs bundled by their scenario's group (a scenario without one is its own group)."""
    bundles: dict[str, list[Job]] = {}
    for job in jobs:
        bundles.setdefault(group_of.get(job.scenario) or job.scenario, []).append(job)
    return [tuple(b) for b in bundles.values()]


def _inline(work: Sequence[Group], bar: tqdm) -> Iterator[list[JobResult]]:
    for group in work:
        yield run_group(group, progress=bar.update)


def _pool(work: Sequence[Group], workers: int, bar: tqdm) -> Iterator[list[JobResult]]:
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = {pool.submit(run_group, group): group for group in work}
        for future in concurrent.futures.as_completed(futures):
            bar.update(_blocks(futures[future]))
            yield future.result()


def _dask(work: Sequence[Group], address: str, bar: tqdm) -> Iterator[list[JobResult]]:
    distributed = import_extra("distributed", "dask", "diffik bench --scheduler")
    Client, as_completed = distributed.Client, distributed.as_completed
    with Client(address) as client:
        futures = client.map(run_group, list(work), pure=False)
        sizes = {f.key: _blocks(g) for f, g in zip(futures, work, strict=True)}
        for future in as_completed(futures):
            bar.update(sizes[future.key])
            yield future.result()


def sweep(options: SweepOptions) -> SweepResult:
    """Run the benchmark sweep and (optionally) write the report.

    Raises:
        InvalidInput: bad options (unknown scenario, ``workers < 1``, a CSV with
            other columns).
        UnknownSolver: an unknown solver name.
        MissingExtra: tqdm, or matplotlib for the report, is not installed
            (``pip install 'diffik[bench]'``), or Dask for ``scheduler``
            (``'diffik[dask]'``); checked before anything runs.
    """
    if options.workers < 1:
        raise InvalidInput(f"workers must be >= 1, got {options.workers!r}")
    progress_bar = import_extra("tqdm", "bench", "diffik bench").tqdm
    if options.report:
        import_extra("matplotlib", "bench", "the benchmark's report")
    if options.scheduler is not None:
        import_extra("distributed", "dask", "diffik bench --scheduler")
    out = Path(options.out)
    csv_path = out / CSV_NAME
    result = SweepResult(csv_path=csv_path, session=_session())
    if options.fresh:
        csv_path.unlink(missing_ok=True)
        (out / TRACES_NAME).unlink(missing_ok=True)
    done = store.measured_keys(store.read_rows(csv_path))
    jobs, result.skipped = plan(options, done, result.session, result.unavailable)
    catalogue = importlib.import_module(options.catalogue)
    work = groups(jobs, {j.scenario: catalogue.get_scenario(j.scenario).group for j in jobs})
    total = sum(_blocks(group) for group in work)
    with progress_bar(
        total=total, unit="block", disable=not options.progress, desc="diffik bench"
    ) as bar:
        if options.scheduler is not None:
            results: Iterator[list[JobResult]] = _dask(work, options.scheduler, bar)
        elif options.workers > 1 and len(work) > 1:
            results = _pool(work, options.workers, bar)
        else:
            results = _inline(work, bar)
        for group_results in results:
            for job_result in group_results:
                result.rows_written += store.append_rows(csv_path, job_result.rows)
                store.write_traces(out / TRACES_NAME, job_result.traces)
                result.measured.append(job_result.scenario)
    if options.report:
        from .report import write_report

        result.report_path = write_report(out, store.read_rows(csv_path), notes=options.notes)
    return result


def summary(result: SweepResult) -> dict[str, Any]:
    """The sweep's outcome as JSON-ready data (for ``diffik bench --json``)."""
    return {
        "csv": str(result.csv_path),
        "report": None if result.report_path is None else str(result.report_path),
        "rows_written": result.rows_written,
        "measured": sorted(result.measured),
        "skipped": sorted(result.skipped),
        "unavailable": dict(sorted(result.unavailable.items())),
        "session": result.session,
    }
