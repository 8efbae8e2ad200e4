"""The ROS-free policy core: chunk queue, reset, speech and prefix caching, context gate."""

from __future__ import annotations

import numpy as np
import pytest
from vlas_policy.action_tokens import action_token_range
from vlas_policy.model.checkpoint import tiny_checkpoint
from vlas_policy.policy import ContextGate, Observation, ProprioBuilder, VLASPolicy


class CountingEncoder:
    """A stand-in Whisper (fixed states) that counts how often it runs."""

    def __init__(self):
        self.calls = 0

    def encode(self, samples):
        self.calls += 1
        return np.random.default_rng(len(samples)).standard_normal((50, 512)).astype(np.float32)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return tiny_checkpoint(tmp_path_factory.mktemp("ck") / "tiny", robot="ur5", seed=0)


def make_policy(ckpt, **kw) -> VLASPolicy:
    pol = VLASPolicy.from_checkpoint(ckpt, **kw)
    pol.speech_encoder = CountingEncoder()
    return pol


def obs(seed=0) -> Observation:
    rng = np.random.default_rng(seed)
    img = lambda: rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)  # noqa: E731
    return Observation(img(), img(), rng.standard_normal(13).astype(np.float32))


def test_select_action_pops_a_chunk_then_refills(ckpt):
    pol = make_policy(ckpt)
    pol.set_instruction(text="open the drawer")
    calls = []
    predict = pol.predict_chunk
    pol.predict_chunk = lambda o: calls.append(1) or predict(o)
    lo, hi = action_token_range(pol.vocab_size)
    rows = [pol.select_action(obs(i)) for i in range(7)]
    assert len(calls) == 2  # r = 5 rows from the first chunk, then a new one
    assert all(r.shape == (7,) and ((r >= lo) & (r <= hi)).all() for r in rows)
    pol.set_instruction(text="pick up the red block")  # a new instruction drops the queue
    assert len(pol.queue) == 0
    pol.select_action(obs())
    assert len(calls) == 3


def test_speech_is_encoded_once_per_instruction_and_caches_are_exact(ckpt):
    cached = make_policy(ckpt)
    plain = make_policy(ckpt, prefix_cache=False, speech_cache=False)
    samples = np.zeros(16000, np.float32)
    for pol in (cached, plain):
        pol.set_instruction(speech_samples=samples, knowledge="alice owns the cup")
    for i in range(3):
        a, b = cached.predict_chunk(obs(i)), plain.predict_chunk(obs(i))
        np.testing.assert_array_equal(a.tokens, b.tokens)
        assert a.stop == b.stop
    assert cached.speech_encoder.calls == 1 and plain.speech_encoder.calls == 3
    cached.set_knowledge("bob likes the left side")  # a late context keeps the speech states
    cached.predict_chunk(obs())
    assert cached.speech_encoder.calls == 1


def test_reset_and_bad_use(ckpt):
    pol = make_policy(ckpt, r=3)
    with pytest.raises(RuntimeError, match="before set_instruction"):
        pol.predict_chunk(obs())
    with pytest.raises(ValueError, match="needs text"):
        pol.set_instruction()
    pol.set_instruction(text="open the drawer")
    chunk = pol.predict_chunk(obs())
    assert chunk.tokens.shape == (3, 7) and chunk.stop is False  # stop only read at trained r
    pol.reset()
    assert not pol.has_instruction and len(pol.queue) == 0


def test_proprio_builder_orders_joints_and_appends_tcp():
    from vlas_description.kinematics import Kinematics
    from vlas_description.robots import load_robot

    robot = load_robot("ur5")
    build = ProprioBuilder("ur5", list(robot.joint_names), tcp=True)
    q = [*robot.home, 0.02]
    names = list(robot.joint_names)
    vec = build(names[::-1], q[::-1])  # any order on /joint_states
    assert vec.shape == (13,)
    np.testing.assert_allclose(vec[:7], q, atol=1e-6)
    np.testing.assert_allclose(vec[7:], Kinematics(robot).fk(robot.home).as_vector(), atol=1e-5)
    with pytest.raises(KeyError, match="gripper_finger_joint"):
        build(names[:-1], q[:-1])


def test_context_gate_before_after_and_timeout():
    gate = ContextGate(timeout_s=1.0, keep=2)
    assert gate.offer("a", "early") is False
    assert gate.wait("a", now=0.0) == "early"  # arrived before the clip
    assert gate.wait("b", now=0.0) is None and not gate.expired(0.5)
    assert gate.offer("b", "late") is True  # the one we wait for
    gate.clear()
    gate.wait("c", now=10.0)
    assert gate.expired(11.0)
    gate.offer("d", "x")
    gate.offer("e", "y")
    assert "a" not in gate.contexts and len(gate.contexts) == 2
