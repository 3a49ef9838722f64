"""SuperPoint (DeTone, Malisiewicz, Rabinovich, CVPR-W 2018), written for gsmap.

Parameter names follow the official release (superpoint_v1.pth of
SuperGluePretrainedNetwork), so that file loads with
`torch.load(path, weights_only=True)` and `load_state_dict(strict=True)`:
a shared VGG-style encoder conv1a..conv4b (3x3, ReLU, 2x2 max-pool after
blocks 1-3: 1/8 resolution), a detector head convPa (3x3, 256) + convPb
(1x1, 65 = 8x8 cell positions + "no keypoint" dustbin) and a descriptor head
convDa (3x3, 256) + convDb (1x1, 256).

Detection: softmax over the 65 channels, drop the dustbin, depth-to-space to a
full-resolution heatmap, non-maximum suppression, threshold, border removal,
top-k. Heatmap pixel (row, col) is image pixel (row, col): centres at
integers, as gsmap. Descriptors: the 1/8 map is L2-normalised, sampled
bilinearly at the keypoints (cell i covers pixels 8i..8i+7, so its centre is
pixel 8i + 3.5) and L2-normalised again.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class SuperPointNet(nn.Module):
    def __init__(self, descriptor_dim: int = 256):
        super().__init__()
        c1, c2, c3, c4, c5 = 64, 64, 128, 128, 256
        self.conv1a = nn.Conv2d(1, c1, 3, padding=1)
        self.conv1b = nn.Conv2d(c1, c1, 3, padding=1)
        self.conv2a = nn.Conv2d(c1, c2, 3, padding=1)
        self.conv2b = nn.Conv2d(c2, c2, 3, padding=1)
        self.conv3a = nn.Conv2d(c2, c3, 3, padding=1)
        self.conv3b = nn.Conv2d(c3, c3, 3, padding=1)
        self.conv4a = nn.Conv2d(c3, c4, 3, padding=1)
        self.conv4b = nn.Conv2d(c4, c4, 3, padding=1)
        self.convPa = nn.Conv2d(c4, c5, 3, padding=1)
        self.convPb = nn.Conv2d(c5, 65, 1)
        self.convDa = nn.Conv2d(c4, c5, 3, padding=1)
        self.convDb = nn.Conv2d(c5, descriptor_dim, 1)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """image [B,1,H,W] gray in [0,1], H and W multiples of 8 ->
        (heatmap [B,H,W] keypoint probability, descriptors [B,D,H/8,W/8] L2-normalised)."""
        x = image
        for a, b, pool in ((self.conv1a, self.conv1b, True), (self.conv2a, self.conv2b, True),
                           (self.conv3a, self.conv3b, True), (self.conv4a, self.conv4b, False)):
            x = F.relu(b(F.relu(a(x))))
            if pool:
                x = F.max_pool2d(x, 2, 2)
        logits = self.convPb(F.relu(self.convPa(x)))                  # [B,65,h,w]
        prob = logits.softmax(dim=1)[:, :64]                           # drop the dustbin
        heat = F.pixel_shuffle(prob, 8)[:, 0]                          # channel 8*r + c -> pixel (8i+r, 8j+c)
        desc = F.normalize(self.convDb(F.relu(self.convDa(x))), p=2, dim=1)
        return heat, desc


def nms(heat: torch.Tensor, radius: int) -> torch.Tensor:
    """Keep local maxima of heat [B,H,W] within a (2r+1)^2 window; zero elsewhere.

    Plain max-pool NMS keeps plateaus of equal values; two extra rounds
    suppress the neighbours of kept maxima so near-duplicates go (as in the paper's release).
    """
    def pool(x):
        return F.max_pool2d(x, kernel_size=2 * radius + 1, stride=1, padding=radius)

    x = heat[:, None]
    zeros = torch.zeros_like(x)
    keep = x == pool(x)
    for _ in range(2):
        supp = pool(keep.float()) > 0
        x_s = torch.where(supp, zeros, x)
        new = x_s == pool(x_s)
        keep = keep | (new & ~supp)
    return torch.where(keep, x, zeros)[:, 0]


def sample_descriptors(desc: torch.Tensor, kp: torch.Tensor, cell: int = 8) -> torch.Tensor:
    """desc [1,D,h,w], kp [N,2] pixels (centres at integers) -> [N,D] L2-normalised.

    Cell i has its centre at pixel cell*i + (cell-1)/2; align_corners=True puts
    -1 / +1 on the first / last cell centre.
    """
    _, d, h, w = desc.shape
    off = (cell - 1) / 2.0
    gx = (kp[:, 0] - off) / max(cell * (w - 1), 1) * 2 - 1
    gy = (kp[:, 1] - off) / max(cell * (h - 1), 1) * 2 - 1
    grid = torch.stack([gx, gy], dim=-1)[None, None].to(desc.dtype)    # [1,1,N,2]
    s = F.grid_sample(desc, grid, mode="bilinear", align_corners=True, padding_mode="border")
    return F.normalize(s[0, :, 0].t(), p=2, dim=1)


def detect(heat: torch.Tensor, *, nms_radius: int = 4, threshold: float = 0.005, border: int = 4,
           max_keypoints: int | None = None, valid_hw: tuple[int, int] | None = None):
    """heat [H,W] -> (keypoints [N,2] (u,v) float, scores [N]), strongest first."""
    H, W = heat.shape
    vh, vw = valid_hw if valid_hw is not None else (H, W)
    s = nms(heat[None], nms_radius)[0]
    mask = s > threshold
    mask[:border] = False
    mask[:, :border] = False
    mask[max(vh - border, 0):] = False
    mask[:, max(vw - border, 0):] = False
    vu = mask.nonzero()
    scores = s[vu[:, 0], vu[:, 1]]
    order = torch.argsort(scores, descending=True)
    if max_keypoints is not None:
        order = order[:max_keypoints]
    kp = vu[order].flip(1).to(heat.dtype)
    return kp, scores[order]
