"""Every mink 1.3 task in the first, a middle and the last level, on models that suit it.

For each task and position, through :func:`diffik.build_hierarchy`, :func:`diffik.solve_ik`
and :class:`diffik.IKSolver`:

- the task's level rows are mink's own: ``A = diag(c) J`` and ``b = -c a e`` are
  ``mink.Task.compute_qp_residual``'s weighted Jacobian and error (rows of cost 0
  dropped), and ``A^T A``, ``-A^T b`` are ``compute_qp_objective``'s ``(H, c)`` (the
  tasks here have ``lm_damping = 0``; diffik ignores it by design); an objective-only
  task's rows factor its ``(H, c)``: ``A^T A = H``, ``A^T b = -c``;
- :class:`diffik.IKSolver` builds the same rows (first step and fast path) and the same
  velocity;
- ``hdaqp`` meets the closed form within ``diffik.solve.registry.tolerance("hdaqp")``;
- strictness: level 1 of the answer is a least-squares optimum of level 1 alone (its
  residual equals numpy's ``lstsq`` residual to 1e-8);
- the default limits (``mink.ConfigurationLimit``) give a finite answer without error.

Models: an inline 7-DOF arm with two equalities (1 + 3 rows), an inline floating base,
and Menagerie's kuka_iiwa_14, unitree_g1, unitree_h1 and aloha (its two gripper
equalities) when ``mujoco_menagerie`` and ``MENAGERIE_ROOT`` are there (else skipped).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mink
import mujoco
import numpy as np
import pytest

import diffik
from diffik.solve.registry import tolerance
from tests.helpers.hqp_helpers import relative_error

DT = 0.01

#: A 7-DOF arm (six hinges and a slide) with a site, and two equalities: a joint
#: coupling (1 row) and a connect of the last body to a world point (3 rows).
ARM_XML = """
<mujoco>
  <option><flag gravity="disable"/></option>
  <worldbody>
    <body name="b1"><joint name="j1" axis="0 0 1" range="-3 3"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="1"/>
      <body name="b2" pos="0.3 0 0"><joint name="j2" axis="0 1 0" range="-3 3"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="1"/>
        <body name="b3" pos="0.3 0 0"><joint name="j3" axis="1 0 0" range="-3 3"/>
          <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.03" mass="0.8"/>
          <body name="b4" pos="0.2 0 0"><joint name="j4" axis="0 1 0" range="-3 3"/>
            <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.03" mass="0.6"/>
            <body name="b5" pos="0.2 0 0"><joint name="j5" axis="0 0 1" range="-3 3"/>
              <geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.03" mass="0.5"/>
              <body name="b6" pos="0.1 0 0"><joint name="j6" axis="1 0 0" range="-3 3"/>
                <geom type="sphere" size="0.03" mass="0.3"/>
                <body name="b7" pos="0.05 0 0">
                  <joint name="j7" type="slide" axis="1 0 0" range="-0.1 0.1"/>
                  <geom type="sphere" size="0.02" mass="0.1"/>
                  <site name="tip" pos="0.05 0 0"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <equality>
    <joint name="couple" joint1="j2" joint2="j4" polycoef="0 0.5 0 0 0"/>
    <connect name="pin" body1="b7" body2="world" anchor="0 0 0"/>
  </equality>
</mujoco>
"""

#: A floating base (free joint) with two 3-DOF legs and feet sites: nq = 13, nv = 12.
FLOAT_XML = """
<mujoco>
  <worldbody>
    <body name="torso" pos="0 0 1"><freejoint name="root"/>
      <geom type="box" size="0.1 0.15 0.2" mass="5"/>
      <site name="head" pos="0 0 0.2"/>
      <body name="left" pos="0 0.1 -0.2">
        <joint name="l1" axis="0 1 0" range="-2 2"/><joint name="l2" axis="1 0 0" range="-1 1"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.4" size="0.04" mass="1"/>
        <body pos="0 0 -0.4"><joint name="l3" axis="0 1 0" range="-2 2"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.4" size="0.04" mass="1"/>
          <site name="left_foot" pos="0 0 -0.4"/>
        </body>
      </body>
      <body name="right" pos="0 -0.1 -0.2">
        <joint name="r1" axis="0 1 0" range="-2 2"/><joint name="r2" axis="1 0 0" range="-1 1"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.4" size="0.04" mass="1"/>
        <body pos="0 0 -0.4"><joint name="r3" axis="0 1 0" range="-2 2"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.4" size="0.04" mass="1"/>
          <site name="right_foot" pos="0 0 -0.4"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


