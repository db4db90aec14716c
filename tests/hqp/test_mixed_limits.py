"""Box limits mixed with others (a collision limit, a user's limit): the kept builder's
in-place hard rows (:meth:`diffik.hqp.hard_rows.LimitRows.fill`) equal the validated
path's (:meth:`~diffik.hqp.hard_rows.LimitRows.rows` and range recovery), step after
step, as the other limits' row counts grow and shrink; bad values still raise the
InvalidInput naming the limit."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any

import mink
import mujoco
import numpy as np
import pytest

import diffik
from diffik.hqp.build import HierarchyBuilder
from diffik.hqp.hard_rows import HardRows, LimitRows
from diffik.hqp.problem import Hierarchy
from diffik.hqp.range_recovery import recover_range
from tests.helpers.aloha import closing_in

DT = 0.01


def validated(limits: list[Any], model: mujoco.MjModel, cfg: mink.Configuration) -> HardRows:
    """The hard rows through the validated path, a fresh evaluator (nothing kept)."""
    return recover_range(LimitRows(limits, model).rows(cfg, DT), limits)


def assert_same(built: Hierarchy, ref: HardRows) -> None:
    """Every hard-row field of ``built`` equals ``ref``'s exactly."""
    np.testing.assert_array_equal(built.G, ref.G)
    np.testing.assert_array_equal(built.h, ref.h)
    assert built.G.shape == ref.G.shape and built.h.shape == ref.h.shape
    assert built.box is not None and ref.box is not None
    np.testing.assert_array_equal(built.box[0], ref.box[0])
    np.testing.assert_array_equal(built.box[1], ref.box[1])
    assert built.general is not None
    np.testing.assert_array_equal(built.general, ref.general)
    assert built.limit_names == ref.names
    assert built.limit_slices == ref.slices


def collision_rows(limit: Any, cfg: mink.Configuration) -> int:
    return int(limit.compute_qp_inequalities(cfg, DT).h.shape[0])


@pytest.fixture
def aloha_walk(
    menagerie_model: Callable[..., mujoco.MjModel],
) -> tuple[mujoco.MjModel, diffik.Stack, list[np.ndarray]]:
    """ALOHA's dual stack and configurations of its arms closing in (0, few, many rows)."""
    model = menagerie_model("aloha")
    stack, solver, cfg = closing_in(model)
    qs = []
    for _ in range(40):
        qs.append(cfg.q.copy())
        cfg.integrate_inplace(solver.solve_v(cfg), DT)
    return model, stack, qs


def test_aloha_in_place_rows_equal_the_validated_ones_as_the_pairs_come_and_go(
    aloha_walk: tuple[mujoco.MjModel, diffik.Stack, list[np.ndarray]],
) -> None:
    model, stack, qs = aloha_walk
    limit = stack.limits[-1]
    assert isinstance(limit, diffik.StepCollisionAvoidanceLimit)
    builder = HierarchyBuilder(model, stack.levels, stack.limits)
    cfg = mink.Configuration(model, qs[0])
    counts = []
    # forward, back, jumps: every growth and shrink of the collision rows, and repeats
    order = [*range(len(qs)), *range(len(qs) - 1, -1, -3), 0, 39, 0, 20, 20, 19]
    previous = None
    for k in order:
        cfg.update(qs[k])
        counts.append(collision_rows(limit, cfg))
        built = builder.build(cfg, DT)
        assert_same(built, validated(stack.limits, model, cfg))
        if previous is not None and counts[-1] == counts[-2]:
            assert built.G is previous  # the same shape: the kept buffers, written in place
        previous = built.G
    assert 0 in counts and any(0 < c < 10 for c in counts) and max(counts) >= 30
    changes = sum(a != b for a, b in itertools.pairwise(counts))
    assert changes >= 10  # the plan was made again at every change of shape


