"""core.pose_lag: the lag of a pose stream behind its command."""
import numpy as np
import pytest

from hexapod_ros.core.pose_lag import pose_lag


def _multisine(t):
    return np.stack([0.01 * np.sin(2 * np.pi * 0.3 * t) + 0.004 * np.sin(2 * np.pi * 1.7 * t + 1.0),
                     0.002 * np.sin(2 * np.pi * 0.9 * t)], axis=1)


@pytest.mark.parametrize("lag", [0.0, 0.0123, 0.0411, 0.25, -0.05])
def test_the_lag_of_sparse_noisy_samples_is_found(lag):
    t_ref = np.arange(0.0, 20.0, 0.001)
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(1.0, 19.0, 25))  # 25 frames at random times: a starved tracker
    x = _multisine(t - lag) + rng.normal(0.0, 2e-5, (t.size, 2))
    assert pose_lag(t, x, t_ref, _multisine(t_ref)) == pytest.approx(lag, abs=5e-4)
    # a constant offset (a calibration's bias) is no lag: before it was taken out, it moved the lag by 0.8 ms
    assert pose_lag(t, x + [5e-4, -2e-4], t_ref, _multisine(t_ref)) == pytest.approx(lag, abs=5e-4)


def test_too_few_samples_are_refused():
    with pytest.raises(ValueError, match="3 or more"):
        pose_lag([1.0, 2.0], np.zeros((2, 2)), [0.0, 1.0, 2.0], np.zeros((3, 2)))
