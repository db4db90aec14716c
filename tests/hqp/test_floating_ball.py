"""IK solves on a floating base with a ball joint: the non-box limit paths.

A free joint (7 qpos, 6 dofs), a limited ball joint (4 qpos, 3 dofs) and a hinge: nq = 12,
nv = 10. mink's ConfigurationLimit with a limited ball joint is not a box limit (its rows
come from mink, :func:`diffik.hqp.hard_rows.hard_rows`' general path), the
VelocityLimit on the hinge and the ball is; the step must satisfy mink's own rows.
"""

from __future__ import annotations

from typing import Any

import mink
import mujoco
import numpy as np
import pytest

import diffik
from diffik.hqp.hard_rows import LimitRows

XML = """
<mujoco>
  <compiler angle="radian"/>
  <worldbody>
    <body name="base" pos="0 0 1">
      <freejoint/>
      <geom type="box" size="0.1 0.1 0.1" mass="1"/>
      <body name="upper" pos="0 0 0.1">
        <joint name="ball" type="ball" range="0 1.0" limited="true"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.4" size="0.03" mass="0.5"/>
        <body name="lower" pos="0 0 0.4">
          <joint name="elbow" type="hinge" axis="0 1 0" range="-2 2" limited="true"/>
          <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="0.3"/>
          <site name="tip" pos="0.3 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
DT = 0.01


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(XML)


def test_a_floating_base_with_a_ball_joint_solves_within_minks_rows(model) -> None:
    assert (model.nq, model.nv) == (12, 10)
    cfg = mink.Configuration(model)
    cfg.update(np.concatenate([[0, 0, 1, 1, 0, 0, 0], [1, 0, 0, 0], [0.5]]))
    tip = mink.FrameTask("tip", "site", position_cost=1.0, orientation_cost=0.0)
    goal = cfg.get_transform_frame_to_world("tip", "site")
    tip.set_target(mink.SE3.from_translation(np.array([0.05, 0.02, -0.03])) @ goal)
    base = mink.FrameTask("base", "body", position_cost=1.0, orientation_cost=1.0)
    base.set_target_from_configuration(cfg)  # the base holds still at level 1
    posture = mink.PostureTask(model, cost=1e-2)
    posture.set_target_from_configuration(cfg)
    limits = [
        mink.ConfigurationLimit(model),
        mink.VelocityLimit(model, {"ball": np.full(3, 2.0), "elbow": 2.0}),
    ]
    rows = LimitRows(limits, model)
    assert rows.stack is None and rows.positions == (1,)  # the ball makes it no box
    levels: list[list[Any]] = [[base], [tip], [posture]]
    ik = diffik.IKSolver(model, levels, DT, "hdaqp", limits)
    start = float(np.linalg.norm(tip.compute_error(cfg)[:3]))
    for _ in range(40):
        res = ik.solve(cfg)
        assert res.fallback is None and res.backend == "hdaqp"
        fn = diffik.solve_ik_result(cfg, levels, DT, "hdaqp", limits)
        np.testing.assert_allclose(res.dq, fn.dq, rtol=0, atol=1e-7)  # hdaqp's tolerance
        for limit in limits:  # mink's own rows hold (its ConfigurationLimit, ball included)
            con = limit.compute_qp_inequalities(cfg, DT)
            if con.G is not None and con.h is not None:
                assert np.all(con.G @ res.dq <= con.h + 1e-8), type(limit).__name__
        assert np.all(np.abs(res.dq[6:]) <= 2.0 * DT + 1e-9)  # ball and elbow speeds
        cfg.integrate_inplace(res.v, DT)
    assert res.level_residuals[0] < 1e-9  # the base held
    np.testing.assert_allclose(cfg.q[:3], [0, 0, 1], atol=1e-9)
    final = float(np.linalg.norm(tip.compute_error(cfg)[:3]))
    assert final < 1e-3 < start  # the tip reached its goal, 6 cm away
