"""Force image and mask encodings (benchmark.inputs.force_image): colour wheel, blob sigma and place, box mask."""

from __future__ import annotations

import colorsys

import cv2
import numpy as np
import pytest
import torch

from benchmark.inputs import force_image as fi

SRC = (427, 561)  # (H, W) of a Kinect v1 frame


def test_saturation_is_the_impulse_on_a_log_scale():
    # hand-worked: 0.04 N s -> 0.2, 3.6 N s -> 1, their geometric mean 0.379... N s -> 0.6; outside: clipped
    j = np.array([0.04, 3.6, np.sqrt(0.04 * 3.6), 0.01, 10.0])
    np.testing.assert_allclose(fi.impulse_saturation(j), [0.2, 1.0, 0.6, 0.2, 1.0], atol=1e-12)
    got = fi.impulse_saturation(torch.tensor(j, dtype=torch.float64)).numpy()
    np.testing.assert_allclose(got, [0.2, 1.0, 0.6, 0.2, 1.0], atol=1e-9)
    # two pushes that differ only in magnitude give different force images
    a, b = fi.force_images([100, 100], [50, 50], [30.0, 30.0], fi.impulse_saturation([0.3, 0.6]), SRC)
    assert np.abs(a - b).max() > 0.05


def test_colour_at_the_centre_encodes_azimuth_and_saturation():
    azimuths = np.array([0.0, 45.0, 90.0, 135.0, 200.0, 315.0, 359.0])
    levels = np.array([1, 2, 3, 3, 2, 1, 3])
    img = fi.force_images(np.full(7, 100), np.full(7, 50), azimuths, levels / 3, SRC)
    assert img.shape == (7, 3, *SRC) and img.dtype == np.float32
    centre = img[:, :, 50, 100]  # (7, 3) RGB at the impact pixel
    hue, sat, val = fi.rgb_to_hsv(centre)
    np.testing.assert_allclose(val, 1.0, atol=1e-6)  # value = the blob, peak 1
    np.testing.assert_allclose(sat, levels / 3, atol=1e-5)
    np.testing.assert_allclose(fi.azimuth_from_colour(centre), azimuths, atol=1e-3)
    assert hue[0] == pytest.approx(0.0, abs=1e-6)


def test_wheel_primaries():
    rgb = fi.wheel_colour([0, 120, 240, 60], [1, 1, 1, 1])
    np.testing.assert_allclose(rgb, [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]], atol=1e-6)
    np.testing.assert_allclose(fi.wheel_colour([77.0], [0.0]), [[1, 1, 1]])  # no magnitude: white


def test_wheel_and_its_torch_twin_agree_with_colorsys():
    rng = np.random.default_rng(4)
    azimuth, sat = rng.uniform(-720, 720, 200), rng.uniform(0, 1, 200)
    want = np.array([colorsys.hsv_to_rgb((a % 360) / 360, s, 1.0) for a, s in zip(azimuth, sat)])
    np.testing.assert_allclose(fi.wheel_colour(azimuth, sat), want, atol=1e-6)
    got = fi.wheel_colour_torch(torch.tensor(azimuth, dtype=torch.float32), torch.tensor(sat, dtype=torch.float32))
    np.testing.assert_allclose(got.numpy(), want, atol=1e-5)
    hue, s, v = fi.rgb_to_hsv(want)
    back = np.array([colorsys.rgb_to_hsv(*c) for c in want])
    np.testing.assert_allclose(s, back[:, 1], atol=1e-9)
    np.testing.assert_allclose(v, back[:, 2], atol=1e-9)
    d = (hue - back[:, 0] * 360 + 180) % 360 - 180
    np.testing.assert_allclose(d[back[:, 1] > 1e-6], 0, atol=1e-6)


def test_sigma_is_five_source_pixels():
    img = fi.force_images(200, 150, 30.0, 1.0, SRC)[0]  # full saturation at 30 deg: R = value
    value = img.max(axis=0)  # (H, W): the HSV value
    assert value[150, 205] == pytest.approx(np.exp(-0.5), rel=1e-5)  # 5 px right
    assert value[145, 200] == pytest.approx(np.exp(-0.5), rel=1e-5)  # 5 px up
    assert value[160, 200] == pytest.approx(np.exp(-2.0), rel=1e-5)  # 10 px down
    # and a moment fit: the blob's spread along x is 5 px
    row = value[150]
    xs = np.arange(row.size)
    mean = (row * xs).sum() / row.sum()
    assert np.sqrt((row * (xs - mean) ** 2).sum() / row.sum()) == pytest.approx(5.0, rel=1e-3)


