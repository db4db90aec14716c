"""Targets, tables and report writers on hand-made rows (no measurement)."""

import math
from pathlib import Path
from typing import Any

import pytest

from diffik.bench import report, tables, targets
from diffik.bench.methods import BASELINE
from tests.helpers.bench_fakes import full_row

MINK = targets.MINK_DAQP
PNG = b"\x89PNG\r\n\x1a\n"


def timed(scenario: str, key: tuple[str, str], run: int, t: float, base: float, **more: Any):
    return full_row(
        scenario=scenario, method=key[0], solver=key[1], run=run, t_median_us=t,
        t_p95_us=1.5 * t, t_p99_us=more.pop("p99", 2 * t), baseline_median_us=base,
        ratio_to_baseline=t / base, success_rate=more.pop("success", 1.0),
        leakage=more.pop("leakage", 0.0), violation=0.0, res1_final=1e-12, res2_final=0.5,
        steps_to_converge=more.pop("converge", 12.0), **more,
    )  # fmt: skip


@pytest.fixture
def rows() -> list[dict[str, Any]]:
    out = []
    for run, base in ((0, 50.0), (1, 60.0)):
        out += [
            timed("seed", BASELINE, run, base, base),
            timed("seed", targets.HDAQP, run, (20.0, 40.0)[run], base, leakage=1e-12),
            timed("seed", MINK, run, 100.0, base, leakage=1e-5,
                  converge=(14.0, math.nan)[run]),
            timed("seed", targets.CASCADE_DAQP, run, 90.0, base),
            timed("seed", targets.CLOSED_FORM, run, 0.5 * base, base),
            timed("arm7-poses", targets.HDAQP, run, 300.0, 30.0, p99=(900.0, 1300.0)[run],
                  levels=3, res3_final=0.25),
            timed("arm7-poses", BASELINE, run, 30.0, 30.0, levels=3),
            timed("scale-planar3", targets.HDAQP, run, 10.0, 5.0, nlinks=3),
            timed("scale-planar50", targets.HDAQP, run, 40.0, 8.0, nlinks=50),
            timed("seed", ("cascade", "quadprog"), run, 80.0, base, success=0.25,
                  note="SolverFailure: no solution"),
        ]  # fmt: skip
    return out


def by_name(found: list[targets.Check]) -> dict[str, targets.Check]:
    return {c.name: c for c in found}


def test_targets_pair_runs_of_one_worker(rows: list[dict[str, Any]]) -> None:
    found = targets.checks(rows)
    names = [c.name for c in found]
    assert len(found) == 8  # no robot rows: issue 11's robot targets are left out
    assert targets.robot_checks(rows) == []
    seed_hdaqp = found[0]
    assert seed_hdaqp.value == pytest.approx(0.3)  # median of 20/100 and 40/100
    assert seed_hdaqp.met is True
    assert found[1].value is None and found[1].met is None  # no arm7-seed rows
    assert "no run of hdaqp and mink-1e-02/daqp" in found[1].detail
    assert found[2].value == pytest.approx(0.9) and found[2].met is True
    assert found[4].value == pytest.approx(0.5) and found[4].met is True
    p99 = by_name(found)[names[5]]
    assert p99.value == 1100.0 and p99.met is False  # the median over runs
    assert "worst run 1300 us" in p99.detail
    scaling = by_name(found)[names[6]]
    assert scaling.value == pytest.approx(4.0) and scaling.met is False
    assert scaling.threshold == targets.SCALING_TARGET == 2.0
    leak = found[7]
    assert leak.value == pytest.approx(1e-12) and leak.met is True
    assert "mink 1e-02: 1.0e-05" in leak.detail


