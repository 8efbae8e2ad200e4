"""Scoring: LDA separates classes that raw cosine mixes, s-norm, the speaker offset,
threshold calibration, the safetensors round trip and the shipped artifact."""

import json

import numpy as np
import pytest
from voice_rag.scoring import (
    DEFAULT_MODEL,
    ScoringConfig,
    ScoringModel,
    _unit,
    calibrate_threshold,
    centroid_cosine,
)
from voice_rag.voiceprint import FEATURE_DIM


def blobs(n_classes, per_class, seed, dim=20, noise_dims=16):
    """Classes apart in 4 low-variance dims, drowned by 16 high-variance nuisance dims."""
    rng = np.random.default_rng(seed)
    means = np.concatenate(
        [rng.normal(0, 1, (n_classes, dim - noise_dims)), np.zeros((n_classes, noise_dims))], axis=1
    )
    x = np.repeat(means, per_class, axis=0)
    x[:, : dim - noise_dims] += rng.normal(0, 0.1, (len(x), dim - noise_dims))
    x[:, dim - noise_dims :] += rng.normal(0, 3.0, (len(x), noise_dims))
    return x.astype(np.float32), np.repeat(np.arange(n_classes), per_class)


def top1(model, x, y, n_classes):
    cents = np.stack([model.speaker_model(x[y == c][:5]) for c in range(n_classes)])
    s, _ = model.scores(model.project(x[5::1]), cents)
    return np.mean(s.argmax(1) == y[5:])


def test_lda_learns_the_discriminative_directions_from_other_classes():
    train_x, train_y = blobs(60, 10, seed=0)
    # new classes, never seen in fitting: the projection must generalize
    test_x, test_y = blobs(30, 12, seed=1)
    lda = ScoringModel.fit(train_x, train_y, ScoringConfig(feature_dim=20, out_dim=6))
    raw = ScoringModel.fit(
        train_x, train_y, ScoringConfig(feature_dim=20, out_dim=20, projection="identity")
    )
    assert top1(lda, test_x, test_y, 30) > 0.95
    assert top1(raw, test_x, test_y, 30) < 0.6


def test_snorm_scores_and_identify():
    x, y = blobs(40, 10, seed=2)
    model = ScoringModel.fit(x, y, ScoringConfig(feature_dim=20, out_dim=6, cohort_top=10))
    assert model.cohort.shape == (40, 6)
    cents = {f"s{c}": model.speaker_model(x[y == c]) for c in range(3)}
    m = model.with_threshold(1.0).identify(x[y == 1][0], cents)
    assert m.speaker == "s1" and m.accepted and m.ranked[0][0] == "s1" and len(m.ranked) == 3
    assert m.score > m.ranked[1][1]
    assert not model.with_threshold(1e9).identify(x[0], cents).accepted
    empty = model.identify(x[0], {})
    assert empty.speaker == "unknown" and not empty.accepted


def test_speaker_offset_levels_a_tight_and_a_scattered_speaker():
    """Two unseen speakers whose clips scatter differently: raw cosines of their genuine
    probes sit at different levels, less each speaker's offset at one level near 0."""
    x, y = blobs(40, 10, seed=4)
    config = ScoringConfig(feature_dim=20, out_dim=6, snorm=False, speaker_offset=True)
    model = ScoringModel.fit(x, y, config)
    assert 0 < model.config.offset_prior < 1  # the fit voices' mean, for a one-clip speaker
    rng = np.random.default_rng(5)
    centre = rng.normal(0, 1, 20).astype(np.float32)
    centre[4:] = 0
    tight, loose = (
        centre + np.concatenate([rng.normal(0, s, (30, 4)), rng.normal(0, 3, (30, 16))], axis=1)
        for s in (0.05, 0.4)
    )
    models = np.stack([model.speaker_model(tight[:20]), model.speaker_model(loose[:20])])
    assert models.shape == (2, 7) and models[0, -1] > models[1, -1]
    scores, raw = model.scores(model.project(np.concatenate([tight[20:], loose[20:]])), models)
    genuine_raw = [raw[:10, 0].mean(), raw[10:, 1].mean()]
    genuine = [scores[:10, 0].mean(), scores[10:, 1].mean()]
    assert genuine_raw[0] - genuine_raw[1] > 0.05
    assert abs(genuine[0] - genuine[1]) < 0.5 * (genuine_raw[0] - genuine_raw[1])
    assert model.offset(tight[:1]) == model.config.offset_prior
    with pytest.raises(ValueError, match="speaker_offset"):
        ScoringConfig(feature_dim=20, out_dim=6, snorm=True, speaker_offset=True)


