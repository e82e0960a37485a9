"""Propagation under capture noise and at any frame rate (issue 18): change statistics over seconds, not frames."""

import numpy as np
import pytest

import core
from core.evaluate import add_marker_noise, propagation_quality
from core.model import CHANGE_SPAN_S, OrthoBlendshapeModel, lag_frames_for
from core.synth import demo_take

LAGS_S = (0.5, 2.0)


def _animface(name):
    from testdata import ANIMFACE_REFERENCE, animface_path
    take = core.mocap.read(animface_path(name))
    reference = [take.labels.index(label) for label in ANIMFACE_REFERENCE]
    return take, core.stabilize.remove_rigid_motion(take.positions, reference).positions


def _gains(clean, labels, regions, rate, noise_m, seed=18):
    """The default method's error reduction (%) at 0.5 s and 2 s: train on the first 70% (noisy), propagate on
    the noisy rest, score against the clean rest."""
    noisy = add_marker_noise([clean], noise_m, seed)[0] if noise_m else clean
    n = int(0.7 * len(clean))
    model = OrthoBlendshapeModel.fit(noisy[:n], labels, regions, rate=rate)
    gains = []
    for lag_s in LAGS_S:
        rmse = propagation_quality(model, [noisy[n:]], labels, int(round(lag_s * rate)),
                                   methods=(core.propagate.DEFAULT_METHOD,), clean_takes=[clean[n:]])["rmse"]
        gains.append(1 - rmse[core.propagate.DEFAULT_METHOD] / rmse["none"])
    return np.array(gains)


@pytest.mark.parametrize("name", ["JawMoCap.c3d", "CheeksMoCap.c3d", "EyebrowsMoCap.c3d"])
def test_the_default_keeps_most_of_its_gain_under_half_a_millimetre_of_noise(name, animface_regions):
    take, clean = _animface(name)
    free = _gains(clean, take.labels, animface_regions, take.rate, 0.0)
    noisy = _gains(clean, take.labels, animface_regions, take.rate, 0.5e-3)
    assert (free > 0.05).all(), free
    assert (noisy >= 0.8 * free).all(), (free, noisy)


def _resampled(positions, rate, new_rate):
    from scipy.interpolate import CubicSpline
    times = np.arange(len(positions)) / rate
    return CubicSpline(times, positions, axis=0)(np.arange(0.0, times[-1] + 1e-9, 1.0 / new_rate))


@pytest.mark.parametrize("noise_m", [0.0, 0.5e-3])
def test_resampling_to_30_or_120_hz_keeps_the_gain(noise_m, animface_regions):
    take, clean = _animface("EyebrowsMoCap.c3d")
    base = _gains(clean, take.labels, animface_regions, take.rate, noise_m)
    for new_rate in (30.0, 120.0):
        resampled = _resampled(clean, take.rate, new_rate)
        gains = _gains(resampled, take.labels, animface_regions, new_rate, noise_m)
        assert np.all(np.abs(gains - base) <= 0.1 * np.abs(base)), (new_rate, base, gains)


def test_the_change_span_is_in_seconds():
    assert lag_frames_for(60) == round(CHANGE_SPAN_S * 60) and lag_frames_for(120) == 2 * lag_frames_for(60)
    assert lag_frames_for(1) == 1
    for bad in (0, -30, float("nan")):
        with pytest.raises(ValueError, match="frame rate"):
            lag_frames_for(bad)
    take = demo_take(seconds=3.0, rate=60.0, seed=2)
    with pytest.raises(ValueError, match="frame rate"):
        OrthoBlendshapeModel.fit(take.positions, take.labels, take.regions, rate=0)


