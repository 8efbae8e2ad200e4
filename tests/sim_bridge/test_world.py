"""The physical cell: shared FK agrees with pybullet, position control tracks, cameras render."""

import numpy as np
import pybullet as p
import pytest
from sim_bridge.world import World
from vlas_description.robots import ROBOTS


@pytest.fixture(scope="module", params=ROBOTS)
def world(request):
    w = World(request.param, camera_size=(64, 48))
    yield w
    w.close()


def test_shared_fk_agrees_with_pybullet_link_state(world):
    rng = np.random.default_rng(0)
    robot = world.robot
    for _ in range(10):
        q = robot.home + rng.uniform(-0.5, 0.5, robot.n_arm)
        q = np.clip(q, world.kin.lower, world.kin.upper)
        world.reset_robot(q)
        fk = world.tcp_pose()
        pb = world.link_pose(robot.ee_link)
        assert np.linalg.norm(fk.pos - pb.pos) < 1e-5
        assert np.allclose(fk.rot, pb.rot, atol=1e-5)
    world.reset_robot()


def test_position_control_reaches_joint_and_gripper_targets(world):
    robot = world.robot
    world.reset_robot()
    goal = robot.home + np.array([0.2, -0.15, 0.2, 0.1, -0.2, -0.3, 0.1][: robot.n_arm])
    world.set_joint_targets(goal, 0.015)
    t0 = world.time
    world.step(int(1.5 * world.physics_hz))
    assert world.time - t0 == pytest.approx(1.5)
    q = world.joint_positions()
    assert np.max(np.abs(q[:-1] - goal)) < 5e-3
    assert q[-1] == pytest.approx(0.015, abs=1e-3)
    world.reset_robot()


def test_both_cameras_render_rgb_at_the_configured_size(world):
    static = world.render("static")
    wrist = world.render("gripper")
    for img in (static, wrist):
        assert img.shape == (48, 64, 3) and img.dtype == np.uint8
        assert img.std() > 5.0
    assert not np.array_equal(static, wrist)
    assert world.render("static", (32, 32)).shape == (32, 32, 3)
    fx, fy, cx, cy = world.camera_intrinsics("static")
    assert fx == fy > 0 and cx == pytest.approx(31.5) and cy == pytest.approx(23.5)


def test_gripper_camera_looks_along_the_tool_axis(world):
    """A red box right under the TCP fills the wrist view; panning the arm away loses it."""
    world.reset_robot()
    tcp = world.tcp_pose().pos
    c = world.client
    half = (0.1, 0.1, 0.01)
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
    vis = p.createVisualShape(
        p.GEOM_BOX, halfExtents=half, rgbaColor=(1, 0, 0, 1), physicsClientId=c
    )
    box = p.createMultiBody(0, col, vis, (tcp[0], tcp[1], 0.01), physicsClientId=c)

    def red_fraction(img):
        return np.mean((img[..., 0] > 150) & (img[..., 1] < 80) & (img[..., 2] < 80))

    below = red_fraction(world.render("gripper"))
    q = world.robot.home.copy()
    q[0] += 2.0
    world.reset_robot(q)
    away = red_fraction(world.render("gripper"))
    world.reset_robot()
    p.removeBody(box, physicsClientId=c)
    assert below > 0.02 and away < below / 3


@pytest.mark.parametrize("size", [(64, 64), (96, 64)])
def test_static_view_uv_is_where_the_static_camera_shows_each_object(size):
    from sim_bridge.scene import Scene
    from sim_bridge.world import static_view_uv

    world = World("ur5", camera_size=size)
    try:
        scene = Scene(world)
        scene.reset(seed=3)
        _, bodies = world.render_segmented("static")
        w, h = size
        for name in scene.object_names():
            rows, cols = np.nonzero(bodies == scene.objects[name].body_id)
            seen = np.array([(cols.mean() + 0.5) / w, (rows.mean() + 0.5) / h])
            uv = static_view_uv(scene.pose(name).pos[None], w / h)[0]
            # the centre against the centroid of the part that shows: within a pixel
            assert np.abs((uv - seen) * [w, h]).max() < 1.0, name
    finally:
        world.close()