class Robot:
    """A model, a configuration a little away from its keyframe, a site and a body."""

    def __init__(self, model: mujoco.MjModel, q: np.ndarray, site: str, body: str) -> None:
        self.model, self.site, self.body = model, site, body
        self.q = q
        self.cfg = mink.Configuration(model, q)


def _arm() -> Robot:
    model = mujoco.MjModel.from_xml_string(ARM_XML)
    q = np.array([0.3, 0.4, -0.2, 0.5, 0.1, -0.3, 0.02])
    return Robot(model, q, "tip", "b3")


def _floating() -> Robot:
    model = mujoco.MjModel.from_xml_string(FLOAT_XML)
    q = np.zeros(model.nq)
    q[:7] = [0.05, -0.02, 1.0, np.cos(0.1), 0.0, np.sin(0.1), 0.0]
    q[7:] = [0.3, 0.1, -0.6, 0.2, -0.1, -0.4]
    return Robot(model, q, "left_foot", "right")


def _menagerie(name: str, key: str, site: str, body: str) -> Callable[[], Robot]:
    def load() -> Robot:
        mm = pytest.importorskip("mujoco_menagerie", reason="mujoco_menagerie not installed")
        root = os.environ.get("MENAGERIE_ROOT")
        if not root or not (Path(root) / name).is_dir():
            pytest.skip(f"MENAGERIE_ROOT ({root!r}) has no {name} folder")
        model = mm.get(name).model("scene")
        data = mujoco.MjData(model)
        mujoco.mj_resetDataKeyframe(model, data, model.key(key).id)
        q = data.qpos.copy()
        rng = np.random.default_rng(0)
        for j in range(model.njnt):  # hinges nudged inside their ranges
            if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
                a = model.jnt_qposadr[j]
                lo, hi = model.jnt_range[j] if model.jnt_limited[j] else (-1.0, 1.0)
                q[a] = np.clip(q[a] + 0.05 * rng.standard_normal(), lo + 1e-3, hi - 1e-3)
        return Robot(model, q, site, body)

    return load


ROBOTS: dict[str, Callable[[], Robot]] = {
    "arm": _arm,
    "floating": _floating,
    "iiwa": _menagerie("kuka_iiwa_14", "home", "attachment_site", "link4"),
    "g1": _menagerie("unitree_g1", "stand", "left_palm", "pelvis"),
    "h1": _menagerie("unitree_h1", "stand", "left_wrist", "pelvis"),
    "aloha": _menagerie("aloha", "neutral_pose", "left/gripper", "left/base_link"),
}
_LOADED: dict[str, Robot] = {}


def robot(name: str) -> Robot:
    if name not in _LOADED:
        _LOADED[name] = ROBOTS[name]()
    r = _LOADED[name]
    r.cfg.update(r.q)
    return r


def _nudge(rng_seed: int, n: int, scale: float) -> np.ndarray:
    return scale * np.random.default_rng(rng_seed).standard_normal(n)


# Each maker builds the task with a target a little away from the current state.
def frame_task(r: Robot) -> Any:
    t = mink.FrameTask(r.site, "site", position_cost=1.0, orientation_cost=[0.5, 0.2, 0.0])
    pose = r.cfg.get_transform_frame_to_world(r.site, "site")
    t.set_target(pose @ mink.SE3.exp(_nudge(1, 6, 0.02)))
    return t


def relative_frame_task(r: Robot) -> Any:
    t = mink.RelativeFrameTask(r.site, "site", r.body, "body", 1.0, 0.3)
    pose = r.cfg.get_transform(r.site, "site", r.body, "body")
    t.set_target(pose @ mink.SE3.exp(_nudge(2, 6, 0.02)))
    return t