def test_issue_11_robot_targets() -> None:
    """Each robot's hdaqp / mink-stack ratio against its bound, the humanoids' p99 over
    median, the functional call on the iiwa, the cascade against the same peer."""
    rows = []
    for run in (0, 1):
        for robot, t in (("unitree_g1", 90.0), ("unitree_h1", 110.0), ("aloha", 70.0),
                         ("kuka_iiwa_14", 30.0)):  # fmt: skip
            scenario = f"robot-{robot}"
            rows += [
                timed(scenario, targets.MINK_STACK, run, 100.0, 100.0),
                timed(scenario, targets.HDAQP, run, t, 100.0, p99=(1.5, 3.0)[run] * t),
                timed(scenario, targets.CASCADE_DAQP, run, 120.0, 100.0),
                timed(scenario, targets.SOLVE_IK, run, 50.0, 100.0),
            ]
    found = {c.name: c for c in targets.robot_checks(rows)}
    g1 = found["IKSolver (hdaqp) <= 1 x mink's weighted step, unitree_g1"]
    assert g1.value == pytest.approx(0.9) and g1.met is True
    h1 = found["IKSolver (hdaqp) <= 1 x mink's weighted step, unitree_h1"]
    assert h1.value == pytest.approx(1.1) and h1.met is False
    assert found["IKSolver (hdaqp) <= 0.8 x mink's weighted step, aloha"].met is True
    assert found["IKSolver (hdaqp) <= 0.35 x mink's weighted step, kuka_iiwa_14"].met is True
    fn = found["functional solve_ik <= 0.6 x mink's weighted step, kuka_iiwa_14"]
    assert fn.value == pytest.approx(0.5) and fn.met is True
    p99 = found["IKSolver (hdaqp) p99 <= 2 x its median, unitree_g1"]
    assert p99.value == pytest.approx(2.25) and p99.met is False  # median of 1.5 and 3
    cascade = found["cascade (daqp) <= 1.0 x mink's weighted step, aloha"]
    assert cascade.value == pytest.approx(1.2) and cascade.met is False
    arm7 = found["IKSolver (hdaqp) <= 0.35 x mink (daqp), arm7 pose / posture / damping"]
    assert arm7.value is None and arm7.met is None  # no arm7-poses rows of mink


def test_ratio_across_sessions_goes_through_the_baseline(rows: list[dict[str, Any]]) -> None:
    moved = [
        {**r, "session": "S2", "worker": "w2"} if (r["method"], r["solver"]) == MINK else r
        for r in rows
    ]
    value, how = targets.paired_ratio(moved, targets.HDAQP, MINK, "seed")
    # Per run: (20/50) / (100/50) = 0.2 and (40/60) / (100/60) = 0.4.
    assert value == pytest.approx(0.3)
    assert "baseline" in how
    value, how = targets.paired_ratio(moved, targets.HDAQP, targets.HDAQP, "scale-planar50",
                                      "scale-planar3")  # fmt: skip
    assert value == pytest.approx(4.0)


def test_metric_table_medians_and_normalized_sgm(rows: list[dict[str, Any]]) -> None:
    keys = [BASELINE, targets.HDAQP, MINK]
    text = tables.metric_table(rows, keys, ["seed"], "t_median_us", "median", tables.fmt_time,
                               sgm=True)  # fmt: skip
    lines = text.splitlines()
    assert lines[0] == "| method | seed | sgm (best = 1) |"
    # hdaqp: median(20, 40) = 30 is the best; on one scenario the sgm is the value itself.
    assert lines[3] == "| hdaqp | 30.0 | 1.00 |"
    assert lines[2] == f"| numpy-pinv | 55.0 | {55 / 30:.2f} |"
    assert lines[4] == f"| mink-1e-02/daqp | 100 | {100 / 30:.2f} |"
    # Two scenarios: hdaqp has no time on the second, so it counts 10 x the slowest (600).
    two = [*rows, timed("other", BASELINE, 0, 60.0, 60.0), timed("other", MINK, 0, 30.0, 60.0)]
    lines = tables.metric_table(two, keys, ["seed", "other"], "t_median_us", "median",
                                tables.fmt_time, sgm=True).splitlines()  # fmt: skip
    shift = tables.TIME_SHIFT_US

    def sgm(a: float, b: float) -> float:
        return math.sqrt((a + shift) * (b + shift)) - shift

    means = [sgm(55.0, 60.0), sgm(30.0, 600.0), sgm(100.0, 30.0)]
    best = min(means)
    assert best == means[2]  # mink: slow on seed, fastest on the other
    assert lines[2] == f"| numpy-pinv | 55.0 | 60.0 | {means[0] / best:.2f} |"
    assert lines[3] == f"| hdaqp | 30.0 | — | {sgm(30.0, 600.0) / best:.2f} |"
    assert lines[4] == f"| mink-1e-02/daqp | 100 | 30.0 | {sgm(100.0, 30.0) / best:.2f} |"
    assert tables.steps_cell(targets.select(rows, "seed", MINK)) == "14 (1/2)"
    assert tables.steps_cell([]) == "—"
    assert tables.method_keys(rows)[:3] == [BASELINE, targets.CLOSED_FORM, targets.HDAQP]


