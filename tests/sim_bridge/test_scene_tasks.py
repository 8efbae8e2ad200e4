"""Scene randomization by seed, task sampling, and success detectors on constructed states."""

import json

import numpy as np
import pybullet as p
import pytest
from sim_bridge.cell import SimCell
from sim_bridge.expert import ScriptedExpert
from sim_bridge.scene import BLOCK_SIZE, MIN_SPACING, N_BLOCKS, N_CUPS, REGIONS, TRAY_TOP
from sim_bridge.tasks import (
    FAMILIES,
    PERSONAL_FAMILIES,
    Stage,
    Task,
    TaskMonitor,
    knowledge_text,
    sample_task,
    stage_success,
)


@pytest.fixture(scope="module")
def cell():
    c = SimCell("ur5")
    yield c
    c.close()


def _place(cell, name, xyz, yaw=0.0):
    body = cell.scene.objects[name].body_id
    quat = p.getQuaternionFromEuler((0, 0, yaw))
    p.resetBasePositionAndOrientation(body, xyz, quat, physicsClientId=cell.world.client)
    p.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0), physicsClientId=cell.world.client)


def test_scene_is_random_by_seed_and_repeatable(cell):
    cell.reset(5)
    first = cell.scene.state()
    cell.reset(6)
    other = cell.scene.state()
    cell.reset(5)
    again = cell.scene.state()
    assert first["objects"].keys() == again["objects"].keys()
    for name, obj in first["objects"].items():  # the same up to solver round-off
        assert np.allclose(obj["pos"], again["objects"][name]["pos"], atol=1e-3)
    assert first["tray"] == again["tray"]
    assert first["objects"] != other["objects"]
    json.dumps(first)  # JSON-able
    names = cell.scene.object_names()
    assert len(cell.scene.object_names("block")) == N_BLOCKS
    assert len(cell.scene.object_names("cup")) == N_CUPS
    assert len(set(names)) == len(names)
    xy = np.array([first["objects"][n]["pos"][:2] for n in names])
    gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy))
    assert gaps.min() > MIN_SPACING - 0.01  # settled, not overlapping


def test_colors_vary_across_seeds(cell):
    seen = set()
    for seed in range(8):
        cell.reset(seed)
        seen.add(tuple(sorted(cell.scene.object_names())))
    assert len(seen) > 3


@pytest.mark.parametrize("family", FAMILIES)
def test_sampled_tasks_are_valid_and_not_already_done(cell, family):
    rng = np.random.default_rng(1)
    cell.reset(2)
    for _ in range(5):
        task = sample_task(rng, cell.scene, family)
        assert task.family == family
        for stage in task.stages:
            assert stage.obj in cell.scene.objects and stage.instruction
        assert not TaskMonitor(task, cell.scene).update()
        assert Task.from_dict(json.loads(json.dumps(task.to_dict()))) == task


def test_a_recorded_task_on_a_redrawn_scene_resets_to_that_scene(cell):
    """Seed 40's scene has no feasible push, so `reset(40, family="push")` draws its task on a
    redrawn scene; a record keeps 40, and `reset_recorded` rebuilds the redrawn scene (the
    seed's own scene lacks the task's objects or places them elsewhere)."""
    task = cell.reset(40, family="push")
    drawn = cell.scene.seed
    assert drawn != 40
    poses = {n: cell.scene.pose(n).pos for n in cell.scene.object_names()}
    cell.reset(0, family="lift")
    assert cell.reset_recorded(40, Task.from_dict(task.to_dict())) == task
    assert cell.scene.seed == drawn and cell.monitor is not None
    assert set(cell.scene.object_names()) == set(poses)
    for name, pos in poses.items():
        np.testing.assert_allclose(cell.scene.pose(name).pos, pos, atol=1e-6)


def test_personal_knowledge_is_randomized_so_it_decides_the_answer(cell):
    cell.reset(4)
    rng = np.random.default_rng(0)
    owned, regions, texts = set(), set(), set()
    for _ in range(60):
        own = sample_task(rng, cell.scene, "ownership")
        kind = "cup" if own.instruction.endswith("cup") else "block"
        assert own.stages[0].obj == own.knowledge["owns"][kind]
        owned.add(own.stages[0].obj)
        pref = sample_task(rng, cell.scene, "preference")
        assert pref.stages[0].target == pref.knowledge["prefers_region"]
        regions.add(pref.stages[0].target)
        texts.add(own.instruction)
    # One instruction text ("pick up my cup") maps to every cup: only knowledge tells which.
    assert len(owned & set(cell.scene.object_names("cup"))) == N_CUPS
    assert len(regions) >= 4
    assert texts == {"pick up my cup", "pick up my block"}
    assert f"my cup is the {own.knowledge['owns']['cup']}." in knowledge_text(own.knowledge)
    for family in PERSONAL_FAMILIES:
        assert sample_task(rng, cell.scene, family).needs


