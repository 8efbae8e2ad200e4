"""The pointer's query trained on its own, and the prompts that name each object of a frame."""

from __future__ import annotations

import numpy as np
import torch
from vlas_policy.model.pointer import TargetPointer
from vlas_policy.train.pointer_query import hits


def test_the_query_learns_which_token_the_words_name():
    """Toy prompts: the state says which of 4 objects is meant; each scene puts them on other
    tokens. Only the query trains; the hit rate goes from chance to nearly all."""
    torch.manual_seed(0)
    width, n_tokens, n = 16, 8, 512
    ptr = TargetPointer(width=width, side=2)
    objects = torch.randn(4, width)
    which = torch.randint(0, 4, (n,))
    states = objects[which] + 0.1 * torch.randn(n, width)
    tokens, targets = torch.randn(n, n_tokens, width) * 0.1, torch.zeros(n, n_tokens)
    for i in range(n):
        cell = int(torch.randint(0, n_tokens, ()))
        tokens[i, cell] += objects[which[i]]
        targets[i, cell] = 1.0
    spoken = np.arange(n) % 2 == 1
    ptr.requires_grad_(False)
    ptr.q.requires_grad_(True)
    before = hits(ptr, states, tokens, targets, spoken)
    opt = torch.optim.Adam(ptr.q.parameters(), 1e-2)
    for _ in range(200):
        loss = -(targets * ptr.attend(states, tokens)).sum(1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = hits(ptr, states, tokens, targets, spoken)
    assert before["val_hit_all"] < 0.5 < 0.95 < after["val_hit_all"]
    assert after["val_hit_spoken"] > 0.9 and after["val_hit_typed"] > 0.9
    assert after["val_mass_all"] > before["val_mass_all"]


def test_frames_name_the_objects_they_show_and_the_knowledge_says_which_is_mine():
    from sim_bridge.scene import PIXEL_CLASSES
    from vlas_policy.train.pointer_query import frame_objects, frame_prompts

    labels = np.zeros((3, 16, 16), np.uint8)
    red, pink, cyan = (PIXEL_CLASSES.index(n) for n in ("red block", "pink cup", "cyan cup"))
    labels[:, 2:6, 2:6] = red
    labels[:, 8:12, 8:12] = pink
    labels[2, 0, 0] = cyan  # one pixel: too small to be named
    assert frame_objects(labels[2]) == ["red block", "pink cup"]
    prompts = frame_prompts(labels, [0, 1, 2] * 20, "train", ["v1", "v2"], 0.5, 2, seed=0)
    assert len(prompts) == 120 and {p.target for p in prompts} == {"red block", "pink cup"}
    assert 0.3 < np.mean([p.voice is not None for p in prompts]) < 0.7
    assert {p.voice for p in prompts} == {None, "v1", "v2"}
    owned = [p for p in prompts if p.knowledge]
    assert 0.3 < len(owned) / len(prompts) < 0.7
    for p in owned:  # "pick up my <alias>": the knowledge says which object that is
        assert p.target in p.knowledge and p.target not in p.text
    for p in prompts:
        if not p.knowledge:
            assert p.target in p.text
    held = frame_prompts(labels, [0] * 30, "held_out", ["v3"], 0.0, 1, seed=1)
    assert all(p.voice is None for p in held)
