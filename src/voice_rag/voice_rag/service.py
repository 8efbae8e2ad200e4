"""Voice RAG without ROS: clip bytes in, the /vlas/context record out; enrollment too.

    rag = VoiceRag(ProfileStore("profiles.db"))
    rag.enroll("alice", [wav_bytes, ...])
    ctx = rag.context(wav_bytes)   # {"clip_id", "speaker", "score", "knowledge", ...}

Below the threshold the speaker is "unknown" and the knowledge is empty: never the
knowledge of the closest enrolled person. The node and the CLI are thin wrappers of this.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from vlas_speech.frontend import AudioDecodeError, AudioInfo, clip_id, decode_audio

from voice_rag.knowledge import Knowledge, render_knowledge
from voice_rag.scoring import DEFAULT_MODEL, ScoringModel
from voice_rag.store import ProfileStore
from voice_rag.voiceprint import NoSpeechError, Voiceprinter

UNKNOWN = "unknown"


class ClipError(ValueError):
    """A clip that cannot be identified or enrolled; `reason` is a short grep-able name."""

    def __init__(self, reason: str, message: str, clip: str = ""):
        super().__init__(message)
        self.reason = reason
        self.clip_id = clip


class VoiceRag:
    def __init__(
        self,
        store: ProfileStore,
        model: ScoringModel | None = None,
        printer: Voiceprinter | None = None,
        model_path: Path | str = DEFAULT_MODEL,
    ):
        self.store = store
        self.model = model or ScoringModel.load(model_path)
        self.printer = printer or Voiceprinter()
        self._centroids: dict[str, np.ndarray] = {}
        self._seen_version: int | None = None
        self.refresh()

    @property
    def model_version(self) -> str:
        return self.model.version

    def refresh(self, force: bool = False) -> None:
        """Reload the speaker models when another connection committed (PRAGMA
        data_version); those another scoring model made are rebuilt from the stored clips."""
        version = self.store.data_version()
        if not force and version == self._seen_version:
            return
        cents = self.store.centroids()
        if any(v != self.model_version for _, v in cents.values()):
            self.store.recompute_centroids(self.model.speaker_model, self.model_version)
            cents = self.store.centroids()
        self._centroids = {n: c for n, (c, _) in cents.items()}
        self._seen_version = self.store.data_version()

    @property
    def centroids(self) -> dict[str, np.ndarray]:
        """The enrolled speakers' models (ScoringModel.speaker_model) as last loaded."""
        return dict(self._centroids)

    def clip_features(self, data: bytes) -> tuple[np.ndarray, AudioInfo, str]:
        """Decode and featurize one clip; ClipError names what was wrong."""
        cid = clip_id(data)
        try:
            samples, info = decode_audio(data)
            return self.printer.features(samples), info, cid
        except AudioDecodeError as exc:
            raise ClipError("bad_audio", str(exc), cid) from exc
        except NoSpeechError as exc:
            raise ClipError("no_speech", str(exc), cid) from exc

    def context(self, data: bytes) -> dict:
        """The /vlas/context record for one clip."""
        t0 = time.perf_counter()
        feats, info, cid = self.clip_features(data)
        self.refresh()
        match = self.model.identify(feats, self._centroids)
        accepted = match.accepted
        speaker = match.speaker if accepted else UNKNOWN
        knowledge = self.knowledge_text(speaker) if accepted else ""
        return {
            "clip_id": cid,
            "speaker": speaker,
            "score": round(match.score, 4) if np.isfinite(match.score) else None,
            "threshold": match.threshold,
            "knowledge": knowledge,
            "latency_s": round(time.perf_counter() - t0, 4),
            "duration_s": round(info.duration_s, 3),
            "clipped_fraction": round(info.clipped_fraction, 4),
            "candidates": [[n, round(s, 3)] for n, s in match.ranked[:3]],
        }

    def tell(self, name: str, knowledge: Knowledge, replace: bool = False) -> str:
        """Add `knowledge` to `name`'s profile (`replace`: instead of what it held), whole or
        not at all; returns the profile's knowledge text."""
        self.store.tell(name, knowledge, replace)
        return self.knowledge_text(name)

    def knowledge_text(self, name: str) -> str:
        """The knowledge text of an enrolled speaker, exactly as the policy sees it."""
        return render_knowledge(self.store.knowledge(name))

    def enroll(self, name: str, clips: list[bytes]) -> int:
        """Enroll every clip (one committed transaction each); returns the speaker's clip count.

        A bad clip raises ClipError after the good ones before it were committed.
        """
        n = 0
        for data in clips:
            feats, _, cid = self.clip_features(data)
            n = self.store.add_features(
                name, feats[None], self.model.speaker_model, self.model_version, clip_ids=[cid]
            )
        self.refresh(force=True)
        return n
