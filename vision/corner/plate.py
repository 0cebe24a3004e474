"""The plate score: is the inside of a corner a diffuser plate's texture-less surface?

Image frame: x right, y down, pixels; a positive angle turns +x toward +y.

Physics.  A diffuser plate is a thick diffusing sheet: it has no texture of its own and
shows what lies under it only through its diffusion (blurred over tens of pixels).  A film
is thin: it shows its own texture (prism lines, dots, speckle, mottle) and the edges of
what lies under it sharply.  So at the scales of a few pixels the inside of a plate corner
is *sensor noise and nothing else*, while a film's inside has energy there above the noise.

Measure.  The interior region (between the arms, from a margin past the edges' blur to
the depth taught from the surface ROI) is read from the image's pyramid (2x2 averaging,
float; white noise stays white with sigma / 2**k at level k) by nearest-neighbour sampling
in the arms' frame (interpolation would filter the noise).  The noise sigma is the
region's own (Immerkaer's operator at level 0, blind to edges and one-directional texture;
right for signal-dependent noise).  Tests, each a ratio to what is allowed
(:func:`decide`): the region's sigma against the image's (a fine texture; a clipped
inside), the Laplacian energy at 2 and 4 px over the region and in its worst 4 x 4 block,
the worst block's coherence (one-directional structure: an edge seen through a film), the
strongest spectral peak (a periodic texture, even below the noise), and the energy at 8 px
in the median block of a region twice as deep (a faint cloudiness everywhere).  The
allowances are the estimates' own spread plus the taught plate's own texture by the same
measure; the score is blind to the plate's gray level, the gain and the contrast's sign.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

LEVELS = 4
BLOCKS = 4
MIN_BLOCK_PX = 8   # a block's side at a level must be this many pixels for its energy to count
_LAP = np.array([[0, 1, 0], [1, -4, 1], [0, 1, 0]], np.float32)
_LAP_GAIN = 20.0   # sum of squares of the Laplacian kernel: its response to unit white noise
_IMM = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)


def _polygon(model, x: float, y: float, angle_deg: float, near_px: float, far_px: float):
    """The interior region's corners in the image (4, 2) and its arm frame (origin, e1, e2)."""
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    R = np.array([[c, -s], [s, c]])
    if model.has_arms:
        o, e1, e2, _ = model.arm_frame()
    else:  # first-release model: the surface rectangle
        r = np.asarray(model.surface_rect, np.float64)
        o, e1, e2 = np.array([r[0], r[1]]), np.array([1.0, 0.0]), np.array([0.0, 1.0])
        near_px, far_px = 0.0, float(min(r[2] - r[0], r[3] - r[1]))
    t = np.array([x, y])
    O, E1, E2 = t + R @ o, R @ e1, R @ e2
    quad = np.array([O + near_px * E1 + near_px * E2, O + far_px * E1 + near_px * E2,
                     O + far_px * E1 + far_px * E2, O + near_px * E1 + far_px * E2])
    return quad, O, E1, E2


