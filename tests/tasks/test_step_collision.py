"""diffik.StepCollisionAvoidanceLimit's rows are mink's CollisionAvoidanceLimit's without
the +inf rows (the pairs beyond the detection distance), ``h`` multiplied by ``dt``: ``h``
exactly, ``G`` to round-off, on ALOHA with its arms closing in and on a small model with
every branch (a plane, penetration, below the minimum distance, no broadphase)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import mink
import mujoco
import numpy as np
import pytest

import diffik
from tests.helpers.aloha import closing_in

DT = 0.01
#: |G - mink's G| allowed: the contact Jacobians are summed in another order.
G_ATOL = 1e-14


def minks(limit: diffik.StepCollisionAvoidanceLimit, cfg: mink.Configuration) -> Any:
    return mink.CollisionAvoidanceLimit.compute_qp_inequalities(limit, cfg, DT)


def assert_rows_are_minks(
    limit: diffik.StepCollisionAvoidanceLimit, cfg: mink.Configuration
) -> int:
    """Our rows against mink's at ``cfg``; the number of rows."""
    ours, theirs = limit.compute_qp_inequalities(cfg, DT), minks(limit, cfg)
    assert ours.G is not None and ours.h is not None and theirs.G is not None
    near = np.isfinite(theirs.h)
    assert ours.G.shape == (int(near.sum()), cfg.model.nv)
    np.testing.assert_array_equal(ours.h, theirs.h[near] * DT)
    np.testing.assert_allclose(ours.G, theirs.G[near], rtol=0, atol=G_ATOL)
    return int(near.sum())


def test_aloha_rows_are_minks_as_the_arms_close_in(
    menagerie_model: Callable[..., mujoco.MjModel],
) -> None:
    model = menagerie_model("aloha")
    stack, solver, cfg = closing_in(model)
    limit = stack.limits[-1]
    assert isinstance(limit, diffik.StepCollisionAvoidanceLimit)
    counts = []
    for _ in range(40):
        counts.append(assert_rows_are_minks(limit, cfg))
        cfg.integrate_inplace(solver.solve_v(cfg), DT)
    assert counts[0] == 0 and max(counts) >= 30 and any(0 < c < 10 for c in counts)


SCENE = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1"/>
    <body name="a" pos="0 0 0.5">
      <joint name="ax" type="slide" axis="1 0 0"/>
      <joint name="az" type="slide" axis="0 0 1"/>
      <geom name="a1" type="capsule" size="0.05 0.1" euler="0 90 0"/>
      <body name="a2" pos="0.2 0 0">
        <joint name="ah" type="hinge" axis="0 1 0"/>
        <geom name="a2" type="sphere" size="0.05" pos="0.05 0 0"/>
      </body>
    </body>
    <body name="b" pos="0.6 0 0.5">
      <joint name="bh" type="hinge" axis="0 0 1"/>
      <geom name="b1" type="box" size="0.05 0.05 0.05"/>
      <geom name="b2" type="capsule" size="0.03 0.1" pos="0 0 -0.15"/>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.mark.parametrize("broadphase", ["sphere-and-plane", "off"])
@pytest.mark.parametrize("relaxation", [0.0, 0.2])
def test_every_branch_of_minks_rows(broadphase: str, relaxation: float) -> None:
    model = mujoco.MjModel.from_xml_string(SCENE)
    limit = diffik.StepCollisionAvoidanceLimit(
        model,
        [(["a1", "a2"], ["b1", "b2", "floor"])],
        gain=0.7,
        minimum_distance_from_collisions=0.02,
        collision_detection_distance=0.1,
        bound_relaxation=relaxation,
    )
    if broadphase == "off":
        limit.broadphase = False
    else:
        limit.broadphase_min_pairs = 0  # mink's broadphase on its few pairs (planes too)
    cfg = mink.Configuration(model)
    seen = set()
    for ax in np.linspace(0.0, 0.4, 41):
        for az in (0.0, -0.4, -0.46):  # a2 over the floor, then into it
            cfg.update(np.array([ax, az, 0.3 * ax, 2.0 * ax]))
            rows = assert_rows_are_minks(limit, cfg)
            d = min(
                mujoco.mj_geomDistance(model, cfg.data, a, b, 1.0, np.zeros(6))
                for a, b in limit.geom_id_pairs
            )
            seen.add((rows > 0, d < 0.0, 0.0 <= d <= 0.02))
    assert (False, False, False) in seen  # no pair near
    assert any(s[1] for s in seen)  # penetration: the row's sign flips
    assert any(s[2] for s in seen)  # below the minimum distance: h = relaxation dt


def test_new_pairs_after_construction_are_used() -> None:
    model = mujoco.MjModel.from_xml_string(SCENE)
    limit = diffik.StepCollisionAvoidanceLimit(
        model, [(["a1"], ["b1"])], collision_detection_distance=0.3
    )
    cfg = mink.Configuration(model, np.array([0.3, 0.0, 0.0, 0.0]))
    assert assert_rows_are_minks(limit, cfg) == 1
    limit.geom_id_pairs = [*limit.geom_id_pairs, (1, 4)]  # a1 and b2, set by hand
    limit.max_num_contacts = 2
    assert assert_rows_are_minks(limit, cfg) == 2
    limit.geom_id_pairs.append((2, 3))  # a2 and b1, in place
    limit.max_num_contacts = 3
    assert assert_rows_are_minks(limit, cfg) == 3


def test_two_configurations_in_turn_each_get_their_own_rows() -> None:
    """The broadphase keeps a view of the last MjData's geom positions: another
    configuration (another MjData) is read from its own."""
    model = mujoco.MjModel.from_xml_string(SCENE)
    limit = diffik.StepCollisionAvoidanceLimit(
        model, [(["a1", "a2"], ["b1", "b2"])], collision_detection_distance=0.1
    )
    limit.broadphase_min_pairs = 0
    near = mink.Configuration(model, np.array([0.3, 0.0, 0.0, 0.0]))
    far = mink.Configuration(model, np.array([-0.5, 0.0, 0.0, 0.0]))
    for _ in range(2):
        assert assert_rows_are_minks(limit, near) > 0
        assert assert_rows_are_minks(limit, far) == 0
