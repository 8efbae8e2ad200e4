"""Speaker scoring: a linear projection of voiceprint features (LDA, fitted on training
voices only), cosine to each enrolled centroid less that speaker's own offset, and a
threshold calibrated for each number of enrolled speakers.

    model = ScoringModel.load()                        # the committed artifact in voice_rag/data
    speaker = model.speaker_model(enroll_features)     # (k + 1,) stored per speaker
    best = model.identify(probe_features, {"alice": speaker_alice, "bob": speaker_bob})
    best.speaker, best.score, best.accepted

Why each step (bench/bench_voice_id.py measures each): cosine on resemblyzer embeddings
confuses espeak-ng voices that differ in pitch, speed or accent; the projection weights the
embedding and the pitch, spectrum and rhythm cues by how well they separate training voices.
A timbre the projection never saw scatters more in it, so its genuine cosines run lower:
the speaker offset (the mean cosine of each enrollment clip to the centroid of the others)
measures that on the speaker's own enrollment and takes it off, so one threshold serves
every speaker. Symmetric score normalization (s-norm) against a cohort of training-voice
centroids is the other way to that end; it lost on the calibration voices. The artifact is
made by bench/train_voice_scoring.py.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

DATA_DIR = Path(__file__).resolve().parent / "data"
DEFAULT_MODEL = DATA_DIR / "voice_scoring.safetensors"
PROJECTIONS = ("lda", "identity")


@dataclass(frozen=True)
class ScoringConfig:
    """How the artifact was made; saved inside it and checked on load."""

    feature_dim: int
    out_dim: int = 96
    projection: str = "lda"  # "identity": the first out_dim features as they are
    within_reg: float = 1e-3  # ridge added to the within-class scatter, relative to its trace
    snorm: bool = True
    speaker_offset: bool = False  # score = cosine - the speaker's leave-one-out mean cosine
    offset_prior: float = 0.0  # the offset of a speaker with one clip: the fit voices' mean
    cohort_top: int = 100  # adaptive s-norm: mean/std over this many closest cohort voices
    threshold: float = 3.0  # accept the best speaker when its score is at least this
    # (enrolled speakers, threshold) pairs, fewest first: with n speakers enrolled, the
    # threshold of the first size >= n (the last past the end); empty: `threshold` for any n
    gallery_thresholds: tuple[tuple[int, float], ...] = ()
    target_fa: float = 0.01  # false-accept rate the thresholds were calibrated for
    n_train_voices: int = 0
    clips_per_voice: int = 0
    seed: int = 0
    version: str = "voice-scoring-3"

    def __post_init__(self):
        table = tuple((int(n), float(t)) for n, t in self.gallery_thresholds)  # JSON: lists
        object.__setattr__(self, "gallery_thresholds", table)
        if [n for n, _ in table] != sorted({n for n, _ in table}) or any(n < 1 for n, _ in table):
            raise ValueError(f"gallery_thresholds sizes must rise from 1 up, got {table}")
        if self.feature_dim <= 0:
            raise ValueError(f"feature_dim must be positive, got {self.feature_dim}")
        if not 0 < self.out_dim <= self.feature_dim:
            raise ValueError(f"out_dim must be in 1..feature_dim, got {self.out_dim}")
        if self.projection not in PROJECTIONS:
            raise ValueError(f"projection must be one of {PROJECTIONS}, got {self.projection!r}")
        if self.within_reg < 0:
            raise ValueError(f"within_reg must be >= 0, got {self.within_reg}")
        if self.snorm and self.speaker_offset:
            raise ValueError("snorm and speaker_offset are two normalizations: choose one")
        if self.cohort_top < 2:
            raise ValueError(f"cohort_top must be >= 2, got {self.cohort_top}")
        if not 0 < self.target_fa < 1:
            raise ValueError(f"target_fa must be in (0, 1), got {self.target_fa}")


@dataclass(frozen=True)
class Match:
    """The nearest enrolled speaker for a probe; `accepted` iff score >= the threshold for
    the number of speakers enrolled."""

    speaker: str
    score: float  # score of the nearest speaker (s-norm, or cosine less its offset)
    cosine: float  # raw cosine to its centroid in the projected space
    accepted: bool
    ranked: tuple[tuple[str, float], ...]  # (speaker, score), nearest first
    threshold: float  # the one for the number of speakers it was compared with


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)


def _centroid(p: np.ndarray) -> np.ndarray:
    """(k,) the unit centroid of (N, k) projected clips."""
    return _unit(p.mean(axis=0))


def fit_lda(
    x: np.ndarray, labels: np.ndarray, out_dim: int, within_reg: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Standardize, then LDA: (mean, scale, W (D, out_dim)) maximizing between/within scatter."""
    mean = x.mean(axis=0)
    scale = x.std(axis=0) + 1e-6
    z = (x - mean) / scale
    classes = np.unique(labels)
    mu = np.stack([z[labels == c].mean(axis=0) for c in classes])
    within = np.zeros((z.shape[1], z.shape[1]))
    for c, m in zip(classes, mu, strict=True):
        d = z[labels == c] - m
        within += d.T @ d
    within /= len(z)
    between = np.cov(mu.T, bias=True)
    within += within_reg * np.trace(within) / len(within) * np.eye(len(within))
    # Whiten the within-class scatter, then take the top between-class directions.
    evals, evecs = np.linalg.eigh(within)
    whiten = evecs / np.sqrt(np.maximum(evals, 1e-12))
    b = whiten.T @ between @ whiten
    bvals, bvecs = np.linalg.eigh(b)
    order = np.argsort(bvals)[::-1][:out_dim]
    w = whiten @ bvecs[:, order]
    return mean.astype(np.float32), scale.astype(np.float32), w.astype(np.float32)


