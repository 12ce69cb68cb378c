"""Feature statistics: LeRobot's quantiles, exact per episode and merged as LeRobot merges them."""

from __future__ import annotations

import numpy as np
import pytest

from taskanchor_data.stats import QUANTILE_KEYS, QUANTILES, FeatureStats, merge_stats


def test_quantile_keys_are_lerobots():
    assert QUANTILE_KEYS == ("q01", "q10", "q50", "q90", "q99")


def test_numeric_quantiles_are_numpys():
    values = np.random.default_rng(0).standard_normal((137, 4)).astype(np.float32)
    stats = FeatureStats.of_values(values)
    expected = np.quantile(values.astype(np.float64), QUANTILES, axis=0)
    for key, q in zip(QUANTILE_KEYS, expected, strict=True):
        np.testing.assert_allclose(stats.quantiles[key], q, rtol=1e-12)
    assert stats.quantiles["q01"].shape == stats.mean.shape == (4,)


def test_scalar_of_one_frame_has_its_value_as_every_quantile():
    stats = FeatureStats.of_values(np.array([3.5]))
    assert all(stats.quantiles[key].tolist() == [3.5] for key in QUANTILE_KEYS)


def test_image_quantiles_are_numpys_per_channel_in_unit_range():
    rng = np.random.default_rng(1)
    images = rng.integers(0, 256, (5, 7, 9, 3), dtype=np.uint8)
    images[..., 2] //= 8  # a channel with a narrow range, so channels differ
    stats = FeatureStats.of_images(images)
    pixels = images.reshape(-1, 3).astype(np.float64) / 255.0
    expected = np.quantile(pixels, QUANTILES, axis=0)  # (5, 3)
    for key, q in zip(QUANTILE_KEYS, expected, strict=True):
        assert stats.quantiles[key].shape == (3, 1, 1)
        np.testing.assert_allclose(stats.quantiles[key].reshape(3), q, atol=1e-12)


def test_merged_quantiles_are_the_count_weighted_mean_as_lerobot_aggregates():
    rng = np.random.default_rng(2)
    parts = [rng.normal(loc, 1.0, (n, 2)) for loc, n in ((0.0, 10), (5.0, 30), (-2.0, 1))]
    episodes = [{"x": FeatureStats.of_values(p)} for p in parts]
    merged = merge_stats(episodes)["x"]
    counts = np.array([10, 30, 1], dtype=np.float64)
    for key, q in zip(QUANTILE_KEYS, QUANTILES, strict=True):
        per_part = np.stack([np.quantile(p, q, axis=0) for p in parts])
        np.testing.assert_allclose(merged.quantiles[key], counts @ per_part / counts.sum())
    pooled = np.concatenate(parts)
    np.testing.assert_allclose(merged.mean, pooled.mean(0))
    np.testing.assert_allclose(merged.std, pooled.std(0))
    assert merged.count == 41
    assert merged.to_json()["q50"] == merged.quantiles["q50"].tolist()


def test_stats_reject_missing_quantiles():
    one = np.zeros(2)
    with pytest.raises(ValueError, match="quantiles must be"):
        FeatureStats(one, one, one, one, 1, {"q50": one})
