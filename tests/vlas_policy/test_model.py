"""The VLAS network and its processing: configs, tokenizer, speech/vision paths, decoding."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
import torch
from vlas_policy.action_tokens import action_token_range, decode
from vlas_policy.model.checkpoint import build, load_checkpoint, save_checkpoint
from vlas_policy.model.config import LLMConfig, SpeechConfig, VisionConfig, VLASConfig
from vlas_policy.model.llama_step import LlamaStepper
from vlas_policy.model.modeling import Batch, SpeechProjector
from vlas_policy.model.processor import MARKERS, NormStats
from vlas_policy.model.speech_encoder import SpeechEncoder, n_states
from vlas_policy.model.tokenizer import TextTokenizer
from vlas_policy.model.vision import stack_views
from vlas_speech.frontend import decode_audio

JOINTS = [f"j{i}" for i in range(7)]
TEXTS = ["pick up the red block", "open the drawer", "alice owns the blue cup", *MARKERS]


def tiny_cfg(**kw) -> VLASConfig:
    kw.setdefault(
        "vision", VisionConfig(hidden_size=32, num_layers=1, num_heads=2, intermediate_size=64)
    )
    return VLASConfig(
        llm=LLMConfig(hidden_size=64, num_layers=2, num_heads=2, intermediate_size=128),
        proprio_joints=JOINTS,
        **kw,
    )


@pytest.fixture(scope="module")
def tok():
    return TextTokenizer.train(TEXTS, vocab_size=200)


def tiny_model(tok, seed=0, **kw):
    cfg = tiny_cfg(**kw)
    return build(cfg, tok, NormStats.identity(cfg.proprio_dim), seed=seed)


def fit(model, batch, steps: int, lr: float, params=None) -> dict:
    """`steps` AdamW steps on one batch; the last step's outputs."""
    opt = torch.optim.AdamW(model.parameters() if params is None else params, lr=lr)
    for _ in range(steps):
        out = model(batch)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
    return out


def views(rng):
    return [rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for _ in range(2)]


def robot_batch(proc, rng, n=4, speech=True):
    prompts, targets, pix, prop = [], [], [], []
    for i in range(n):
        states = rng.standard_normal((50, 512)).astype(np.float32) if speech and i % 2 else None
        prompts.append(
            proc.prefix("open the drawer", states, "alice owns the blue cup") + proc.suffix(i, i)
        )
        chunk = np.full((5, 7), -0.5 + 0.25 * i, np.float32)
        targets.append(proc.action_targets(chunk, done=i == 0))
        pix.append(proc.pixels(*views(rng)))
        prop.append(proc.proprio(rng.standard_normal(13)))
    return Batch(prompts, targets, torch.stack(pix), torch.stack(prop))


def test_config_errors_name_the_field_and_value(tmp_path):
    with pytest.raises(ValueError, match=r"vision.patch_size=7"):
        VisionConfig(patch_size=7)
    with pytest.raises(ValueError, match=r"speech.backend='onnx'"):
        SpeechConfig(backend="onnx")
    with pytest.raises(ValueError, match=r"chunk_size=0"):
        tiny_cfg(chunk_size=0)
    cfg = tiny_cfg(chunk_size=3)
    cfg.save(tmp_path / "config.json")
    back = VLASConfig.load(tmp_path / "config.json")
    assert back == cfg and isinstance(back.llm, LLMConfig) and back.proprio_dim == 13


def test_tokenizer_spells_unseen_words_and_round_trips(tok, tmp_path):
    ids = tok.encode("Pick up the zebra")
    assert tok.token_id("<unk>") not in ids
    assert tok.decode(ids) == "pick up the zebra"
    tok.save(tmp_path / "tokenizer.json")
    assert TextTokenizer.load(tmp_path / "tokenizer.json").encode("open the drawer") == tok.encode(
        "open the drawer"
    )


def test_speech_trim_counts_and_reshape():
    assert n_states(16000, 5) == 50  # 1 s: 100 mel frames -> 50 states
    assert n_states(16000 * 2 + 1, 5) == 105  # rounded up to a multiple of 5
    assert n_states(16000 * 40, 5) == 1500
    proj = SpeechProjector(512, 5, 64)
    assert proj(torch.zeros(50, 512)).shape == (10, 64)


def test_whisper_base_encoder_trimmed_and_full():
    wav = subprocess.run(["espeak-ng", "-v", "en-us", "--stdout", "pick up the red block"],
                         check=True, capture_output=True).stdout  # fmt: skip
    samples, _ = decode_audio(wav)
    keep = n_states(len(samples), 5)
    trimmed = SpeechEncoder(SpeechConfig()).encode(samples)
    assert trimmed.shape == (keep, 512) and keep < 300 and np.isfinite(trimmed).all()
    full = SpeechEncoder(SpeechConfig(trim_to_utterance=False)).encode(samples)
    assert full.shape == (1500, 512)
    ref = full[:keep]
    cos = np.sum(trimmed * ref, 1) / np.linalg.norm(trimmed, axis=1) / np.linalg.norm(ref, axis=1)
    assert cos.mean() > 0.8  # the short window keeps the states over the speech close


def test_stack_views_puts_static_on_top():
    red = np.zeros((64, 64, 3), np.uint8)
    red[..., 0] = 255
    blue = np.zeros((64, 64, 3), np.uint8)
    blue[..., 2] = 255
    img = stack_views(red, blue, 64)
    assert img.shape == (3, 64, 64)
    assert img[0, :32].mean() > img[0, 32:].mean() and img[2, 32:].mean() > img[2, :32].mean()


def test_training_steps_fit_a_batch(tok):
    torch.manual_seed(0)
    model, proc = tiny_model(tok)
    batch = robot_batch(proc, np.random.default_rng(0))
    first = float(model(batch)["loss"].detach())
    out = fit(model, batch, 25, 5e-3)
    assert float(out["loss"].detach()) < 0.3 * first
    assert float(out["action_acc"]) > 0.9


def test_decode_chunk_in_range_and_prefix_cache_is_exact(tok):
    model, proc = tiny_model(tok, seed=1)
    model.eval()
    rng = np.random.default_rng(1)
    prefix = proc.prefix(
        None, rng.standard_normal((50, 512)).astype(np.float32), "alice owns the blue cup"
    )
    cache, n, _, _ = model.prefill(prefix)
    lo, hi = action_token_range(model.cfg.vocab_size)
    for _ in range(2):  # the second chunk reuses the same cache
        pix, prop = proc.pixels(*views(rng)), proc.proprio(rng.standard_normal(13))
        cached, stop_c = model.decode_chunk(proc.suffix(), pix, prop, 5, proc.status_ids, cache, n)
        fresh, stop_f = model.decode_chunk(
            proc.suffix(), pix, prop, 5, proc.status_ids, prefix=prefix
        )
        assert cached.shape == (5, 7) and ((cached >= lo) & (cached <= hi)).all()
        np.testing.assert_array_equal(cached, fresh)
        assert stop_c == stop_f
        assert cache.get_seq_length() == n  # the prefix cache is only read


