"""The MuJoCo loop: the seed's fixed point in both modes, limits, tracking, arm7, solvers."""

import csv
import json
import math
from pathlib import Path
from typing import Any

import mink
import mujoco
import numpy as np
import pytest

import diffik
from diffik.loop.controller import Controller, seed_levels
from diffik.loop.run_log import RunLog, summarize
from diffik.loop.simulation import simulate
from diffik.loop.trajectories import CircleTrajectory, FixedTarget, JointTarget
from diffik.seed import reference as seed
from diffik.solve.registry import tight_solvers, tolerance

#: The seed's reference figures (diffik.seed.reference): the exact fixed point, the
#: minimum-norm joints reaching (3, 3), and its squared norm.
Q_STAR = np.array(seed.FIXED_POINT)
Q_STAR_NORM2 = seed.FIXED_POINT_NORM2
VMAX = 3.14159  # planar3's diffik_vmax [rad/s]
RANGE = 3.5  # planar3's joint range [rad]
#: Actuated mode, stated tolerances. At rest the servos hold q = q_ref exactly (no gravity
#: about the z hinges), so the fixed point is reached as in the kinematic mode; while the
#: arm moves, inertia makes the joints lag the references: at most SERVO_LAG [rad]
#: (measured 0.008 rad at the velocity limit), and the tip lags a 4 s circle of radius
#: 2 m by at most ACTUATED_TRACKING [m] (measured 7e-4 m).
SERVO_LAG = 0.02
ACTUATED_TRACKING = 2e-3
#: Kinematic tracking of the same circle (measured 1.4e-4 m): what remains is the
#: second-order term of the kinematics, 0.5 dq^T H dq per step, divided by the gain.
KINEMATIC_TRACKING = 5e-4


def seed_run(model, duration, mode="kinematic", solver="hdaqp", dt=1e-3, limits=None, **kw):
    tip, joints = seed_levels(model, dt=dt)
    controller = Controller(model, [[tip], [joints]], dt=dt, solver=solver, limits=limits)
    controller.bind(tip, kw.get("target", FixedTarget([3.0, 3.0])))
    q_des, mask = kw.get("q_des", np.zeros(3)), kw.get("mask", np.ones(3))
    controller.bind(joints, JointTarget(q_des, mask))
    return simulate(controller, duration, mode), controller, tip, joints


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return diffik.load_scene("planar3")


@pytest.fixture(scope="module")
def kinematic(model):
    return seed_run(model, 3.0)[0]


@pytest.fixture(scope="module")
def actuated(model):
    return seed_run(model, 3.0, mode="actuated")[0]


def test_kinematic_mode_reaches_the_seed_fixed_point(kinematic, model) -> None:
    np.testing.assert_allclose(kinematic.q[-1], Q_STAR, atol=1e-6)
    assert abs(kinematic.q[-1] @ kinematic.q[-1] - Q_STAR_NORM2) < 1e-6
    assert kinematic.tip_error[-1] < 1e-6
    summary = summarize(kinematic, model)
    assert summary.converged and summary.time_to_converge is not None
    assert summary.time_to_converge < 2.5  # "a few seconds" from the singular start
    assert summary.backend == "hdaqp" and summary.fallbacks == 0


def test_kinematic_mode_integrates_exactly_and_violates_no_limit(kinematic) -> None:
    dt = kinematic.metadata["dt"]
    # Hinge joints: q_{k+1} = q_k + v_k dt (mj_integratePos), to round-off.
    np.testing.assert_allclose(
        kinematic.q[1:], kinematic.q[:-1] + kinematic.v[:-1] * dt, atol=1e-14
    )
    assert np.abs(kinematic.q).max() <= RANGE + 1e-9
    # The limit is on the step dq = v dt [rad]; it holds to 1e-9 [rad].
    assert (np.abs(kinematic.v) * dt).max() <= VMAX * dt + 1e-9
    # The start is singular: the velocity limit is what carries the arm out of it.
    assert kinematic.active[:, kinematic.limit_names.index("VelocityLimit")].any()


def test_without_the_velocity_limit_the_arm_ends_pinned_at_its_limits(model) -> None:
    log, *_ = seed_run(model, 1.0, limits=[mink.ConfigurationLimit(model)])
    assert log.tip_error[-1] > 5.0  # far from the target, and staying there
    assert np.abs(log.q[-1]).min() > RANGE - 1e-3  # every joint at a limit
    assert not summarize(log, model).converged


