"""KITTI 2011_09_26 calibration (the real recording day's numbers), scaled to a
synthetic image size, and the calibration chain camera 2 <- Velodyne <- IMU.

Scaling an image by s maps pixel centre u to (u + 0.5) * s - 0.5 (pixel centres
at integer coordinates), so every P_rect / K is left-multiplied by
S = [[sx, 0, (sx - 1) / 2], [0, sy, (sy - 1) / 2], [0, 0, 1]]; the camera
baselines K^-1 P[:, 3] do not change.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gsmap.geometry import invert_T, make_T

FULL_WIDTH, FULL_HEIGHT = 1242, 375
RAW_WIDTH, RAW_HEIGHT = 1392, 512

# calib_cam_to_cam.txt of 2011_09_26 (calib_time 09-Jan-2012 13:57:47)
CAM_TO_CAM = {
    "calib_time": "09-Jan-2012 13:57:47",
    "corner_dist": [9.950000e-02],
    "cams": {
        "00": {
            "K": [9.842439e+02, 0.0, 6.900000e+02, 0.0, 9.808141e+02, 2.331966e+02, 0.0, 0.0, 1.0],
            "D": [-3.728755e-01, 2.037299e-01, 2.219027e-03, 1.383707e-03, -7.233722e-02],
            "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            "T": [2.573699e-16, -1.059758e-16, 1.614870e-16],
            "R_rect": [9.999239e-01, 9.837760e-03, -7.445048e-03, -9.869795e-03, 9.999421e-01, -4.278459e-03,
                       7.402527e-03, 4.351614e-03, 9.999631e-01],
            "P_rect": [7.215377e+02, 0.0, 6.095593e+02, 0.0, 0.0, 7.215377e+02, 1.728540e+02, 0.0,
                       0.0, 0.0, 1.0, 0.0],
        },
        "01": {
            "K": [9.895267e+02, 0.0, 7.020000e+02, 0.0, 9.878386e+02, 2.455590e+02, 0.0, 0.0, 1.0],
            "D": [-3.644661e-01, 1.790019e-01, 1.148107e-03, -6.298563e-04, -5.314062e-02],
            "R": [9.993513e-01, 1.860866e-02, -3.083487e-02, -1.887662e-02, 9.997863e-01, -8.421873e-03,
                  3.067156e-02, 8.998467e-03, 9.994890e-01],
            "T": [-5.370000e-01, 4.822061e-03, -1.252488e-02],
            "R_rect": [9.996878e-01, -8.976826e-03, 2.331651e-02, 8.876121e-03, 9.999508e-01, 4.418952e-03,
                       -2.335503e-02, -4.210612e-03, 9.997184e-01],
            "P_rect": [7.215377e+02, 0.0, 6.095593e+02, -3.875744e+02, 0.0, 7.215377e+02, 1.728540e+02, 0.0,
                       0.0, 0.0, 1.0, 0.0],
        },
        "02": {
            "K": [9.597910e+02, 0.0, 6.960217e+02, 0.0, 9.569251e+02, 2.241806e+02, 0.0, 0.0, 1.0],
            "D": [-3.691481e-01, 1.968681e-01, 1.353473e-03, 5.677587e-04, -6.770705e-02],
            "R": [9.999758e-01, -5.267463e-03, -4.552439e-03, 5.251945e-03, 9.999804e-01, -3.413835e-03,
                  4.570332e-03, 3.389843e-03, 9.999838e-01],
            "T": [5.956621e-02, 2.900141e-04, 2.577209e-03],
            "R_rect": [9.998817e-01, 1.511453e-02, -2.841595e-03, -1.511724e-02, 9.998853e-01, -9.338510e-04,
                       2.827154e-03, 9.766976e-04, 9.999955e-01],
            "P_rect": [7.215377e+02, 0.0, 6.095593e+02, 4.485728e+01, 0.0, 7.215377e+02, 1.728540e+02, 2.163791e-01,
                       0.0, 0.0, 1.0, 2.745884e-03],
        },
        "03": {
            "K": [9.037596e+02, 0.0, 6.957519e+02, 0.0, 9.019653e+02, 2.242509e+02, 0.0, 0.0, 1.0],
            "D": [-3.639558e-01, 1.788651e-01, 6.029694e-04, -3.922424e-04, -5.382460e-02],
            "R": [9.995599e-01, 1.699522e-02, -2.431313e-02, -1.704422e-02, 9.998531e-01, -1.809756e-03,
                  2.427880e-02, 2.223358e-03, 9.997028e-01],
            "T": [-4.731050e-01, 5.551470e-03, -5.250882e-03],
            "R_rect": [9.998321e-01, -7.193136e-03, 1.685599e-02, 7.232804e-03, 9.999712e-01, -2.293585e-03,
                       -1.683901e-02, 2.415116e-03, 9.998553e-01],
            "P_rect": [7.215377e+02, 0.0, 6.095593e+02, -3.395242e+02, 0.0, 7.215377e+02, 1.728540e+02, 2.199936e+00,
                       0.0, 0.0, 1.0, 2.729905e-03],
        },
    },
}

# calib_velo_to_cam.txt (calib_time 15-Mar-2012 11:37:16): p_cam0 = R p_velo + T
VELO_TO_CAM = {
    "calib_time": "15-Mar-2012 11:37:16",
    "R": [7.533745e-03, -9.999714e-01, -6.166020e-04, 1.480249e-02, 7.280733e-04, -9.998902e-01,
          9.998621e-01, 7.523790e-03, 1.480755e-02],
    "T": [-4.069766e-03, -7.631618e-02, -2.717806e-01],
}

# calib_imu_to_velo.txt (calib_time 25-May-2012 16:47:16): p_velo = R p_imu + T
IMU_TO_VELO = {
    "calib_time": "25-May-2012 16:47:16",
    "R": [9.999976e-01, 7.553071e-04, -2.035826e-03, -7.854027e-04, 9.998898e-01, -1.482298e-02,
          2.024406e-03, 1.482454e-02, 9.998881e-01],
    "T": [-8.086759e-01, 3.195559e-01, -7.997231e-01],
}


def image_size(scale: float) -> tuple[int, int]:
    """(width, height) of the rectified image at `scale`: (round(1242 s), round(375 s))."""
    return max(1, round(FULL_WIDTH * scale)), max(1, round(FULL_HEIGHT * scale))


def _pixel_scale(sx: float, sy: float) -> np.ndarray:
    return np.array([[sx, 0.0, 0.5 * (sx - 1.0)], [0.0, sy, 0.5 * (sy - 1.0)], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class KittiCalib:
    """The calibration of a synthetic drive at one image scale."""

    width: int
    height: int
    P_rect: dict[str, np.ndarray]     # "00".."03" -> [3,4]
    K_raw: dict[str, np.ndarray]      # unrectified K [3,3], scaled likewise
    raw_size: tuple[int, int]
    R_rect_00: np.ndarray             # [3,3]
    T_cam0_velo: np.ndarray           # [4,4] (unrectified camera 0)
    T_velo_imu: np.ndarray            # [4,4]

    @property
    def K(self) -> np.ndarray:
        """[3,3] intrinsics of rectified camera 2 = P_rect_02[:3,:3]."""
        return self.P_rect["02"][:, :3].copy()

    @property
    def T_cam2_velo(self) -> np.ndarray:
        """[4,4] Velodyne -> rectified camera 2 (KITTI devkit chain:
        P_rect_02 @ R_rect_00 @ T_cam0_velo = K @ T_cam2_velo[:3])."""
        P = self.P_rect["02"]
        T_cam2_rect0 = make_T(np.eye(3), np.linalg.solve(P[:, :3], P[:, 3]))
        R_rect = make_T(self.R_rect_00, np.zeros(3))
        return T_cam2_rect0 @ R_rect @ self.T_cam0_velo

    @property
    def T_cam2_imu(self) -> np.ndarray:
        return self.T_cam2_velo @ self.T_velo_imu

    @property
    def T_imu_velo(self) -> np.ndarray:
        return invert_T(self.T_velo_imu)


def kitti_calib(scale: float) -> KittiCalib:
    """The 2011_09_26 calibration for images rendered at `scale`."""
    width, height = image_size(scale)
    S = _pixel_scale(width / FULL_WIDTH, height / FULL_HEIGHT)
    raw_w, raw_h = max(1, round(RAW_WIDTH * scale)), max(1, round(RAW_HEIGHT * scale))
    S_raw = _pixel_scale(raw_w / RAW_WIDTH, raw_h / RAW_HEIGHT)
    P, K_raw = {}, {}
    for cam, c in CAM_TO_CAM["cams"].items():
        P[cam] = S @ np.array(c["P_rect"]).reshape(3, 4)
        K_raw[cam] = S_raw @ np.array(c["K"]).reshape(3, 3)
    T_cam0_velo = make_T(np.array(VELO_TO_CAM["R"]).reshape(3, 3), np.array(VELO_TO_CAM["T"]))
    T_velo_imu = make_T(np.array(IMU_TO_VELO["R"]).reshape(3, 3), np.array(IMU_TO_VELO["T"]))
    R_rect_00 = np.array(CAM_TO_CAM["cams"]["00"]["R_rect"]).reshape(3, 3)
    return KittiCalib(width, height, P, K_raw, (raw_w, raw_h), R_rect_00, T_cam0_velo, T_velo_imu)


def _fmt(values) -> str:
    # 12 significant digits: scaled values survive a text round trip to ~1e-12.
    return " ".join(f"{float(v):.12e}" for v in np.asarray(values, dtype=np.float64).ravel())


def calib_cam_to_cam_text(calib: KittiCalib) -> str:
    lines = [f"calib_time: {CAM_TO_CAM['calib_time']}", f"corner_dist: {_fmt(CAM_TO_CAM['corner_dist'])}"]
    for cam, c in CAM_TO_CAM["cams"].items():
        lines += [
            f"S_{cam}: {_fmt(calib.raw_size)}",
            f"K_{cam}: {_fmt(calib.K_raw[cam])}",
            f"D_{cam}: {_fmt(c['D'])}",
            f"R_{cam}: {_fmt(c['R'])}",
            f"T_{cam}: {_fmt(c['T'])}",
            f"S_rect_{cam}: {_fmt((calib.width, calib.height))}",
            f"R_rect_{cam}: {_fmt(c['R_rect'])}",
            f"P_rect_{cam}: {_fmt(calib.P_rect[cam])}",
        ]
    return "\n".join(lines) + "\n"


def calib_velo_to_cam_text(calib: KittiCalib) -> str:
    T = calib.T_cam0_velo
    return (f"calib_time: {VELO_TO_CAM['calib_time']}\nR: {_fmt(T[:3, :3])}\nT: {_fmt(T[:3, 3])}\n"
            "delta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n")


def calib_imu_to_velo_text(calib: KittiCalib) -> str:
    T = calib.T_velo_imu
    return f"calib_time: {IMU_TO_VELO['calib_time']}\nR: {_fmt(T[:3, :3])}\nT: {_fmt(T[:3, 3])}\n"