def test_drafted_decoding_gives_the_one_token_greedy_chunk_in_fewer_forwards(tok, monkeypatch):
    torch.manual_seed(0)
    model, proc = tiny_model(tok)
    batch = robot_batch(proc, np.random.default_rng(0))
    fit(model, batch, 25, 5e-3)  # the batch's chunks repeat one step five times
    model.eval()
    forwards = []
    feed = LlamaStepper.__call__
    monkeypatch.setattr(
        LlamaStepper, "__call__", lambda s, x: forwards.append(len(x)) or feed(s, x)
    )

    def chunk(b, draft=None, draft_tokens=7):
        forwards.clear()
        pix, prop = batch.pixels[b], batch.proprio[b]
        out = model.decode_chunk(proc.suffix(), pix, prop, 5, proc.status_ids,
                                 prefix=batch.prompts[b][:3], draft=draft,
                                 draft_tokens=draft_tokens)  # fmt: skip
        return out, len(forwards)

    for b in range(len(batch.prompts)):
        (greedy, stop), n_plain = chunk(b, draft_tokens=0)  # one token per forward
        assert n_plain == 5 * 7 + 1
        for draft in (None, greedy[0], np.full(7, model.action_lo)):
            (tokens, stop_d), n = chunk(b, draft)
            np.testing.assert_array_equal(tokens, greedy)
            assert stop_d == stop
            if (greedy == greedy[0]).all():  # a repeated step: each forward checks a step
                assert n <= (6 if draft is greedy[0] else 13), (b, n)
    assert (greedy == greedy[0]).all()  # the fit repeats its steps


def test_checkpoint_round_trip_gives_the_same_chunk(tok, tmp_path):
    model, proc = tiny_model(tok, seed=2)
    model.eval()
    rng = np.random.default_rng(2)
    prefix = proc.prefix("open the drawer")
    pix, prop = proc.pixels(*views(rng)), proc.proprio(rng.standard_normal(13))
    before, _ = model.decode_chunk(proc.suffix(), pix, prop, 5, proc.status_ids, prefix=prefix)
    save_checkpoint(tmp_path / "ck", model, proc)
    model2, proc2 = load_checkpoint(tmp_path / "ck")
    after, _ = model2.decode_chunk(
        proc2.suffix(), pix, prop, 5, proc2.status_ids, prefix=proc2.prefix("open the drawer")
    )
    np.testing.assert_array_equal(before, after)
    assert np.all(np.abs(decode(after, model2.cfg.vocab_size)) <= 1)


def test_real_scale_path_loads_local_hf_checkpoints(tok, tmp_path):
    """The same classes as Whisper large-v2 / CLIP ViT-L / Llama-7B, randomly initialised tiny."""
    from transformers import (
        CLIPVisionConfig,
        CLIPVisionModel,
        LlamaConfig,
        LlamaForCausalLM,
        WhisperConfig,
        WhisperModel,
    )  # fmt: skip

    torch.manual_seed(0)
    LlamaForCausalLM(LlamaConfig(vocab_size=1024, hidden_size=64, num_hidden_layers=2, num_attention_heads=2,
                                 intermediate_size=128)).save_pretrained(tmp_path / "llama")  # fmt: skip
    CLIPVisionModel(CLIPVisionConfig(image_size=56, patch_size=14, hidden_size=32, num_hidden_layers=1,
                                     num_attention_heads=2, intermediate_size=64)).save_pretrained(tmp_path / "clip")  # fmt: skip
    WhisperModel(WhisperConfig(d_model=32, encoder_layers=1, decoder_layers=1, encoder_attention_heads=2,
                               decoder_attention_heads=2, encoder_ffn_dim=64,
                               decoder_ffn_dim=64)).save_pretrained(tmp_path / "whisper")  # fmt: skip
    cfg = VLASConfig(
        speech=SpeechConfig(backend="hf", path=str(tmp_path / "whisper"), hidden_size=32),
        vision=VisionConfig(
            path=str(tmp_path / "clip"), image_size=56, patch_size=14, token_pool=1, hidden_size=32
        ),
        llm=LLMConfig(path=str(tmp_path / "llama")),
        proprio_joints=JOINTS,
    )
    model, proc = build(cfg, tok, NormStats.identity(13))
    assert model.cfg.vocab_size == 1024 and model.cfg.llm.hidden_size == 64  # the checkpoint's
    assert action_token_range(1024) == (768, 1023)
    states = SpeechEncoder(cfg.speech).encode(
        np.random.default_rng(0).uniform(-0.3, 0.3, 24000).astype(np.float32)
    )
    assert states.shape == (75, 32)  # full 30 s window, trimmed to the 1.5 s clip
    rng = np.random.default_rng(3)
    batch = Batch([proc.prefix(None, states, "alice owns the blue cup") + proc.suffix()],
                  [proc.action_targets(np.zeros((5, 7)), False)],
                  torch.stack([proc.pixels(*views(rng))]), torch.stack([proc.proprio(np.zeros(13))]))  # fmt: skip
    assert torch.isfinite(model(batch)["loss"])
    save_checkpoint(tmp_path / "ck", model.eval(), proc)
    model2, proc2 = load_checkpoint(tmp_path / "ck")
    args = (proc.suffix(), batch.pixels[0], batch.proprio[0], 5, proc.status_ids)
    a, _ = model.decode_chunk(*args, prefix=batch.prompts[0][:3])
    b, _ = model2.decode_chunk(*args, prefix=batch.prompts[0][:3])
    np.testing.assert_array_equal(a, b)
    assert ((a >= 768) & (a <= 1023)).all()


def test_goal_offsets_point_at_the_next_gripper_event():
    from vlas_policy.train.batches import goal_offsets

    tcp = np.stack([np.arange(6.0), np.zeros(6), np.zeros(6)], axis=1)
    grip = np.array([1, 1, -1, -1, 1, 1], np.float32)  # close at step 2, open at step 4
    got = goal_offsets(tcp, grip)
    np.testing.assert_allclose(got[:, 0], [2, 1, 2, 1, 1, 0])  # 2 -> 4, last step -> itself
    assert not got[:, 1:].any()


def test_grasp_places_hold_the_first_event_until_it_and_none_without_one():
    from vlas_policy.train.batches import grasp_places

    tcp = np.stack([np.arange(6.0), np.ones(6), np.zeros(6)], axis=1)
    got = grasp_places(tcp, np.array([1, 1, -1, -1, 1, 1], np.float32))
    np.testing.assert_allclose(got[:2], [[2, 1, 0], [2, 1, 0]])  # close at step 2
    assert np.isnan(got[2:]).all()
    assert np.isnan(grasp_places(tcp, np.ones(6, np.float32))).all()  # a push: no event


