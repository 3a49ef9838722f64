"""Build configuration and presets.

Loss weights (Eq. 5 of the paper; the paper gives no values, these are ours):
- lambda_ssim = 0.2: the 3DGS value; more SSIM sharpens edges but slows colour convergence.
- lambda_depth = 0.1 on the *relative* LiDAR depth error |D - D_lidar| / D_lidar:
  relative so a 1 m error at 50 m weighs like 2 cm at 1 m (the metric we report is
  relative); 0.1 keeps it below the photometric term (~0.05-0.1 L1) once the
  geometry is right, yet strong enough early to pin the depth to the LiDAR.
- lambda_depth_prior = 0.3: without LiDAR the depth term uses the triangulated,
  plane-sweep stereo and road-prior points (sparse, a few % of the pixels); a stronger
  weight keeps the road and facades where they are measured to be (LiDAR-free town
  anchors: see docs/benchmarks.md).
- lambda_opacity = 0.05 on BCE(O_G, 1 - sky): enough to keep Gaussians out of the
  sky (and to fill non-sky pixels) without fighting the colours.
- lambda_aniso = 0.01 (ratio above 10): needle-like Gaussians are what make novel
  views streak; a weak hinge leaves ordinary elongation free.
- lambda_pose_smooth = 1.0 (squared SE(3)-delta differences between frames): box
  poses from tracklets are good to a few cm, the deltas should stay smooth.
- lambda_deform = 1.0: deformed Gaussians are pushed back inside their box.
"""
from __future__ import annotations

import dataclasses

from gsmap.config import Config


@dataclasses.dataclass(frozen=True)
class BuildConfig(Config):
    # frames and resolution
    frames: str | None = None                 # "A:B" python-style slice of drive frames (B exclusive)
    stride: int = 1
    holdout: int = 10                         # every N-th frame held out (0 = none); frames with i % N == N//2
    scale: float | None = None                # image scale of training/evaluation; None = auto (see train_scale)
    device: str = "cpu"                       # cpu | cuda (cuda = gsplat backend)
    seed: int = 0
    iters: int = 800
    # coarse to fine: (fraction of iterations, downscale) steps
    res_schedule: tuple = ((0.0, 4), (0.15, 2), (0.4, 1))
    # loss weights (see module docstring)
    lambda_ssim: float = 0.2
    lambda_depth: float = 0.1
    lambda_depth_prior: float = 0.3         # the same term on a LiDAR-free build's prior points (see below)
    lambda_opacity: float = 0.05
    lambda_aniso: float = 0.01
    aniso_max_ratio: float = 10.0
    lambda_pose_smooth: float = 1.0
    lambda_deform: float = 1.0
    # learning rates (3DGS's; means scaled by the scene extent and decayed exponentially)
    lr_means: float = 1.6e-4
    lr_means_final: float = 1.6e-6
    lr_scales: float = 5e-3
    lr_quats: float = 1e-3
    lr_opacity: float = 5e-2
    lr_sh0: float = 2.5e-3
    lr_shN: float = 1.25e-4
    lr_sky: float = 1e-2
    lr_pose: float = 5e-4
    lr_mlp: float = 1e-3
    # densification (3DGS's rules, per node; thresholds in 3DGS units)
    densify_start: int = 200
    densify_stop_frac: float = 0.6
    densify_every: int = 100
    grad_threshold: float = 2e-4
    percent_dense: float = 0.01
    prune_opacity: float = 0.005
    reset_every: int = 0                      # opacity reset period (0 = never)
    max_gaussians: int = 150_000
    sh_degree: int = 3
    sh_increase_every: int = 300
    # initialisation
    init: str = "auto"                        # auto | lidar | triangulated | ply
    init_points: str | None = None
    voxel: float = 0.15
    max_init_points: int = 100_000
    n_near: int = 15_000
    n_far: int = 8_000
    # LiDAR-free builds: plane-sweep stereo points (0 = none) and road-plane points. 120k road
    # points were best without the stereo points (session 2); with them, 60k + 60k leave the
    # Gaussian budget room to densify (the LiDAR build starts ~40k below max_gaussians too).
    n_dense: int = 60_000
    n_ground: int = 60_000
    rigid_nodes: bool = True
    deformable_nodes: bool = True
    sky_resolution: int = 64
    smpl_model: str | None = None
    smpl_params: str | None = None
    # bookkeeping
    eval_every: int = 0                       # 0 = only at the end
    checkpoint_every: int = 500
    previews: int = 4
    explode_factor: float = 20.0              # loss above this x its running mean = divergence
    # decoded frames kept in memory (LRU); more are decoded again when needed. ~2.5 MB
    # each for KITTI at scale 0.5: a 96-frame drive stays fully cached (~240 MB).
    frame_cache: int = 96


# Sized on the 2-core dev box (synthetic town, 60 frames, scale 0.5): 900 steps of
# `fast` took 408 CPU-seconds for 27.6 dB held out (1500 steps: 31.8 dB), so `fast`
# stops at 800 steps to fit 5 minutes of wall time with a margin; `default` runs
# 3000 steps (about 4x the work) to stay well inside its 30 minutes.
def train_scale(cfg: "BuildConfig", width: int) -> float:
    """The image scale a build trains at: `cfg.scale`, or automatically full
    resolution for images up to 700 px wide and half for wider ones (KITTI's
    1242x375 -> 621x188, the size the presets are budgeted for)."""
    if cfg.scale is not None:
        return float(cfg.scale)
    return 1.0 if width <= 700 else 0.5


PRESETS: dict[str, BuildConfig] = {
    "fast": BuildConfig(),
    "default": BuildConfig(iters=3000, res_schedule=((0.0, 4), (0.1, 2), (0.3, 1)), densify_start=300,
                           densify_every=150, max_gaussians=200_000, reset_every=0, voxel=0.12,
                           max_init_points=130_000, eval_every=1000, checkpoint_every=1000),
    "quality": BuildConfig(iters=20000, res_schedule=((0.0, 2), (0.1, 1)), densify_start=500, densify_every=100,
                           max_gaussians=400_000, reset_every=3000, voxel=0.08, max_init_points=250_000,
                           eval_every=5000, checkpoint_every=2000, scale=1.0),
}
