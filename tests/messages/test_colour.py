"""The channel reductions of messages/colour.py give numpy's own results, bit for bit."""

import numpy as np
import pytest

from lightstage.messages.colour import all_channels, any_channel, channel_mean


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.int32, np.float16, np.float32, np.float64, np.bool_])
@pytest.mark.parametrize("channels", [1, 3, 4])
def test_channel_mean_is_numpys_mean_over_the_last_axis(dtype, channels):
    rng = np.random.default_rng(channels)
    image = (rng.random((37, 41, channels)) * 250).astype(dtype)
    want = image.mean(axis=-1)
    got = channel_mean(image)
    assert got.dtype == want.dtype and got.shape == want.shape
    assert np.array_equal(got, want)  # the same additions in the same order, then the same division


def test_channel_mean_of_a_strided_view_and_with_non_finite_values():
    rng = np.random.default_rng(0)
    image = rng.random((20, 30, 3)).astype(np.float32)
    image[3, 4, 1], image[5, 6, 2], image[7, 8, 0] = np.nan, np.inf, -np.inf
    view = image[::2, ::3]
    assert np.array_equal(channel_mean(view), view.mean(axis=-1), equal_nan=True)
    assert not np.shares_memory(channel_mean(view), image)  # a new plane, the image untouched


@pytest.mark.parametrize("channels", [1, 2, 3])
def test_any_and_all_channels_are_numpys(channels):
    rng = np.random.default_rng(channels)
    mask = rng.random((33, 17, channels)) > 0.6
    assert np.array_equal(any_channel(mask), mask.any(axis=-1))
    assert np.array_equal(all_channels(mask), mask.all(axis=-1))
    before = mask.copy()
    any_channel(mask), all_channels(mask)
    assert np.array_equal(mask, before)  # the first channel is copied, not or-ed in place
