"""SuperPoint + SuperGlue, the paper's own choice, with weights the user supplies.

Magic Leap's licence forbids shipping the trained weights, so they come from a
folder the user gives (`--weights DIR`) holding the official files
`superpoint_v1.pth` and `superglue_outdoor.pth` (or `superglue_indoor.pth`),
loaded with torch.load(weights_only=True) into gsmap's own implementation
(gsmap/features/superpoint.py, superglue.py). Nothing is downloaded.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gsmap.errors import InputError
from gsmap.features.base import Features, Matches, check_image, resize_for_network, scale_keypoints_back
from gsmap.features.torch_utils import check_device, image_to_tensor, load_state_dict

SUPERPOINT_FILE = "superpoint_v1.pth"
SUPERGLUE_FILES = {"outdoor": "superglue_outdoor.pth", "indoor": "superglue_indoor.pth"}
_HINT = ("pass --weights DIR holding the official superpoint_v1.pth and superglue_outdoor.pth "
         "(from magicleap/SuperGluePretrainedNetwork; their licence forbids shipping them)")


def _weights_file(weights: Path | None, name: str) -> Path:
    if weights is None:
        raise InputError(f"superpoint+superglue needs its weights ({name})", hint=_HINT)
    weights = Path(weights)
    p = weights / name if weights.is_dir() or not weights.suffix else weights
    if not p.is_file():
        raise InputError(f"weights file {name} not found", p, _HINT)
    return p


def _load_into(model, path: Path, what: str):
    sd = load_state_dict(path, what, _HINT)
    try:
        model.load_state_dict(sd, strict=True)
    except RuntimeError as e:
        first = str(e).strip().splitlines()
        raise InputError(f"{what} weights do not match the official layout: {' '.join(first[:3])[:300]}",
                         path, _HINT) from e
    return model


class SuperPointExtractor:
    def __init__(self, weights: Path | None, device: str = "cpu", max_keypoints: int | None = None,
                 max_side: int | None = 1600, nms_radius: int = 4, keypoint_threshold: float = 0.005):
        from gsmap.features.superpoint import SuperPointNet

        self.name = "superpoint"
        self.device = check_device(device)
        self.max_keypoints = max_keypoints or 2048
        self.max_side = max_side
        self.nms_radius = nms_radius
        self.keypoint_threshold = keypoint_threshold
        path = _weights_file(weights, SUPERPOINT_FILE)
        self.net = _load_into(SuperPointNet(), path, "SuperPoint").eval().to(self.device)
        self.config = {"max_keypoints": self.max_keypoints, "max_side": max_side, "nms_radius": nms_radius,
                       "keypoint_threshold": keypoint_threshold}

    def extract(self, image: np.ndarray) -> Features:
        import torch
        import torch.nn.functional as F

        from gsmap.features.superpoint import detect, sample_descriptors

        image = check_image(image)
        h, w = image.shape[:2]
        small, scale = resize_for_network(image, self.max_side)
        sh, sw = small.shape[:2]
        x = image_to_tensor(small, self.device, gray=True)
        ph, pw = (-sh) % 8, (-sw) % 8
        if ph or pw:   # pad bottom/right; no keypoint is taken from the padding
            x = F.pad(x, (0, pw, 0, ph), mode="replicate")
        with torch.inference_mode():
            heat, desc = self.net(x)
            kp, sc = detect(heat[0], nms_radius=self.nms_radius, threshold=self.keypoint_threshold,
                            max_keypoints=self.max_keypoints, valid_hw=(sh, sw))
            d = sample_descriptors(desc, kp)
        kp_np = kp.cpu().numpy()
        return Features(scale_keypoints_back(kp_np, scale), d.cpu().numpy(), sc.cpu().numpy(), (w, h))


class SuperGlueMatcher:
    def __init__(self, weights: Path | None, device: str = "cpu", variant: str = "outdoor",
                 sinkhorn_iterations: int = 50, match_threshold: float = 0.2):
        from gsmap.features.superglue import SuperGlueNet

        if variant not in SUPERGLUE_FILES:
            raise InputError(f"unknown SuperGlue weights {variant!r}; choose one of {sorted(SUPERGLUE_FILES)}")
        self.name = "superglue"
        self.device = check_device(device)
        self.sinkhorn_iterations = sinkhorn_iterations
        self.match_threshold = match_threshold
        path = _weights_file(weights, SUPERGLUE_FILES[variant])
        self.net = _load_into(SuperGlueNet(), path, "SuperGlue").eval().to(self.device)
        self.config = {"variant": variant, "sinkhorn_iterations": sinkhorn_iterations,
                       "match_threshold": match_threshold}

    def match(self, f0: Features, f1: Features) -> Matches:
        import torch

        if len(f0) == 0 or len(f1) == 0:
            return Matches.empty()
        if f0.descriptors.shape[1] != 256 or f1.descriptors.shape[1] != 256:
            raise InputError("SuperGlue needs 256-d SuperPoint descriptors")

        def t(a):
            return torch.from_numpy(np.ascontiguousarray(a, np.float32)).to(self.device)

        with torch.inference_mode():
            m0, c0 = self.net(t(f0.keypoints)[None], t(f0.scores)[None], t(f0.descriptors).t()[None], f0.image_size,
                              t(f1.keypoints)[None], t(f1.scores)[None], t(f1.descriptors).t()[None], f1.image_size,
                              sinkhorn_iterations=self.sinkhorn_iterations, match_threshold=self.match_threshold)
        m0 = m0.cpu().numpy()
        c0 = c0.cpu().numpy()
        i0 = np.flatnonzero(m0 >= 0)
        return Matches(i0, m0[i0], c0[i0])