def test_place_detectors_on_constructed_states(cell):
    cell.reset(7)
    blocks = cell.scene.object_names("block")
    cup = cell.scene.object_names("cup")[0]
    a, b = blocks[0], blocks[1]
    start = {n: cell.scene.pose(n) for n in cell.scene.object_names()}
    tray = Stage("place_tray", cup, None, "x")
    region = Stage("place_region", a, "left", "x")
    stack = Stage("stack", a, b, "x")
    assert not stage_success(cell.scene, tray, start)
    tx, ty = cell.scene.tray_xy
    _place(cell, cup, (tx, ty, TRAY_TOP + 0.04))
    assert stage_success(cell.scene, tray, start)
    _place(cell, cup, (tx, ty, TRAY_TOP + 0.12))  # hovering above the tray: not placed
    assert not stage_success(cell.scene, tray, start)
    x0, y0, x1, y1 = REGIONS["left"]
    _place(cell, a, ((x0 + x1) / 2, (y0 + y1) / 2, BLOCK_SIZE / 2))
    assert stage_success(cell.scene, region, start)
    assert not stage_success(cell.scene, Stage("place_region", a, "right", "x"), start)
    bx, by, bz = cell.scene.pose(b).pos
    _place(cell, a, (bx + 0.005, by, bz + BLOCK_SIZE))
    assert stage_success(cell.scene, stack, start)
    _place(cell, a, (bx + 0.04, by, bz + BLOCK_SIZE))
    assert not stage_success(cell.scene, stack, start)


def test_push_and_rotate_detectors_on_constructed_states(cell):
    cell.reset(8)
    a = cell.scene.object_names("block")[0]
    start = {n: cell.scene.pose(n) for n in cell.scene.object_names()}
    x, y, z = start[a].pos
    yaw = float(np.arctan2(start[a].rot[1, 0], start[a].rot[0, 0]))
    left, right = Stage("push", a, "left", "x"), Stage("push", a, "right", "x")
    _place(cell, a, (x, y + 0.07, z), yaw)
    assert stage_success(cell.scene, left, start) and not stage_success(cell.scene, right, start)
    _place(cell, a, (x, y + 0.07, z + 0.08), yaw)  # carried there, not pushed
    assert not stage_success(cell.scene, left, start)
    _place(cell, a, (x, y, z), yaw + 0.7)
    assert stage_success(cell.scene, Stage("rotate", a, "left", "x"), start)
    assert not stage_success(cell.scene, Stage("rotate", a, "right", "x"), start)
    _place(cell, a, (x, y, z), yaw + 0.2)
    assert not stage_success(cell.scene, Stage("rotate", a, "left", "x"), start)


def test_two_stage_monitor_advances_in_order(cell):
    cell.reset(9)
    task = sample_task(np.random.default_rng(3), cell.scene, "two_stage")
    first, second = task.stages
    monitor = TaskMonitor(task, cell.scene)
    x0, y0, x1, y1 = REGIONS[second.target]
    half = cell.scene.objects[second.obj].half_height
    _place(cell, second.obj, ((x0 + x1) / 2, (y0 + y1) / 2, half))
    assert not monitor.update() and monitor.stage_index == 0  # second before first: not yet
    tx, ty = cell.scene.tray_xy
    _place(cell, first.obj, (tx, ty, TRAY_TOP + cell.scene.objects[first.obj].half_height))
    assert monitor.update() and monitor.stage_index == 2


def test_the_monitor_tells_why_a_stage_has_not_passed(cell):
    cell.reset(7)
    a, b = cell.scene.object_names("block")[:2]
    pa, pb = cell.scene.pose(a).pos.copy(), cell.scene.pose(b).pos.copy()
    place = Task("place_region", (Stage("place_region", a, "left", "x"),))
    monitor = TaskMonitor(place, cell.scene)
    monitor.update()
    assert monitor.failure() == "not_grasped" and monitor.taken() is None
    _place(cell, b, pb + (0, 0, 0.05))  # the other block up, and back down
    monitor.update()
    _place(cell, b, pb)
    monitor.update()
    assert monitor.failure() == "wrong_object" and monitor.taken() == b
    monitor = TaskMonitor(place, cell.scene)
    _place(cell, a, pa + (0, 0, 0.05))  # up, not in the jaws: let go
    monitor.update()
    assert monitor.failure() == "dropped"
    _place(cell, a, pa)
    push = Task("push", (Stage("push", a, "left", "x"),))
    monitor = TaskMonitor(push, cell.scene)
    monitor.update()
    assert monitor.failure() == "untouched"
    _place(cell, b, pb + (0.03, 0, 0))
    monitor.update()
    assert monitor.failure() == "wrong_object" and monitor.taken() == b
    _place(cell, a, pa + (0, -0.03, 0))  # moved, the wrong way
    monitor.update()
    assert monitor.failure() == "short"
    # In the expert's closed jaws, on the way to the tray: held.
    task = cell.reset(21, family="place_tray")
    expert = ScriptedExpert(cell)
    while expert.phase != "carry":
        cell.step_action(expert.act())
    assert cell.monitor.failure() == "held"
    while not expert.done:
        cell.step_action(expert.act())
    assert cell.success() and cell.monitor.failure() is None, task.instructions
