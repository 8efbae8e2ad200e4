"""Train one stage of VLAS (or the text-only VLA baseline) on the generated data.

    python -m vlas_policy.train.run --stage text  --data data --out runs/s0 --steps 1500
    python -m vlas_policy.train.run --stage asr   --data data --out runs/s1 --init-from runs/s0
    python -m vlas_policy.train.run --stage sqa   --data data --out runs/s2 --init-from runs/s1
    python -m vlas_policy.train.run --stage robot --data data --out runs/s3 --init-from runs/s2
    python -m vlas_policy.train.run --stage vla   --data data --out runs/vla --init-from runs/s0

`--data` holds demos/, asr/ and sqa/ as vlas_policy.data.generate writes them (stages I
and II also use the demos' spoken instructions as ASR pairs, so they run before asr/ exists);
`--synthetic N` uses N synthetic episodes instead (smoke runs). The same `--out` again
resumes. What each stage trains (the paper starts from a pretrained Vicuna; the tiny CPU
model has none, so stage 0 first teaches the Llama the project's text):

    text   LLM only        next-token on instructions, knowledge, questions, answers
    asr    speech MLP only transcripts from speech (the LLM frozen)           lr 1e-3
    sqa    all but frozen encoders, ASR + spoken questions about the scene   lr 3e-4
    robot  all but frozen encoders, demos, speech_fraction of them spoken    lr 3e-4
    vla    the same on the same demos with text instructions only
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from vlas_policy.model.checkpoint import build, copy_documents, load_checkpoint
from vlas_policy.model.config import VLASConfig
from vlas_policy.model.fine_place import FINE_PLACE_CONFIG, FINE_PLACE_LOSS
from vlas_policy.model.modeling import Batch, Part
from vlas_policy.model.processor import MARKERS, NormStats, VLASProcessor
from vlas_policy.model.speech_encoder import SpeechEncoder, cache_dir
from vlas_policy.model.tokenizer import TextTokenizer
from vlas_policy.train.batches import (
    SpeechStore,
    StepTable,
    concat_tables,
    encoder_tag,
    robot_batch,
    speech_text_batch,
)
from vlas_policy.train.loop import TrainConfig, train
from vlas_policy.train.relabel import load_table

DEFAULT_LR = {"text": 1e-3, "asr": 1e-3, "sqa": 3e-4, "robot": 3e-4, "vla": 3e-4}
HELD_OUT = 0.05  # share of episodes / samples kept out of training for the held-out loss


class Corpus:
    """Demo episodes, ASR and SQA samples (lists), from a data directory or synthetic."""

    def __init__(self, episodes: list, asr: list, sqa: list):
        self.episodes, self.asr, self.sqa = episodes, asr, sqa

    @classmethod
    def from_dir(cls, root: Path, kinds: set[str]) -> Corpus:
        from vlas_policy.data.loader import AsrDataset, DemoDataset, SqaDataset

        def load(sub, ds_cls, **kw):
            return list(ds_cls(root / sub, **kw)) if sub in kinds and (root / sub).is_dir() else []

        asr = load("asr", AsrDataset)
        if "demo_speech" in kinds and (root / "demos").is_dir():
            asr += demo_asr_samples(root / "demos")
        if "demo_text" in kinds:  # the text stage reads only what the demos say
            demos = DemoDataset(root / "demos").metas if (root / "demos").is_dir() else []
            episodes = [SimpleNamespace(instruction=m["instruction"], knowledge=m["knowledge"],
                                        speech_wav=b"") for m in demos]  # fmt: skip
        else:
            episodes = (  # read lazily, one episode at a time (StepTable keeps what it needs)
                DemoDataset(root / "demos", successful_only=True)
                if "demos" in kinds and (root / "demos").is_dir()
                else []
            )
        return cls(
            episodes,
            asr,
            load("sqa", SqaDataset),
        )

    @classmethod
    def synthetic(cls, n: int, seed: int, n_joints: int) -> Corpus:
        from vlas_policy.train import synthetic

        return cls(
            synthetic.episodes(n, seed, n_joints=n_joints),
            synthetic.asr_samples(16),
            synthetic.sqa_samples(16),
        )

    def texts(self) -> list[str]:
        out = [e.instruction for e in self.episodes] + [
            e.knowledge for e in self.episodes if e.knowledge
        ]
        out += [s.text for s in self.asr] + [
            t for s in self.sqa for t in (s.question, s.answer, s.knowledge) if t
        ]
        return out


def demo_asr_samples(root: Path) -> list:
    """The demos' spoken instructions as ASR pairs (training voices only, as the demos).

    Stage I can then run before (or without) the separate ASR corpus; only the clip and
    its meta are read, not the images."""
    from vlas_policy.data.loader import AsrSample, DemoDataset

    ds = DemoDataset(root)
    out = []
    for j, meta in enumerate(ds.metas):
        wav = ds.record(j, names=("speech_wav",)).speech_wav
        out.append(AsrSample(meta["instruction"], meta["voice"], wav, meta))
    return out


def split(items: list, seed: int) -> tuple[list, list]:
    """A fixed held-out share (at least one item when there are two or more)."""
    order = np.random.default_rng(seed).permutation(len(items))
    n_val = max(1 if len(items) > 1 else 0, int(HELD_OUT * len(items)))
    return [items[i] for i in order[n_val:]], [items[i] for i in order[:n_val]]


def held_out_episodes(demos: Path, seed: int = 0) -> set[int]:
    """The demo episode ids whose records the robot stage holds out (as `run` splits them)."""
    from vlas_policy.data.loader import DemoDataset

    metas = DemoDataset(demos, successful_only=True).metas
    _, val_i = split(list(range(len(metas))), seed)
    return {int(metas[i].get("episode", -1)) for i in val_i}


def new_model(corpus: Corpus, robot: str, seed: int, vocab: int = 2000):
    from vlas_description.robots import load_robot

    tok = TextTokenizer.train([*corpus.texts(), *MARKERS], vocab_size=vocab)
    cfg = VLASConfig(robot=robot, proprio_joints=list(load_robot(robot).joint_names))
    return build(cfg, tok, NormStats.identity(cfg.proprio_dim), seed=seed)


def text_batch(sentences: list[str], proc: VLASProcessor, idx) -> Batch:
    prompts = [[Part("text", [proc.tok.bos_id])] for _ in idx]
    return Batch(prompts, [proc.text_targets(sentences[i]) for i in idx], None, None)


def trainable_params(model, stage: str, freeze_vision: bool = False) -> list:
    """A pretrained tower (`vision.path`) stays frozen, as in LLaVA; so does a grounded one
    (train/grounding.py: its encoder and class head) when `freeze_vision`."""
    if stage == "text":
        return list(model.llm.parameters())
    if stage == "asr":
        return list(model.speech_projector.parameters())
    tower = ()  # name prefixes of the frozen parameters in model.vision
    if freeze_vision:
        tower = ("encoder.", "class_head.")
    elif model.cfg.vision.path:
        tower = ("encoder.",)
    frozen = {id(p) for n, p in model.vision.named_parameters() if n.startswith(tower)}
    return [p for p in model.parameters() if id(p) not in frozen]


def run(
    cfg: TrainConfig,
    corpus: Corpus,
    robot: str = "ur5",
    speech_store: Path | None = None,
    progress=True,
    stop_after: int | None = None,
):
    """Build or load the model, prepare the stage's batches, train; returns the loss log."""
    if cfg.init_from:
        model, proc = load_checkpoint(cfg.init_from)
    else:
        model, proc = new_model(corpus, robot, cfg.seed)
    mcfg = model.cfg
    if cfg.held_pointer:  # before the tables: their labels follow it (needs a fine place)
        model.enable_held_pointer()
    bs = cfg.batch_size
    store = None
    if cfg.stage in ("asr", "sqa", "robot"):
        store = SpeechStore(
            speech_store or cache_dir() / "speech_states" / "states.h5", encoder_tag(mcfg.speech)
        )
    if cfg.stage in ("asr", "sqa"):
        wavs = [s.speech_wav for s in corpus.asr + (corpus.sqa if cfg.stage == "sqa" else [])]
        _fill(store, wavs, mcfg, cfg, progress)

    if cfg.stage == "text":
        train_s, val_s = split(sorted(set(corpus.texts())), cfg.seed)

        def make(step):
            return text_batch(
                train_s,
                proc,
                np.random.default_rng([cfg.seed, step]).integers(len(train_s), size=bs),
            )

        evals = [text_batch(val_s, proc, range(len(val_s)))] if val_s else []
    elif cfg.stage in ("asr", "sqa"):
        pool = corpus.asr + (corpus.sqa if cfg.stage == "sqa" else [])
        if not pool:
            raise ValueError(f"stage {cfg.stage}: the corpus has no ASR/SQA samples")
        train_s, val_s = split(pool, cfg.seed)

        def make(step):
            idx = np.random.default_rng([cfg.seed, step]).integers(len(train_s), size=bs)
            return speech_text_batch([train_s[i] for i in idx], proc, store)

        evals = [
            speech_text_batch(val_s[i : i + bs], proc, store) for i in range(0, len(val_s), bs)
        ]
    else:
        train_i, val_i = split(list(range(len(corpus.episodes))), cfg.seed)
        eps, r = corpus.episodes, mcfg.chunk_size
        labels, pointer = None, None
        if cfg.pointer_weight:
            from vlas_policy.train.pointer_labels import episode_targets, home_label_maps

            labels = home_label_maps(Path(cfg.pointer_labels))

            def pointer(ep):
                return episode_targets(ep, labels, mcfg)

        table = StepTable.from_episodes((eps[i] for i in train_i), r, proc, mcfg.robot, pointer)
        held: set[int] = set()  # demo episode indices of the held-out records, read once

        def held_out():
            for i in val_i:
                ep = eps[i]
                held.add(int(ep.meta.get("episode", -1)))
                yield ep

        vt = StepTable.from_episodes(held_out(), r, proc, mcfg.robot, pointer) if val_i else None
        # The demo steps' statistics, unless the model has been trained on robot data: its
        # weights and the place heads' buffers (the TCP's mean and std, the jaws' threshold)
        # were fitted to the normalization it has, whatever demos this stage reads.
        stats = proc.stats
        if not stats.n_steps:
            stats = NormStats.from_data(table.proprio, table.chunks[:, 0])  # the demo steps only
        if cfg.relabel:
            table = concat_tables(table, load_table(Path(cfg.relabel), proc, held, labels))
        n_base, share = len(table), cfg.dagger_share if cfg.dagger else 0.0
        for path in cfg.dagger or ():
            table = concat_tables(table, load_table(Path(path), proc, labels=labels))
        if store is not None:
            _fill(store, [*table.wavs.values(), *(vt.wavs.values() if vt else [])], mcfg, cfg,
                  progress)  # fmt: skip
        proc.stats = stats
        if cfg.proprio_keep is not None:
            mcfg.proprio_keep = None if cfg.proprio_keep == ["all"] else cfg.proprio_keep
            mcfg.__post_init__()
        proc = VLASProcessor(mcfg, proc.tok, proc.stats)
        model.enable_goal_head(cfg.goal_weight)
        model.enable_pointer(cfg.pointer_weight)
        at = slice(len(mcfg.proprio_joints), len(mcfg.proprio_joints) + 3)
        if model.enable_place(cfg.place_weight, stats.proprio_mean[at], stats.proprio_std[at],
                              cfg.place_servo):  # fmt: skip
            from vlas_policy.train.pointer_labels import calibrate_place

            err, n = calibrate_place(model, table)
            if progress:
                print(f"place head calibrated on {n} labeled rows: mean error {err:.4f} m")
        frac = cfg.speech_fraction if cfg.stage == "robot" else 0.0

        def make(step):  # `share` of the rows from the DAgger ones (after the n_base others)
            rng = np.random.default_rng([cfg.seed, step])
            idx = rng.integers(n_base, size=bs)
            if share:
                dagger = rng.random(bs) < share
                idx[dagger] = rng.integers(n_base, len(table), size=int(dagger.sum()))
            return robot_batch(table, idx, proc, store, frac, rng)

        evals = []
        if vt is not None:
            rng = np.random.default_rng([cfg.seed, 2**32 - 1])  # its own stream, apart from steps
            idx = np.sort(rng.choice(len(vt), min(len(vt), 8 * bs), replace=False))
            for i in range(0, len(idx), bs):
                evals.append(robot_batch(vt, idx[i : i + bs], proc, store, frac, rng))
    params = trainable_params(model, cfg.stage, cfg.freeze_vision)
    log = train(cfg, model, proc, params, make, evals, progress, stop_after)
    if cfg.init_from:  # a fine place trained earlier is kept as it is: so are its documents
        copy_documents(cfg.init_from, cfg.out_dir, (FINE_PLACE_CONFIG, FINE_PLACE_LOSS))
    return log


