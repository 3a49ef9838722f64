"""Solid procedural textures (albedo per hit) and the sky.

Each material's albedo is a pure function of the hit's surface coordinates
(`tex`, attached to the mesh) and world position, so every view sees the same
colour at the same surface point. High-frequency octaves fade out where a
pixel's footprint `fp` (metres) cannot resolve them: a camera integrates over
the pixel, so this is what a real image would show, and it keeps the images
free of aliasing that no map could reproduce.
"""
from __future__ import annotations

import numpy as np

from gsmap.synth import materials as M
from gsmap.synth.noise import cell_hash2, fbm2, noise2, noise3

F32 = np.float32


def _att(freq: float | np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Amplitude left of a feature of spatial frequency `freq` (1/m) at footprint fp."""
    return np.clip(1.5 - 2.0 * freq * fp, 0.0, 1.0).astype(F32)


def _bn2(x, y, seed, freq, fp):
    """Band-limited 2D noise in [-0.5, 0.5]; evaluated only where it is not filtered away."""
    a = _att(freq, fp)
    live = np.nonzero(a > 0)[0]
    out = np.zeros(np.shape(x), F32)
    if len(live) == len(a):
        return (noise2(x * freq, y * freq, seed) - F32(0.5)) * a
    if len(live):
        out[live] = (noise2(x[live] * freq, y[live] * freq, seed) - F32(0.5)) * a[live]
    return out


def _bn3(x, y, z, seed, freq, fp):
    a = _att(freq, fp)
    live = np.nonzero(a > 0)[0]
    out = np.zeros(np.shape(x), F32)
    if len(live) == len(a):
        return (noise3(x * freq, y * freq, z * freq, seed) - F32(0.5)) * a
    if len(live):
        out[live] = (noise3(x[live] * freq, y[live] * freq, z[live] * freq, seed) - F32(0.5)) * a[live]
    return out


def _bfbm2(x, y, seed, freq, octaves, fp, lac=2.07):
    tot = np.zeros(np.shape(x), F32)
    amp, norm, f = 1.0, 0.0, freq
    for o in range(octaves):
        tot += F32(amp) * _bn2(x + 13.1 * o, y - 7.7 * o, seed + 31 * o, f, fp)
        norm += amp
        amp *= 0.55
        f *= lac
    return tot / F32(norm)


def _smooth(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return (t * t * (3 - 2 * t)).astype(F32)


def _grey(g: np.ndarray, tint=(1.0, 1.0, 1.0)) -> np.ndarray:
    return g[:, None] * np.asarray(tint, F32)[None, :]


def albedo(mat: np.ndarray, rows: np.ndarray, params: np.ndarray, tex: np.ndarray, pos: np.ndarray, fp: np.ndarray,
           lay) -> np.ndarray:
    """[N,3] albedo in [0,1] for hits with material ids mat [N], parameter row
    indices rows [N] into params [P,16], surface coordinates tex [N,3], world
    positions pos [N,3] and pixel footprints fp [N] (metres)."""
    out = np.empty((len(mat), 3), F32)
    seed = lay.tex_seed
    c = F32(lay.cfg.texture_contrast)
    present = np.nonzero(np.bincount(mat, minlength=1))[0]
    for m in present:
        i = np.nonzero(mat == m)[0] if len(present) > 1 else slice(None)
        fn = _SHADERS.get(int(m))
        if fn is None:
            out[i] = 0.5
            continue
        out[i] = fn(params[rows[i]], tex[i], pos[i], fp[i], seed + 1000 * int(m), c, lay)
    np.clip(out, 0.0, 1.0, out=out)
    return out


def _road(prm, tex, pos, fp, seed, c, lay):
    s, d = tex[:, 0], tex[:, 1]
    g = 0.27 + c * (0.16 * _bfbm2(s, d, seed, 0.07, 3, fp) + 0.3 * _bfbm2(s, d, seed + 1, 1.1, 4, fp))
    grit = 0.5 + _bn2(s, d, seed + 2, 37.0, fp)     # attenuated towards 0.5, where both terms vanish
    g = g + c * (0.2 * _smooth(0.74, 0.84, grit) - 0.09 * _smooth(0.22, 0.1, grit))
    # cracks and tar repairs: thin dark lines and blotches at metre scale (features for matching)
    crack = np.abs(fbm2(s, d, seed + 4, octaves=2, freq=0.3) - 0.5)
    g = g * (1.0 - 0.5 * _att(30.0, fp) * _smooth(0.014, 0.004, crack))
    tar = _smooth(0.6, 0.64, fbm2(s, d, seed + 7, octaves=3, freq=0.45))
    g = g * (1.0 - 0.3 * tar * _att(2.0, fp))
    patch = _smooth(0.62, 0.66, fbm2(s, d, seed + 5, octaves=2, freq=0.05))
    g = g * (1.0 - 0.25 * patch)
    # manhole and drain covers every few tens of metres
    cell = np.floor(s / 17.0)
    hc = cell_hash2(cell, np.floor(d / 3.0), seed + 8)
    cs = (cell + 0.2 + 0.6 * hc) * 17.0
    cd = (np.floor(d / 3.0) + 0.5) * 3.0
    r = np.hypot(s - cs, d - cd)
    cover = (hc > 0.55) & (r < 0.32)
    ring = np.sin(r * 60.0) > 0.3
    g = np.where(cover, np.where(ring, 0.18, 0.3) * (0.8 + 0.4 * hc), g)
    rgb = _grey(g, (1.0, 0.99, 0.96))
    paint = np.zeros(len(s), F32)
    for k, mk in enumerate(lay.markings):
        inside = _smooth(0.5 * mk.width + 0.01, 0.5 * mk.width - 0.01, np.abs(d - mk.d))
        if mk.dash > 0:
            ph = np.mod(s + 2.1 * k, mk.dash + mk.gap)
            inside = inside * _smooth(0.05, 0.0, ph - mk.dash) * _smooth(0.0, 0.05, ph)
        paint = np.maximum(paint, inside)
    for sz in lay.zebras:
        band = _smooth(1.6, 1.5, np.abs(s - sz)) * _smooth(lay.kerb - lay.cfg.parking_width, lay.kerb - lay.cfg.parking_width - 0.1, np.abs(d))
        stripes = _smooth(0.02, 0.0, np.abs(np.mod(d + 50.0, 1.0) - 0.25) - 0.25)
        paint = np.maximum(paint, band * stripes)
    wear = 0.75 + 0.25 * fbm2(s * 3.0, d * 3.0, seed + 6, octaves=2)
    paint = paint * _smooth(0.3, 0.45, wear)
    col = _grey(0.82 * wear)
    return rgb * (1 - paint[:, None]) + col * paint[:, None]


def _kerb(prm, tex, pos, fp, seed, c, lay):
    s, d, z = tex[:, 0], tex[:, 1], tex[:, 2]
    g = 0.58 + c * (0.2 * _bfbm2(s, z + d, seed, 2.0, 3, fp))
    joint = _smooth(0.015, 0.005, np.abs(np.mod(s + 0.5, 1.0) - 0.5)) * _att(30.0, fp)
    return _grey(g * (1 - 0.5 * joint), (1.0, 1.0, 0.97))


def _sidewalk(prm, tex, pos, fp, seed, c, lay):
    s, d = tex[:, 0], tex[:, 1]
    size = 0.4
    row = np.floor(d / size)
    col = np.floor(s / size + 0.5 * np.mod(row, 2))
    h = cell_hash2(col, row, seed)
    g = 0.5 + c * (0.16 * (h - 0.5) + 0.18 * _bfbm2(s, d, seed + 1, 3.0, 3, fp) + 0.1 * _bfbm2(s, d, seed + 2, 0.2, 2, fp))
    fu = np.mod(s / size + 0.5 * np.mod(row, 2), 1.0)
    fv = np.mod(d / size, 1.0)
    edge = np.minimum(np.minimum(fu, 1 - fu), np.minimum(fv, 1 - fv)) * size
    joint = _smooth(0.012, 0.004, edge) * _att(40.0, fp)
    tint = np.stack([np.ones_like(h), 0.97 + 0.03 * h, 0.92 + 0.05 * h], 1)
    return (g * (1 - 0.45 * joint))[:, None] * tint


def _verge(prm, tex, pos, fp, seed, c, lay):
    x, y = pos[:, 0], pos[:, 1]
    n1 = _bfbm2(x, y, seed, 0.15, 3, fp)
    n2 = _bfbm2(x, y, seed + 1, 3.0, 4, fp)
    dry = _smooth(-0.1, 0.2, n1)[:, None]
    green = np.array([0.22, 0.36, 0.12], F32)
    brown = np.array([0.42, 0.37, 0.24], F32)
    base = green * (1 - dry) + brown * dry
    return base * (0.85 + c * 1.1 * n2)[:, None]


def _facade(prm, tex, pos, fp, seed, c, lay):
    u = tex[:, 0] + prm[:, 11]
    z = tex[:, 1]
    face = tex[:, 2]
    bseed = (prm[:, 14].astype(np.int64) % 100000).astype(np.int32)
    base = prm[:, 0:3]
    style = prm[:, 3]
    floor_h, spacing, win_w, win_h = prm[:, 4], prm[:, 5], prm[:, 6], prm[:, 7]
    height = prm[:, 15]
    n = len(u)
    stain = _bfbm2(u + bseed, z, seed, 0.35, 3, fp)
    grain = _bfbm2(u + bseed, z, seed + 1, 6.0, 2, fp, lac=2.9)
    g = 1.0 + c * (0.35 * stain + 0.25 * grain)
    # bricks (only on brick facades)
    mortar = np.zeros(n, F32)
    kb = np.nonzero(style == 1)[0]
    if len(kb):
        bh, bl = 0.075, 0.25
        ub, zb, fb = u[kb], z[kb], fp[kb]
        row = np.floor(zb / bh)
        shift = 0.5 * np.mod(row, 2)
        col = np.floor(ub / bl + shift)
        rnd = cell_hash2(col + bseed[kb], row, seed + 2)
        fz = zb / bh - row
        fu = ub / bl + shift - col
        mortar[kb] = np.maximum(_smooth(0.16, 0.08, fz), _smooth(0.05, 0.02, fu)) * _att(1.0 / bh, fb)
        g[kb] *= 1 + 0.35 * (rnd - 0.5) * _att(1.0 / bl, fb)
    # concrete panels
    kp = np.nonzero(style == 2)[0]
    if len(kp):
        up, zp, ph = u[kp] / 1.5, z[kp], floor_h[kp] * 0.5
        pu, pz = np.mod(up, 1.0), np.mod(zp / ph, 1.0)
        pj = np.maximum(_smooth(0.02, 0.005, np.minimum(pu, 1 - pu)), _smooth(0.03, 0.01, np.minimum(pz, 1 - pz)))
        pr = cell_hash2(np.floor(up) + bseed[kp], np.floor(zp / ph), seed + 3)
        g[kp] *= 1 + 0.12 * (pr - 0.5) - 0.35 * pj * _att(20.0, fp[kp])
    dirt = 1.0 - 0.3 * np.exp(-z / 0.7) * (0.5 + noise2(u * 2.0, z * 2.0, seed + 4))
    # a cornice band at every floor line and streaks of rain under the windows
    fl = np.mod(z, floor_h)
    g = g * (1.0 - 0.22 * _smooth(0.14, 0.1, fl) * _att(8.0, fp) + 0.12 * _smooth(0.2, 0.14, np.abs(fl - 0.17)))
    streak = _smooth(0.55, 0.8, noise2(u * 6.0 + bseed, z * 0.4, seed + 9)) * _att(6.0, fp)
    g = g * (1.0 - 0.18 * streak)
    rgb = base * (g * dirt)[:, None]
    rgb = rgb * (1 - mortar)[:, None] + mortar[:, None] * np.array([0.72, 0.7, 0.66], F32)
    # windows
    wc = np.floor(u / spacing)
    wf = np.floor(z / floor_h)
    wu = (u / spacing - wc - 0.5) * spacing            # metres from the window column centre
    wz = z - wf * floor_h
    wall = face < 4
    ground = wf == 0
    hr = cell_hash2(wc + bseed, wf, seed + 5)
    half_w = np.where(ground, 0.42 * spacing, 0.5 * win_w)
    z_lo = np.where(ground, 0.45, prm[:, 12] * floor_h)
    z_hi = np.where(ground, np.minimum(2.6, floor_h - 0.25), np.minimum(z_lo + win_h, floor_h - 0.2))
    door = ground & (hr < 0.22)
    z_lo = np.where(door, 0.0, z_lo)
    half_w = np.where(door, np.minimum(0.55, half_w), half_w)
    top_ok = z < height - 0.9
    inside = wall & top_ok & (np.abs(wu) < half_w) & (wz > z_lo) & (wz < z_hi)
    frame_w = 0.07
    inner = inside & (np.abs(wu) < half_w - frame_w) & (wz > z_lo + frame_w) & (wz < z_hi - frame_w)
    k = np.nonzero(inside)[0]
    if len(k):
        fr_col = np.where(prm[k, 13:14] > 0.5, np.array([[0.85, 0.85, 0.82]], F32), np.array([[0.22, 0.2, 0.18]], F32))
        rgb[k] = fr_col
        kk = np.nonzero(inner)[0]
        h = hr[kk]
        tint = prm[kk, 8:11]
        rel = (wz[kk] - z_lo[kk]) / np.maximum(z_hi[kk] - z_lo[kk], 0.1)
        glass = tint * (0.5 + 1.2 * h)[:, None] + (0.12 * rel)[:, None]
        refl = noise2(u[kk] * 1.3 + bseed[kk], z[kk] * 0.7, seed + 6)
        glass = glass + (0.12 * refl)[:, None]
        curtain = (h > 0.55) & (rel > 0.45 + 0.3 * cell_hash2(wc[kk], wf[kk] + 7, seed + 7))
        ccol = np.stack([0.75 + 0.2 * h, 0.68 + 0.1 * h, 0.55 + 0.15 * (1 - h)], 1).astype(F32)
        glass = np.where(curtain[:, None], ccol * (0.8 + 0.2 * noise2(u[kk] * 8, z[kk] * 8, seed + 8))[:, None], glass)
        lit = h > 0.93
        glass = np.where(lit[:, None], np.array([[0.95, 0.85, 0.55]], F32), glass)
        dk = door[kk]
        glass = np.where(dk[:, None], (np.array([[0.35, 0.22, 0.12]], F32) * (0.6 + h[:, None])), glass)
        mull = (np.abs(wu[kk]) < 0.025) & (hr[kk] > 0.3) & ~dk
        glass = np.where(mull[:, None], fr_col[np.searchsorted(k, kk)], glass)
        rgb[kk] = glass
    return rgb


def _roof(prm, tex, pos, fp, seed, c, lay):
    x, y = pos[:, 0], pos[:, 1]
    return prm[:, 0:3] * (0.85 + 0.3 * _bfbm2(x, y, seed, 1.0, 3, fp))[:, None]


def _bark(prm, tex, pos, fp, seed, c, lay):
    x, y, z = pos[:, 0], pos[:, 1], pos[:, 2]
    n = _bn3(x, y, z * 0.15, seed, 9.0, fp) + 0.5 * _bn3(x, y, z, seed + 1, 3.0, fp)
    return prm[:, 0:3] * (0.9 + 1.1 * n)[:, None]


def _foliage(prm, tex, pos, fp, seed, c, lay):
    x, y, z = pos[:, 0], pos[:, 1], pos[:, 2]
    n1 = _bn3(x, y, z, seed, 1.3, fp)
    n2 = _bn3(x, y, z, seed + 1, 4.5, fp)
    n3 = _bn3(x, y, z, seed + 2, 13.0, fp)
    g = 0.85 + 0.7 * n1 + 0.8 * n2 + 0.9 * n3
    hue = np.clip(0.5 + n1 * 1.5, 0, 1)[:, None]
    col = prm[:, 0:3] * (1 - hue) + prm[:, 0:3] * np.array([1.25, 1.1, 0.6], F32) * hue
    return col * np.maximum(g, 0.15)[:, None]


def _metal(prm, tex, pos, fp, seed, c, lay):
    x, y, z = pos[:, 0], pos[:, 1], pos[:, 2]
    base = np.where(prm[:, 0:1] > 0, prm[:, 0:3], np.array([[0.55, 0.56, 0.58]], F32))
    return base * (0.9 + 0.4 * _bn3(x, y, z, seed, 4.0, fp))[:, None]


def _sign(prm, tex, pos, fp, seed, c, lay):
    kind = prm[:, 0]
    y, z = tex[:, 1], tex[:, 2] - prm[:, 3]
    half = 0.5 * prm[:, 4]
    r = np.sqrt(y * y + z * z) / half
    box = np.maximum(np.abs(y), np.abs(z)) / half
    diamond = (np.abs(y) + np.abs(z)) / half
    rgb = np.full((len(y), 3), 0.6, F32)
    white, red, blue, yellow, black = (np.array(v, F32) for v in ([0.92] * 3, [0.75, 0.08, 0.08], [0.08, 0.25, 0.65],
                                                                  [0.9, 0.75, 0.1], [0.08] * 3))
    k0, k1, k2, k3 = kind == 0, kind == 1, kind == 2, kind == 3
    rgb[k0] = np.where((r[k0] < 0.7)[:, None], white, np.where((r[k0] < 0.98)[:, None], red, 0.6))
    arrow = (np.abs(y) < 0.12 * half) & (z < 0.5 * half) | ((np.abs(y) < 0.5 * half - np.abs(z - 0.4 * half)) & (z > 0.1 * half))
    rgb[k1] = np.where(arrow[k1, None], white, blue)
    rgb[k2] = np.where((diamond[k2] < 0.7)[:, None], yellow, np.where((diamond[k2] < 0.95)[:, None], black, 0.6))
    bars = cell_hash2(np.floor(y / (0.08 * half)), np.floor(z / (0.2 * half)), seed) > 0.5
    rgb[k3] = np.where((bars[k3] & (box[k3] < 0.8))[:, None], black, white)
    return rgb


def _paint(prm, tex, pos, fp, seed, c, lay):
    x, y, z = tex[:, 0], tex[:, 1], tex[:, 2]
    n = _bn3(x, y, z, seed + int(1e3 * 0), 2.5, fp)
    sill = np.where(z < 0.4, 0.45, 1.0)
    rgb = prm[:, 0:3] * ((0.95 + 0.25 * n) * sill)[:, None]
    # number plates front and back
    l = prm[:, 4]
    plate = (np.abs(y) < 0.26) & (np.abs(z - 0.45) < 0.06) & (np.abs(x) > 0.5 * l - 0.03) & (l > 0)
    rgb[plate] = np.array([0.9, 0.9, 0.85], F32)
    return rgb


def _glass(prm, tex, pos, fp, seed, c, lay):
    x, y, z = tex[:, 0], tex[:, 1], tex[:, 2]
    g = 0.1 + 0.05 * z + 0.25 * np.clip(_bn3(x, y, z, seed, 1.5, fp) + 0.2, 0, 1)
    return _grey(g, (0.9, 1.0, 1.15))


def _tyre(prm, tex, pos, fp, seed, c, lay):
    return _grey(0.06 + 0.04 * (noise3(tex[:, 0] * 9, tex[:, 1] * 9, tex[:, 2] * 9, seed)))


def _cloth(prm, tex, pos, fp, seed, c, lay):
    x, y, z = tex[:, 0], tex[:, 1], tex[:, 2]
    return prm[:, 0:3] * (0.85 + 0.5 * _bn3(x, y, z, seed, 7.0, fp) + 0.3 * _bn3(x, y, z, seed + 1, 2.0, fp))[:, None]


def _skin(prm, tex, pos, fp, seed, c, lay):
    return prm[:, 0:3] * (0.95 + 0.1 * noise3(tex[:, 0] * 5, tex[:, 1] * 5, tex[:, 2] * 5, seed))[:, None]


def _lamp(prm, tex, pos, fp, seed, c, lay):
    return np.where(prm[:, 0:1] > 0, prm[:, 0:3], 0.9).astype(F32)


_SHADERS = {
    M.ROAD: _road, M.KERB: _kerb, M.SIDEWALK: _sidewalk, M.VERGE: _verge, M.FACADE: _facade, M.ROOF: _roof,
    M.BARK: _bark, M.FOLIAGE: _foliage, M.METAL: _metal, M.SIGN: _sign, M.PAINT: _paint, M.GLASS: _glass,
    M.TYRE: _tyre, M.CLOTH: _cloth, M.SKIN: _skin, M.LAMP: _lamp,
}


def sky(dirs: np.ndarray, sun: np.ndarray, seed: int, fp_angle: float) -> np.ndarray:
    """[N,3] sky colour for unit directions dirs [N,3] (G frame, z up): a
    horizon-to-zenith gradient, a sun glow and clouds on a plane 800 m up.
    It depends on the direction only (a sky at infinity)."""
    dz = dirs[:, 2].astype(F32)
    t = np.clip(dz / 0.6, 0.0, 1.0) ** 0.7
    horizon = np.array([0.80, 0.85, 0.90], F32)
    zenith = np.array([0.30, 0.50, 0.82], F32)
    rgb = horizon * (1 - t[:, None]) + zenith * t[:, None]
    s = sun.astype(F32)
    cos_sun = np.clip(dirs[:, 0] * s[0] + dirs[:, 1] * s[1] + dirs[:, 2] * s[2], -1.0, 1.0)
    rgb = rgb + (0.35 * np.exp((cos_sun - 1.0) * 40.0))[:, None] * np.array([1.0, 0.95, 0.8], F32)
    up = dz > 0.005
    k = np.nonzero(up)[0]
    if len(k):
        h = 800.0 / (dz[k] + 0.08)
        px, py = dirs[k, 0] * h, dirs[k, 1] * h
        fp = h * fp_angle
        cov = 0.5 + _bfbm2(px / 300.0, py / 300.0, seed, 1.0, 5, fp / 300.0)
        cloud = _smooth(0.45, 0.75, cov) * np.clip(dz[k] * 8.0, 0.0, 1.0)
        shade = 0.85 + 0.15 * _smooth(0.5, 0.9, cov)
        ccol = np.array([0.93, 0.93, 0.95], F32) * shade[:, None]
        rgb[k] = rgb[k] * (1 - cloud[:, None]) + ccol * cloud[:, None]
    rgb[~up] = rgb[~up] * 0.92
    return np.clip(rgb, 0.0, 1.0)
