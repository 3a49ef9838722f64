"""Loss terms and image metrics."""
import math

import pytest
import torch

from gsmap.train.image_metrics import depth_rel_errors, psnr, ssim_value
from gsmap.train.losses import anisotropy_loss, depth_loss, l1, opacity_loss, ssim, total_loss


def _img(seed=0, H=24, W=32):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(H, W, 3, generator=g)


def test_ssim_identity_and_ordering():
    a = _img()
    assert float(ssim(a, a)) == pytest.approx(1.0, abs=1e-5)
    slightly = (a + 0.02 * _img(1)).clamp(0, 1)
    noisy = (a + 0.3 * (_img(2) - 0.5)).clamp(0, 1)
    assert 1.0 > float(ssim(a, slightly)) > float(ssim(a, noisy)) > 0.0


def test_ssim_matches_kornia_in_the_interior():
    kornia = pytest.importorskip("kornia")
    a, b = _img(3), (_img(3) * 0.7 + 0.3 * _img(4))
    ours = __import__("gsmap.train.losses", fromlist=["ssim_map"]).ssim_map(a, b)
    ref = kornia.metrics.ssim(a.permute(2, 0, 1)[None], b.permute(2, 0, 1)[None], 11)[0].mean(0)
    torch.testing.assert_close(ours[6:-6, 6:-6], ref[6:-6, 6:-6], atol=1e-4, rtol=1e-4)


def test_ssim_of_a_constant_shift():
    # Pure luminance shift of a constant image: SSIM = (2 mu_x mu_y + C1) / (mu_x^2 + mu_y^2 + C1).
    a = torch.full((20, 20, 3), 0.4)
    b = torch.full((20, 20, 3), 0.6)
    c1 = 0.01 ** 2
    expect = (2 * 0.4 * 0.6 + c1) / (0.4 ** 2 + 0.6 ** 2 + c1)
    m = __import__("gsmap.train.losses", fromlist=["ssim_map"]).ssim_map(a, b)
    assert float(m[10, 10]) == pytest.approx(expect, rel=1e-4)


def test_depth_loss_only_on_lidar_pixels():
    d = torch.tensor([[10.0, 5.0], [2.0, 7.0]])
    lidar = torch.tensor([[8.0, 0.0], [4.0, 0.0]])
    assert float(depth_loss(d, lidar)) == pytest.approx((2 / 8 + 2 / 4) / 2)
    assert float(depth_loss(d, torch.zeros(2, 2))) == 0.0


def test_opacity_loss_is_bce_against_not_sky():
    alpha = torch.tensor([[0.9, 0.1]])
    sky = torch.tensor([[False, True]])
    assert float(opacity_loss(alpha, sky)) == pytest.approx(-math.log(0.9), rel=1e-5)


def test_anisotropy_hinge():
    ls = torch.log(torch.tensor([[1.0, 1.0, 1.0], [20.0, 1.0, 1.0]]))
    assert float(anisotropy_loss(ls, 10.0)) == pytest.approx(5.0)


def test_total_loss_combines_terms():
    a, b = _img(5), _img(6)
    loss, terms = total_loss(a, b, lambda_ssim=0.2)
    assert float(loss) == pytest.approx(0.8 * float(l1(a, b)) + 0.2 * (1 - float(ssim(a, b))), rel=1e-5)
    assert set(terms) == {"l1", "ssim"}


def test_metrics():
    a = torch.zeros(4, 4, 3)
    b = torch.full((4, 4, 3), 0.1)
    assert psnr(a, b) == pytest.approx(20.0)
    m = torch.zeros(4, 4, dtype=torch.bool)
    assert math.isnan(psnr(a, b, m))
    m[0, 0] = True
    assert psnr(a, b, m) == pytest.approx(20.0)
    assert ssim_value(b, b) == pytest.approx(1.0, abs=1e-5)
    e = depth_rel_errors(torch.tensor([1.0, 2.0, 3.0]), torch.tensor([2.0, float("inf"), 3.0]))
    torch.testing.assert_close(e, torch.tensor([0.5, 0.0]))