def com_task(r: Robot) -> Any:
    t = mink.ComTask(cost=[1.0, 1.0, 0.5])
    t.set_target(r.cfg.data.subtree_com[1] + _nudge(3, 3, 0.01))
    return t


def posture_task(r: Robot) -> Any:
    t = mink.PostureTask(r.model, cost=0.1, gain=0.5)
    q = r.cfg.q.copy()
    mujoco.mj_integratePos(r.model, q, _nudge(4, r.model.nv, 0.05), 1.0)
    t.set_target(q)
    return t


def damping_task(r: Robot) -> Any:
    return mink.DampingTask(r.model, cost=0.2)


def dof_freezing_task(r: Robot) -> Any:
    return mink.DofFreezingTask(r.model, dof_indices=[1, r.model.nv - 2])


def look_at_task(r: Robot) -> Any:
    t = mink.LookAtTask(r.site, "site", axis=(1.0, 0.0, 0.0), cost=0.7)
    position = r.cfg.get_transform_frame_to_world(r.site, "site").translation()
    t.set_target(position + np.ones(3))
    return t


def axis_align_task(r: Robot) -> Any:
    t = mink.AxisAlignTask(r.site, "site", axis=(0.0, 0.0, 1.0), cost=0.7)
    t.set_target(np.array([0.1, 0.2, 1.0]))
    return t


def equality_task(r: Robot) -> Any:
    if r.model.neq == 2 and r.model.equality(0).name == "couple":  # the inline arm
        return mink.EqualityConstraintTask(r.model, cost=[1.0, 0.5], equalities=["pin", "couple"])
    return mink.EqualityConstraintTask(r.model, cost=1.0)  # all of the model's


def kinetic_energy_task(r: Robot) -> Any:
    t = mink.KineticEnergyRegularizationTask(cost=1e-3)
    t.set_dt(DT)
    return t


TASKS: dict[str, tuple[Callable[[Robot], Any], tuple[str, ...]]] = {
    "FrameTask": (frame_task, ("arm", "floating", "iiwa", "g1", "aloha")),
    "RelativeFrameTask": (relative_frame_task, ("arm", "floating", "g1", "aloha")),
    "ComTask": (com_task, ("arm", "floating", "g1", "h1")),
    "PostureTask": (posture_task, ("arm", "floating", "iiwa", "g1", "h1", "aloha")),
    "DampingTask": (damping_task, ("arm", "floating", "h1")),
    "DofFreezingTask": (dof_freezing_task, ("arm", "floating", "g1")),
    "LookAtTask": (look_at_task, ("arm", "iiwa", "aloha")),
    "AxisAlignTask": (axis_align_task, ("arm", "floating", "h1")),
    "EqualityConstraintTask": (equality_task, ("arm", "aloha")),
    "KineticEnergyRegularizationTask": (kinetic_energy_task, ("arm", "floating", "iiwa", "h1")),
}
CASES = [(t, m) for t, (_, models) in TASKS.items() for m in models]


def hierarchy_with(r: Robot, task: Any, position: str) -> tuple[list[list[Any]], int]:
    """``task`` alone in level 1, 2 (of 3) or 2 (the last of 2), other levels around it:
    above, one frozen DOF (leaves nv - 1 directions); below, a posture."""
    above = mink.DofFreezingTask(r.model, dof_indices=[r.model.nv - 1])
    below = mink.PostureTask(r.model, cost=1e-2)
    below.set_target(r.cfg.q)
    if position == "first":
        return [[task], [below]], 0
    if position == "middle":
        return [[above], [task], [below]], 1
    return [[above], [task]], 1


def mink_rows(task: Any, cfg: mink.Configuration) -> tuple[np.ndarray, np.ndarray]:
    """The rows mink's objective is made of, cost-0 rows dropped (the reference)."""
    if isinstance(task, mink.Task):
        jac, err, mu = task.compute_qp_residual(cfg)
        assert mu == 0.0
        keep = np.flatnonzero(np.asarray(task.cost) != 0)
        return jac[keep], err[keep]
    raise TypeError(task)