def test_pointer_places_with_the_held_pointer_add_the_release_point():
    from vlas_policy.train.batches import grasp_places, pointer_places

    tcp = np.stack([np.arange(7.0), np.ones(7), np.zeros(7)], axis=1)
    grip = np.array([1, 1, -1, -1, -1, 1, 1], np.float32)  # close at step 2, open at step 5
    np.testing.assert_array_equal(pointer_places(tcp, grip, held=False), grasp_places(tcp, grip))
    got = pointer_places(tcp, grip, held=True)
    np.testing.assert_allclose(got[:2, 0], [2, 2])  # the grasp
    np.testing.assert_allclose(got[2:5, 0], [5, 5, 5])  # the release
    assert np.isnan(got[5:]).all()
    lift = pointer_places(tcp, np.array([1, 1, -1, -1, -1, -1, -1], np.float32), held=True)
    np.testing.assert_allclose(lift[2:, 0], 6)  # kept to the end: the last step
    assert np.isnan(pointer_places(tcp, np.ones(7, np.float32), held=True)).all()  # a push


def test_place_calibration_recovers_a_cubic_camera_map():
    from vlas_policy.model.pointer import TargetPlace

    rng = np.random.default_rng(0)
    where = torch.as_tensor(rng.uniform(-1, 1, (200, 2)), dtype=torch.float32)
    r, c = where[:, 0], where[:, 1]
    place = torch.stack([0.5 + 0.2 * r + 0.03 * r**3, 0.3 * c - 0.05 * r * c, 0.02 + 0 * r], 1)
    head = TargetPlace(16, 7, [0.0] * 3, [1.0] * 3)
    assert head.calibrate(where, place) < 1e-5
    reading = head(torch.zeros(200, 16), where, torch.zeros(200, 13))[1]
    torch.testing.assert_close(reading.place, place, atol=1e-5, rtol=0)


def test_goal_head_learns_its_target_and_survives_a_checkpoint(tok, tmp_path):
    torch.manual_seed(0)
    model, proc = tiny_model(tok, goal_weight=1.0)
    rng = np.random.default_rng(3)
    batch = robot_batch(proc, rng)
    batch.goal = torch.tensor(rng.uniform(-0.3, 0.3, (4, 3)), dtype=torch.float32)
    plain = model(Batch(batch.prompts, batch.targets, batch.pixels, batch.proprio))
    assert "goal_loss" not in plain  # no goals in the batch: token loss only
    first = float(model(batch)["goal_loss"])
    out = fit(model, batch, 40, 5e-3)
    assert float(out["goal_loss"]) < 0.2 * first
    save_checkpoint(tmp_path / "ck", model.eval(), proc)
    loaded, _ = load_checkpoint(tmp_path / "ck")
    assert loaded.goal_head is not None and loaded.cfg.goal_weight == 1.0
    loaded.enable_goal_head(0.0)  # dropped: config and weights agree again
    save_checkpoint(tmp_path / "plain", loaded, proc)
    assert load_checkpoint(tmp_path / "plain")[0].goal_head is None


def test_proprio_keep_hides_the_arm_pose_from_the_network(tok):
    _, proc = tiny_model(tok, proprio_keep=["j6"])
    q = np.random.default_rng(4).standard_normal(13)
    seen = proc.proprio(q).numpy()
    assert seen[6] == pytest.approx(q[6]) and not np.delete(seen, 6).any()
    _, proc_all = tiny_model(tok)
    np.testing.assert_allclose(proc_all.proprio(q).numpy(), q, rtol=1e-6)
    with pytest.raises(ValueError, match="proprio_keep"):
        tiny_cfg(proprio_keep=["elbow"])


def test_pixel_classes_add_their_word_embeddings_to_the_vision_tokens(tok, tmp_path):
    model, proc = tiny_model(tok, seed=3, vision=VisionConfig(
        hidden_size=32, num_layers=1, num_heads=2, intermediate_size=64, token_pool=1))  # fmt: skip
    model.eval()
    pix = torch.stack([proc.pixels(*views(np.random.default_rng(3)))])
    plain = model.vision(pix)
    model.set_pixel_classes(["other", "red block", "blue cup"], proc.tok)
    words = model.class_words()
    table = model.llm.get_input_embeddings().weight
    assert torch.equal(words[0], torch.zeros_like(words[0]))  # the background adds no words
    red = table[proc.tok.encode("red block")].mean(0)
    torch.testing.assert_close(words[1], red)
    with torch.no_grad():  # all the class head's belief on "red block": + its words everywhere
        model.vision.class_head.weight.zero_()
        model.vision.class_head.bias.copy_(torch.tensor([0.0, 50.0, 0.0]))
        torch.testing.assert_close(model.vision(pix, words), plain + red, atol=1e-4, rtol=0)
    save_checkpoint(tmp_path / "ck", model, proc)
    again, _ = load_checkpoint(tmp_path / "ck")
    assert again.cfg.vision.pixel_classes == ["other", "red block", "blue cup"]
    assert torch.equal(again.class_ids, model.class_ids)
    torch.testing.assert_close(again.vision(pix, again.class_words()), plain + red, atol=1e-4,
                               rtol=0)  # fmt: skip


def test_instruction_gate_marks_the_tokens_that_match_the_instruction(tok, tmp_path):
    model, proc = tiny_model(tok, seed=4)
    model.eval()
    rng = np.random.default_rng(4)
    pix, prop = proc.pixels(*views(rng)), proc.proprio(rng.standard_normal(13))
    with torch.no_grad():
        plain = model.vision(pix[None])
    model.vision.add_instruction_gate(model.cfg.llm.hidden_size)
    queries = model.instruction_query([proc.prefix("pick up the red block"),
                                       proc.prefix("open the drawer")])  # fmt: skip
    with torch.no_grad():
        a, b = model.vision(torch.stack([pix, pix]), None, queries)
    assert not torch.allclose(a, b)  # the same image, told apart by the instruction
    mark = model.vision.gate_mark
    gates = ((a - plain[0]) @ mark) / (mark @ mark)  # each token moved along the mark only
    assert bool(((gates > 0) & (gates < 1)).all())
    with pytest.raises(ValueError, match="prefix"):
        model.decode_chunk(proc.suffix(), pix, prop, 5, proc.status_ids,
                           cache=model.prefill(proc.prefix("open the drawer"))[0])  # fmt: skip
    save_checkpoint(tmp_path / "ck", model, proc)
    again, proc2 = load_checkpoint(tmp_path / "ck")
    prefix = proc2.prefix("open the drawer")
    before, _ = model.decode_chunk(proc.suffix(), pix, prop, 5, proc.status_ids, prefix=prefix)
    after, _ = again.decode_chunk(proc2.suffix(), pix, prop, 5, proc2.status_ids, prefix=prefix)
    np.testing.assert_array_equal(before, after)


