"""The detokenizer core on token streams: direction, limits, continuity, timeout, IK failure."""

import dataclasses

import numpy as np
import pytest
from vlas_description.ee_action import POS_SCALE_M
from vlas_description.kinematics import Kinematics
from vlas_description.robots import ROBOTS, load_robot
from vlas_policy.detokenizer import ChunkError, Detokenizer, DetokenizerParams, parse_chunk

from vlas_policy import action_tokens as tok

VOCAB = tok.DEFAULT_VOCAB_SIZE
RATE = 125.0
DT = 1.0 / RATE


def make(robot="ur5", kinematics=None, **overrides):
    detok = Detokenizer(DetokenizerParams(robot=robot, **overrides), kinematics=kinematics)
    r = detok.robot
    detok.set_joint_state(r.joint_names, np.append(r.home, r.gripper_open))
    return detok


def chunk(actions):
    a = np.asarray(actions, dtype=float).reshape(-1, 7)
    return tok.encode(a, VOCAB), (a.shape[0], 7)


def drive(detok, n_ticks, chunks=None, t0=0.0, stamped=False):
    """Run `n_ticks` control cycles on a perfectly tracking arm; `chunks[k]` arrives at tick k.
    `stamped`: the joint states carry their time, as /joint_states does."""
    chunks = chunks or {}
    out = []
    for k in range(n_ticks):
        now = t0 + k * DT
        if k in chunks:
            ids, dims = chunks[k]
            detok.submit_chunk(ids, dims, now)
        cmd = detok.tick(now)
        out.append(cmd)
        detok.set_joint_state(detok.joint_names, cmd.position, now if stamped else None)
    return out


def tcp(detok, cmd):
    return detok.kin.fk(cmd.position[: detok.n_arm]).pos


def start_of(detok):
    return detok.measured.copy()


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("axis,sign", [(0, 1.0), (1, -1.0), (2, -1.0)])
def test_tcp_moves_in_the_commanded_direction(name, axis, sign, within_limits):
    detok = make(name)
    q0 = start_of(detok)
    p0 = detok.kin.fk(q0[: detok.n_arm]).pos
    a = np.zeros(7)
    a[axis], a[6] = 0.5 * sign, 1.0
    # 10 steps at 10 Hz, sent as two 5-step chunks; then let the arm settle.
    cmds = drive(detok, 250, {0: chunk([a] * 5), 62: chunk([a] * 5)})
    moved = tcp(detok, cmds[-1]) - p0
    expected = 10 * 0.5 * sign * POS_SCALE_M
    assert moved[axis] == pytest.approx(expected, abs=2e-3)
    assert np.linalg.norm(np.delete(moved, axis)) < 2e-3
    within_limits([c.position for c in cmds], DT, detok.robot.limits, start=q0)
    assert detok.counts["steps"] == 10 and detok.counts["ik_failures"] == 0


def test_gripper_opens_and_closes_with_the_action():
    detok = make()
    close = np.zeros(7)
    close[6] = -1.0
    cmds = drive(detok, 200, {0: chunk([close] * 5)})
    assert cmds[-1].position[-1] == pytest.approx(detok.robot.gripper_closed, abs=2e-4)
    open_ = np.zeros(7)
    open_[6] = 1.0
    cmds = drive(detok, 200, {0: chunk([open_] * 5)}, t0=2.0)
    assert cmds[-1].position[-1] == pytest.approx(detok.robot.gripper_open, abs=2e-4)


@pytest.mark.parametrize("name", ROBOTS)
def test_random_token_streams_stay_within_limits(name, within_limits):
    rng = np.random.default_rng(7)
    detok = make(name)
    q0 = start_of(detok)
    lo, hi = tok.action_token_range(VOCAB)
    chunks, k = {}, 0
    while k < 2500:
        r = int(rng.integers(1, 9))
        chunks[k] = (rng.integers(lo, hi + 1, size=r * 7), (r, 7))
        k += int(rng.integers(5, 80))  # sometimes before, sometimes after the queue runs dry
    cmds = drive(detok, 2500, chunks)
    within_limits([c.position for c in cmds], DT, detok.robot.limits, start=q0)
    assert detok.streamer.clamps == 0 and detok.streamer.errors == 0
    assert detok.counts["rejected_chunks"] == 0 and detok.counts["steps"] > 100