def pyramid(gray: np.ndarray, levels: int = LEVELS) -> list[np.ndarray]:
    """Levels 0..levels-1 of ``gray`` by 2x2 area averaging (white noise stays white, sigma / 2**k).

    Level 0 is the image; the others are float32: rounding them to 8 bits would add a
    quantisation noise (1/12 gray**2) larger than the sensor noise left at level 3."""
    pyr = [gray]
    g = gray
    for _ in range(levels - 1):
        h, w = (g.shape[0] // 2) * 2, (g.shape[1] // 2) * 2
        src = g[:h, :w] if g.dtype == np.float32 else g[:h, :w].astype(np.float32)
        g = cv2.resize(src, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        pyr.append(g)
    return pyr


def region_energy(pyr, origin, e1, e2, a0: float, a1: float, levels, want_sigma: bool = False,
                  want_coherence: bool = True):
    """Laplacian energy of the region ``origin + a e1 + b e2`` (a, b in [a0, a1], image pixels)
    at the given levels of the image's pyramid, over the region and per block.

    The region is read at each level in its own frame by nearest-neighbour sampling: every
    sample is one pixel of that level, so white noise stays white (interpolation would
    smooth it).  Blocks: up to 4 x 4, at least MIN_BLOCK_PX level pixels on a side.

    Returns
    -------
    dict with, per level in ``levels``: ``energy`` (mean squared Laplacian, gray**2),
    ``blocks`` (1-D array, NaN where a block is mostly outside the image), ``count``
    (samples); and ``inside`` (share of the region in the image, at the first level),
    ``sigma_local`` (Immerkaer's noise sigma at level 0, when asked).
    """
    origin = np.asarray(origin, np.float64)
    out = {"energy": {}, "blocks": {}, "count": {}, "inside": 0.0, "sigma_local": math.nan}
    first = True
    for k in levels:
        if k >= len(pyr):
            break
        f = 2.0 ** k
        n = int((a1 - a0) // f)
        nbs = min(max(n // MIN_BLOCK_PX, 1), BLOCKS)   # plain ints: np.clip on a scalar is slow
        n = n // nbs * nbs
        if n < 6:
            break
        img = pyr[k]
        # patch pixel (j, i) -> arm coords (a0 + (j + .5) f, a0 + (i + .5) f) -> image point
        # P -> level-k pixel (P + .5) / f - .5: one patch pixel is one level-k pixel
        t = (origin + (a0 + 0.5 * f) * (e1 + e2) + 0.5) / f - 0.5
        M = np.array([[e1[0], e2[0], t[0]], [e1[1], e2[1], t[1]]])
        patch = cv2.warpAffine(img, M.astype(np.float32), (n, n),
                               flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_REPLICATE).astype(np.float32, copy=False)
        h, w = img.shape
        # the patch's four corners in the level image (plain floats: tiny numpy arrays are slow)
        m00, m01, m02, m10, m11, m12 = M.ravel().tolist()
        r = n - 1
        cqx = (m02, r * m00 + m02, r * m01 + m02, r * m00 + r * m01 + m02)
        cqy = (m12, r * m10 + m12, r * m11 + m12, r * m10 + r * m11 + m12)
        whole = min(cqx) > 0.5 and max(cqx) < w - 1.5 and min(cqy) > 0.5 and max(cqy) < h - 1.5
        if whole:
            ok = np.ones((n, n), np.float32)
        else:
            jj = np.arange(n, dtype=np.float32)
            qx = M[0, 0] * jj[None, :] + M[0, 1] * jj[:, None] + M[0, 2]
            qy = M[1, 0] * jj[None, :] + M[1, 1] * jj[:, None] + M[1, 2]
            ok = ((qx > 0.5) & (qx < w - 1.5) & (qy > 0.5) & (qy < h - 1.5)).astype(np.float32)
        if first:
            out["inside"] = float(ok.mean())
            first = False
        ok[0, :] = ok[-1, :] = ok[:, 0] = ok[:, -1] = 0     # the Laplacian needs its neighbours
        cnt = float(ok.sum())
        if cnt < 16:
            continue
        lap = cv2.filter2D(patch, cv2.CV_32F, _LAP)
        e2_ = lap * lap
        if whole:            # ok is 1 but on the border: the same numbers as e2_ * ok
            e2_[0, :] = e2_[-1, :] = e2_[:, 0] = e2_[:, -1] = 0.0
        else:
            e2_ *= ok
        out["energy"][k] = float(e2_.sum(dtype=np.float64) / cnt)
        out["count"][k] = cnt
        if want_sigma and k == 0:
            imm = np.abs(cv2.filter2D(patch, cv2.CV_32F, _IMM)) * ok
            out["sigma_local"] = float(imm.sum(dtype=np.float64) / cnt) * math.sqrt(math.pi / 2.0) / 6.0
        q = n // nbs
        bc = ok.reshape(nbs, q, nbs, q).sum((1, 3), dtype=np.float64)
        be = e2_.reshape(nbs, q, nbs, q).sum((1, 3), dtype=np.float64)
        out["blocks"][k] = np.where(bc >= 0.5 * q * q, be / np.maximum(bc, 1.0), np.nan).ravel()
        if k in COHERENT and nbs > 1 and want_coherence:
            out.setdefault("coherence", {})[k] = _block_coherence(patch, ok, nbs, q)
    return out


def spectral_peak(pyr, origin, e1, e2, a0: float, a1: float, size_max: int = 128,
                  level: int = 1) -> float:
    """How far the strongest narrow peak of the region's power spectrum stands above the
    spectrum around it (ratio to the 5 x 5 median of its neighbourhood), read at pyramid
    ``level`` (periods of 2 to size / 3 level pixels: 4 to 85 px at level 1 and size 128);
    NaN for a region smaller than 32 level pixels.

    A periodic texture (prism lines, a dot grid) puts its energy into a few frequencies:
    hundreds of times the noise there, while over a whole band it may add only a little.
    White noise gives ratios of about 10 at most; a diffuser shows no periodic pattern
    (its diffusion erases the pitch of anything under it).  What a diffuser does show, an
    edge under it diffused into a ramp, puts its energy on a line through zero frequency,
    falling with the frequency: the 5 x 5 median beside that line is the noise, so a peak
    must also stand above the geometric mean of the spectrum RADIAL_STEP bins nearer zero
    and farther out in its own direction (a power law's or a Gaussian's falling line does
    not; a periodic texture's peak does, also where its lines run along an edge and its
    peak lies on that edge's line)."""
    f = 2.0 ** level
    n = int((a1 - a0) / f)
    size = 1 << int(math.floor(math.log2(max(min(n, size_max), 1))))
    if size < 32 or level >= len(pyr):
        return math.nan
    img = pyr[level]
    t = (origin + (a0 + 0.5 * f) * (e1 + e2) + 0.5) / f - 0.5
    M = np.array([[e1[0], e2[0], t[0]], [e1[1], e2[1], t[1]]], np.float32)
    patch = cv2.warpAffine(img, M, (size, size), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    w, use, inner, outer = _spectral_tools(size)
    patch -= float(patch.mean())
    dft = cv2.dft(patch * w, flags=cv2.DFT_COMPLEX_OUTPUT)
    spec = np.fft.fftshift(dft[..., 0] ** 2 + dft[..., 1] ** 2)
    flat = spec.ravel()              # flat indices (the masks' row-major order): cheaper gathers
    s_use = flat.take(use)
    local = np.maximum(cv2.medianBlur(spec, 5).ravel().take(use), np.sqrt(flat.take(inner) * flat.take(outer)))
    ratio = s_use / np.maximum(local, 1e-6 * float(spec.mean()) + 1e-12)
    return float(ratio.max())


@functools.lru_cache(maxsize=4)
def _spectral_tools(size: int):
    """(2-D Hann window, flat indices of the frequencies searched: periods 2 to size / 3 px,
    one half-plane, and for each of them the flat indices of the frequencies RADIAL_STEP bins
    nearer zero and farther out in the same direction) for a size x size spectrum (zero
    frequency at the centre)."""
    h = np.hanning(size).astype(np.float32)
    yy, xx = np.mgrid[0:size, 0:size]
    c = size // 2
    r = np.hypot(xx - c, yy - c)
    use = (r >= 3.0) & ((yy > c) | ((yy == c) & (xx > c)))
    def along(dr):
        f = np.maximum(r[use] + dr, 1.0) / r[use]
        yi = np.clip(np.rint(c + (yy[use] - c) * f), 0, size - 1).astype(int)
        xi = np.clip(np.rint(c + (xx[use] - c) * f), 0, size - 1).astype(int)
        return yi * size + xi
    # as flat indices into the (size, size) spectrum
    return np.outer(h, h), np.flatnonzero(use), along(-RADIAL_STEP), along(RADIAL_STEP)


def _block_coherence(patch, ok, nbs: int, q: int) -> np.ndarray:
    """Per block, how much of the band-passed gradient energy has one direction:
    (l1 - l2) / (l1 + l2) of the structure tensor of the gradients of ``patch`` minus its
    blur (sigma 1.5 level pixels: ramps and what is diffused are taken out).  Noise gives
    about 2 / sqrt(samples); an edge or a line across the block (a thing seen sharply
    through a thin film, a prism line) gives up to 1."""
    hp = patch - cv2.GaussianBlur(patch, (0, 0), 1.5, borderType=cv2.BORDER_REPLICATE)
    gx = cv2.Sobel(hp, cv2.CV_32F, 1, 0, ksize=3) * ok
    gy = cv2.Sobel(hp, cv2.CV_32F, 0, 1, ksize=3) * ok
    n = nbs * q
    sxx = (gx * gx)[:n, :n].reshape(nbs, q, nbs, q).sum((1, 3), dtype=np.float64)
    syy = (gy * gy)[:n, :n].reshape(nbs, q, nbs, q).sum((1, 3), dtype=np.float64)
    sxy = (gx * gy)[:n, :n].reshape(nbs, q, nbs, q).sum((1, 3), dtype=np.float64)
    tr = sxx + syy
    return (np.sqrt((sxx - syy) ** 2 + 4 * sxy * sxy) / np.maximum(tr, 1e-9)).ravel()


COHERENT = (1, 2)    # levels whose blocks are tested for one-directional structure
FINE = (0, 1, 2)     # 1-4 px: a plate is its noise there, nothing else
COARSE = (3,)        # 8 px: a plate's own cloudiness and what lies under it, diffused
MIN_COARSE_FAR_PX = 100.0   # the coarse test needs an interior taught at least this deep
COARSE_NEAR_PX = 32.0   # the coarse region starts this far beyond the fine one (the edge's reach)
RADIAL_STEP = 3.0   # bins: beyond the Hann window's main lobe (2 bins)
PEAK_RATIO = 40.0    # a spectral peak this many times its surroundings: a periodic texture
COHERENCE_NOISE = 4.0    # the coherence of noise's blocks stays below this / sqrt(samples)
COHERENCE_MARGIN = 0.1   # and the taught plate's worst block's, plus this
QUIET_FACTOR = 0.4   # a region's noise below this share of the image's: clipped or smoothed
SHOT_FACTOR = 1.6    # a region's noise may be this much above the image's (shot noise, bright plate)
ZERO_AT = 3.0        # a region with this many times the allowed energy somewhere scores 0


def _tolerance(n: float, k: int) -> float:
    """Allowed relative excess of an energy estimated from ``n`` samples at level ``k``: 4 of
    its standard deviations (a mean square of n Gaussian samples: sqrt(2 / n)), and for a
    plate that is not quite the taught one (its own faint texture, what it diffuses from
    under it) a quarter of the noise's energy at levels 1-2, half at level 3."""
    return 4.0 * math.sqrt(2.0 / max(n, 1.0)) + (0.25 if k <= 2 else 0.5)


def plate_stats(model, pyr, x, y, angle_deg, near_px=None, first_level=0) -> dict:
    """Raw statistics of the model's interior at a pose: the fine region (``interior_px``)
    at levels 0-2, the coarse region (from COARSE_NEAR_PX further in to twice as deep) at
    levels 3-4.  ``pyr``: the image's :func:`pyramid` (or the image)."""
    if isinstance(pyr, np.ndarray):
        pyr = pyramid(pyr)
    near = model.interior_px[0] if near_px is None else near_px
    far = model.interior_px[1]
    if not model.has_arms:
        r = np.asarray(model.surface_rect, np.float64)
        near, far = 0.0, float(min(r[2] - r[0], r[3] - r[1]))
    _, o, e1, e2 = _polygon(model, x, y, angle_deg, near, far)
    fine = region_energy(pyr, o, e1, e2, near, far, [k for k in FINE if k >= first_level],
                         want_sigma=first_level == 0, want_coherence=first_level == 0)
    c0 = near + COARSE_NEAR_PX
    if first_level > 0:     # a quick look (a coarse pose): the fine levels over the region only
        return {"fine": fine, "coarse": {"energy": {}, "blocks": {}, "count": {}, "inside": 0.0},
                "near_px": near, "far_px": far, "inside": fine["inside"]}
    # the deeper region only for a plate-sized inside (a small part's corner: what lies
    # beyond its inside is not the part)
    coarse = region_energy(pyr, o, e1, e2, c0, max(2.0 * far, c0 + 64.0), COARSE) \
        if far >= MIN_COARSE_FAR_PX else {"energy": {}, "blocks": {}, "count": {}, "inside": 0.0}
    fine["peak"] = spectral_peak(pyr, o, e1, e2, near, max(2.0 * far, near + 64.0)) \
        if first_level == 0 else math.nan
    return {"fine": fine, "coarse": coarse, "near_px": near, "far_px": far,
            "inside": fine["inside"] if fine["count"] else coarse["inside"]}


def decide(stats: dict, sigma_image: float, excess=None):
    """(S, D per test) of a region's statistics, S in [0, 1].

    Noise: the region's own (Immerkaer at level 0, for signal-dependent noise), whitened by
    2x2 averaging: N_k = 20 (sigma / 2**k)**2 at level k.
    * level 0: D = (sigma_local / (1.6 sigma_image))**2, a fine texture beyond any noise of
      this image;
    * levels 1-2, over the region and in its worst block: D = E / ((1 + t) N + X), t the
      estimate's tolerance (:func:`_tolerance`), X the taught plate's own excess there;
    * level 3, in the median block of the deeper region: the same (a texture everywhere;
      one place with something diffused under the plate does not count).
    S = 1 while every D <= 1, falling linearly to 0 at ZERO_AT."""
    fine, coarse = stats["fine"], stats["coarse"]
    sig_loc = fine["sigma_local"]
    sig = max(sig_loc if math.isfinite(sig_loc) and sig_loc > 0 else sigma_image, 0.3)
    levels = FINE + COARSE
    nl = len(levels)
    ok_x = excess is not None and len(excess) >= 3 * nl
    x_mean = dict(zip(levels, np.asarray(excess[:nl], float))) if ok_x else {}
    x_worst = dict(zip(levels, np.asarray(excess[nl:2 * nl], float))) if ok_x else {}
    x_med = dict(zip(levels, np.asarray(excess[2 * nl:3 * nl], float))) if ok_x else {}
    x_coh = dict(zip(levels, np.asarray(excess[3 * nl:], float))) if ok_x and len(excess) == 4 * nl else {}
    d = {}
    if math.isfinite(sig_loc) and sigma_image > 0:
        # far noisier than this camera anywhere: a fine texture; far quieter: clipped
        # (saturated) or smoothed, no evidence of a diffuse surface either way
        d["sigma0"] = max((sig_loc / (SHOT_FACTOR * sigma_image)) ** 2,
                          (QUIET_FACTOR * sigma_image / max(sig_loc, 1e-3)) ** 2)
    for k in FINE[1:]:
        if k not in fine["energy"]:
            continue
        nk = _LAP_GAIN * (sig / 2.0 ** k) ** 2
        xk = x_mean.get(k, 0.0)
        d[f"mean{k}"] = fine["energy"][k] / ((1 + _tolerance(fine["count"][k], k)) * nk + xk)
        b = fine["blocks"][k]
        if len(b) > 1 and np.isfinite(b).any():
            nb = fine["count"][k] / len(b)
            d[f"block{k}"] = float(np.nanmax(b)) / ((1 + _tolerance(nb, k)) * nk + x_worst.get(k, 0.0))
    for k, c in fine.get("coherence", {}).items():
        if np.isfinite(c).any():
            nb = fine["count"][k] / max(1, len(c))
            allow = max(COHERENCE_NOISE / math.sqrt(max(nb, 1.0)), x_coh.get(k, 0.0)) + COHERENCE_MARGIN
            d[f"line{k}"] = float(np.nanmax(c)) / allow
    if math.isfinite(fine.get("peak", math.nan)):
        d["peak"] = fine["peak"] / PEAK_RATIO
    for k in COARSE:
        if k not in coarse["energy"]:
            continue
        nk = _LAP_GAIN * (sig / 2.0 ** k) ** 2
        b = coarse["blocks"][k]
        med = float(np.nanmedian(b)) if np.isfinite(b).any() else coarse["energy"][k]
        nb = coarse["count"][k] / max(1, len(b))
        d[f"median{k}"] = med / ((1 + _tolerance(nb, k)) * nk + x_med.get(k, 0.0))
    worst = max(d.values()) if d else ZERO_AT
    return float(np.clip((ZERO_AT - worst) / (ZERO_AT - 1.0), 0.0, 1.0)), d, sig


def band_ratios(model, pyr, x, y, angle_deg, sigma_image, near_px=None):
    """Energy over the noise per level (fine levels over the region, coarse ones in the
    median block), for reports."""
    st = plate_stats(model, pyr, x, y, angle_deg, near_px)
    sig_raw = st["fine"]["sigma_local"]
    sig = max(sig_raw if math.isfinite(sig_raw) else sigma_image, 0.3)
    out = []
    for k in FINE + COARSE:
        src = st["fine"] if k in FINE else st["coarse"]
        if k not in src["energy"]:
            out.append(math.nan)
            continue
        b = src["blocks"][k]
        e = src["energy"][k] if k in FINE or not np.isfinite(b).any() else float(np.nanmedian(b))
        out.append(e / (_LAP_GAIN * (sig / 2.0 ** k) ** 2))
    return np.array(out), (sig_raw if math.isfinite(sig_raw) else math.nan)


def edge_sigma(model, gray: np.ndarray, x: float, y: float, angle_deg: float, n_along: int = 24,
               half_px: float = 12.0) -> float:
    """Blur (Gaussian sigma, px) of the arms' edges at a pose: the profile across each arm,
    averaged along it with the contrast's sign aligned per sample (polarity free), and the
    width of its derivative's peak (FWHM / 2.355).  The larger of the two arms; 1 px for a
    model without arms."""
    if not model.has_arms:
        return 1.0
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    R = np.array([[c, -s], [s, c]])
    o, e1, e2, lens = model.arm_frame()
    t = np.array([x, y])
    u = np.arange(-half_px, half_px + 1e-6, 0.5)
    sig = []
    for e, ln, other in ((e1, lens[0], e2), (e2, lens[1], e1)):
        n = np.array([-e[1], e[0]])
        if n @ other < 0:
            n = -n                                   # toward the interior
        along = np.linspace(min(half_px + 6.0, 0.5 * ln), ln, n_along)
        P = (o[None, :] + along[:, None] * e[None, :]) @ R.T + t
        N = R @ n
        mx = (P[:, 0:1] + N[0] * u[None, :]).astype(np.float32)
        my = (P[:, 1:2] + N[1] * u[None, :]).astype(np.float32)
        prof = cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
        d = np.gradient(prof, 0.5, axis=1)
        mid = np.abs(u) <= 3.0
        sg = np.sign(d[:, mid].sum(1))
        dm = (d * sg[:, None]).mean(0)
        i = int(np.flatnonzero(mid)[np.argmax(dm[mid])])
        pk = dm[i]
        if pk <= 0:
            continue
        lo, hi = i, i
        while lo > 0 and dm[lo - 1] > 0.5 * pk:
            lo -= 1
        while hi < len(dm) - 1 and dm[hi + 1] > 0.5 * pk:
            hi += 1
        sig.append(max((hi - lo + 1) * 0.5 / 2.3548, 0.5))
    return float(max(sig)) if sig else 1.0


def near_margin(sigma_px: float) -> float:
    """Where the interior starts inside the arms: past the edge's blur (3 sigma) and 1.5 px."""
    return max(4.0, 3.0 * sigma_px + 1.5)


def taught_excess(model, gray, sigma_image: float) -> np.ndarray:
    """The taught plate's own energy above its noise per level (gray**2), by the measure of
    each test of :func:`decide`: over the region (levels 1-2), in its worst block (levels
    1-2) and in its median block (level 3; what the plate shows everywhere, not what
    happened to lie under it at one place).  A corner whose inside is not quite flat, taught
    so, keeps its score; and its blocks' worst coherence (levels 1-2).  4 x len(FINE + COARSE)
    values (0 where a test does not apply)."""
    x, y = model.reference_xy
    st = plate_stats(model, gray, x, y, 0.0)
    sig = st["fine"]["sigma_local"]
    sig = max(sig if math.isfinite(sig) else sigma_image, 0.3)
    mean, worst, med = [], [], []
    for k in FINE + COARSE:
        src = st["fine"] if k in FINE else st["coarse"]
        if k == 0 or k not in src["energy"]:
            mean.append(0.0)
            worst.append(0.0)
            med.append(0.0)
            continue
        nk = _LAP_GAIN * (sig / 2.0 ** k) ** 2
        b = src["blocks"][k]
        fin = np.isfinite(b).any()
        mean.append(max(0.0, src["energy"][k] - nk))
        worst.append(max(0.0, (float(np.nanmax(b)) if fin else src["energy"][k]) - nk))
        med.append(max(0.0, (float(np.nanmedian(b)) if fin else src["energy"][k]) - nk))
    coh = [float(np.nanmax(st["fine"].get("coherence", {}).get(k, np.array([0.0]))))
           if k in COHERENT else 0.0 for k in FINE + COARSE]
    return np.array(mean + worst + med + coh, np.float32)


def plate_score(model, pyr, x: float, y: float, angle_deg: float, sigma_image: float,
                near_px: float | None = None, first_level: int = 0):
    """(S, S_fine, S_coarse, details) of the model's interior at a pose, S in [0, 1]
    (:func:`decide`, times the share of the region inside the image)."""
    st = plate_stats(model, pyr, x, y, angle_deg, near_px, first_level)
    s, d, sig = decide(st, sigma_image, model.plate_ref)
    fine = [v for k, v in d.items() if not k.startswith("median")]
    coarse = [v for k, v in d.items() if k.startswith("median")]
    s_f = float(np.clip((ZERO_AT - max(fine)) / (ZERO_AT - 1), 0, 1)) if fine else 1.0
    s_c = float(np.clip((ZERO_AT - max(coarse)) / (ZERO_AT - 1), 0, 1)) if coarse else 1.0
    inside = st["inside"]
    return s * min(1.0, inside), s_f, s_c, {"D": d, "sigma": sig, "inside": inside, "near_px": st["near_px"]}