def test_sigma_scales_with_output_size():
    src, out = (400, 800), (200, 400)  # half size: sigma 2.5 px
    img = fi.force_images(401, 201, 0.0, 1.0, src, out)[0]  # source pixel 401 -> output 200.25
    value = img.max(axis=0)
    row = value[100]
    xs = np.arange(row.size)
    mean = (row * xs).sum() / row.sum()
    assert mean == pytest.approx((401 + 0.5) / 2 - 0.5, abs=1e-3)
    assert np.sqrt((row * (xs - mean) ** 2).sum() / row.sum()) == pytest.approx(2.5, rel=1e-2)


@pytest.mark.parametrize("out", [(64, 64), (227, 227), (100, 160)])
def test_blob_sits_at_the_impact_pixel_after_resizing(out):
    rng = np.random.default_rng(0)
    u, v = rng.integers(0, SRC[1], 16), rng.integers(0, SRC[0], 16)
    img = fi.force_images(u, v, rng.uniform(0, 360, 16), rng.integers(1, 4, 16) / 3, SRC, out)
    assert img.shape == (16, 3, *out)
    value = img.max(axis=1).reshape(16, -1)
    rows, cols = np.unravel_index(value.argmax(axis=1), out)
    expect_rows = np.floor((v + 0.5) * out[0] / SRC[0])  # the output pixel holding the source pixel centre
    expect_cols = np.floor((u + 0.5) * out[1] / SRC[1])
    np.testing.assert_array_equal(rows, expect_rows)
    np.testing.assert_array_equal(cols, expect_cols)


def test_torch_twin_matches_numpy():
    rng = np.random.default_rng(1)
    u, v = rng.integers(0, SRC[1], 8), rng.integers(0, SRC[0], 8)
    az, lev = rng.uniform(0, 360, 8), rng.integers(1, 4, 8)
    ref = fi.force_images(u, v, az, lev / 3, SRC, (64, 80))
    got = fi.force_images_torch(torch.as_tensor(u), torch.as_tensor(v), torch.as_tensor(az), torch.as_tensor(lev / 3),
                                SRC, (64, 80))
    np.testing.assert_allclose(got.numpy(), ref, atol=1e-5)
    boxes = np.array([[10, 20, 200, 300], [300, 100, 560, 420]], dtype=np.float64)
    np.testing.assert_allclose(fi.box_masks_torch(torch.as_tensor(boxes), SRC, (64, 80)).numpy(),
                               fi.box_masks(boxes, SRC, (64, 80)), atol=1e-5)


def test_mask_is_one_inside_and_zero_far_outside():
    boxes = np.array([[100, 80, 300, 250], [0, 0, 561, 427]])
    m = fi.box_masks(boxes, SRC)
    assert m.shape == (2, 1, *SRC) and m.dtype == np.float32
    assert m[0, 0, 165, 200] == pytest.approx(1.0, abs=1e-6)  # box centre
    assert m[0, 0, 400, 500] == pytest.approx(0.0, abs=1e-6)  # far outside
    assert m[0, 0, 165, 100] == pytest.approx(0.5, abs=0.02)  # on the left edge: half the kernel
    assert m[1, 0, 200, 280] == pytest.approx(1.0, abs=1e-6)
    small = fi.box_masks(boxes, SRC, (64, 64))
    assert small.shape == (2, 1, 64, 64)
    cy, cx = int(165 * 64 / 427), int(200 * 64 / 561)
    assert small[0, 0, cy, cx] == pytest.approx(1.0, abs=1e-4) and small[0, 0, 63, 63] < 1e-6
    hard = fi.box_masks(boxes, SRC, blur_sigma_px=0)
    assert set(np.unique(hard)) == {0.0, 1.0} and hard[0].sum() == 200 * 170


def test_mask_matches_opencv_blur_of_the_binary_box():
    binary = np.zeros(SRC, np.float32)
    binary[80:250, 100:300] = 1.0
    sigma = fi.MASK_SIGMA_PX
    ksize = int(2 * np.ceil(4 * sigma) + 1)
    ref = cv2.GaussianBlur(binary, (ksize, ksize), sigma, borderType=cv2.BORDER_CONSTANT)
    ours = fi.box_masks([[100, 80, 300, 250]], SRC)[0, 0]
    assert np.abs(ours - ref).max() < 0.02  # sampled vs continuous kernel: close, not equal


def test_mask_is_the_integral_of_the_gaussian_over_the_box():
    # one output pixel at a time by numerical integration (scipy quad) of the 1-D Gaussian over the box's extent
    from scipy.integrate import quad
    from scipy.stats import norm

    box = [[30.0, 12.0, 70.0, 40.0]]
    m = fi.box_masks(box, (60, 100))[0, 0]
    sigma = fi.MASK_SIGMA_PX
    for y, x in [(26, 50), (12, 30), (5, 80), (45, 71)]:
        cy, cx = y + 0.5, x + 0.5
        wx = quad(lambda t: norm.pdf(t, cx, sigma), 30, 70)[0]
        wy = quad(lambda t: norm.pdf(t, cy, sigma), 12, 40)[0]
        assert m[y, x] == pytest.approx(wx * wy, abs=1e-6)
