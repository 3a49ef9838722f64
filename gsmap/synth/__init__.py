"""Procedural KITTI raw drives with ground truth (open3d ray casting).

`synthesize(out_dir, SynthConfig)` writes a KITTI raw day folder (calibration,
images, Velodyne scans, oxts, tracklets, masks), ground truth under gt/ and a
query set under queries/. Presets: town, boulevard, highway.
"""
from gsmap.synth.config import PRESETS, SynthConfig
from gsmap.synth.generate import DRIVE_NAME, synthesize

__all__ = ["PRESETS", "SynthConfig", "synthesize", "DRIVE_NAME"]