def test_summarize_refuses_a_model_other_than_the_logs(kinematic) -> None:
    """Was an IndexError deep in the velocity check."""
    with pytest.raises(
        diffik.InvalidInput,
        match=r"the log was recorded on a model with nq = 3, nv = 3: expected the model given "
        r"\(nq = 7, nv = 7\)",
    ):
        summarize(kinematic, diffik.load_scene("arm7"))


@pytest.mark.parametrize("option", ["tol", "vtol", "hold"])
def test_summarize_rejects_non_positive_tolerances(kinematic, model, option) -> None:
    with pytest.raises(diffik.InvalidInput, match=f"{option} must be positive and finite"):
        options: dict[str, Any] = {option: -1.0}
        summarize(kinematic, model, **options)


def test_actuated_mode_reaches_the_seed_fixed_point(actuated, model) -> None:
    np.testing.assert_allclose(actuated.q[-1], Q_STAR, atol=1e-6)
    assert actuated.tip_error[-1] < 1e-6
    assert summarize(actuated, model).converged
    assert np.abs(actuated.q_ref - actuated.q).max() < SERVO_LAG
    # The commanded positions stay within range.
    assert np.abs(actuated.ctrl).max() <= RANGE and np.abs(actuated.q_ref).max() <= RANGE


def test_actuated_commands_stay_in_range_when_level_2_asks_beyond_it(model) -> None:
    """Joint 3 asked for 4 rad, beyond its 3.5 rad limit, while the tip holds (3, 3)."""
    log, *_ = seed_run(
        model, 3.0, mode="actuated", q_des=np.array([0.0, 0.0, 4.0]), mask=np.array([0, 0, 1])
    )
    assert log.ctrl[:, 2].max() <= RANGE and log.q_ref[:, 2].max() <= RANGE
    assert log.q[:, 2].max() <= RANGE + 1e-4  # the joint's own overshoot (measured 7e-6)
    assert abs(log.q[-1, 2] - RANGE) < 1e-6  # pressed against the limit, held there
    assert log.tip_error[-1] < 1e-6  # while level 1 keeps the tip on the target
    # Level 2 is then left with the part the limit forbids: gain * (4 - 3.5).
    assert log.level_residuals[-1, 1] == pytest.approx(0.01 * (4.0 - RANGE), rel=1e-5)


def test_the_control_period_may_be_a_multiple_of_the_time_step(model) -> None:
    log, *_ = seed_run(model, 3.0, mode="actuated", dt=0.002)
    assert log.steps == 1500
    np.testing.assert_allclose(log.q[-1], Q_STAR, atol=1e-6)
    tip, joints = seed_levels(model, dt=0.0015)
    controller = Controller(model, [[tip], [joints]], dt=0.0015)
    with pytest.raises(diffik.InvalidInput, match=r"dt = 0.0015 s must be an integer multiple"):
        simulate(controller, 1.0, "actuated")


def _closed_form_level2_residual(model, tip, joints, circle, t, q, dt) -> float:
    cfg = mink.Configuration(model, q)
    circle.apply(tip, t, dt)
    hierarchy = diffik.build_hierarchy(cfg, [[tip], [joints]], dt, limits=[])
    (a1, b1), (a2, b2) = [(lv.A, lv.b) for lv in hierarchy.levels]
    dq, _ = diffik.task_priority([(a1, b1), (a2, b2)])
    return float(np.linalg.norm(a2 @ dq - b2))


@pytest.mark.parametrize("mode", ["kinematic", "actuated"])
def test_a_circle_is_tracked_and_level_2_is_as_low_as_level_1_allows(model, mode) -> None:
    circle = CircleTrajectory([6.0, 0.0], 2.0, 4.0)
    log, _, tip, joints = seed_run(model, 6.0, mode=mode, target=circle)
    tail = log.t >= 2.0
    bound = KINEMATIC_TRACKING if mode == "kinematic" else ACTUATED_TRACKING
    assert log.tip_error[tail].max() < bound
    assert not log.active[tail].any()
    assert log.level_residuals[tail, 0].max() < 1e-8
    # Level 2's residual is the closed form's (the lexicographic optimum) at each state.
    for k in np.flatnonzero(tail)[::100]:
        ref = _closed_form_level2_residual(model, tip, joints, circle, log.t[k], log.q[k], 1e-3)
        assert log.level_residuals[k, 1] == pytest.approx(ref, rel=1e-7, abs=1e-10)