@pytest.mark.parametrize("name", ["unitree_g1", "unitree_h1", "kuka_iiwa_14", "aloha"])
def test_the_four_robots_kept_builder_equals_the_validated_rows(
    name: str, menagerie_model: Callable[..., mujoco.MjModel]
) -> None:
    model = menagerie_model(name)
    stack = diffik.make_stack(model)
    cfg = diffik.home_configuration(model)
    stack.hold(cfg)
    builder = diffik.IKSolver(model, stack.levels, DT, "hdaqp", stack.limits).builder
    rng = np.random.default_rng(3)
    q0 = cfg.q.copy()
    for _ in range(5):
        q = q0.copy()
        q[model.nq - model.nu :] += rng.uniform(-0.3, 0.3, model.nu)  # the actuated joints
        cfg.update(q)
        assert_same(builder.build(cfg, DT), validated(stack.limits, model, cfg))


ARM = """
<mujoco>
  <compiler angle="radian"/>
  <worldbody>
    <body name="l1">
      <joint name="j1" type="hinge" axis="0 0 1" range="-1 1"/>
      <geom type="capsule" size="0.05" fromto="0 0 0 1 0 0"/>
      <body name="l2" pos="1 0 0">
        <joint name="j2" type="hinge" axis="0 0 1" range="-2 2"/>
        <geom type="capsule" size="0.05" fromto="0 0 0 1 0 0"/>
        <body name="l3" pos="1 0 0">
          <joint name="j3" type="slide" axis="1 0 0" range="-0.2 0.2"/>
          <joint name="j4" type="hinge" axis="0 1 0"/>
          <geom type="sphere" size="0.05"/>
          <site name="tip"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


class Rows(mink.Limit):
    """A user's limit: ``count(q)`` rows (some ``+inf``), one a unit row when ``unit(q)``."""

    def __init__(self, model: mujoco.MjModel, cost: float = 1.0):
        self.model = model
        self.cost = cost
        self.bad: str | None = None

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> Any:
        q = configuration.q
        nv = self.model.nv
        k = int(np.floor(4 * abs(q[0]))) % 4  # 0 to 3 rows as q[0] moves
        g = np.array([[1.0, 2.0, 0.5 * i, q[1]] for i in range(k + 1)])[:, :nv]
        h = np.array([0.1 + q[2]] * k + [np.inf])  # the last row +inf: dropped
        if q[1] > 0.5:  # a unit row: it joins the box
            g = np.vstack([g, np.eye(nv)[:1]])
            h = np.append(h, 0.01)
        if self.bad == "nan":
            h[0] = np.nan
        elif self.bad == "nan-in-inf-row":
            g[-1, 0] = np.nan  # G must be finite in every row, +inf ones too
        elif self.bad == "-inf":
            h[0] = -np.inf
        elif self.bad == "shape":
            g = np.zeros((g.shape[0], nv + 1))
        elif self.bad == "h-shape":
            h = h[:-1]
        elif self.bad == "list":  # not an array: the validated path converts it
            return mink.Constraint(G=g.tolist(), h=h.tolist())
        elif self.bad == "none":
            return mink.Constraint()
        return mink.Constraint(G=g, h=h)


def arm_limits(model: mujoco.MjModel, cost: float = 1.0) -> list[Any]:
    return [
        mink.ConfigurationLimit(model),
        Rows(model, cost),
        mink.VelocityLimit(model, {"j1": 2.0, "j2": 2.0, "j3": 1.0, "j4": 2.0}),
    ]


@pytest.mark.parametrize("cost", [1.0, 2.5, np.float64(0.5), 3])
def test_a_user_limit_of_varying_rows_gives_the_validated_rows(cost: float) -> None:
    model = mujoco.MjModel.from_xml_string(ARM)
    limits = arm_limits(model, cost)
    task = mink.FrameTask("tip", "site", position_cost=1.0, orientation_cost=0.0)
    task.set_target(mink.SE3.from_translation(np.array([1.5, 0.5, 0.0])))
    builder = HierarchyBuilder(model, [[task]], limits)
    cfg = mink.Configuration(model)
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(60):
        q = rng.uniform([-0.9, -1.0, -0.15, -1.0], [0.9, 1.0, 0.15, 1.0])
        if rng.random() < 0.2:
            q[2] = 0.5  # j3 outside its range [-0.2, 0.2]: range recovery
        cfg.update(q)
        built = builder.build(cfg, DT)
        ref = validated(limits, model, cfg)
        assert_same(built, ref)
        seen.add((ref.G.shape[0], ref.general.size, q[2] > 0.2))
    rows = {s[0] for s in seen}
    assert len(rows) >= 4  # the shapes changed
    assert any(s[2] for s in seen) and any(not s[2] for s in seen)
    # a step with the unit row in the box: fewer general rows than the user limit's rows
    assert any(n < r - 8 for r, n, _ in seen)