@pytest.mark.parametrize("name", ROBOTS)
def test_adversarial_streams_stay_within_limits_and_the_workspace(name, within_limits):
    """All-max and all-min actions into the workspace walls, sign flips every step, and
    garbage chunks (wrong shape, out-of-range ids, NaN, empty) mixed in."""
    detok = make(name)
    q0 = start_of(detok)
    ws = detok.robot.workspace
    all_max, all_min = np.ones(7), -np.ones(7)
    flip = [all_max if i % 2 else all_min for i in range(8)]
    garbage = [
        (np.arange(34) + VOCAB - 256, (5, 7)),  # 34 ids for a [5, 7] layout
        (np.full(30, VOCAB - 1), (5, 6)),  # 6 per step
        (np.full(35, VOCAB - 257), (5, 7)),  # one below the action range
        (np.full(35, VOCAB), (5, 7)),  # one above
        (np.array([np.nan] * 7), (1, 7)),
        (np.array([], dtype=np.int64), (0, 7)),
        (np.full(7 * 65, VOCAB - 1), (65, 7)),  # too long
    ]
    chunks = {}
    for i in range(40):
        kind = i % 4
        if kind == 3:
            chunks[i * 30] = garbage[(i // 4) % len(garbage)]
        else:
            chunks[i * 30] = chunk([[all_max] * 5, [all_min] * 5, flip][kind])
    cmds = drive(detok, 1300, chunks)
    pos = [c.position for c in cmds]
    within_limits(pos, DT, detok.robot.limits, start=q0)
    assert detok.streamer.clamps == 0
    assert detok.counts["rejected_chunks"] == 10 and detok.counts["steps"] >= 90
    events = detok.drain_events()
    rejected = [e for e in events if e.name == "chunk_rejected"]
    assert len(rejected) == 10 and all(e.details["reason"] for e in rejected)
    # Every IK target stayed in the box; the arm ends near it.
    assert detok.target_pose is None or np.all(
        (detok.target_pose.pos >= ws.lower - 1e-9) & (detok.target_pose.pos <= ws.upper + 1e-9)
    )
    end = tcp(detok, cmds[-1])
    assert np.all(end >= ws.lower - 0.01) and np.all(end <= ws.upper + 0.01)


def test_all_max_pushes_into_the_wall_and_stops_there():
    detok = make()
    a = np.zeros(7)
    a[0] = 1.0  # +x at full speed, far beyond the box
    cmds = drive(detok, 600, {k: chunk([a] * 5) for k in range(0, 500, 50)})
    assert tcp(detok, cmds[-1])[0] == pytest.approx(detok.robot.workspace.upper[0], abs=2e-3)


def test_a_new_chunk_replaces_the_rest_without_a_jump():
    detok = make()
    lim = detok.robot.limits
    fwd, back = np.zeros(7), np.zeros(7)
    fwd[0], back[0] = 1.0, -1.0
    fwd[6] = back[6] = 1.0
    cmds = drive(detok, 60, {0: chunk([fwd] * 10)})
    moving = cmds[-1]
    assert np.max(np.abs(moving.velocity)) > 0.05
    assert len(detok.queue) > 0
    detok.submit_chunk(*chunk([back] * 3), now=60 * DT)
    assert len(detok.queue) == 3  # the rest of the old chunk is gone
    nxt = drive(detok, 3, t0=60 * DT)[0]
    assert np.all(np.abs(nxt.velocity - moving.velocity) <= lim.acceleration * DT * (1 + 1e-6))
    assert np.all(np.abs(nxt.position - moving.position) <= lim.velocity * DT * (1 + 1e-6))
    # The new chunk's steps accumulate on the target pose the old one had reached.
    before = detok.target_pose.pos.copy()
    drive(detok, 30, t0=63 * DT)
    assert detok.target_pose.pos[0] < before[0]


def test_no_chunk_within_the_timeout_decelerates_and_holds():
    detok = make(chunk_timeout_s=0.3)
    a = np.zeros(7)
    a[2], a[6] = 1.0, 1.0
    cmds = drive(detok, 250, {0: chunk([a] * 20)})  # 2 s of steps; the timeout hits at 0.3 s
    names = [e.name for e in detok.drain_events()]
    assert "chunk_timeout" in names
    assert not detok.queue and not detok.active
    t_stop = int(0.3 / DT) + 1
    assert np.max(np.abs(cmds[t_stop].velocity)) > 0.01  # it was moving when the timeout hit
    tail = np.array([c.position for c in cmds[-60:]])
    assert np.ptp(tail, axis=0).max() < 1e-12  # holding still
    assert np.all(np.abs(cmds[-1].velocity) < 1e-9)
    assert detok.counts["steps"] < 6  # the rest of the chunk was not executed


def test_reset_flushes_the_queue_and_stops():
    detok = make()
    a = np.zeros(7)
    a[1], a[6] = 1.0, 1.0
    drive(detok, 20, {0: chunk([a] * 20)})
    detok.reset("new instruction")
    assert not detok.queue and detok.streamer.braking
    cmds = drive(detok, 200, t0=20 * DT)
    assert np.all(np.abs(cmds[-1].velocity) < 1e-9)
    assert "queue_flushed" in [e.name for e in detok.drain_events()]
    # The next chunk starts from the measured pose.
    p_rest = tcp(detok, cmds[-1])
    b = np.zeros(7)
    b[2], b[6] = 0.5, 1.0
    cmds = drive(detok, 200, {0: chunk([b] * 4)}, t0=2.0)
    np.testing.assert_allclose(tcp(detok, cmds[-1]) - p_rest, [0, 0, 4 * 0.5 * 0.02], atol=2e-3)


class FailingAfter(Kinematics):
    """The real solver that reports failure from the n-th solve on (an unreachable region)."""

    def __init__(self, robot, n_ok):
        super().__init__(robot)
        self.n_ok, self.calls = n_ok, 0

    def ik(self, goal, q_seed, **kw):
        self.calls += 1
        res = super().ik(goal, q_seed, **kw)
        return res if self.calls <= self.n_ok else dataclasses.replace(res, success=False)


def test_ik_failure_keeps_the_last_good_target_and_holds(within_limits):
    robot = load_robot("ur5")
    detok = make(kinematics=FailingAfter(robot, n_ok=3))
    q0 = start_of(detok)
    a = np.zeros(7)
    a[0], a[6] = 1.0, 1.0
    cmds = drive(detok, 300, {0: chunk([a] * 8)})
    assert detok.counts["ik_failures"] == 5
    failed = [e for e in detok.drain_events() if e.name == "ik_failed"]
    assert len(failed) == 5 and failed[0].level == "warn"
    p0 = detok.kin.fk(q0[:6]).pos
    moved = tcp(detok, cmds[-1]) - p0
    assert moved[0] == pytest.approx(3 * POS_SCALE_M, abs=1e-3)  # three good steps, then held
    assert np.all(np.abs(cmds[-1].velocity) < 1e-9)
    within_limits([c.position for c in cmds], DT, robot.limits, start=q0)


def test_bad_joint_states_are_rejected_once_per_spell():
    detok = make()
    names = list(detok.joint_names)
    assert not detok.set_joint_state(names[:3], [0.0, 0.0, 0.0])
    assert not detok.set_joint_state(names, [np.nan] * len(names))
    assert not detok.set_joint_state(names, [0.0])
    assert [e.name for e in detok.drain_events()] == ["bad_joint_state"]
    assert detok.set_joint_state(names[:6], list(detok.robot.home))  # gripper optional


def test_chunk_before_any_joint_state_is_rejected_and_nothing_is_commanded():
    detok = Detokenizer(DetokenizerParams())
    assert not detok.submit_chunk(*chunk(np.zeros((5, 7))), now=0.0)
    assert detok.tick(0.0) is None
    assert detok.drain_events()[0].details["reason"] == "no /joint_states received yet"


def test_parse_chunk_reasons():
    ok = parse_chunk(tok.encode(np.zeros((2, 7)), VOCAB), (2, 7), VOCAB, 64)
    assert ok.shape == (2, 7) and np.all(ok == 0.0)
    assert parse_chunk(tok.encode(np.zeros((3, 7)), VOCAB), [], VOCAB, 64).shape == (3, 7)
    cases = [
        (np.zeros(10, dtype=np.int64) + VOCAB - 1, None, "whole number"),
        (np.zeros(14, dtype=np.int64) + VOCAB - 1, (7, 2), "layout"),
        (np.zeros(14, dtype=np.int64) + VOCAB - 1, (2, 7, 1), "layout"),
        (np.array([5] * 7), (1, 7), "outside the action range"),
        (np.array([VOCAB - 1.5] * 7), (1, 7), "non-integer"),
        (np.array([np.inf] * 7), (1, 7), "non-finite"),
        (np.array([], dtype=np.int64), None, "empty"),
    ]
    for ids, dims, reason in cases:
        with pytest.raises(ChunkError, match=reason):
            parse_chunk(ids, dims, VOCAB, 64)


def test_params_name_the_bad_field():
    with pytest.raises(ValueError, match="action_rate_hz"):
        DetokenizerParams(action_rate_hz=0.0)
    with pytest.raises(ValueError, match="robot"):
        DetokenizerParams(robot="kuka")
    with pytest.raises(ValueError, match="vocab_size"):
        DetokenizerParams(vocab_size=100)
    with pytest.raises(ValueError, match="realtime_priority"):
        DetokenizerParams(realtime_priority=100)


def test_the_node_module_loads_without_torch():
    import subprocess
    import sys

    code = (
        "import sys, vlas_policy.detokenizer_node; "
        "assert 'torch' not in sys.modules, 'torch was imported'; "
        "assert not any(m.startswith('vlas_policy.model') for m in sys.modules)"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_a_teleported_arm_voids_the_trajectory_and_holds_where_it_is():
    """A sim reset moves the arm home in one step: the rest of the chunk must not pull it
    back to where the old trajectory was."""
    detok = make()
    a = np.zeros(7)
    a[0], a[2], a[6] = 1.0, -1.0, 1.0
    cmds = drive(detok, 40, {0: chunk([a] * 20)}, stamped=True)  # full speed, no false alarm
    assert "joint_jump" not in [e.name for e in detok.drain_events()]
    assert np.max(np.abs(cmds[-1].velocity)) > 0.01 and detok.active
    moved = cmds[-1].position.copy()
    moved[:6] = detok.robot.home
    detok.set_joint_state(detok.joint_names, moved, 40 * DT)
    events = {e.name: e.details for e in detok.drain_events()}
    assert events["joint_jump"]["dropped_steps"] > 0
    assert not detok.queue and not detok.active
    held = drive(detok, 60, t0=41 * DT, stamped=True)
    np.testing.assert_allclose([c.position[:6] for c in held], [moved[:6]] * 60, atol=1e-9)
    assert np.all(np.abs(held[-1].velocity) < 1e-9)


def test_a_clock_jump_back_flushes_instead_of_stalling():
    detok = make()
    a = np.zeros(7)
    a[0], a[6] = 0.5, 1.0
    drive(detok, 30, {0: chunk([a] * 20)}, t0=100.0)
    drive(detok, 5, t0=0.0)  # sim reset: time restarts at 0
    assert "queue_flushed" in [e.name for e in detok.drain_events()]
    cmds = drive(detok, 200, {0: chunk([a] * 3)}, t0=1.0)
    assert detok.counts["steps"] >= 3 + 3 and np.all(np.abs(cmds[-1].velocity) < 1e-9)


def test_the_trajectory_stays_on_the_clock_when_ticks_are_late_or_early():
    detok = make()
    a = np.zeros(7)
    a[0], a[6] = 1.0, 1.0
    on_time = make()
    drive(on_time, 41, {0: chunk([a] * 5)})
    detok.submit_chunk(*chunk([a] * 5), now=0.0)
    for k in range(41):
        if k % 4 == 3:
            continue  # a missed tick: the next one runs both updates
        cmd = detok.tick(k * DT)
        assert detok.command_time == pytest.approx(k * DT)
    assert detok.tick(40.3 * DT) is None  # early: nothing new is due
    np.testing.assert_allclose(cmd.position, on_time.streamer.last.position, atol=1e-12)
    late = detok.tick(100 * DT)  # a long stall: one update, no jump
    assert np.all(np.abs(late.position - cmd.position) <= detok.robot.limits.velocity * DT)


def test_a_chunk_run_to_its_end_finishes_its_last_target_at_the_timeout():
    detok = make(chunk_timeout_s=0.45)
    a = np.zeros(7)
    a[1], a[6] = 1.0, 1.0
    cmds = drive(detok, 200, {0: chunk([a] * 5)})  # steps at 0.0 .. 0.4 s, timeout at 0.45 s
    timeout = [e for e in detok.drain_events() if e.name == "chunk_timeout"]
    assert timeout and timeout[0].details["dropped_steps"] == 0 and timeout[0].level == "info"
    assert not detok.streamer.braking
    p0 = detok.kin.fk(detok.robot.home).pos
    np.testing.assert_allclose(tcp(detok, cmds[-1]) - p0, [0, 5 * POS_SCALE_M, 0], atol=1e-3)


def lagging(detok, n_ticks, chunks=None, t0=0.0, lag=0.5, every=1):
    """`drive` on an arm that covers only `1 - lag` of the way to each command, and whose
    joint states (stamped) arrive every `every` ticks: a slow sim, a sparse stream."""
    chunks = chunks or {}
    q = detok.measured.copy()
    for k in range(n_ticks):
        now = t0 + k * DT
        if k in chunks:
            detok.submit_chunk(*chunks[k], now)
        cmd = detok.tick(now)
        q = q + (1 - lag) * (cmd.position - q)
        if k % every == 0:
            detok.set_joint_state(detok.joint_names, q, now)
    return q


def test_a_late_chunk_goes_on_from_the_last_target_not_the_lagging_arm():
    """The demonstrations accumulate actions on the commanded target; a chunk after the
    timeout must not lose what an arm behind its commands has not yet covered."""
    detok = make(chunk_timeout_s=0.45)
    a = np.zeros(7)
    a[1], a[6] = 1.0, 1.0
    p0 = detok.kin.fk(detok.robot.home).pos
    # The second chunk comes after the timeout, with the joint states arriving sparsely.
    lagging(detok, 150, {0: chunk([a] * 5), 70: chunk([a] * 5)}, lag=0.9, every=25)
    timeouts = [e for e in detok.drain_events() if e.name == "chunk_timeout"]
    assert len(timeouts) == 2 and all(e.details["dropped_steps"] == 0 for e in timeouts)
    step = tok.decode(chunk([a])[0], VOCAB)[0, 1] * POS_SCALE_M  # one step, as quantized
    np.testing.assert_allclose(detok.target_pose.pos - p0, [0, 10 * step, 0], atol=1e-6)


def test_an_arm_still_on_its_way_is_not_resynced_but_a_blocked_one_is():
    detok = make(chunk_timeout_s=0.45, resync_still_s=0.2)
    a = np.zeros(7)
    a[0], a[6] = 1.0, 1.0
    target = drive(detok, 100, {0: chunk([a] * 5)})[-1].position.copy()  # run to rest
    t = 100 * DT
    for k in range(60):  # 0.2 rad short of the command, closing in at 0.5 rad/s
        q = target.copy()
        q[1] -= max(0.0, 0.2 - 0.5 * k * DT)
        detok.set_joint_state(detok.joint_names, q)
        detok.tick(t := t + DT)
    assert "resynced" not in [e.name for e in detok.drain_events()]
    blocked = target.copy()
    blocked[1] -= 0.1  # stopped short, and the states show it still: re-anchor there
    for _ in range(60):
        detok.set_joint_state(detok.joint_names, blocked)
        cmd = detok.tick(t := t + DT)
    assert [e.name for e in detok.drain_events()].count("resynced") == 1
    np.testing.assert_allclose(cmd.position[:6], blocked[:6], atol=1e-9)


def test_a_joint_state_stream_that_stops_does_not_resync():
    detok = make(chunk_timeout_s=0.45)
    a = np.zeros(7)
    a[0], a[6] = 1.0, 1.0
    lagging(detok, 30, {0: chunk([a] * 5)}, lag=0.9)  # then no more states
    cmds = drive_ticks_only(detok, 200, t0=30 * DT)
    assert "resynced" not in [e.name for e in detok.drain_events()]
    np.testing.assert_allclose(cmds[-1].position[:6], detok.joint_target[:6], atol=1e-9)


def drive_ticks_only(detok, n_ticks, t0):
    return [detok.tick(t0 + k * DT) for k in range(n_ticks)]