@pytest.mark.parametrize(
    ("task_name", "model_name", "position"),
    [(t, m, p) for t, m in CASES for p in ("first", "middle", "last")],
)
def test_every_mink_task_in_every_level(task_name: str, model_name: str, position: str) -> None:
    r = robot(model_name)
    make, _ = TASKS[task_name]
    task = make(r)
    levels, k = hierarchy_with(r, task, position)
    cfg, nv = r.cfg, r.model.nv

    h = diffik.build_hierarchy(cfg, levels, DT, limits=[])
    a, b = h.levels[k].A, h.levels[k].b
    assert a.shape[1] == nv and a.shape[0] > 0
    objective = task.compute_qp_objective(cfg)
    scale = max(1.0, float(np.abs(objective.H).max()))
    if isinstance(task, mink.Task):
        ref_a, ref_b = mink_rows(task, cfg)
        np.testing.assert_allclose(a, ref_a, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(b, ref_b, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(-a.T @ b, objective.c, rtol=1e-10, atol=1e-12 * scale)
    else:  # objective-only: the rows factor (H, c)
        np.testing.assert_allclose(a.T @ b, -objective.c, rtol=1e-10, atol=1e-12 * scale)
    np.testing.assert_allclose(a.T @ a, objective.H, rtol=1e-10, atol=1e-12 * scale)

    solver = diffik.IKSolver(r.model, levels, DT, limits=[])
    for _ in range(2):  # the validated first step, then the fast path
        built = solver.build(cfg)
        for lv, ref in zip(built.levels, h.levels, strict=True):
            np.testing.assert_array_equal(lv.A, ref.A)
            np.testing.assert_array_equal(lv.b, ref.b)

    dq_cf = diffik.solve_ik(cfg, levels, DT, solver="closed-form", limits=[]) * DT
    dq = diffik.solve_ik(cfg, levels, DT, solver="hdaqp", limits=[]) * DT
    np.testing.assert_allclose(solver.solve_v(cfg) * DT, dq, rtol=0, atol=1e-15)
    dq_qp = diffik.solve_ik(cfg, levels, DT, solver="quadprog", limits=[]) * DT
    assert relative_error(dq_qp, dq_cf) <= tolerance("quadprog"), (task_name, position)
    assert relative_error(dq, dq_cf) <= tolerance("hdaqp"), (task_name, position)

    # Strictness: level 1 is at its own least-squares optimum.
    a1, b1 = h.levels[0].A, h.levels[0].b
    best = np.linalg.lstsq(a1, b1, rcond=None)[0]
    assert np.linalg.norm(a1 @ dq - b1) <= np.linalg.norm(a1 @ best - b1) + 1e-8

    v = diffik.solve_ik(cfg, levels, DT)  # default limits: mink.ConfigurationLimit
    assert v.shape == (nv,) and np.all(np.isfinite(v))


def test_equality_task_rows_follow_the_active_equalities() -> None:
    """EqualityConstraintTask's row count changes with ``data.eq_active``: IKSolver
    re-plans and keeps building what build_hierarchy builds."""
    r = robot("arm")
    task = equality_task(r)
    levels = [[task], [damping_task(r)]]
    solver = diffik.IKSolver(r.model, levels, DT, limits=[])
    cfg = r.cfg
    assert solver.build(cfg).levels[0].A.shape == (4, 7)
    try:
        cfg.data.eq_active[r.model.equality("pin").id] = 0
        cfg.update()
        built = solver.build(cfg)
        ref = diffik.build_hierarchy(cfg, levels, DT, limits=[])
        assert built.levels[0].A.shape == ref.levels[0].A.shape == (1, 7)
        np.testing.assert_array_equal(built.levels[0].A, ref.levels[0].A)
        np.testing.assert_array_equal(built.levels[0].b, ref.levels[0].b)
        jac, err, _ = task.compute_qp_residual(cfg)
        np.testing.assert_allclose(built.levels[0].A, jac, rtol=1e-12)
        np.testing.assert_allclose(built.levels[0].b, err, rtol=1e-12)
    finally:
        cfg.data.eq_active[:] = 1
        cfg.update()
    assert solver.build(cfg).levels[0].A.shape == (4, 7)