def test_a_list_or_no_rows_from_a_user_limit_go_through_the_validated_path() -> None:
    model = mujoco.MjModel.from_xml_string(ARM)
    limits = arm_limits(model)
    builder = HierarchyBuilder(model, [[mink.PostureTask(model, cost=1.0)]], limits)
    builder.levels[0][0].set_target(np.zeros(model.nq))
    cfg = mink.Configuration(model, np.array([0.6, 0.1, 0.0, 0.0]))
    assert_same(builder.build(cfg, DT), validated(limits, model, cfg))
    for bad in ("list", "none", None):
        limits[1].bad = bad
        assert_same(builder.build(cfg, DT), validated(limits, model, cfg))


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ("nan", r"limit 2 \(Rows\): the vector must be finite"),
        ("-inf", r"limit 2 \(Rows\): the vector must be finite"),
        ("nan-in-inf-row", r"limit 2 \(Rows\): the matrix must be finite"),
        ("shape", r"limit 2 \(Rows\): the matrix must have shape \(m, 4\)"),
        ("h-shape", r"limit 2 \(Rows\): the vector must have shape"),
    ],
)
def test_bad_values_from_a_user_limit_raise_naming_it(bad: str, message: str) -> None:
    model = mujoco.MjModel.from_xml_string(ARM)
    limits = arm_limits(model)
    builder = HierarchyBuilder(model, [[mink.PostureTask(model, cost=1.0)]], limits)
    builder.levels[0][0].set_target(np.zeros(model.nq))
    cfg = mink.Configuration(model, np.array([0.6, 0.1, 0.0, 0.0]))
    for _ in range(3):  # the rows kept: the next step takes the in-place path
        built = builder.build(cfg, DT)
    assert built.G.shape[0] == 6 + 2 + 8  # the box limits' 6 + 8, the user limit's 2
    limits[1].bad = bad
    with pytest.raises(diffik.InvalidInput, match=message):
        builder.build(cfg, DT)
    with pytest.raises(diffik.InvalidInput, match=message):  # and the validated path alike
        LimitRows(limits, model).rows(cfg, DT)
    limits[1].bad = None  # good again: the same rows as before
    assert_same(builder.build(cfg, DT), validated(limits, model, cfg))


def test_a_user_limit_of_zero_cost_gives_no_rows() -> None:
    model = mujoco.MjModel.from_xml_string(ARM)
    limits = arm_limits(model, cost=0.0)
    builder = HierarchyBuilder(model, [[mink.PostureTask(model, cost=1.0)]], limits)
    builder.levels[0][0].set_target(np.zeros(model.nq))
    cfg = mink.Configuration(model)
    for q0 in (0.6, 0.9, 0.6):
        cfg.update(np.array([q0, 0.7, 0.0, 0.0]))  # 2 or 3 rows and a unit row, all dropped
        built = builder.build(cfg, DT)
        assert_same(built, validated(limits, model, cfg))
        assert built.limit_names == ("ConfigurationLimit", "VelocityLimit")


def test_a_limit_of_negative_cost_raises_naming_it() -> None:
    model = mujoco.MjModel.from_xml_string(ARM)
    limits = arm_limits(model, cost=1.0)
    builder = HierarchyBuilder(model, [[mink.PostureTask(model, cost=1.0)]], limits)
    builder.levels[0][0].set_target(np.zeros(model.nq))
    cfg = mink.Configuration(model, np.array([0.6, 0.1, 0.0, 0.0]))
    builder.build(cfg, DT)
    limits[1].cost = -1.0
    with pytest.raises(diffik.InvalidInput, match=r"limit 2 \(Rows\): cost must be"):
        builder.build(cfg, DT)