def test_arm7_reaches_twenty_random_reachable_poses(tmp_path: Path) -> None:
    """Poses by FK of random configurations around home (half the half-range, seeded)."""
    model = diffik.load_scene("arm7")
    data = mujoco.MjData(model)
    home = model.key_qpos[0].copy()
    lo, hi = model.jnt_range.T
    vmax = diffik.velocity_limit(model).limit
    rng = np.random.default_rng(7)
    dt = 0.005  # 200 Hz keeps the 20 runs within the test budget
    for _ in range(20):
        q = np.clip(home + 0.5 * rng.uniform(-1, 1, 7) * (hi - lo) / 2, 0.95 * lo, 0.95 * hi)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pose = FixedTarget(data.site("tip").xpos.copy(), data.site("tip").xmat.reshape(3, 3))
        tip, joints = seed_levels(model, dt=dt)
        controller = Controller(model, [[tip], [joints]], dt=dt)
        controller.bind(tip, pose)
        controller.bind(joints, JointTarget(home, np.ones(7)))
        log = simulate(controller, 3.0, "kinematic", home)
        summary = summarize(log, model, tol=1e-4)
        assert summary.converged, f"target from q = {q}"
        assert log.tip_error[-1] < 1e-6 and log.orientation_error[-1] < 1e-6
        assert np.all(log.q >= lo - 1e-9) and np.all(log.q <= hi + 1e-9)
        assert (np.abs(log.v) * dt - vmax * dt).max() <= 1e-9


#: The loop integrates per-step differences: a per-step bias d shifts the fixed point by
#: d / gain (gain 0.01), and the velocity-saturated transient amplifies more. Active-set
#: solvers and ADMM with tight settings meet hdaqp to 1e-6 [rad] along the whole seed run
#: (measured: daqp 6e-7, quadprog and pyqpmad 8e-11, osqp 1e-9, qpalm 9e-9, scs 2e-9).
#: Interior-point solvers are looser when the velocity limit is active (clarabel and piqp
#: up to 3e-5 rad per step, measured): along the run they meet it to IPM_TRAJECTORY [rad]
#: (measured 4.9e-4 clarabel, 1.7e-4 piqp, 6e-7 proxqp, 3e-7 cvxopt).
TRAJECTORY = 1e-6
IPM_TRAJECTORY = 5e-3
IPM = ("clarabel", "cvxopt", "piqp", "proxqp")
#: The reference, and the closed form (which refuses the limits' inequality rows).
NOT_COMPARED = ("hdaqp", "closed-form")


@pytest.fixture(scope="module")
def reference(model):
    return seed_run(model, 0.5)[0]


@pytest.mark.parametrize("solver", [s for s in tight_solvers() if s not in NOT_COMPARED])
def test_tight_solvers_give_the_same_trajectory(model, reference, solver) -> None:
    log, *_ = seed_run(model, 0.5, solver=solver)
    bound = IPM_TRAJECTORY if solver in IPM else TRAJECTORY
    assert np.abs(log.q - reference.q).max() < max(bound, 10 * tolerance(solver))


def test_log_saves_and_loads(kinematic, tmp_path: Path) -> None:
    kinematic.metadata["scene"] = "planar3"
    loaded = RunLog.load(kinematic.save(tmp_path / "run.npz"))
    for name in RunLog.ARRAYS:
        np.testing.assert_array_equal(getattr(loaded, name), getattr(kinematic, name))
    assert loaded.metadata == kinematic.metadata
    assert loaded.limit_names == kinematic.limit_names
    path = kinematic.save(tmp_path / "run.csv")
    with path.open() as f:
        meta = json.loads(f.readline().removeprefix("# "))
        rows = list(csv.DictReader(f))
    assert meta["scene"] == "planar3" and meta["mode"] == "kinematic"
    assert len(rows) == kinematic.steps
    assert float(rows[-1]["q_1"]) == kinematic.q[-1, 1]  # repr round-trips exactly
    assert rows[0]["backend"] == "hdaqp" and rows[5]["active_1"] in ("0", "1")
    with pytest.raises(diffik.InvalidInput, match=r"must end in \.npz or \.csv, got '.*\.txt'"):
        kinematic.save(tmp_path / "run.txt")
    junk = tmp_path / "junk.npz"
    junk.write_text("not a log")  # was numpy's ValueError about pickled data
    with pytest.raises(diffik.InvalidInput, match=r"junk\.npz' is not a run log written by "):
        RunLog.load(junk)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))  # an npz, not a log: was a KeyError
    with pytest.raises(diffik.InvalidInput, match=r"other\.npz' is not a run log .*KeyError"):
        RunLog.load(tmp_path / "other.npz")
    with pytest.raises(FileNotFoundError):
        RunLog.load(tmp_path / "missing.npz")