def test_target_pointer_learns_which_token_the_instruction_names(tok, tmp_path):
    torch.manual_seed(5)
    model, proc = tiny_model(tok, seed=5, pointer_weight=1.0)
    rng = np.random.default_rng(5)
    pix, prop = proc.pixels(*views(rng)), proc.proprio(rng.standard_normal(13))
    where = {"pick up the red block": 3, "open the drawer": 12}  # the same image for both
    prompts, targets, pointer = [], [], torch.zeros(4, model.cfg.vision.n_tokens)
    for i, text in enumerate([*where, *where]):
        prompts.append(proc.prefix(text) + proc.suffix(i, i))
        assert [p.kind for p in prompts[-1]][-4:] == ["image", "pointer", "proprio", "text"]
        targets.append(proc.action_targets(np.zeros((5, 7), np.float32), False))
        pointer[i, where[text]] = 1.0
    pointer[3] = 0  # an unlabeled row: skipped by the pointer loss
    batch = Batch(prompts, targets, torch.stack([pix] * 4), torch.stack([prop] * 4),
                  pointer=pointer)  # fmt: skip
    out = fit(model, batch, 60, 3e-3)
    assert float(out["pointer_acc"]) == 1.0 and float(out["pointer_loss"]) < 0.5
    model.eval()
    prefix = proc.prefix("open the drawer")
    cache, n, state, _ = model.prefill(prefix)
    with torch.no_grad():
        attn = model.pointer(state[None], model.vision(pix[None]))[1].exp()[0]
    assert int(attn.argmax()) == 12 and float(attn[12]) > 0.5
    cached, _ = model.decode_chunk(proc.suffix(), pix, prop, 5, proc.status_ids, cache, n,
                                   prefix_state=state)  # fmt: skip
    fresh, _ = model.decode_chunk(proc.suffix(), pix, prop, 5, proc.status_ids, prefix=prefix)
    np.testing.assert_array_equal(cached, fresh)
    save_checkpoint(tmp_path / "ck", model, proc)
    again, proc2 = load_checkpoint(tmp_path / "ck")
    after, _ = again.decode_chunk(proc2.suffix(), pix, prop, 5, proc2.status_ids, prefix=prefix)
    np.testing.assert_array_equal(fresh, after)


def test_place_head_learns_where_the_pointed_object_is_and_keeps_a_policy_unchanged(tok, tmp_path):
    torch.manual_seed(6)
    model, proc = tiny_model(tok, seed=6, pointer_weight=1.0)
    rng = np.random.default_rng(6)
    pix = proc.pixels(*views(rng))
    prefix = proc.prefix("open the drawer")
    prop = proc.proprio(rng.standard_normal(13))
    before, _ = model.decode_chunk(proc.suffix(), pix, prop, 5, proc.status_ids, prefix=prefix)
    model.enable_place(1.0, [0.0] * 3, [0.5] * 3)  # the TCP is proprio 7..9, here std 0.5 m
    with_place, _ = model.decode_chunk(proc.suffix(), pix, prop, 5, proc.status_ids,
                                       prefix=prefix)  # fmt: skip
    np.testing.assert_array_equal(before, with_place)  # the offset embedding starts at zero
    place = {
        "pick up the red block": (3, [0.4, 0.1, 0.05]),
        "open the drawer": (12, [0.5, -0.2, 0.3]),
    }
    prompts, targets, props = [], [], []
    pointer = torch.zeros(8, model.cfg.vision.n_tokens)
    for i, text in enumerate([*place] * 4):
        prompts.append(proc.prefix(text) + proc.suffix(i, i))
        targets.append(proc.action_targets(np.zeros((5, 7), np.float32), False))
        props.append(proc.proprio(rng.standard_normal(13)))
        pointer[i, place[text][0]] = 1.0
    label = torch.tensor([place[t][1] for t in [*place] * 4])
    label[7] = float("nan")  # a row without a grasp place: skipped by the place loss
    batch = Batch(prompts, targets, torch.stack([pix] * 8), torch.stack(props),
                  pointer=pointer, place=label)  # fmt: skip
    first = float(model(batch)["place_err"])
    out = fit(model, batch, 150, 3e-3)
    assert float(out["place_err"]) < 0.03 < first
    content, edge = torch.zeros(2, 64), model.pointer.static_cells[1]
    beyond = torch.stack([edge, edge + torch.tensor([0.5, 0.0])])  # into the gripper view
    with torch.no_grad():
        places = model.pointer.read(content[:, None], torch.ones(2, 1), beyond, props[0][None])
    torch.testing.assert_close(places[1].place[0], places[1].place[1])  # held to the view
    model.eval()
    save_checkpoint(tmp_path / "ck", model, proc)
    again, proc2 = load_checkpoint(tmp_path / "ck")
    assert again.cfg.place_weight == 1.0
    torch.testing.assert_close(again.pointer.place.tcp_std, torch.full((3,), 0.5))
    fresh, _ = model.decode_chunk(proc.suffix(), pix, prop, 5, proc.status_ids, prefix=prefix)
    after, _ = again.decode_chunk(proc2.suffix(), pix, prop, 5, proc2.status_ids, prefix=prefix)
    np.testing.assert_array_equal(fresh, after)


def fine_place_rows(tok, seed: int, n: int):
    """A tiny model with the fine place, and n random rows: pixels, proprio, prefix states."""
    torch.manual_seed(seed)
    model, proc = tiny_model(tok, seed=seed, pointer_weight=1.0, place_weight=1.0, fine_place=True)
    rng = np.random.default_rng(seed)
    pix = torch.stack([proc.pixels(*views(rng)) for _ in range(n)])
    prop = torch.stack([proc.proprio(rng.standard_normal(13)) for _ in range(n)])
    return model, proc, pix, prop, torch.randn(n, 64)


def test_held_pointer_reads_its_own_query_while_the_jaws_are_closed(tok, tmp_path):
    model, proc, pix, prop, state = fine_place_rows(tok, 8, 4)
    prop[:2, 0], prop[2:, 0] = 1.0, -1.0  # the jaws (proprio 0 here): open, open, closed, closed
    with torch.no_grad():
        tokens = model.vision(pix)
        before = model.pointer(state, tokens, prop, pix)[1]
        assert model.enable_held_pointer() and not model.enable_held_pointer()
        same = model.pointer(state, tokens, prop, pix)[1]
        torch.testing.assert_close(same, before)  # a copy of the query: nothing changes yet
        model.pointer.held_q.weight.mul_(-3.0)
        after = model.pointer(state, tokens, prop, pix)[1]
    torch.testing.assert_close(after[:2], before[:2])  # open jaws: the grasp's query
    assert (after[2:] - before[2:]).abs().max() > 0.1  # closed: the held query
    save_checkpoint(tmp_path / "ck", model.eval(), proc)
    again, _ = load_checkpoint(tmp_path / "ck")
    assert again.cfg.held_pointer
    with torch.no_grad():
        torch.testing.assert_close(again.pointer(state, again.vision(pix), prop, pix)[1], after)
    with pytest.raises(ValueError, match="held_pointer"):
        tiny_cfg(pointer_weight=1.0, place_weight=1.0, held_pointer=True)  # no fine place


