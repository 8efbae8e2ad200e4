"""A VLAS checkpoint directory: config.json, model.safetensors, tokenizer.json, normalization.json.

The frozen speech encoder is not stored (it is the packaged Whisper weights, or the local
checkpoint the config names); everything trained here is.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import torch
from safetensors.torch import load_model, save_model

from vlas_policy.model.config import VLASConfig
from vlas_policy.model.fine_place import FINE_PLACE_CONFIG, FINE_PLACE_LOSS
from vlas_policy.model.modeling import VLASModel
from vlas_policy.model.processor import NormStats, VLASProcessor
from vlas_policy.model.tokenizer import TextTokenizer

FILES = ("config.json", "model.safetensors", "tokenizer.json", "normalization.json")


def copy_documents(src: str | Path, dst: str | Path, names) -> None:
    """Copy those of the files `names` that checkpoint `src` has into `dst`: what documents a
    checkpoint (a stage's config, a loss curve) goes with the weights made from it."""
    for name in names:
        if (Path(src) / name).exists():
            shutil.copyfile(Path(src) / name, Path(dst) / name)


# What lies beside a checkpoint's weights to say how they were made: each stage's config,
# loss curve and record (train/*.py write them; a test in test_model.py keeps it whole).
DOCUMENTS = ("recipe.json", "train_config.json", "loss.csv", "loss.png", FINE_PLACE_CONFIG,
             FINE_PLACE_LOSS, "grasp_height.json", "servo_gate.json", "held_place.json",
             "destination_config.json", "destination_loss.png", "destination.json",
             "unseen_words_config.json", "unseen_words_loss.png", "unseen_words.json",
             "speech_distill_config.json", "speech_distill_loss.png", "speech_distill.json",
             "pointer_query_config.json", "pointer_query_loss.png", "pointer_query.json",
             "held_query_config.json", "held_query_loss.png", "held_query.json",
             "goal_query_config.json", "goal_query_loss.png", "goal_query.json",
             "scene_pointer_config.json", "scene_pointer_loss.png", "scene_pointer.json",
             "drop_spot_config.json", "drop_spot_loss.png", "drop_spot.json")  # fmt: skip


def carry_documents(src: str | Path, dst: str | Path, own) -> None:
    """Copy `src`'s DOCUMENTS but the stage's `own` (written by it) into `dst`: a stage that
    trains one part, the rest frozen, leaves the others' documents as true as they were."""
    copy_documents(src, dst, [name for name in DOCUMENTS if name not in own])


def save_checkpoint(path: str | Path, model: VLASModel, processor: VLASProcessor) -> Path:
    """Write the four files atomically enough: each goes to a temp name, then is renamed."""
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    writers = {
        "config.json": model.cfg.save,
        "model.safetensors": lambda p: save_model(model, str(p)),
        "tokenizer.json": processor.tok.save,
        "normalization.json": processor.stats.save,
    }
    for name, write in writers.items():
        tmp = out / f".{name}.tmp"
        write(tmp)
        tmp.replace(out / name)
    return out


def load_checkpoint(path: str | Path, device: str = "cpu") -> tuple[VLASModel, VLASProcessor]:
    """Model (eval mode, on `device`) and processor from a checkpoint directory."""
    src = Path(path)
    missing = [f for f in FILES if not (src / f).exists()]
    if missing:
        raise FileNotFoundError(f"checkpoint {src} lacks {', '.join(missing)}")
    cfg = VLASConfig.load(src / "config.json")
    tok = TextTokenizer.load(src / "tokenizer.json")
    stats = NormStats.load(src / "normalization.json")
    model = VLASModel(cfg, pretrained=False)
    load_model(model, str(src / "model.safetensors"), device=str(torch.device(device)))
    model.to(device).eval()
    return model, VLASProcessor(cfg, tok, stats)


def build(cfg: VLASConfig, tokenizer: TextTokenizer, stats: NormStats, seed: int = 0):
    """A freshly initialised model and its processor; vocab_size defaults to the shared one."""
    from vlas_policy.action_tokens import DEFAULT_VOCAB_SIZE, N_BINS

    if not cfg.llm.path:
        if cfg.vocab_size == 0:
            cfg.vocab_size = DEFAULT_VOCAB_SIZE
        if tokenizer.n_text > cfg.vocab_size - N_BINS:
            raise ValueError(
                f"vocab_size={cfg.vocab_size}: tokenizer has {tokenizer.n_text} text ids, "
                f"more than the {cfg.vocab_size - N_BINS} slots before the action tokens"
            )
    torch.manual_seed(seed)
    model = VLASModel(cfg)
    return model, VLASProcessor(cfg, tokenizer, stats)


def tiny_checkpoint(path: str | Path, robot: str = "ur5", seed: int = 0, texts=()) -> Path:
    """A randomly initialised default-size checkpoint (tests, latency benchmarks)."""
    from vlas_description.robots import load_robot

    from vlas_policy.model.processor import MARKERS

    corpus = [*texts, *MARKERS, "pick up the red block", "open the drawer", "alice owns the cup"]
    tok = TextTokenizer.train(corpus, vocab_size=300)
    cfg = VLASConfig(robot=robot, proprio_joints=list(load_robot(robot).joint_names))
    model, proc = build(cfg, tok, NormStats.identity(cfg.proprio_dim), seed=seed)
    return save_checkpoint(path, model.eval(), proc)
