"""Encode the demos' spoken instructions with the frozen Whisper into the SpeechStore, once.

    python -m vlas_policy.train.prefill --data data --store runs/default/speech_states.h5

The recipe runs this beside the text stage, so the speech stages find every clip encoded.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vlas_policy.model.config import SpeechConfig
from vlas_policy.model.speech_encoder import SpeechEncoder
from vlas_policy.train.batches import SpeechStore, encoder_tag
from vlas_policy.train.run import demo_asr_samples


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--store", type=Path, required=True)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    cfg = SpeechConfig()  # the default model's frozen encoder
    store = SpeechStore(a.store, encoder_tag(cfg))
    wavs = [s.speech_wav for s in demo_asr_samples(a.data / "demos")]
    n = store.fill(wavs, SpeechEncoder(cfg, threads=a.threads))
    print(f"encoded {n} new clips; the store holds {len(store)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
