"""Stage I / II corpora, the voice rule, phrasings, and a generator killed mid-run."""

import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from sim_bridge.tasks import DIRECTIONS, REGION_PHRASES, Stage, Task
from vlas_policy.data import paraphrases, speakers
from vlas_policy.data.config import GenConfig
from vlas_policy.data.corpora import CATEGORIES, AsrMaker
from vlas_policy.data.format import DataFormatError, Record, shard_name, wav_array, write_shard
from vlas_policy.data.generate import generate
from vlas_policy.data.loader import AsrDataset, SqaDataset
from vlas_policy.data.record import phrasing_key, stage_values
from vlas_policy.data.stats import write_stats
from vlas_speech.frontend import decode_audio
from vlas_speech.voices import Voice, held_out_voices


def side(y: float) -> str:
    return "left" if y > 0 else "right"


def test_sqa_questions_are_answered_from_the_scene_and_the_knowledge(tmp_path):
    generate(GenConfig(kind="sqa", episodes=12, seed=3, shard_size=6), tmp_path, 2, False)
    ds = SqaDataset(tmp_path)
    assert len(ds) == 12 and {ds[j].category for j in range(12)} == set(CATEGORIES)
    for j in range(len(ds)):
        s = ds[j]
        assert s.static_rgb.shape == s.gripper_rgb.shape == (64, 64, 3) and s.static_rgb.std() > 5
        assert decode_audio(s.speech_wav)[1].duration_s > 0.5
        objects = s.meta["objects"]
        if s.category == "ownership":  # only the asker's knowledge says which one is theirs
            owned = {o["alias"]: o["object"] for o in s.meta["knowledge_data"]["ownership"]}
            owned |= {o.split()[-1]: o for o in owned.values()}
            alias = next(w for w in s.question.split() if w in owned)
            mine = objects[owned[alias]]
            assert s.answer in (mine["color"], f"the {owned[alias]}", side(mine["pos"][1]))
            assert s.knowledge and s.answer != ""
        pos = {n: np.asarray(o["pos"][:2]) for n, o in objects.items()}
        if m := re.fullmatch(r"is the (\w+ \w+) left or right of the (\w+ \w+)", s.question):
            assert s.answer == side(pos[m[1]][1] - pos[m[2]][1])
        if m := re.fullmatch(r"is the (\w+ \w+) nearer to or farther .* the (\w+ \w+)", s.question):
            near = np.linalg.norm(pos[m[1]]) < np.linalg.norm(pos[m[2]])
            assert s.answer == ("nearer" if near else "farther")
        if m := re.fullmatch(r"what color is the (left|right)most (\w+)", s.question):
            ys = {n: p[1] for n, p in pos.items() if objects[n]["kind"] == m[2]}
            best = (max if m[1] == "left" else min)(ys, key=ys.get)
            assert s.answer == objects[best]["color"]
        if s.category == "count":
            asked = "left" if "left" in s.question else "right"
            kind = s.question.split()[2].rstrip("s")
            pool = [n for n, o in objects.items() if kind == "object" or o["kind"] == kind]
            n = sum(side(objects[o]["pos"][1]) == asked for o in pool)
            assert s.answer == ("zero", "one", "two", "three", "four", "five", "six", "seven")[n]


def test_asr_corpus_has_transcripts_in_many_training_voices(tmp_path):
    generate(GenConfig(kind="asr", episodes=6, seed=5, shard_size=3), tmp_path, 2, False)
    ds = AsrDataset(tmp_path)
    voices = {ds[j].voice for j in range(len(ds))}
    assert len(voices) == 6
    assert all(Voice.from_key(v).split == "train" for v in voices)
    assert all(ds[j].text and decode_audio(ds[j].speech_wav)[1].duration_s > 0.3 for j in range(6))
    assert ds.stats["n_voices"] == 6


def test_held_out_voices_never_reach_training_data(monkeypatch):
    held = set(held_out_voices())
    rng = np.random.default_rng(0)
    assert not any(speakers.draw_voice(rng) in held for _ in range(3000))
    with pytest.raises(speakers.HeldOutVoiceError):
        speakers.check_training_voice(held_out_voices()[0])
    # Even a bank that offered a held-out voice for training is stopped by the generator.
    monkeypatch.setattr(speakers, "training_voices", held_out_voices)
    with pytest.raises(speakers.HeldOutVoiceError):
        AsrMaker().make(GenConfig(kind="asr", episodes=1), 0)