def _fill(store: SpeechStore, wavs: list[bytes], mcfg: VLASConfig, cfg: TrainConfig, progress):
    """Encode the clips the store lacks (the frozen Whisper runs once per clip, ever)."""
    from vlas_speech.frontend import clip_id

    if any(w and clip_id(w) not in store for w in wavs):
        store.fill(wavs, SpeechEncoder(mcfg.speech, threads=cfg.threads), progress=progress)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--stage", required=True, choices=list(DEFAULT_LR))
    ap.add_argument("--out", required=True)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", type=Path, help="directory with demos/, asr/, sqa/")
    src.add_argument("--synthetic", type=int, metavar="N", help="N synthetic episodes instead")
    ap.add_argument("--init-from", default=None)
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--lr", type=float, default=None)
    ap.add_argument("--speech-fraction", type=float, default=0.5)
    ap.add_argument("--proprio-keep", nargs="+", default=None, metavar="NAME",
                    help="robot/vla: proprio entries the model sees (VLASConfig.proprio_keep); "
                         "'all' for every one; default: as the --init-from checkpoint")  # fmt: skip
    ap.add_argument(
        "--relabel",
        default=None,
        metavar="NPZ",
        help="robot/vla: add home-pose relabeled samples (vlas_policy.train.relabel)",
    )
    ap.add_argument("--dagger", nargs="+", default=None, metavar="NPZ",
                    help="robot/vla: add DAgger rows (vlas_policy.train.dagger)")  # fmt: skip
    ap.add_argument("--dagger-share", type=float, default=0.25,
                    help="share of each batch drawn from the DAgger rows")  # fmt: skip
    ap.add_argument("--goal-weight", type=float, default=0.0,
                    help="robot/vla: weight of the auxiliary goal loss (VLASConfig.goal_weight)")  # fmt: skip
    ap.add_argument("--pointer-weight", type=float, default=0.0,
                    help="robot/vla: weight of the target pointer's loss (model/pointer.py)")  # fmt: skip
    ap.add_argument("--pointer-labels", default=None, metavar="NPZ",
                    help="the pointer's labels: grounding frames (train/pointer_labels.py)")  # fmt: skip
    ap.add_argument("--place-weight", type=float, default=0.0,
                    help="robot/vla: weight of the pointer's place loss (TargetPlace)")  # fmt: skip
    ap.add_argument("--place-servo", action="store_true",
                    help="robot/vla: the place offset as a prior on the x/y/z action tokens")  # fmt: skip
    ap.add_argument("--held-pointer", action="store_true",
                    help="robot/vla: the pointer's own query while the jaws are closed, "
                         "trained on where the held object goes (needs a fine place)")  # fmt: skip
    ap.add_argument("--freeze-vision", action="store_true",
                    help="keep the CLIP tower as --init-from has it (after grounding)")  # fmt: skip
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ckpt-every", type=int, default=200)
    ap.add_argument("--eval-every", type=int, default=100)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--demo-only", action="store_true",
                    help="only the demos: their texts (text stage) and clips (asr stage)")  # fmt: skip
    ap.add_argument("--bf16", action="store_true", help="bfloat16 autocast (CPU AVX512-BF16)")
    ap.add_argument("--speech-store", type=Path, default=None, help="HDF5 cache of Whisper states")
    a = ap.parse_args(argv)
    cfg = TrainConfig(
        stage=a.stage, out_dir=a.out, init_from=a.init_from, steps=a.steps, batch_size=a.batch_size,
        lr=a.lr or DEFAULT_LR[a.stage], speech_fraction=a.speech_fraction,
        goal_weight=a.goal_weight, proprio_keep=a.proprio_keep, relabel=a.relabel,
        dagger=a.dagger, dagger_share=a.dagger_share,
        freeze_vision=a.freeze_vision, pointer_weight=a.pointer_weight,
        pointer_labels=a.pointer_labels, place_weight=a.place_weight,
        place_servo=a.place_servo, held_pointer=a.held_pointer, seed=a.seed,
        ckpt_every=a.ckpt_every, eval_every=a.eval_every, threads=a.threads, bf16=a.bf16,
    )  # fmt: skip
    if a.synthetic:
        from vlas_description.robots import load_robot

        corpus = Corpus.synthetic(a.synthetic, a.seed, len(load_robot(a.robot).joint_names))
    else:
        kinds = {
            "text": {"demo_text", "asr", "sqa"},
            "asr": {"asr", "demo_speech"},
            "sqa": {"asr", "sqa", "demo_speech"},
        }.get(a.stage, {"demos"})
        if a.demo_only:
            kinds -= {"asr", "sqa"}
        corpus = Corpus.from_dir(a.data, kinds)
    log = run(cfg, corpus, a.robot, a.speech_store)
    last = log[-1] if log else {}
    print(f"stage {a.stage}: {len(log)} steps, last {last}; checkpoint in {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