class ScoringModel:
    """Projection + cohort + threshold; the only place a score is computed."""

    def __init__(
        self,
        config: ScoringConfig,
        mean: np.ndarray,
        scale: np.ndarray,
        w: np.ndarray,
        cohort: np.ndarray,
    ):
        if w.shape != (config.feature_dim, config.out_dim):
            raise ValueError(f"projection shape {w.shape} does not match config {config}")
        if cohort.ndim != 2 or cohort.shape[1] != config.out_dim:
            raise ValueError(f"cohort shape {cohort.shape} does not match out_dim")
        self.config = config
        self.mean, self.scale, self.w = (np.asarray(a, np.float32) for a in (mean, scale, w))
        self.cohort = _unit(np.asarray(cohort, np.float32))  # (C, k) training-voice centroids

    @property
    def threshold(self) -> float:
        return self.config.threshold

    def threshold_for(self, n_speakers: int) -> float:
        """The accept threshold with `n_speakers` enrolled: a stranger's best score rises with
        the number of speakers it is compared with, so fewer speakers allow a lower one."""
        for n, t in self.config.gallery_thresholds:
            if n >= n_speakers:
                return t
        table = self.config.gallery_thresholds
        return table[-1][1] if table else self.config.threshold

    @property
    def version(self) -> str:
        """Names the projection: stored speaker models made by another one are recomputed."""
        c = self.config
        digest = hashlib.sha1(self.w.tobytes() + self.mean.tobytes()).hexdigest()[:8]
        return f"{c.version}:{c.projection}:{c.feature_dim}x{c.out_dim}:{digest}"

    def project(self, features: np.ndarray) -> np.ndarray:
        """(N, D) or (D,) features -> unit vectors in the projected space."""
        f = np.asarray(features, dtype=np.float32)
        if f.shape[-1] != self.config.feature_dim:
            raise ValueError(
                f"features have {f.shape[-1]} dims, model wants {self.config.feature_dim}"
            )
        return _unit(((f - self.mean) / self.scale) @ self.w)

    def _enrolled(self, features: np.ndarray) -> np.ndarray:
        """(N, k) projected enrollment clips; at least one."""
        f = np.atleast_2d(features)
        if len(f) == 0:
            raise ValueError("a centroid needs at least one enrollment clip")
        return self.project(f)

    def offset(self, features: np.ndarray) -> float:
        """What this speaker's genuine cosines run at (see `_offset`)."""
        return self._offset(self._enrolled(features))

    def _offset(self, p: np.ndarray) -> float:
        """From the mean cosine of each projected enrollment clip `p` to the centroid of the
        others (`offset_prior` with one clip; 0 without speaker_offset), carried over from a
        centroid of n - 1 clips to one of n."""
        if not self.config.speaker_offset:
            return 0.0
        if len(p) < 2:
            return self.config.offset_prior
        others = _unit(p.sum(axis=0, keepdims=True) - p)
        return centroid_cosine(float(np.mean(np.sum(p * others, axis=1))), len(p) - 1, len(p))

    def speaker_model(self, features: np.ndarray) -> np.ndarray:
        """(k + 1,) what the store keeps per speaker: the centroid, then the offset."""
        p = self._enrolled(features)
        return np.append(_centroid(p), np.float32(self._offset(p)))

    def _cohort_stats(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mean, std) of each row's cosines to its `cohort_top` closest cohort voices."""
        sims = v @ self.cohort.T
        top = min(self.config.cohort_top, sims.shape[1])
        best = -np.partition(-sims, top - 1, axis=1)[:, :top]
        return best.mean(axis=1), best.std(axis=1) + 1e-6

    def scores(self, probes: np.ndarray, speakers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(scores, raw cosines), each (P, S), of projected probes against (S, k + 1) speaker
        models."""
        p = np.atleast_2d(probes)
        models = np.atleast_2d(speakers)
        c, offsets = models[:, :-1], models[:, -1]
        raw = p @ c.T
        if not self.config.snorm:
            return raw - offsets[None, :], raw
        mp, sp = self._cohort_stats(p)
        mc, sc = self._cohort_stats(c)
        norm = 0.5 * ((raw - mp[:, None]) / sp[:, None] + (raw - mc[None, :]) / sc[None, :])
        return norm, raw

    def nearest(self, probes: np.ndarray, speakers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(index, score), each (P,), of the speaker nearest each projected probe: the highest
        cosine decides who, that speaker's normalized score whether to accept."""
        scores, raw = self.scores(probes, speakers)
        best = raw.argmax(axis=1)
        return best, scores[np.arange(len(best)), best]

    def identify(self, features: np.ndarray, speakers: dict[str, np.ndarray]) -> Match:
        """Nearest enrolled speaker (name -> speaker_model) for one clip's features; not
        accepted below the threshold for this many speakers."""
        threshold = self.threshold_for(len(speakers))
        if not speakers:
            return Match("unknown", float("-inf"), float("nan"), False, (), threshold)
        names = list(speakers)
        norm, raw = self.scores(self.project(features), np.stack([speakers[n] for n in names]))
        order = np.argsort(-raw[0])
        ranked = tuple((names[i], float(norm[0, i])) for i in order)
        i = order[0]
        score = float(norm[0, i])
        return Match(names[i], score, float(raw[0, i]), score >= threshold, ranked, threshold)

    def save(self, path: Path | str = DEFAULT_MODEL, extra: dict | None = None) -> None:
        """safetensors (the arrays, the config in its metadata) plus a JSON beside: the config
        and `extra` (how it was trained and calibrated)."""
        from safetensors.numpy import save_file

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tensors = {"mean": self.mean, "scale": self.scale, "w": self.w, "cohort": self.cohort}
        config = json.dumps(asdict(self.config), sort_keys=True)
        save_file(
            {k: np.ascontiguousarray(v) for k, v in tensors.items()}, str(path), {"config": config}
        )
        record = {"config": asdict(self.config), **(extra or {})}
        path.with_suffix(".json").write_text(json.dumps(record, indent=1) + "\n")

    @classmethod
    def load(cls, path: Path | str = DEFAULT_MODEL) -> ScoringModel:
        from safetensors import safe_open

        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(
                f"scoring model {path} missing; bench/train_voice_scoring.py makes it"
            )
        with safe_open(str(path), framework="numpy") as f:
            config = ScoringConfig(**json.loads(f.metadata()["config"]))
            t = {k: f.get_tensor(k) for k in ("mean", "scale", "w", "cohort")}
        return cls(config, t["mean"], t["scale"], t["w"], t["cohort"])

    @classmethod
    def fit(cls, features: np.ndarray, labels: np.ndarray, config: ScoringConfig) -> ScoringModel:
        """Fit the projection on training-voice clips; their per-voice centroids become the
        s-norm cohort and their mean offset the prior of a one-clip speaker."""
        labels = np.asarray(labels)
        if config.projection == "lda":
            mean, scale, w = fit_lda(features, labels, config.out_dim, config.within_reg)
        else:
            d = config.feature_dim
            mean, scale = np.zeros(d, np.float32), np.ones(d, np.float32)
            w = np.eye(d, config.out_dim, dtype=np.float32)
        model = cls(config, mean, scale, w, np.zeros((1, config.out_dim), np.float32))
        voices = [model.project(features[labels == c]) for c in np.unique(labels)]
        cohort = np.stack([_centroid(p) for p in voices])
        if config.speaker_offset:
            prior = float(np.mean([model._offset(p) for p in voices if len(p) > 1]))
            config = ScoringConfig(**{**asdict(config), "offset_prior": prior})
        return cls(config, mean, scale, w, cohort)

    def with_threshold(
        self, threshold: float, gallery: tuple[tuple[int, float], ...] = ()
    ) -> ScoringModel:
        """The same model accepting at `threshold` (and `gallery`'s per-size thresholds; none:
        `threshold` whatever the number of speakers)."""
        fields = {**asdict(self.config), "threshold": float(threshold)}
        config = ScoringConfig(**{**fields, "gallery_thresholds": gallery})
        return ScoringModel(config, self.mean, self.scale, self.w, self.cohort)


def centroid_cosine(level: float, m: int, n: int) -> float:
    """The mean cosine of a clip to the centroid of n other clips, given `level` to the
    centroid of m. With clips = a speaker's direction plus independent scatter, pairwise
    cosine rho, a clip's cosine to the centroid of m others is rho / sqrt(rho + (1 - rho) / m):
    solved for rho at m, read at n. Fewer clips scatter their centroid more, so the
    leave-one-out mean alone undershoots most where a speaker has the fewest clips."""
    level = float(np.clip(level, 1e-6, 1.0))
    a = level * level * (1 - 1 / m)
    rho = (a + np.sqrt(a * a + 4 * level * level / m)) / 2
    return float(rho / np.sqrt(rho + (1 - rho) / n))


def calibrate_threshold(impostor_scores: np.ndarray, target_fa: float) -> float:
    """The lowest threshold whose false-accept rate on `impostor_scores` is <= target_fa
    (ties count together: identical clips give identical scores)."""
    a = np.sort(np.asarray(impostor_scores, dtype=np.float64))
    if len(a) == 0:
        raise ValueError("calibration needs impostor scores")
    allowed = int(np.floor(target_fa * len(a) + 1e-9))  # this many may be accepted
    above = len(a) - np.searchsorted(a, a, side="right")  # scores strictly above each
    top = np.float32(a[np.argmax(above <= allowed)])
    return float(np.nextafter(top, np.float32(np.inf)))  # above it also in float32 scores