def test_held_peak_moves_only_the_held_rows_place_and_survives_a_checkpoint(tok, tmp_path):
    model, proc, pix, prop, state = fine_place_rows(tok, 11, 2)
    prop[:, 0] = torch.tensor([1.0, -1.0])  # the jaws open, then closed
    model.enable_held_pointer()
    with torch.no_grad():
        tokens = model.vision(pix)
        mean = model.pointer(state, tokens, prop, pix)[2].place
        assert not model.set_held_peak(True)
        peak = model.pointer(state, tokens, prop, pix)[2].place
    torch.testing.assert_close(peak[0], mean[0])  # open jaws: the grasp's reading
    assert (peak[1] - mean[1]).norm() > 1e-4  # closed: read near the peak
    save_checkpoint(tmp_path / "ck", model.eval(), proc)
    again, _ = load_checkpoint(tmp_path / "ck")
    assert again.cfg.held_peak and again.pointer.held_peak
    with pytest.raises(ValueError, match="held_peak"):
        tiny_cfg(held_peak=True)  # no held pointer


def test_held_not_grasped_moves_only_the_lifted_rows_attention_and_survives_a_checkpoint(
    tok, tmp_path
):
    from vlas_policy.model.fine_place import PlaceHold

    model, proc, pix, prop, state = fine_place_rows(tok, 12, 1)
    model.enable_held_pointer()
    opened, closed = prop.clone(), prop.clone()
    opened[:, 0], closed[:, 0] = 1.0, -1.0
    z_at = int(model.pointer.place.tcp_at) + 2  # the TCP's height (identity normalization)
    low, closed[:, z_at] = closed.clone(), 0.2  # held low (a turn) and lifted
    low[:, z_at] = 0.02
    assert not model.set_held_not_grasped(True)
    hold = PlaceHold()
    with torch.no_grad():
        tokens = model.vision(pix)
        grasp = model.pointer(state, tokens, opened, pix, hold)[1]
        torch.testing.assert_close(grasp, model.pointer(state, tokens, opened, pix)[1])
        peak = int(grasp[0, : tokens.shape[1] // 2].argmax())
        assert hold.grasped == peak
        turned = model.pointer(state, tokens, low, pix, hold)[1]
        assert torch.isfinite(turned).all()
        held = model.pointer(state, tokens, closed, pix, hold)[1]
        assert held[0, peak] == float("-inf")
        plain = model.pointer(state, tokens, closed, pix)[1]  # no hold: nothing left out
        assert torch.isfinite(plain).all()
    save_checkpoint(tmp_path / "ck", model.eval(), proc)
    again, _ = load_checkpoint(tmp_path / "ck")
    assert again.cfg.held_not_grasped and again.pointer.held_not_grasped
    with pytest.raises(ValueError, match="held_not_grasped"):
        tiny_cfg(held_not_grasped=True)  # no held pointer


def test_approach_lock_moves_only_the_open_jaws_attention_and_survives_a_checkpoint(tok, tmp_path):
    from vlas_policy.model.fine_place import PlaceHold

    model, proc, pix, prop, state = fine_place_rows(tok, 14, 1)
    opened, closed = prop.clone(), prop.clone()
    opened[:, 0], closed[:, 0] = 1.0, -1.0
    assert model.set_approach_lock(0.5) == 0.0
    hold = PlaceHold()
    with torch.no_grad():
        tokens = model.vision(pix)
        plain = model.pointer(state, tokens, opened, pix)[1]  # no hold: as without the lock
        torch.testing.assert_close(plain, model.pointer.attend(state, tokens, opened))
        first = model.pointer(state, tokens, opened, pix, hold)[1]
        torch.testing.assert_close(first, plain)  # its first peak: as it is
        hold.first = (hold.first + 1) % 8  # as if it had peaked first on another token
        locked = model.pointer(state, tokens, opened, pix, hold)[1]
        assert int(locked.argmax()) == hold.first
        shut = model.pointer(state, tokens, closed, pix, hold)[1]
        torch.testing.assert_close(shut, model.pointer.attend(state, tokens, closed))
        assert hold.first is None
    save_checkpoint(tmp_path / "ck", model.eval(), proc)
    again, _ = load_checkpoint(tmp_path / "ck")
    assert again.cfg.approach_lock == 0.5 and again.pointer.approach_lock == 0.5
    with pytest.raises(ValueError, match="approach_lock"):
        tiny_cfg(pointer_weight=1.0, place_weight=1.0, approach_lock=0.5)  # no fine place
    with pytest.raises(ValueError, match="approach_lock"):
        model.set_approach_lock(-1.0)
    assert model.cfg.approach_lock == 0.5  # left as it was


def test_held_fine_reads_the_held_rows_object_to_the_pixel_and_survives_a_checkpoint(tok, tmp_path):
    from vlas_policy.model.fine_place import PlaceHold

    model, proc, pix, prop, state = fine_place_rows(tok, 13, 1)
    model.enable_held_pointer()
    with pytest.raises(ValueError, match="held_fine"):
        model.set_held_fine(True)  # no pixel classes
    model.set_pixel_classes(["other", "tray", "red block"], proc.tok)
    prop[:, 0] = -1.0  # the jaws closed
    prop[:, int(model.pointer.place.tcp_at) + 2] = 0.2  # lifted (identity normalization)
    with torch.no_grad():
        tokens = model._modal_tokens(pix, None)[0]
        before = model.pointer(state, tokens, prop, pix, PlaceHold())[2].place
        low = prop.clone()
        low[:, int(model.pointer.place.tcp_at) + 2] = 0.02  # held low: a turn
        low_before = model.pointer(state, tokens, low, pix, PlaceHold())[2].place
        assert not model.set_held_fine(True)
        objects = model._modal_tokens(pix, None)[2]
        assert objects.shape == tokens.shape[:2] and (objects.abs() <= 1).all()
        hold = PlaceHold()
        block = model.pointer(state, tokens, prop, pix, hold, None, torch.ones_like(objects))
        tray = model.pointer(state, tokens, prop, pix, PlaceHold(), None, -torch.ones_like(objects))
        turn = model.pointer(state, tokens, low, pix, PlaceHold(), None, torch.ones_like(objects))
    torch.testing.assert_close(turn[2].place, low_before)  # not lifted: as it was
    fine_xy = model.pointer.fine(
        pix, block[1].exp(), model.pointer.look(tokens, block[1].exp())[0]
    )[0]
    torch.testing.assert_close(block[2].place[:, :2], fine_xy)  # pointing at an object
    torch.testing.assert_close(hold.held_fine, fine_xy)
    torch.testing.assert_close(tray[2].place, before)  # at the tray: the held place map's
    save_checkpoint(tmp_path / "ck", model.eval(), proc)
    again, _ = load_checkpoint(tmp_path / "ck")
    assert again.cfg.held_fine and again.pointer.held_fine


def test_a_read_region_moves_the_held_release_point_and_survives_a_checkpoint(tok, tmp_path):
    from vlas_policy.model.destination import DestinationReading

    model, proc, pix, prop, state = fine_place_rows(tok, 10, 2)
    prop[:, 0] = torch.tensor([1.0, -1.0])  # the jaws open, then closed
    model.enable_held_pointer()
    model.enable_destination(["left", "right"])
    right = torch.tensor([0.47, -0.24, 0.04])
    with torch.no_grad():
        model.destination.places.copy_(torch.stack([right * torch.tensor([1, -1, 1]), right]))
        model.destination.out[-1].bias.copy_(torch.tensor([0.0, 50.0, 0.0]))  # reads "right"
    prefix = proc.prefix("put the red block on the right")
    dest = model.prefill(prefix)[3]
    assert dest.region.tolist() == [True]
    both = DestinationReading(dest.place.expand(2, 3), dest.region.expand(2))
    with torch.no_grad():
        tokens = model.vision(pix)
        plain = model.pointer(state, tokens, prop, pix)[2].place
        read = model.pointer(state, tokens, prop, pix, destination=both)[2].place
    torch.testing.assert_close(read[1], right)  # held: the region's release point
    torch.testing.assert_close(read[0], plain[0])  # open jaws: the pointer's place
    model.eval()
    save_checkpoint(tmp_path / "ck", model, proc)
    again, proc2 = load_checkpoint(tmp_path / "ck")
    assert again.cfg.destination_regions == ["left", "right"]
    torch.testing.assert_close(again.prefill(prefix)[3].place, dest.place)
    for p in prop:  # the decode reads the destination from the prefix itself
        fresh, _ = model.decode_chunk(proc.suffix(), pix[0], p, 5, proc.status_ids, prefix=prefix)
        after, _ = again.decode_chunk(proc2.suffix(), pix[0], p, 5, proc2.status_ids,
                                      prefix=prefix)  # fmt: skip
        np.testing.assert_array_equal(fresh, after)
    with pytest.raises(ValueError, match="destination_regions"):
        tiny_cfg(
            pointer_weight=1.0, place_weight=1.0, fine_place=True, destination_regions=["left"]
        )


def test_the_policy_says_which_region_its_destination_reading_sends_a_held_object_to(tok, tmp_path):
    from vlas_policy.policy import VLASPolicy

    model, proc = fine_place_rows(tok, 13, 1)[:2]
    with pytest.raises(ValueError, match="destination"):
        VLASPolicy(model.eval(), proc).destination_readout()
    model.enable_held_pointer()
    model.enable_destination(["left", "right"])
    with torch.no_grad():
        model.destination.places.copy_(torch.tensor([[0.47, 0.25, 0.04], [0.47, -0.25, 0.04]]))
        model.destination.out[-1].bias.copy_(torch.tensor([0.0, 50.0, 0.0]))  # reads "right"
    policy = VLASPolicy.from_checkpoint(save_checkpoint(tmp_path / "ck", model.eval(), proc))
    policy.set_instruction(text="put the red block on the right")
    assert policy.destination_readout() == "right"
    with torch.no_grad():
        policy.model.destination.out[-1].bias.copy_(torch.tensor([0.0, 0.0, 50.0]))  # none
    policy.set_instruction(text="lift the red block")
    assert policy.destination_readout() is None
    with torch.no_grad():  # none over "right" by 10: a margin of 20 reads "right"
        policy.model.destination.out[-1].bias.copy_(torch.tensor([0.0, 40.0, 50.0]))
    assert policy.model.set_destination_margin(20.0) == 0.0
    policy.set_instruction(text="lift the red block")
    assert policy.destination_readout() == "right"
    policy.model.set_destination_margin(5.0)
    policy.set_instruction(text="lift the red block")
    assert policy.destination_readout() is None


def test_jaws_closed_on_nothing_read_the_grasp_query_with_held_with_object(tok, tmp_path):
    model, proc, pix, prop, state = fine_place_rows(tok, 9, 3)
    prop[:, 0] = torch.tensor([1.0, -0.5, -2.0])  # jaws open, stopped by an object, shut
    model.enable_held_pointer()
    with torch.no_grad():
        model.pointer.held_q.weight.mul_(-3.0)
        tokens = model.vision(pix)
        closed = model.pointer(state, tokens, prop, pix)[1]  # every closed row is held
        model.enable_held_with_object(-1.0)
        holding = model.pointer(state, tokens, prop, pix)[1]
        plain = model.pointer.attend(state, tokens)  # the grasp's query on every row
    assert model.pointer.held(prop).tolist() == [False, True, False]
    torch.testing.assert_close(holding[:2], closed[:2])
    torch.testing.assert_close(holding[2], plain[2])  # shut on nothing: the grasp's query
    assert (holding[2] - closed[2]).abs().max() > 0.1
    save_checkpoint(tmp_path / "ck", model.eval(), proc)
    again, _ = load_checkpoint(tmp_path / "ck")
    assert again.cfg.held_with_object and float(again.pointer.fine.empty_below) == -1.0
    with torch.no_grad():
        torch.testing.assert_close(again.pointer(state, again.vision(pix), prop, pix)[1], holding)
    with pytest.raises(ValueError, match="held_with_object"):
        tiny_cfg(pointer_weight=1.0, place_weight=1.0, fine_place=True, held_with_object=True)


def test_place_head_needs_the_pointer_and_the_tcp(tok):
    with pytest.raises(ValueError, match="place_weight"):
        tiny_cfg(place_weight=1.0)
    with pytest.raises(ValueError, match="place_weight"):
        tiny_cfg(place_weight=1.0, pointer_weight=1.0, proprio_keep=["gripper_finger_joint"])


def test_servo_prior_steps_toward_the_place_and_counts_the_chunks_own_steps(tok, tmp_path):
    from vlas_policy.action_tokens import decode

    torch.manual_seed(7)
    model, proc = tiny_model(tok, seed=7, pointer_weight=1.0, place_weight=1.0, place_servo=True)
    place = model.pointer.place
    with torch.no_grad():  # place (0.03, -0.01, 0) m wherever the pointer looks; a wide-open gate
        place.calib.weight.zero_()
        place.calib.bias.copy_(torch.tensor([0.03, -0.01, 0.0]))
        place.gate.bias.fill_(5000.0)
    rng = np.random.default_rng(7)
    pix, prop = proc.pixels(*views(rng)), proc.proprio(np.zeros(13))  # the TCP at the origin
    prefix = proc.prefix("open the drawer")
    tokens, _ = model.decode_chunk(proc.suffix(), pix, prop, 5, proc.status_ids, prefix=prefix)
    xyz = decode(tokens, model.cfg.vocab_size)[:, :3]
    # offset 1.5 / -0.5 / 0 steps: one full and a half step in x, half a step back in y
    np.testing.assert_allclose(xyz[:, 0], [1, 0.5, 0, 0, 0], atol=0.02)  # a few bins: the LLM
    np.testing.assert_allclose(xyz[:, 1], [-0.5, 0, 0, 0, 0], atol=0.02)
    np.testing.assert_allclose(xyz[:, 2], 0, atol=0.02)
    save_checkpoint(tmp_path / "ck", model, proc)
    again, proc2 = load_checkpoint(tmp_path / "ck")
    assert again.cfg.place_servo and again.pointer.place.gate is not None
    after, _ = again.decode_chunk(proc2.suffix(), pix, prop, 5, proc2.status_ids, prefix=prefix)
    np.testing.assert_array_equal(tokens, after)


def test_a_held_object_is_servoed_up_before_it_goes_across(tok, tmp_path):
    from vlas_policy.action_tokens import decode

    torch.manual_seed(7)
    model, proc = tiny_model(tok, seed=7, pointer_weight=1.0, place_weight=1.0, place_servo=True,
                             fine_place=True, held_pointer=True)  # fmt: skip
    with torch.no_grad():  # the release point (0.1, 0, -0.05) m; a wide-open gate
        model.pointer.place.calib.weight.zero_()
        model.pointer.place.calib.bias.copy_(torch.tensor([0.1, 0.0, -0.05]))
        model.pointer.place.gate.bias.fill_(5000.0)
    rng = np.random.default_rng(7)
    pix, prop = proc.pixels(*views(rng)), proc.proprio(np.zeros(13))
    prop[0], prop[7:10] = -1.0, 0.0  # the jaws (proprio 0 here) closed, the TCP at the origin
    prefix = proc.prefix("put the red block on the tray")

    def chunk():
        tokens, _ = model.decode_chunk(proc.suffix(), pix, prop, 5, proc.status_ids, prefix=prefix)
        return decode(tokens, model.cfg.vocab_size)[:, :3]

    straight = chunk()  # straight at the release point: across and down at once
    np.testing.assert_allclose(straight[:, 0], 1, atol=0.02)
    np.testing.assert_allclose(straight[:, 2], [-1, -1, -0.5, 0, 0], atol=0.02)
    assert model.set_carry_height(0.03) == 0.0
    carried = chunk()  # up to the carry height first, in place
    np.testing.assert_allclose(carried[:, 2], [1, 0.5, 0, 0, 0], atol=0.02)
    np.testing.assert_allclose(carried[:, :2], 0, atol=0.02)
    save_checkpoint(tmp_path / "ck", model, proc)
    again, _ = load_checkpoint(tmp_path / "ck")
    assert again.cfg.carry_height == 0.03 and again.pointer.place.carry_z == 0.03
    with pytest.raises(ValueError, match="carry_height"):
        model.set_carry_height(-0.1)
    assert model.cfg.carry_height == 0.03  # a refused height leaves the one it had


def held_carry_model(tok):
    """A tiny model with the servo prior, the fine place and the held pointer; its processor,
    a stacked image, a zero proprio and a tray prompt's prefix."""
    torch.manual_seed(7)
    model, proc = tiny_model(tok, seed=7, pointer_weight=1.0, place_weight=1.0, place_servo=True,
                             fine_place=True, held_pointer=True)  # fmt: skip
    rng = np.random.default_rng(7)
    pix, prop = proc.pixels(*views(rng)), proc.proprio(np.zeros(13))
    return model, proc, pix, prop, proc.prefix("put the red block on the tray")


def test_the_held_gate_opens_the_servo_only_where_an_object_is_carried(tok, tmp_path):
    from vlas_policy.action_tokens import decode
    from vlas_policy.model.pointer import LIFTED_Z

    model, proc, pix, prop, prefix = held_carry_model(tok)

    def chunk(jaws: float, z: float) -> np.ndarray:
        """The chunk's x steps, the jaws (proprio 0 here: 1 open, -1 closed on something) and
        the TCP at (0, 0, z), the place 0.1 m ahead at the same height."""
        prop[0], prop[7:10] = jaws, torch.tensor([0.0, 0.0, z])
        with torch.no_grad():  # the gate shut: the LLM's own tokens
            model.pointer.place.calib.weight.zero_()
            model.pointer.place.calib.bias.copy_(torch.tensor([0.1, 0.0, z]))
            model.pointer.place.gate.bias.fill_(-5000.0)
        tokens, _ = model.decode_chunk(proc.suffix(), pix, prop, 5, proc.status_ids, prefix=prefix)
        return decode(tokens, model.cfg.vocab_size)[:, 0]

    up, low = LIFTED_Z + 0.05, LIFTED_Z / 2
    free = {(jaws, z): chunk(jaws, z) for jaws in (1.0, -1.0) for z in (up, low)}
    assert not any(np.allclose(x, 1, atol=0.02) for x in free.values())  # the LLM's own steps
    assert model.set_held_gate(10000.0) == 0.0
    np.testing.assert_allclose(chunk(-1.0, up), 1, atol=0.02)  # carried: full steps at the place
    for jaws, z in ((1.0, up), (1.0, low), (-1.0, low)):  # open, or held low (a turn): as it was
        np.testing.assert_array_equal(chunk(jaws, z), free[jaws, z])
    save_checkpoint(tmp_path / "ck", model, proc)
    assert load_checkpoint(tmp_path / "ck")[0].cfg.held_gate == 10000.0
    with pytest.raises(ValueError, match="held_gate"):
        tiny_cfg(pointer_weight=1.0, place_weight=1.0, place_servo=True, held_gate=1.0)


def test_the_touchdown_release_opens_jaws_that_carried_an_object_onto_its_release_point(tok):
    from vlas_policy.action_tokens import decode
    from vlas_policy.model.fine_place import PlaceHold
    from vlas_policy.model.modeling import GRIP_AXIS
    from vlas_policy.model.pointer import LIFTED_Z

    model, proc, pix, prop, prefix = held_carry_model(tok)
    with torch.no_grad():  # the release point read: 0.1 m ahead, 0.05 m up
        model.pointer.place.calib.weight.zero_()
        model.pointer.place.calib.bias.copy_(torch.tensor([0.1, 0.0, 0.05]))

    def grip(x: float, z: float, hold: PlaceHold) -> np.ndarray:
        """The chunk's gripper steps, the jaws closed on something (proprio 0 here: -1) and
        the TCP at (x, 0, z)."""
        prop[0], prop[7:10] = -1.0, torch.tensor([x, 0.0, z])
        tokens, _ = model.decode_chunk(proc.suffix(), pix, prop, 5, proc.status_ids,
                                       prefix=prefix, place_hold=hold)  # fmt: skip
        return decode(tokens, model.cfg.vocab_size)[:, GRIP_AXIS]

    down, near, far = 0.05 + 0.005, 0.1 + 0.01, 0.1 + 0.05
    free = {x: grip(x, down, PlaceHold()) for x in (near, far)}  # the LLM's own
    assert not (free[near] > 0).all()
    assert model.set_touchdown_release(0.015) == 0.0
    carried = PlaceHold()
    grip(0.0, LIFTED_Z + 0.05, carried)  # taken at x = 0 and lifted: carried since
    assert carried.carried
    np.testing.assert_array_equal(grip(far, down, carried), free[far])  # not over it yet
    assert (grip(near, down, carried) > 0).all()  # down on it: every gripper step opens
    np.testing.assert_array_equal(grip(near, down, PlaceHold()), free[near])  # never lifted
    lifted_there = PlaceHold()  # a lift: taken and lifted where the release point is read
    grip(near, LIFTED_Z + 0.05, lifted_there)
    np.testing.assert_array_equal(grip(near, down, lifted_there), free[near])
    with torch.no_grad():  # a release point read high, 0.12 m up
        model.pointer.place.calib.bias.copy_(torch.tensor([0.1, 0.0, 0.12]))
    model.set_touchdown_release(0.0)
    rising = grip(near, LIFTED_Z + 0.01, PlaceHold())  # the LLM's own
    assert not (rising > 0).all()
    model.set_touchdown_release(0.015)
    carried = PlaceHold()
    grip(0.0, 0.03, carried)  # taken low at x = 0, then carried across as it rises
    np.testing.assert_array_equal(grip(near, LIFTED_Z + 0.01, carried), rising)
    assert (grip(near, LIFTED_Z - 0.03, carried) > 0).all()  # lowered from there: opens
    with pytest.raises(ValueError, match="touchdown_release"):
        tiny_cfg(pointer_weight=1.0, place_weight=1.0, place_servo=True, touchdown_release=0.01)


def test_set_servo_gate_rewrites_the_checkpoint_and_keeps_the_trained_bias(tok, tmp_path):
    from vlas_policy.model.pointer import SERVO_GATE_INIT
    from vlas_policy.train.servo_gate import RECORD, set_servo_gate

    model, proc = tiny_model(tok, seed=3, pointer_weight=1.0, place_weight=1.0, place_servo=True)
    ck = save_checkpoint(tmp_path / "ck", model, proc)
    assert set_servo_gate(ck, 1.0) == pytest.approx(SERVO_GATE_INIT)
    assert set_servo_gate(ck, 2.0) == pytest.approx(1.0)
    again, _ = load_checkpoint(ck)
    assert float(again.pointer.place.gate.bias) == 2.0
    torch.testing.assert_close(again.pointer.place.gate.weight, model.pointer.place.gate.weight)
    assert json.loads((ck / RECORD).read_text()) == {"bias": 2.0, "trained_bias": SERVO_GATE_INIT}
    with pytest.raises(ValueError, match="held pointer"):  # a carry height needs one
        set_servo_gate(ck, 1.0, carry_height=0.16)
    for setting in ("held_peak", "held_not_grasped", "held_fine"):  # and so do these
        with pytest.raises(ValueError, match="held pointer"):
            set_servo_gate(ck, 1.0, **{setting: True})
    with pytest.raises(ValueError, match="unknown settings"):
        set_servo_gate(ck, 1.0, servo=True)
    assert float(load_checkpoint(ck)[0].pointer.place.gate.bias) == 2.0  # left as it was
    set_servo_gate(ck, 1.0, grasp_retry=True, turn_release=0.9)  # only the TCP in the proprio
    record = json.loads((ck / RECORD).read_text())
    assert record["grasp_retry"] is True and record["turn_release"] == 0.9
    assert load_checkpoint(ck)[0].cfg.grasp_retry and load_checkpoint(ck)[0].cfg.turn_release
    plain = save_checkpoint(tmp_path / "plain", *tiny_model(tok, seed=3))
    with pytest.raises(ValueError, match="no servo prior"):
        set_servo_gate(plain, 1.0)


def test_servo_gate_opens_where_the_expert_follows_the_offset(tok):
    from vlas_policy.model.pointer import SERVO_GATE_INIT

    def gate_after_training(follow: bool) -> float:
        torch.manual_seed(8)
        model, proc = tiny_model(tok, seed=8, pointer_weight=1.0, place_weight=1.0,
                                 place_servo=True)  # fmt: skip
        rng = np.random.default_rng(8)
        pix = proc.pixels(*views(rng))
        prompts, targets, props = [], [], []
        for i in range(8):  # the TCP somewhere, the (untrained) place wherever it is read
            tcp = rng.uniform(-0.05, 0.05, 3)
            props.append(proc.proprio(np.r_[np.zeros(7), tcp, np.zeros(3)]))
            prompts.append(proc.prefix("pick up the red block") + proc.suffix(i, i))
        batch = Batch(prompts, [[0]] * 8, torch.stack([pix] * 8), torch.stack(props))
        with torch.no_grad():
            img = model.vision(batch.pixels)
            offset = model._pointer_tokens(prompts, img, batch.proprio)[2].offset.numpy()
        for off in offset:  # the expert's servo: clip of what is left, step by step
            left, chunk = off[:3].copy(), rng.uniform(-1, 1, (5, 7)).astype(np.float32)
            for k in range(5 if follow else 0):
                chunk[k, :3] = np.clip(left, -1, 1)
                left -= chunk[k, :3]
            targets.append(proc.action_targets(chunk, False))
        batch.targets = targets
        fit(model, batch, 30, 0.1, [model.pointer.place.gate.bias])
        return float(model.pointer.place.gate.bias.detach())

    assert gate_after_training(follow=True) > SERVO_GATE_INIT + 2
    assert gate_after_training(follow=False) < SERVO_GATE_INIT


def test_checkpoint_documents_name_every_stages_files(tmp_path):
    """DOCUMENTS is every file a stage writes beside the weights, and a frozen stage carries
    the others' over but not its own."""
    from vlas_policy.model.checkpoint import DOCUMENTS, carry_documents
    from vlas_policy.model.fine_place import FINE_PLACE_CONFIG, FINE_PLACE_LOSS
    from vlas_policy.train import (
        destination,
        drop_spot,
        goal_query,
        held_place,
        held_query,
        pointer_query,
        scene_pointer,
        servo_gate,
        speech_distill,
        unseen_words,
    )
    from vlas_policy.train.fine_place import GRASP_HEIGHT_RECORD

    written = {"recipe.json", "train_config.json", "loss.csv", "loss.png", FINE_PLACE_CONFIG,
               FINE_PLACE_LOSS, GRASP_HEIGHT_RECORD, servo_gate.RECORD, held_place.RECORD,
               destination.CONFIG, destination.LOSS, destination.RECORD, unseen_words.CONFIG,
               unseen_words.LOSS, unseen_words.RECORD, speech_distill.CONFIG, speech_distill.LOSS,
               speech_distill.RECORD, pointer_query.CONFIG, pointer_query.LOSS,
               pointer_query.RECORD, held_query.CONFIG, held_query.LOSS, held_query.RECORD,
               goal_query.CONFIG, goal_query.LOSS, goal_query.RECORD, scene_pointer.CONFIG,
               scene_pointer.LOSS, scene_pointer.RECORD, drop_spot.CONFIG, drop_spot.LOSS,
               drop_spot.RECORD}  # fmt: skip
    assert set(DOCUMENTS) == written
    src, dst = tmp_path / "src", tmp_path / "dst"
    src.mkdir()
    dst.mkdir()
    for name in DOCUMENTS:
        (src / name).write_text(name)
    (dst / destination.RECORD).write_text("this stage's own")
    carry_documents(src, dst, (destination.CONFIG, destination.LOSS, destination.RECORD))
    assert (dst / destination.RECORD).read_text() == "this stage's own"
    assert not (dst / destination.CONFIG).exists()
    assert {p.name for p in dst.iterdir()} == set(DOCUMENTS) - {
        destination.CONFIG,
        destination.LOSS,
    }
