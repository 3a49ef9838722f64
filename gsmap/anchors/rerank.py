"""Geometric re-ranking of a global-descriptor shortlist (retrieval's second stage).

VLAD ranks whole-image appearance. On weakly textured roads (the highway preset:
~200 SIFT keypoints per image) anchors 4 m apart look alike, and the anchor
closest to the query can sit at VLAD rank 10-15. So the shortlist is verified
with the anchors' cached local features, as hloc users expect:

1. mutual nearest neighbours with Lowe's ratio test between the query's
   strongest `max_keypoints` keypoints and each candidate's (one matrix product
   over the whole shortlist);
2. the `pool` candidates with most matches lift their matched keypoints with
   their depth into the map's world frame (shared by all anchors) and one
   PnP-RANSAC over the pooled 2D-3D matches gives a coarse query pose. Pooling
   matters on the highway, where no single anchor has enough matches for a
   pose but five together do;
3. with a trusted pose (>= `min_inliers` inliers, within `max_pose_offset_m` of
   a supporting anchor) the anchors are ranked by viewpoint distance to it:
   position first, heading to break ties, anchors looking more than
   `max_heading_deg` away left out. They come from the position KD-tree, so the
   closest anchor is returned even if VLAD did not shortlist it. Without a
   trusted pose the shortlist is ordered by match count (VLAD score breaks ties).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class RerankConfig:
    shortlist: int = 20          # VLAD candidates verified (10 lost a highway query of the drives' own 8)
    max_keypoints: int = 512     # strongest keypoints per image used for matching (cost ~ shortlist x this^2)
    ratio: float = 0.8           # Lowe's ratio test
    pool: int = 5                # candidates with most matches pooled into one PnP
    min_matches: int = 4         # a candidate needs this many matches to join the pool
    min_inliers: int = 10        # pooled PnP inliers needed to trust the coarse pose
    ransac_px: float = 5.0       # a coarse pose suffices; 3 px lost 2 of 120 highway queries (bench/anchors.py)
    ransac_trials: int = 1000
    max_pose_offset_m: float = 10.0   # a pose farther than this from every pooled anchor is not trusted
    max_heading_deg: float = 20.0     # anchors looking farther away than this are not ranked by the pose


@dataclass
class Reranked:
    """Outcome of re-ranking: anchor ids [<=k] best first, and how they were ordered."""

    ids: list[int]
    matches: dict[int, int] = field(default_factory=dict)   # anchor id -> mutual ratio matches
    T_world_cam: np.ndarray | None = None                    # coarse query pose [4,4] if trusted
    pose_inliers: int = 0
    method: str = "matches"                                  # "pose" or "matches"


def strongest(features, n: int):
    """The n highest-scoring keypoints of a Features (all of them if it has fewer)."""
    if len(features) <= n:
        return features
    return features.subset(np.sort(np.argsort(-features.scores, kind="stable")[:n]))


def _as_float(desc: np.ndarray) -> np.ndarray:
    d = np.asarray(desc)
    if d.dtype == np.uint8:  # binary descriptors: squared L2 on the bits = Hamming distance
        d = np.unpackbits(d, axis=1)
    return np.ascontiguousarray(d, dtype=np.float32)


def mutual_ratio_matches(query_desc: np.ndarray, candidate_descs: list[np.ndarray],
                         ratio: float = 0.8) -> list[tuple[np.ndarray, np.ndarray]]:
    """Matches of query descriptors [Nq,D] to each candidate's [Ni,D]: pairs of index
    arrays (query, candidate), kept where the nearest neighbour passes the ratio test
    (d1 < ratio * d2) and is mutual.

    One matrix product over all candidates, padded to a common width so that the
    nearest, second-nearest and reverse searches run on one [Nq, S, Nmax] array."""
    q = _as_float(query_desc)
    cands = [_as_float(c) for c in candidate_descs]
    S = len(cands)
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64))
    width = max([len(c) for c in cands], default=0)
    if len(q) == 0 or width < 2:
        return [empty for _ in cands]
    C = np.zeros((S, width, q.shape[1]), np.float32)
    for j, c in enumerate(cands):
        C[j, :len(c)] = c
    cn = (C * C).sum(2)                                         # [S, W]
    for j, c in enumerate(cands):
        cn[j, len(c):] = np.inf                                 # padding is never a neighbour
    # squared L2 distances |q|^2 + |c|^2 - 2 q.c, in place: [Nq, S, W]
    G = (q @ C.reshape(-1, q.shape[1]).T).reshape(len(q), S, width)
    G *= -2.0
    G += cn[None]
    G += (q * q).sum(1)[:, None, None]
    nn = G.argmin(2)                                            # [Nq, S]
    d1 = np.take_along_axis(G, nn[..., None], 2)[..., 0]
    # mutual: the match is also the nearest query of its candidate point
    # (a min over rows is fast; an argmin over axis 0 is not)
    col_min = G.min(0)                                          # [S, W]
    mutual = d1 <= np.take_along_axis(col_min.T, nn, 0)
    np.put_along_axis(G, nn[..., None], np.inf, 2)
    d2 = G.min(2)
    ok = mutual & (np.sqrt(np.maximum(d1, 0.0)) < ratio * np.sqrt(np.maximum(d2, 0.0)))   # [Nq, S]
    out = []
    for j, c in enumerate(cands):
        if len(c) < 2:
            out.append(empty)
            continue
        iq = np.flatnonzero(ok[:, j])
        out.append((iq.astype(np.int64), nn[iq, j].astype(np.int64)))
    return out


def viewpoint_order(T_world_cam: np.ndarray, centres: np.ndarray, axes: np.ndarray, ids: np.ndarray,
                    max_heading_deg: float) -> np.ndarray:
    """ids [M] of anchors (centres [N,3], optical axes [N,3] in world) sorted by distance
    to the camera T_world_cam (to the centimetre), then by heading difference; anchors
    whose optical axis is more than max_heading_deg off are dropped."""
    ids = np.asarray(ids, np.int64)
    c, f = T_world_cam[:3, 3], T_world_cam[:3, 2]
    dist = np.linalg.norm(centres[ids] - c, axis=1)
    head = np.degrees(np.arccos(np.clip(axes[ids] @ f, -1.0, 1.0)))
    keep = head <= max_heading_deg
    ids, dist, head = ids[keep], dist[keep], head[keep]
    return ids[np.lexsort((ids, head, np.round(dist, 2)))]


def pooled_pose(query_kp: np.ndarray, pool: list[tuple[object, np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
                K_q: np.ndarray, size_q: tuple[int, int], cfg: RerankConfig):
    """One PnP over the lifted matches of several anchors.

    query_kp [Nq,2]; pool: (anchor entry, anchor keypoints [Na,2], depth [H,W],
    query idx [M], anchor idx [M]) per candidate. Returns (T_world_cam [4,4] or None, inliers).
    """
    from gsmap.geometry import invert_T
    from gsmap.reloc.lifting import lift_keypoints
    from gsmap.reloc.pnp import estimate_pose_pnp

    p2, p3 = [], []
    for a, kp_a, depth, iq, ia in pool:
        pts, valid = lift_keypoints(kp_a[ia], depth, a.K, a.T_world_cam)
        p2.append(query_kp[iq][valid])
        p3.append(pts[valid])
    if sum(len(p) for p in p2) < cfg.min_inliers:
        return None, 0
    res = estimate_pose_pnp(np.concatenate(p2), np.concatenate(p3), K_q, size_q[0], size_q[1],
                            max_error_px=cfg.ransac_px, min_inliers=cfg.min_inliers, refine=False,
                            max_ransac_trials=cfg.ransac_trials)
    if not res.success:
        return None, int(res.num_inliers)
    T = invert_T(res.T_cam_world)
    near = min(float(np.linalg.norm(a.centre - T[:3, 3])) for a, *_ in pool)
    if near > cfg.max_pose_offset_m:
        return None, int(res.num_inliers)
    return T, int(res.num_inliers)


def rerank(lib, query_features, shortlist: list[tuple[int, float]], k: int, *, extractor: str,
           K_q: np.ndarray, allowed=None, cfg: RerankConfig = RerankConfig()) -> Reranked:
    """Re-order a VLAD shortlist [(anchor id, score)] of AnchorLibrary `lib` by geometric
    verification against the query's Features (keypoints in the image of intrinsics K_q).
    `allowed(ids [M]) -> bool [M]` restricts what may be returned (e.g. a prior radius)."""
    if not shortlist:
        return Reranked([])
    ids = [i for i, _ in shortlist]
    vlad_rank = {i: r for r, i in enumerate(ids)}
    fq = strongest(query_features, cfg.max_keypoints)
    fa = [strongest(lib.features(extractor, lib.anchors[i].name), cfg.max_keypoints) for i in ids]
    dims = {f.descriptors.shape[1] for f in fa if len(f)}
    if len(fq) and dims and dims != {fq.descriptors.shape[1]}:
        from gsmap.errors import InputError

        raise InputError(f"query descriptors are {fq.descriptors.shape[1]}-d but the anchors' {extractor!r} features "
                         f"are {'/'.join(map(str, sorted(dims)))}-d", lib.mpath,
                         hint=f"re-rank with {extractor!r} query features")
    m = mutual_ratio_matches(fq.descriptors, [f.descriptors for f in fa], cfg.ratio)
    n_matches = {i: len(mm[0]) for i, mm in zip(ids, m)}
    by_matches = sorted(ids, key=lambda i: (-n_matches[i], vlad_rank[i]))

    pool = []
    for i in by_matches[:cfg.pool]:
        if n_matches[i] < cfg.min_matches:
            break
        j = vlad_rank[i]
        a = lib.anchors[i]
        pool.append((a, fa[j].keypoints, lib.depth(a.name), m[j][0], m[j][1]))
    T, inliers = pooled_pose(fq.keypoints, pool, K_q, fq.image_size, cfg) if pool else (None, 0)
    if T is None:
        return Reranked(by_matches[:k], n_matches, None, inliers, "matches")

    n_near = min(len(lib), max(8 * k, len(ids)))
    _, near = lib.positions.nearest(T[:3, 3], n_near)
    if allowed is not None:
        near = near[allowed(near)]
    order = viewpoint_order(T, lib.positions.centres, lib.optical_axes, near, cfg.max_heading_deg)
    out = [int(i) for i in order[:k]]
    # fill up (few anchors with a similar heading nearby) with the best-verified ones
    taken = set(out)
    out += [i for i in by_matches if i not in taken][:k - len(out)]
    return Reranked(out, n_matches, T, inliers, "pose")