def test_breakdown_table_lists_the_headline_methods(rows: list[dict[str, Any]]) -> None:
    split = [{**r, "t_update_us": 2.0, "t_build_us": 5.0, "t_solve_us": 9.0} for r in rows]
    text = report.breakdown_table(split)
    assert text is not None
    lines = text.splitlines()
    assert lines[0] == "| scenario | method | update | build | solve | step |"
    assert "| seed | hdaqp | 2.0 | 5.0 | 9.0 | 30.0 |" in lines
    assert "| arm7-poses | numpy-pinv | 2.0 | 5.0 | 9.0 | 30.0 |" in lines
    assert not any("quadprog" in line for line in lines)  # only the headline methods
    assert report.breakdown_table([]) is None


def test_write_report_and_headline(tmp_path: Path, rows: list[dict[str, Any]]) -> None:
    trace = {
        "scenario": "seed",
        "method": "hdaqp",
        "solver": "hdaqp",
        "residuals": [[1.0, 2.0], [1e-3, 1.5], [0.0, 1.4]],
        "alone": [1.0, 1e-3, 0.0],
    }
    path = report.write_report(tmp_path, rows, traces={"seed|hdaqp|hdaqp": trace},
                               notes="Why: the machine was busy.")  # fmt: skip
    text = path.read_text()
    for section in ("## Solvers", "## Scenarios", "## Targets", "### Step time, median [us]",
                    "### Priority leakage (worst step)", "### Level 3 residual at the last step",
                    "## Figures", "## Known limitations", "## Closing note"):  # fmt: skip
        assert section in text, section
    assert "| mujoco | " in text and "| qpsolvers | " in text and "| CPU | " in text
    targets_table = text.split("## Targets")[1]
    assert targets_table.splitlines()[3] == "|:---|---:|---:|:---|:---|"  # text columns left
    assert "**Target missed**: arm7, three levels (pose, posture, damping), all limits" in text
    assert "measured 1100 us, bound 1000 us" in text
    assert "cascade/quadprog failed 75 % of the steps of seed: `SolverFailure" in text
    assert "Why: the machine was busy." in text
    level3 = text.split("### Level 3 residual at the last step")[1].split("###")[0]
    assert "arm7-poses" in level3 and "seed" not in level3  # only scenarios with 3 levels
    for name in ("step_time.png", "scaling.png", "leakage.png", "residual_traces_seed.png"):
        assert (tmp_path / name).read_bytes()[:8] == PNG, name
        assert f"]({name})" in text
    headline = (tmp_path / "headline.md").read_text().splitlines()
    assert headline[0] == "| target | measured | bound |  |"
    assert len(headline) == 2 + 8
    assert headline[2].endswith("| 0.30 | 0.50 | met |")
    assert "| 1100 us | 1000 us | **missed** |" in "\n".join(headline)


def test_scenarios_are_reported_in_catalogue_order(rows: list[dict[str, Any]]) -> None:
    shuffled = [*reversed(rows), full_row(scenario="zz-unknown")]
    order = report.scenario_order(shuffled)
    assert order == ["seed", "arm7-poses", "scale-planar3", "scale-planar50", "zz-unknown"]


def test_cpu_model_reads_proc_cpuinfo(tmp_path: Path) -> None:
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: Test CPU 9000\n\nmodel name\t: Test CPU 9000\n")
    assert report.cpu_model(info) == "Test CPU 9000 (2 cores)"


def test_cpu_model_falls_back_to_platform_when_cpuinfo_is_absent_or_nameless(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(report.platform, "processor", lambda: "Fake Processor")
    monkeypatch.setattr(report.platform, "machine", lambda: "fake64")
    assert report.cpu_model(tmp_path / "absent") == "Fake Processor"
    monkeypatch.setattr(report.platform, "processor", lambda: "")
    assert report.cpu_model(tmp_path / "absent") == "fake64"
    nameless = tmp_path / "cpuinfo"
    nameless.write_text("processor\t: 0\nflags\t: fpu\n")
    assert report.cpu_model(nameless) == "fake64"
