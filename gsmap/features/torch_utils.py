"""Shared helpers for the torch-based adapters: safe weight loading, no downloads, tensors."""
from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Iterator

import numpy as np

from gsmap.errors import InputError


def load_state_dict(path: Path, what: str, hint: str) -> dict:
    """torch.load(path, weights_only=True) of a state dict, with clear errors."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} weights not found", path, hint)
    try:
        sd = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable checkpoint is bad input
        raise InputError(f"{what} weights could not be read as a plain state dict ({type(e).__name__}: {e})",
                         path, hint) from e
    if not isinstance(sd, dict) or not all(hasattr(v, "shape") for v in sd.values()):
        raise InputError(f"{what} weights are not a state dict of tensors", path, hint)
    return sd


@contextlib.contextmanager
def no_downloads_and_safe_loads() -> Iterator[None]:
    """While third-party constructors run: every torch.load is weights_only=True,
    and any attempt to fetch weights from the internet raises instead."""
    import torch
    import torch.hub

    orig_load = torch.load
    orig_dl = torch.hub.download_url_to_file
    orig_lsd = torch.hub.load_state_dict_from_url

    def safe_load(*args, **kwargs):
        kwargs["weights_only"] = True
        kwargs.setdefault("map_location", "cpu")
        return orig_load(*args, **kwargs)

    def refuse(url, *args, **kwargs):
        raise InputError(f"refusing to download weights from {url}: gsmap never downloads at run time",
                         hint="the weights must ship inside the installed package")

    torch.load = safe_load
    torch.hub.download_url_to_file = refuse
    torch.hub.load_state_dict_from_url = refuse
    try:
        yield
    finally:
        torch.load = orig_load
        torch.hub.download_url_to_file = orig_dl
        torch.hub.load_state_dict_from_url = orig_lsd


def image_to_tensor(image: np.ndarray, device: str, gray: bool = False):
    """float32 RGB [H,W,3] -> torch [1,3,H,W] (or [1,1,H,W] gray) on device."""
    import torch

    if gray:
        from gsmap.features.base import to_gray

        t = torch.from_numpy(np.ascontiguousarray(to_gray(image)))[None, None]
    else:
        t = torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))[None]
    return t.to(device=device, dtype=torch.float32)


def check_device(device: str) -> str:
    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise InputError(f"device {device!r} requested but CUDA is not available", hint="use --device cpu")
    return device


def lightglue_match(model, f0, f1, device: str):
    """Run a LightGlue-style matcher (kornia's LightGlue, LighterGlue) on two
    gsmap.features.Features -> gsmap.features.Matches."""
    import torch

    from gsmap.features.base import Matches

    if len(f0) == 0 or len(f1) == 0:
        return Matches.empty()

    def pack(f):
        return {
            "keypoints": torch.from_numpy(f.keypoints)[None].to(device),
            "descriptors": torch.from_numpy(np.asarray(f.descriptors, np.float32))[None].to(device),
            "image_size": torch.tensor([f.image_size], dtype=torch.float32, device=device),
        }

    with torch.inference_mode():
        out = model({"image0": pack(f0), "image1": pack(f1)})
    m = out["matches"][0].cpu().numpy()
    s = out["scores"][0].cpu().numpy()
    return Matches(m[:, 0], m[:, 1], s)