def test_centroid_cosine_carries_a_level_over_to_a_centroid_of_more_clips():
    """Clips = one direction plus scatter: a new clip's cosine to the centroid of n clips is
    predicted from the leave-one-out level at n - 1, where that level alone runs low."""
    rng = np.random.default_rng(7)
    direction = _unit(rng.normal(size=32))
    for n, scatter in ((2, 0.06), (3, 0.05), (8, 0.08)):
        loo, truth = [], []
        for _ in range(400):
            clips = _unit(direction + rng.normal(0, scatter, (n + 1, 32)))
            enrolled, probe = clips[:n], clips[n]
            others = _unit(enrolled.sum(axis=0, keepdims=True) - enrolled)
            loo.append(np.mean(np.sum(enrolled * others, axis=1)))
            truth.append(probe @ _unit(enrolled.mean(axis=0)))
        predicted = centroid_cosine(float(np.mean(loo)), n - 1, n)
        gap = np.mean(truth) - np.mean(loo)
        assert gap > 0 and abs(predicted - np.mean(truth)) < (0.2 if n < 4 else 0.7) * gap
    assert centroid_cosine(0.9, 4, 4) == pytest.approx(0.9)


def test_fewer_speakers_take_their_own_threshold():
    x, y = blobs(12, 6, seed=6)
    fitted = ScoringModel.fit(x, y, ScoringConfig(feature_dim=20, out_dim=5, snorm=False))
    model = fitted.with_threshold(0.9, ((1, -0.5), (5, 0.2), (40, 0.9)))
    got = [model.threshold_for(n) for n in (1, 2, 5, 6, 40, 100)]
    assert got == [-0.5, 0.2, 0.2, 0.9, 0.9, 0.9]
    assert model.with_threshold(0.3).threshold_for(1) == 0.3  # a set threshold: for every n
    one = {"s0": fitted.speaker_model(x[y == 0])}
    six = {**one, **{f"s{c}": fitted.speaker_model(x[y == c]) for c in range(1, 6)}}
    probe = x[y == 0][0]
    score = fitted.identify(probe, one).score
    model = fitted.with_threshold(score + 1e-3, ((1, score - 1e-3), (6, score + 1e-3)))
    assert model.identify(probe, one).accepted  # alone, the one-speaker threshold
    among = model.identify(probe, six)
    assert among.speaker == "s0" and among.score == score and not among.accepted
    with pytest.raises(ValueError, match="gallery_thresholds"):
        ScoringConfig(feature_dim=20, out_dim=5, gallery_thresholds=((5, 0.1), (2, 0.2)))


def test_calibrated_threshold_meets_the_false_accept_target():
    imp = np.random.default_rng(0).normal(size=1000)
    thr = calibrate_threshold(imp, 0.01)
    assert np.mean(imp >= thr) <= 0.01
    assert np.mean(imp >= np.nextafter(np.sort(imp)[-11], -np.inf)) > 0.01  # tight
    assert calibrate_threshold([0.5], 0.01) > 0.5


def test_save_load_round_trip(tmp_path):
    x, y = blobs(12, 6, seed=3)
    model = ScoringModel.fit(x, y, ScoringConfig(feature_dim=20, out_dim=5)).with_threshold(1.5)
    path = tmp_path / "m.safetensors"
    model.save(path, extra={"note": "test"})
    back = ScoringModel.load(path)
    assert back.config == model.config and back.version == model.version
    np.testing.assert_array_equal(back.project(x[:3]), model.project(x[:3]))
    assert '"note": "test"' in path.with_suffix(".json").read_text()
    with pytest.raises(FileNotFoundError, match="train_voice_scoring"):
        ScoringModel.load(tmp_path / "missing.safetensors")


def test_bad_configs_name_the_field():
    for kwargs, field in (
        ({"feature_dim": 0}, "feature_dim"),
        ({"feature_dim": 4, "out_dim": 5}, "out_dim"),
        ({"feature_dim": 4, "out_dim": 2, "projection": "pca"}, "projection"),
        ({"feature_dim": 4, "out_dim": 2, "target_fa": 0}, "target_fa"),
    ):
        with pytest.raises(ValueError, match=field):
            ScoringConfig(**kwargs)


def test_shipped_model_fits_the_voiceprint_features():
    model = ScoringModel.load(DEFAULT_MODEL)
    assert model.config.feature_dim == FEATURE_DIM and model.config.projection == "lda"
    record = json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())
    assert ScoringConfig(**record["config"]) == model.config  # the JSON beside is this one's
    sizes = [n for n, _ in model.config.gallery_thresholds]
    assert sizes[0] == 1 and model.threshold_for(sizes[-1]) == model.threshold
    assert np.isfinite(model.threshold) and len(model.cohort) >= 100
    assert DEFAULT_MODEL.stat().st_size < 1_000_000  # small enough to commit
