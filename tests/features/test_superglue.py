"""SuperPoint + SuperGlue: official parameter layout, loading user weights, forward shapes, failures."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from gsmap.errors import InputError
from gsmap.features import get_pipeline
from gsmap.features.superglue import SuperGlueNet, log_optimal_transport
from gsmap.features.superpoint import SuperPointNet, nms, sample_descriptors

# names and shapes of the official superpoint_v1.pth / superglue_outdoor.pth (SuperGluePretrainedNetwork)
SUPERPOINT_SHAPES = {
    "conv1a.weight": (64, 1, 3, 3), "conv1b.weight": (64, 64, 3, 3), "conv2a.weight": (64, 64, 3, 3),
    "conv2b.weight": (64, 64, 3, 3), "conv3a.weight": (128, 64, 3, 3), "conv3b.weight": (128, 128, 3, 3),
    "conv4a.weight": (128, 128, 3, 3), "conv4b.weight": (128, 128, 3, 3), "convPa.weight": (256, 128, 3, 3),
    "convPb.weight": (65, 256, 1, 1), "convDa.weight": (256, 128, 3, 3), "convDb.weight": (256, 256, 1, 1),
}
SUPERGLUE_SHAPES = {
    "kenc.encoder.0.weight": (32, 3, 1), "kenc.encoder.1.running_mean": (32,), "kenc.encoder.3.weight": (64, 32, 1),
    "kenc.encoder.9.weight": (256, 128, 1), "kenc.encoder.12.weight": (256, 256, 1),
    "gnn.layers.0.attn.merge.weight": (256, 256, 1), "gnn.layers.0.attn.proj.0.weight": (256, 256, 1),
    "gnn.layers.0.attn.proj.2.bias": (256,), "gnn.layers.0.mlp.0.weight": (512, 512, 1),
    "gnn.layers.0.mlp.1.running_var": (512,), "gnn.layers.0.mlp.3.weight": (256, 512, 1),
    "gnn.layers.17.attn.merge.weight": (256, 256, 1), "final_proj.weight": (256, 256, 1), "bin_score": (),
}


def test_state_dict_layout_is_official():
    sp = SuperPointNet().state_dict()
    assert {k for k in sp if k.endswith(".weight")} == set(SUPERPOINT_SHAPES)
    assert len(sp) == 24 and all(tuple(sp[k].shape) == s for k, s in SUPERPOINT_SHAPES.items())
    sg = SuperGlueNet().state_dict()
    for k, s in SUPERGLUE_SHAPES.items():
        assert tuple(sg[k].shape) == s, k
    assert "gnn.layers.18.attn.merge.weight" not in sg
    assert sum(p.numel() for p in SuperPointNet().parameters()) == 1300865
    # kenc 110,336 + 18 layers x (4 x 65,792 attention + 395,008 MLP) + final_proj 65,792 + bin_score 1
    assert sum(p.numel() for p in SuperGlueNet().parameters()) == 110336 + 18 * (4 * 65792 + 395008) + 65792 + 1


@pytest.fixture(scope="module")
def weights_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("sg_weights")
    torch.manual_seed(0)
    torch.save(SuperPointNet().state_dict(), d / "superpoint_v1.pth")
    torch.save(SuperGlueNet().state_dict(), d / "superglue_outdoor.pth")
    return d


def test_pipeline_loads_user_weights_and_runs(weights_dir, make_texture):
    ex, m = get_pipeline("superpoint+superglue", weights=weights_dir, max_keypoints=300, sinkhorn_iterations=10)
    ref = torch.load(weights_dir / "superpoint_v1.pth", weights_only=True)
    assert torch.equal(ex.net.conv1a.weight, ref["conv1a.weight"])
    img = make_texture(100, 130, seed=2)           # not a multiple of 8: padded inside
    f = ex.extract(img)
    assert f.image_size == (130, 100) and 0 < len(f) <= 300
    assert f.descriptors.shape == (len(f), 256) and np.allclose(np.linalg.norm(f.descriptors, axis=1), 1, atol=1e-5)
    assert np.all(f.keypoints >= 4) and np.all(f.keypoints[:, 0] < 126) and np.all(f.keypoints[:, 1] < 96)
    assert np.all(np.diff(f.scores) <= 0)          # strongest first
    mm = m.match(f, f)
    assert np.all(mm.idx0 < len(f)) and np.all(mm.idx1 < len(f)) and np.all(mm.confidence <= 1)


def test_missing_or_wrong_weights_are_input_errors(tmp_path, weights_dir):
    with pytest.raises(InputError, match="superpoint_v1.pth"):
        get_pipeline("superpoint+superglue")
    with pytest.raises(InputError, match="not found"):
        get_pipeline("superpoint+superglue", weights=tmp_path)
    bad = tmp_path / "bad"
    bad.mkdir()
    sd = SuperPointNet().state_dict()
    sd["conv1a_renamed.weight"] = sd.pop("conv1a.weight")
    torch.save(sd, bad / "superpoint_v1.pth")
    with pytest.raises(InputError, match="official layout") as e:
        get_pipeline("superpoint+superglue", weights=bad)
    assert "superpoint_v1.pth" in e.value.line()
    (bad / "superpoint_v1.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="could not be read"):
        get_pipeline("superpoint+superglue", weights=bad)


def test_sinkhorn_marginals():
    torch.manual_seed(1)
    s = torch.randn(1, 5, 7)
    Z = log_optimal_transport(s, torch.tensor(0.5), iters=200).exp()[0]
    # rows of real points sum to 1; the dustbin row absorbs N, as the marginals demand
    assert torch.allclose(Z[:-1].sum(1), torch.ones(5), atol=1e-4)
    assert torch.allclose(Z[:, :-1].sum(0), torch.ones(7), atol=1e-4)
    assert torch.allclose(Z[-1].sum(), torch.tensor(7.0), atol=1e-3)


def test_nms_and_descriptor_sampling():
    heat = torch.zeros(1, 20, 20)
    heat[0, 5, 5], heat[0, 5, 7], heat[0, 15, 15] = 0.9, 0.5, 0.7
    out = nms(heat, 4)[0]
    assert out[5, 5] == 0.9 and out[5, 7] == 0 and out[15, 15] == 0.7
    # a descriptor map whose channels hold each cell's centre pixel (8i + 3.5): sampling anywhere
    # inside returns the keypoint's own coordinate, since bilinear interpolation of a linear map is exact
    h, w = 4, 6
    gx, gy = torch.meshgrid(torch.arange(w, dtype=torch.float32), torch.arange(h, dtype=torch.float32), indexing="xy")
    desc = torch.stack([gx * 8 + 3.5, gy * 8 + 3.5, torch.full_like(gx, 1000.0)])[None]
    kp = torch.tensor([[3.5, 3.5], [19.5, 11.5], [30.0, 20.25]])
    got = sample_descriptors(desc, kp)
    assert torch.allclose(got[:, 0] / got[:, 2] * 1000.0, kp[:, 0], atol=1e-3)
    assert torch.allclose(got[:, 1] / got[:, 2] * 1000.0, kp[:, 1], atol=1e-3)