def test_a_dataset_holding_a_held_out_voice_is_refused(tmp_path):
    """The dataset-level check (stats.json is written only for clean data): a shard made
    outside the generator, with one held-out voice among training ones, is refused."""
    voices = [speakers.draw_voice(np.random.default_rng(1)), held_out_voices()[0]]
    records = [
        Record(
            {"text": "lift the red block", "voice": v.key, "record": i},
            {"speech_wav": wav_array(b"RIFF")},
        )
        for i, v in enumerate(voices)
    ]
    write_shard(tmp_path / shard_name("asr", 0), "asr", 0, records, {}, len(records))
    with pytest.raises(speakers.HeldOutVoiceError, match=re.escape(held_out_voices()[0].key)):
        write_stats(tmp_path, "asr")
    assert not (tmp_path / "stats.json").exists()
    write_shard(tmp_path / shard_name("asr", 0), "asr", 0, records[:1], {}, 1)
    assert write_stats(tmp_path, "asr")["n_voices"] == 1


def test_phrasings_are_varied_split_and_start_with_the_task_librarys_own():
    for key in paraphrases.TEMPLATES:
        train, held = paraphrases.templates(key, "train"), paraphrases.templates(key, "held_out")
        assert len(train) >= 6 and len(held) >= 2 and not set(train) & set(held)
        assert len({paraphrases.slots(t) == paraphrases.slots(train[0]) for t in train + held}) == 1
    rng = np.random.default_rng(0)
    ids = {paraphrases.render("lift", {"obj": "red block"}, rng, "held_out")[1] for _ in range(50)}
    assert all(paraphrases.is_held_out(i) for i in ids) and len(ids) == 2
    for _ in range(20):  # an id names the template the text was rendered from
        text, tid = paraphrases.render("push", {"obj": "red block", "dir": "left"}, rng, "held_out")
        assert paraphrases.template(tid).format(obj="red block", dir="left") == text
    assert paraphrases.template("lift#0") == "lift the {obj}"
    with pytest.raises(ValueError, match="needs slots"):
        paraphrases.render("stack", {"obj": "red block"}, rng)
    # Template 0 with the canonical names is exactly the task library's instruction.
    owns = {"cup": "pink cup", "block": "red block"}
    tasks = [
        Task("lift", (Stage("lift", "red block", None, "lift the red block"),)),
        Task("push", (Stage("push", "red block", DIRECTIONS[0], "push the red block to the left"),)),
        Task("place_region", (Stage("place_region", "pink cup", "center",
                                    f"place the pink cup {REGION_PHRASES['center']}"),)),
        Task("compound", (Stage("place_region", "pink cup", "left", "put my cup where I like"),),
             {"owns": owns, "prefers_region": "left"}),
        Task("two_stage", (Stage("place_tray", "red block", None, "put my block on the tray"),
                           Stage("place_region", "pink cup", "left",
                                 "then put the pink cup where I like")),
             {"owns": owns, "prefers_region": "left"}),
    ]  # fmt: skip
    for task in tasks:
        for i, stage in enumerate(task.stages):
            first = paraphrases.templates(phrasing_key(task, i))[0]
            values = stage_values(task, i, aliases={"cup": "cup", "block": "block"})
            assert first.format(**values) == stage.instruction.lower()


def test_a_killed_run_keeps_its_finished_shards_and_resumes(tmp_path):
    cmd = [sys.executable, "-m", "vlas_policy.data.generate", "--kind", "asr", "--out",
           str(tmp_path), "--episodes", "30", "--shard-size", "1", "--workers", "1", "--seed", "2"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while len(list(tmp_path.glob("asr-*.h5"))) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finished = sorted(tmp_path.glob("asr-*.h5"))
    assert 3 <= len(finished) < 30, "the run must be killed part way"
    ds = AsrDataset(tmp_path)  # every finished shard is whole and verifies
    assert all(ds[j].text for j in range(len(ds)))
    (tmp_path / "asr-99999.h5").write_bytes(b"\x89HDF\r\n")  # garbage under a shard's name
    with pytest.raises(DataFormatError, match="asr-99999.h5"):
        AsrDataset(tmp_path)
    (tmp_path / "asr-99999.h5").unlink()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=True)
    assert f"{len(finished)} already complete" in done.stdout
    assert len(AsrDataset(tmp_path)) == 30