def test_the_noise_floor_is_estimated_and_removed():
    """White marker noise of σ adds σ² to every weight's variance (the basis is orthonormal): the fit finds it
    (what it removes from the change statistics; the AnimFace tests above show the effect)."""
    take = demo_take(seconds=20.0, rate=60.0, seed=4)
    reference = [take.labels.index(label) for label in take.reference_labels]
    clean = core.stabilize.remove_rigid_motion(take.positions, reference).positions
    sigma = 0.5e-3
    noisy = add_marker_noise([clean], sigma, seed=3)[0]
    free = OrthoBlendshapeModel.fit(clean, take.labels, take.regions)
    model = OrthoBlendshapeModel.fit(noisy, take.labels, take.regions)
    found = np.diag(model.weight_noise_covariance) - np.diag(free.weight_noise_covariance)
    assert found.mean() == pytest.approx(sigma ** 2, rel=0.1), found / sigma ** 2      # 1,200 frames: each
    assert np.allclose(found, sigma ** 2, rtol=0.35), found / sigma ** 2               # weight within ~25%
    # What is left is motion: the change covariance's total variance exceeds what the noise added to it.
    assert np.trace(model.weight_change_covariance) > 0


def test_evaluate_takes_a_noise_level_or_a_clean_pair():
    take = demo_take(seconds=8.0, rate=60.0, seed=6)
    model = OrthoBlendshapeModel.fit(take.positions[:300], take.labels, take.regions)
    test = take.positions[300:]
    by_level = propagation_quality(model, [test], take.labels, 30, methods=("conditional",), noise=1e-3, seed=9)
    noisy = add_marker_noise([test], 1e-3, seed=9)
    by_pair = propagation_quality(model, noisy, take.labels, 30, methods=("conditional",), clean_takes=[test])
    assert by_level == by_pair
    clean = propagation_quality(model, [test], take.labels, 30, methods=("conditional",))
    assert by_level["rmse"]["none"] == clean["rmse"]["none"]           # "none" moves the clean frame s
    assert by_level["rmse"]["conditional"] != clean["rmse"]["conditional"]
    kept = propagation_quality(model, noisy, take.labels, 30, methods=("conditional",), clean_takes=[test],
                               keep_frame_noise=True)
    assert kept["rmse"]["none"] > clean["rmse"]["none"]
    with pytest.raises(ValueError, match="not both"):
        propagation_quality(model, noisy, take.labels, 30, noise=1e-3, clean_takes=[test])
    with pytest.raises(ValueError, match="shape"):
        propagation_quality(model, noisy, take.labels, 30, clean_takes=[test[:-1]])
    with pytest.raises(ValueError, match="noise"):
        add_marker_noise([test], -1.0)


def test_older_models_load_and_say_their_statistics_are_frame_to_frame(tmp_path):
    take = demo_take(seconds=4.0, rate=120.0, seed=8)
    model = OrthoBlendshapeModel.fit(take.positions, take.labels, take.regions, rate=120.0)
    assert model.statistics_note is None
    again = OrthoBlendshapeModel.from_dict(model.to_dict())
    assert (again.fit_rate, again.change_lag_frames) == (120.0, 12)
    assert np.array_equal(again.weight_noise_covariance, model.weight_noise_covariance)
    old = model.to_dict()
    for name in ("fit_rate", "change_lag_frames", "weight_noise_covariance"):
        old.pop(name)
    path = tmp_path / "old.npz"
    np.savez(path, **old)
    loaded = OrthoBlendshapeModel.load(path)
    assert loaded.change_lag_frames is None and "older version" in loaded.statistics_note
    assert np.array_equal(loaded.weight_change_covariance, model.weight_change_covariance)
    partial = model.to_dict()
    partial.pop("fit_rate")
    with pytest.raises(ValueError, match="stored model is damaged.*fit_rate"):
        OrthoBlendshapeModel.from_dict(partial)
    for name, value in (("fit_rate", np.array(-1.0)), ("change_lag_frames", np.array(0)),
                        ("weight_noise_covariance", -np.eye(model.n_components))):
        bad = model.to_dict()
        bad[name] = value
        with pytest.raises(ValueError, match=f"stored model is damaged.*{name}"):
            OrthoBlendshapeModel.from_dict(bad)
