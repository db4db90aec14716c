"""Scenes: the shipped MJCF files, the planar generator, load_scene's errors."""

import sys
from typing import Any

import mink
import mujoco
import numpy as np
import pytest

import diffik
from diffik.scenes import (
    MAX_PLANAR_LINKS,
    PLANAR3_LINKS,
    PLANAR7_LINKS,
    SCENES_DIR,
    planar_arm_xml,
)


def test_planar3_is_the_seed_arm() -> None:
    model = diffik.load_scene("planar3")
    assert model.nq == model.nv == model.nu == 3
    np.testing.assert_array_equal(diffik.planar_links(model), [5.0, 4.0, 3.0])
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    # Stretched along x: the tip is at the arm's reach, 12 m.
    np.testing.assert_allclose(data.site("tip").xpos, [12.0, 0.0, 0.0], atol=1e-12)
    # Radians: a range of +-3.5 stays +-3.5 (degrees would give +-0.061).
    np.testing.assert_allclose(model.jnt_range, [[-3.5, 3.5]] * 3)
    for j in range(3):
        np.testing.assert_array_equal(model.jnt_axis[j], [0.0, 0.0, 1.0])


@pytest.mark.parametrize(
    ("name", "links"), [("planar3", PLANAR3_LINKS), ("planar7", PLANAR7_LINKS)]
)
def test_checked_in_scenes_match_the_generator(name: str, links: tuple[float, ...]) -> None:
    text = (SCENES_DIR / f"{name}.xml").read_text()
    assert text == planar_arm_xml(links, name=name)


def test_generated_planar_name_and_ranges() -> None:
    model = diffik.load_scene("planar12")
    assert model.nq == 12
    np.testing.assert_allclose(diffik.planar_links(model).sum(), 12.0)
    xml = planar_arm_xml([1.0, 2.0], ranges=[(-1.0, 0.5), (-0.25, 2.0)], vmax=[1.0, 2.0])
    model = mujoco.MjModel.from_xml_string(xml)
    np.testing.assert_allclose(model.jnt_range, [[-1.0, 0.5], [-0.25, 2.0]])
    np.testing.assert_allclose(diffik.velocity_limit(model).limit, [1.0, 2.0])
    np.testing.assert_allclose(diffik.velocity_limit(model, scale=0.5).limit, [0.5, 1.0])


def test_the_longest_planar_arm_loads_and_one_more_link_is_refused() -> None:
    """MAX_PLANAR_LINKS is below MuJoCo's nesting limit (496 links load, 497 do not)."""
    model = diffik.load_scene(f"planar{MAX_PLANAR_LINKS}")
    assert model.nv == MAX_PLANAR_LINKS
    np.testing.assert_allclose(diffik.planar_links(model).sum(), 12.0)
    with pytest.raises(diffik.InvalidInput, match=f"at most {MAX_PLANAR_LINKS} links"):
        diffik.load_scene(f"planar{MAX_PLANAR_LINKS + 1}")


def test_load_scene_by_path() -> None:
    model = diffik.load_scene(SCENES_DIR / "planar7.xml")
    assert model.nq == 7


def test_unknown_scene_lists_the_scenes() -> None:
    with pytest.raises(
        diffik.UnknownScene,
        match=r"unknown scene 'nope': expected one of .*planar3.*planar7",
    ):
        diffik.load_scene("nope")
    with pytest.raises(diffik.UnknownScene, match=r"missing\.xml"):
        diffik.load_scene("missing.xml")


def test_loader_not_installed_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "mujoco_menagerie", None)  # import raises ImportError
    with pytest.raises(diffik.UnknownScene) as info:
        diffik.load_scene("unitree_g1")
    assert "\n" not in str(info.value)
    assert str(info.value).endswith(
        "or a MuJoCo Menagerie robot name "
        "(those need the optional loader: pip install 'diffik[robots]')"
    )
    assert diffik.load_scene("arm7").nq == 7  # the shipped scenes need no loader


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"links": []}, "non-empty"),
        ({"links": [1.0, -2.0]}, "positive and finite"),
        ({"links": [1.0, float("nan")]}, "positive and finite"),
        ({"links": [1.0], "ranges": [(1.0, -1.0)]}, "lower < upper"),
        ({"links": [1.0, 1.0], "ranges": [(-1.0, 1.0)]}, "2 \\(lower, upper\\) pairs"),
        ({"links": [1.0], "vmax": 0.0}, "vmax must be positive"),
    ],
)
def test_generator_rejects_bad_input(kwargs: dict, message: str) -> None:
    with pytest.raises(diffik.InvalidInput, match=message):
        planar_arm_xml(**kwargs)


def test_velocity_limit_needs_the_numeric() -> None:
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint name="a"/><geom size="0.1"/></body></worldbody></mujoco>'
    )
    with pytest.raises(diffik.InvalidInput, match="diffik_vmax"):
        diffik.velocity_limit(model)
    with pytest.raises(diffik.InvalidInput, match="diffik_links"):
        diffik.planar_links(model)
    assert isinstance(diffik.velocity_limit(diffik.load_scene("planar3")), mink.VelocityLimit)


@pytest.mark.parametrize("option", ["timestep", "kp", "kv"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("inf")])
def test_generator_rejects_bad_physics(option: str, value: float) -> None:
    with pytest.raises(diffik.InvalidInput, match=f"{option} must be positive and finite"):
        options: dict[str, Any] = {option: value}
        planar_arm_xml([1.0], **options)