def test_summary_time_to_converge_on_a_synthetic_decay(model) -> None:
    n, dt = 2000, 1e-3
    log = RunLog.empty(n, 3, 3, 0, 1, ())
    log.t[:] = np.arange(n) * dt
    log.metadata["dt"] = dt
    log.target_position[:] = 0.0
    log.tip_position[:, 0] = np.exp(-5.0 * log.t)  # error e(t) = exp(-5 t)
    summary = summarize(log, model, tol=1e-2, vtol=1.0)
    assert summary.converged and summary.time_to_converge is not None
    assert abs(summary.time_to_converge - math.log(100.0) / 5.0) <= dt
    log.tip_position[-50:, 0] = 1.0  # a relapse at the end: not converged
    relapsed = summarize(log, model, tol=1e-2, vtol=1.0)
    assert not relapsed.converged and relapsed.time_to_converge is None


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"duration": 0.0}, diffik.InvalidInput, "duration must be positive and finite"),
        ({"mode": "dynamic"}, diffik.InvalidInput, "mode must be one of kinematic, actuated"),
        ({"q0": [0.0, 0.0]}, diffik.InvalidInput, r"q0 must be 3 finite numbers, got \[0.0, 0.0\]"),
    ],
)
def test_simulate_refuses_bad_arguments(model, kwargs, error, message) -> None:
    tip, joints = seed_levels(model)
    controller = Controller(model, [[tip], [joints]])
    args = {"duration": 1.0, "mode": "kinematic", **kwargs}
    with pytest.raises(error, match=message):
        simulate(controller, **args)


def test_a_run_whose_log_would_not_fit_in_memory_is_refused(model, monkeypatch) -> None:
    """simulate preallocates its log: 1e9 s at dt = 1 ms asked numpy for hundreds of GiB
    and raised a raw MemoryError (or was killed)."""
    import diffik.loop.simulation as sim

    tip, joints = seed_levels(model)
    controller = Controller(model, [[tip], [joints]])
    controller.bind(tip, FixedTarget([3.0, 3.0]))
    per_step = RunLog.bytes_per_step(3, 3, 0, 2, controller.limit_names)
    seven = RunLog.empty(7, 3, 3, 0, 2, controller.limit_names)
    assert 7 * per_step == sum(getattr(seven, name).nbytes for name in RunLog.ARRAYS)
    monkeypatch.setattr(sim, "_physical_memory", lambda: 2**30)  # a 1 GiB machine
    steps = math.ceil(0.5 * 2**30 / per_step) + 1  # just over half of it
    with pytest.raises(
        diffik.InvalidInput,
        match=rf"duration / dt = .* = {steps} control steps: their log would take 0\.5 GiB, "
        r"more than 0\.5 of this machine's 1 GiB: expected a shorter duration or a longer dt",
    ):
        simulate(controller, (steps - 0.5) * controller.dt)
    monkeypatch.setattr(sim, "_physical_memory", lambda: None)  # a platform that does not say
    empty = RunLog.empty

    def refuse(cls: type[RunLog], n: int, *args: Any) -> RunLog:
        if n > 10**6:
            raise MemoryError
        return empty(n, *args)

    monkeypatch.setattr(RunLog, "empty", classmethod(refuse))
    with pytest.raises(diffik.InvalidInput, match=r"more than numpy could allocate"):
        simulate(controller, 1e9)
    assert simulate(controller, 0.01).steps == 10  # a run that fits is unchanged
