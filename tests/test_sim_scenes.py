"""Scenes as data: loading, randomised draws (choices, mirroring, shared offsets, held-out options),
success/failure judging, and errors that name the key."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from panovine.config_file import ConfigError
from panovine.sim.expert import read_plan
from panovine.sim.scenes import SceneSpec, draw_scene, scene_names, scene_path
from panovine.sim.robot import SimRobot

COURSE = SceneSpec.load("course")
REACH = SceneSpec.load("reach")


def test_both_task_scenes_load_and_their_expert_plans_parse():
    assert {"course", "reach"} <= set(scene_names())
    for spec in (COURSE, REACH):
        raw = _raw(spec.name)
        scene = draw_scene(spec, np.random.default_rng(0))
        plan = read_plan(scene, ("yaw", "pitch") * 3)
        # every step of the file's plan, in order and of its kind
        kinds = [next(iter(step)) for step in raw["expert"]["steps"]]
        assert [{"GrowUntil": "grow_until", "Aim": "aim", "Bend": "bend", "Track": "track"}[type(s).__name__] for s in plan] == kinds
        assert spec.time_limit == raw["time_limit"] > 0
        assert [f.reason for f in spec.failures] == [f["reason"] for f in raw["failures"]]
        # every element the file lists is drawn (unless only drawn under another option) with its name
        names = {e.name for e in scene.elements}
        assert names <= {e["name"] for e in raw["elements"]} and "floor" in names
    assert {f.reason for f in COURSE.failures} >= {"wrong_branch", "fell", "collision"}


def test_course_is_about_six_metres_long_and_one_and_a_half_tall():
    scene = draw_scene(COURSE, np.random.default_rng(0))
    corners = []
    for e in scene.elements:
        if e.name == "floor":
            continue
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
        corners.append(e.shape.center + (signs * e.shape.size) @ e.shape.rotation.T)
    corners = np.vstack(corners)
    extent = corners.max(axis=0) - corners.min(axis=0)
    assert 3.5 < max(extent[:2]) < 6.5 and 1.0 < corners[:, 2].max() <= 1.5


def test_the_end_of_the_course_is_mirrored_with_its_post():
    draws = {}
    for seed in range(40):
        scene = draw_scene(COURSE, np.random.default_rng(seed))
        draws.setdefault(scene.picks["end_side"], scene)
    assert set(draws) == {"left", "right"}
    right, left = draws["right"], draws["left"]
    shift = left.transform.offsets["far"] - right.transform.offsets["far"]  # the far side's own jitter
    assert shift[0] == 0 and abs(shift[1]) <= 0.1
    for name in ("far_wall", "chute_slope", "exit_sign"):
        a, b = right.element(name).shape, left.element(name).shape
        assert b.center[0] == pytest.approx(2 * 1.4 - a.center[0]) and b.center[1] == pytest.approx(a.center[1] + shift[1])
    # the post stands on the other side of the branch's centre line, beside the free way
    assert (right.objects[0].base_xy[0] - 1.4) * (left.objects[0].base_xy[0] - 1.4) < 0
    # the success region follows the exit
    assert right.success_region.center[0] < 1.4 < left.success_region.center[0]
    # the chute slope of the mirrored scene is still a proper solid
    assert np.isclose(np.linalg.det(left.element("chute_slope").shape.rotation), 1.0)


def test_shared_offsets_move_the_post_and_the_expert_aim_together():
    scenes = [draw_scene(COURSE, np.random.default_rng(seed)) for seed in range(6)]
    posts = np.array([s.objects[0].base_xy for s in scenes])
    assert np.ptp(posts[:, 1]) > 0.02  # placements vary
    for scene in scenes:
        plan = read_plan(scene, ("yaw", "pitch") * 3)
        aim = next(step for step in plan if getattr(step, "at", None) is not None and step.joint == 4)
        # the pass point keeps its place beside the post whatever the offset
        side = np.sign(scene.objects[0].base_xy[0] - aim.at[0])
        assert side == (1 if scene.picks["end_side"] == "right" else -1)
        assert aim.at[1] - scene.objects[0].base_xy[1] == pytest.approx(-3.0 + 2.85)


def test_reach_draws_five_placements_and_never_the_held_out_object_for_demonstrations():
    placements, kinds = set(), set()
    for seed in range(80):
        scene = draw_scene(REACH, np.random.default_rng(seed))
        placements.add(scene.picks["placement"])
        kinds.add(scene.picks["target_kind"])
        (target,) = scene.objects
        assert target.role == "target" and target.name == scene.picks["target_kind"]
        assert np.linalg.norm(target.base_xy) == pytest.approx(2.0, abs=0.08)
    assert len(placements) == 5 and kinds == {"bottle", "carton", "can"}
    evaluation = {draw_scene(REACH, np.random.default_rng(s), demonstration=False).picks["target_kind"] for s in range(80)}
    assert "panel" in evaluation


def test_forced_picks_keep_the_rest_of_the_draw():
    plain = draw_scene(REACH, np.random.default_rng(5))
    forced = draw_scene(REACH, np.random.default_rng(5), fixed_picks={"target_kind": "panel"})
    assert forced.picks["target_kind"] == "panel" and forced.picks["placement"] == plain.picks["placement"]
    assert forced.initial_length == plain.initial_length
    with pytest.raises(ConfigError, match="no option 'cube'"):
        draw_scene(REACH, np.random.default_rng(5), fixed_picks={"target_kind": "cube"})
    with pytest.raises(ConfigError, match="no choice named 'colour'"):
        draw_scene(REACH, np.random.default_rng(5), fixed_picks={"colour": "red"})


def test_the_same_seed_draws_the_same_episode():
    a, b = SimRobot("course", seed=11, render=False), SimRobot("course", seed=11, render=False)
    assert a.scene.picks == b.scene.picks and a.scene.initial_length == b.scene.initial_length
    assert np.array_equal(a.physics.pos[: a.physics.count], b.physics.pos[: b.physics.count])
    assert np.array_equal(a.params.backlash, b.params.backlash)
    c = SimRobot("course", seed=12, render=False)
    assert not np.array_equal(a.params.backlash, c.params.backlash)


def _raw(name: str) -> dict:
    return yaml.safe_load(scene_path(name).read_text())


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d["elements"][3].__setitem__("shape", "cone"), r"elements\[3\].shape: unknown value 'cone' \(one of: box, cylinder, sphere\)"),
        (lambda d: d["elements"][2].__setitem__("varies_with", "weather"), r"elements\[2\].varies_with: no choice named 'weather'"),
        (lambda d: d["objects"][0].__setitem__("when", {"end_side": "up"}), r"objects\[0\].when.end_side: choice end_side has no option 'up'"),
        (lambda d: d.pop("time_limit"), "time_limit: missing"),
        (lambda d: d["failures"].append({"reason": "stuck", "tip_in": d["success"]["tip_in"]}), "always checked"),
        (lambda d: d["failures"][2].__setitem__("knocked", "unicorn"), r"failures\[2\].knocked: no object has role 'unicorn'"),
        (lambda d: d["elements"][0].__setitem__("colour", [1, 0, 0]), r"elements\[0\].colour: unknown key"),
        (lambda d: d["offsets"].__setitem__("obstacle", [[0, 1]]), "offsets.obstacle: expected three"),
    ],
)
def test_scene_errors_name_the_key(edit, message):
    data = copy.deepcopy(_raw("course"))
    edit(data)
    with pytest.raises(ConfigError, match=message):
        SceneSpec.from_mapping(data, source="course.yaml")


def test_expert_plan_errors_name_the_key():
    data = copy.deepcopy(_raw("course"))
    data["expert"]["steps"][1] = {"aim": {"joint": 1, "at": [0, 0, 0]}}
    scene = draw_scene(SceneSpec.from_mapping(data, "course.yaml"), np.random.default_rng(0))
    with pytest.raises(ConfigError, match=r"expert.steps\[1\].aim.joint: joint 1 is a pitch joint"):
        read_plan(scene, ("yaw", "pitch") * 3)


def test_unknown_scene_name_is_a_clear_error():
    with pytest.raises(ConfigError, match="no scene named 'maze'"):
        SceneSpec.load("maze")


def test_cycled_picks_cover_every_combination_evenly_and_never_a_held_out_option():
    from panovine.sim.scenes import cycled_picks

    combos = [tuple(sorted(cycled_picks(REACH, i).items())) for i in range(60)]
    placements = REACH.choices["placement"].options
    kinds = [k for k in REACH.choices["target_kind"].options if k not in REACH.choices["target_kind"].held_out]
    assert len(set(combos[:15])) == len(placements) * len(kinds) == 15  # one full cycle, all distinct
    counts = {c: combos.count(c) for c in set(combos)}
    assert set(counts.values()) == {4}  # 60 = 4 cycles
    assert all(dict(c)["target_kind"] != "panel" for c in combos)
    # any 5 consecutive episodes see all 5 placements; evaluation may cycle the held-out object in
    assert {cycled_picks(REACH, i)["placement"] for i in range(1000, 1005)} == set(placements)
    assert "panel" in {cycled_picks(REACH, i, demonstration=False)["target_kind"] for i in range(20)}
    sides = [cycled_picks(COURSE, i)["end_side"] for i in range(20)]
    assert sides.count("left") == sides.count("right") == 10


def test_scene_vector_describes_the_draw_in_a_fixed_layout():
    from panovine.sim.scenes import scene_vector, scene_vector_names

    names = scene_vector_names(REACH)
    a = draw_scene(REACH, np.random.default_rng(1), fixed_picks={"placement": "left_far", "target_kind": "can"})
    b = draw_scene(REACH, np.random.default_rng(1), fixed_picks={"placement": "right_near", "target_kind": "can"})
    va, vb = scene_vector(a), scene_vector(b)
    assert va.shape == vb.shape == (len(names),)
    assert va[names.index("placement=left_far")] == 1 and va[names.index("placement=right_near")] == 0
    assert vb[names.index("placement=right_near")] == 1
    one_hot = [i for i, n in enumerate(names) if n.startswith("placement=")]
    assert va[one_hot].sum() == 1
    (can,) = [o for o in a.objects if o.name == "can"]
    assert va[names.index("can x")] == pytest.approx(can.start_xy[0]) and va[names.index("can present")] == 1
    assert va[names.index("bottle present")] == 0
    assert va[names.index("offset target x")] == pytest.approx(a.transform.offsets["target"][0])
