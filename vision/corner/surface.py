"""The texture-less gray-scale surface scores of seed 001, Sec. 2.3.

Global score (augmented NCC).  The surface patch is the vector
``p = [q_1 .. q_n]``; it is augmented by one entry ``q_{n+1} = mean(p) + A`` and
both the candidate and the ideal flat surface (all ``q_i`` equal, same
augmentation) are mean-centred; ``T_global`` is the cosine between them.  With
``sigma`` the standard deviation of ``p`` this is exactly::

    T_global = 1 / sqrt(1 + (n + 1) sigma^2 / A^2)

(see :func:`augmented_ncc`, which computes it from the vectors, and the test
that checks both agree).  ``A`` -- the paper's ``q_{n+1}`` -- is solved at
teach time so that the taught surface (its ``sigma_t``, floored at the sensor
noise floor) *just* meets ``tau_score``:  ``A^2 = (n + 1) sigma_t^2 tau^2 /
(1 - tau^2)``, hence ``T_global = 1 / sqrt(1 + (sigma / sigma_t)^2 (1/tau^2 - 1))``
for any patch size.

Local score (augmented gradients).  Each Sobel gradient ``g = (gx, gy)`` is
augmented with ``g_z``; the point's score is the inner product of the
normalised ``(gx, gy, g_z)`` with ``(0, 0, 1)``: ``g_z / sqrt(|g|^2 + g_z^2)``.
``T_local`` averages it over the top-m points -- the m points with the
*strongest* gradients, i.e. the least flat (taking the flattest would score
every texture as flat) -- with m the size of the shape template.  ``g_z`` is
solved at teach time so that the taught surface's ``T_local`` equals
``tau_grad`` (0.98).
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

SURFACE_SIGMA = 1.0  # Gaussian before the surface statistics (as for the shape gradients)
NOISE_GAIN = 1.0 / (2.0 * math.sqrt(math.pi) * SURFACE_SIGMA)  # std of white noise after it
_IMMERKAER = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)


def estimate_noise(gray: np.ndarray, n_side: int = 8, block_px: int = 48) -> float:
    """Sensor noise sigma (gray levels) of an image: Immerkaer's operator (the product of
    the second differences in x and y, blind to edges and to textures that vary along one
    direction only), mean |response| * sqrt(pi/2) / 6 in n_side x n_side blocks spread over
    the image, median over the blocks (saturated and strongly textured blocks fall out)."""
    h, w = gray.shape
    bs = int(min(block_px, h // 3, w // 3))
    if bs < 8:
        return 0.0
    ys = np.linspace(0, h - bs, n_side).astype(int).tolist()
    xs = np.linspace(0, w - bs, n_side).astype(int).tolist()
    # the blocks stacked into one column, filtered at once: a 3x3 filter's response inside
    # a block uses that block's pixels only, row by row as for the block alone
    col = np.concatenate([gray[yy:yy + bs, xx:xx + bs] for yy in ys for xx in xs]).astype(np.float32)
    resp = cv2.filter2D(col, -1, _IMMERKAER)
    vals = [float(np.mean(np.abs(resp[k * bs + 1:(k + 1) * bs - 1, 1:-1]))) for k in range(len(ys) * len(xs))]
    return float(np.median(vals)) * math.sqrt(math.pi / 2.0) / 6.0


@functools.lru_cache(maxsize=8)
def _plane_basis(h: int, w: int) -> np.ndarray:
    """Orthonormal basis (h*w, 3) of the planes a + b x + c y over an h x w patch."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    A = np.stack([np.ones(h * w), xx.ravel() - (w - 1) / 2, yy.ravel() - (h - 1) / 2], 1)
    q, _ = np.linalg.qr(A)
    return q.astype(np.float32)


def patch_stats(patch_f32: np.ndarray, m: int) -> tuple[float, np.ndarray]:
    """(std of the gray values about their best plane, the m largest squared gradient
    magnitudes) of a surface patch.

    The plane is taken out first: vignetting, the lamp's fall-off and a plate's shading
    are illumination, not texture; on a plate they were the largest part of the std."""
    g = cv2.GaussianBlur(patch_f32, (0, 0), SURFACE_SIGMA, borderType=cv2.BORDER_REPLICATE)
    Q = _plane_basis(*g.shape)
    v = g.ravel()
    res = v - Q @ (Q.T @ v)
    std = float(res.std())
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)[1:-1, 1:-1]
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)[1:-1, 1:-1]
    mag2 = (gx * gx + gy * gy).ravel()
    m = int(min(max(m, 1), mag2.size))
    top = np.partition(mag2, mag2.size - m)[mag2.size - m:]
    return std, top


def augmented_ncc(p: np.ndarray, A: float) -> float:
    """T_global from the vectors themselves: cosine of the mean-centred augmented
    candidate and the mean-centred augmented flat surface."""
    p = np.asarray(p, np.float64).ravel()
    q = np.append(p, p.mean() + A)
    flat = np.append(np.full(p.size, p.mean()), p.mean() + A)
    qc, fc = q - q.mean(), flat - flat.mean()
    return float(qc @ fc / (np.linalg.norm(qc) * np.linalg.norm(fc)))


def t_global(std: float, std_t: float, tau_score: float) -> float:
    """Closed form of :func:`augmented_ncc` with A solved for the taught std ``std_t``."""
    k = (1.0 / (tau_score * tau_score) - 1.0)
    return 1.0 / math.sqrt(1.0 + (std / std_t) ** 2 * k)


def augment_value(std_t: float, n: int, tau_score: float) -> float:
    """The paper's q_{n+1} (above the mean): the A for which the taught surface scores tau_score."""
    return math.sqrt((n + 1) * std_t ** 2 * tau_score ** 2 / (1.0 - tau_score ** 2))


def t_local(top_mag2: np.ndarray, gz: float) -> float:
    """Mean of g_z / |(gx, gy, g_z)| over the given (top-m) squared gradient magnitudes."""
    return float(np.mean(gz / np.sqrt(top_mag2 + gz * gz)))


def solve_gz(top_mag2: np.ndarray, tau_grad: float, gz_min: float) -> float:
    """The g_z for which :func:`t_local` of the taught surface equals ``tau_grad`` (bisection),
    floored at ``gz_min`` (a clean synthetic training image would otherwise give ~0)."""
    lo, hi = 1e-6, 1e6
    for _ in range(80):
        mid = math.sqrt(lo * hi)
        if t_local(top_mag2, mid) < tau_grad:
            lo = mid
        else:
            hi = mid
    return max(hi, gz_min)


ROUGH_FACTOR = 3.0  # a surface this many times rougher than the taught one scores 0


def _rescale(t: float, t_taught: float, t_rough: float) -> float:
    return float(np.clip((t - t_rough) / (t_taught - t_rough), 0.0, 1.0))


def surface_score(std: float, top_mag2: np.ndarray, std_t: float, gz: float,
                  tau_score: float, tau_grad: float,
                  rough_factor: float = ROUGH_FACTOR) -> tuple[float, float, float]:
    """(S, T_global, T_local), S in [0, 1].

    Each raw score is rescaled linearly so that the taught surface (or a flatter
    one) gives 1 and a surface ``rough_factor`` times rougher (std, resp.
    gradient magnitudes) gives 0; S is their mean.  The raw scores are too
    compressed to threshold directly (with tau_grad = 0.98, T_local only falls
    to ~0.93 when the gradients double).
    """
    tg = t_global(std, std_t, tau_score)
    tl = t_local(top_mag2, gz)
    tg_rough = t_global(rough_factor * std_t, std_t, tau_score)
    taught_mag2 = (gz * gz) * (1.0 / (tau_grad * tau_grad) - 1.0)  # |g| giving tau_grad
    tl_rough = t_local(np.array([taught_mag2 * rough_factor ** 2]), gz)
    s = 0.5 * (_rescale(tg, tau_score, tg_rough) + _rescale(tl, tau_grad, tl_rough))
    return s, tg, tl


MIN_REF_STD = 0.5  # gray: the surface reference std never below (uint8 quantisation, 0.29)


def surface_at(model, gray: np.ndarray, x: float, y: float, angle_deg: float,
               noise_sigma: float | None = None):
    """(S, T_global, T_local) of the model's surface ROI placed at a pose (full resolution).

    The reference std is the taught surface's own texture combined with this image's
    sensor noise (``noise_sigma``, gray levels; estimated from ``gray`` when None), at
    least :data:`MIN_REF_STD`; g_z is scaled with it.  Models without the taught noise
    (older files) use the taught std as it is."""
    sx0, sy0, sx1, sy1 = (float(v) for v in model.surface_rect)
    w, h = int(round(sx1 - sx0)), int(round(sy1 - sy0))
    c, s_ = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    R = np.array([[c, -s_], [s_, c]], np.float32).astype(np.float64)  # as the search's rotations
    t = np.array([x, y]) + R @ np.array([sx0, sy0])
    M = np.hstack([R, t[:, None]])
    patch = cv2.warpAffine(gray, M, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    corners = (R @ np.array([[0, w, w, 0], [0, 0, h, h]], float)) + t[:, None]
    H, W = gray.shape
    inside = 1.0
    if corners.min() < 0 or corners[0].max() > W - 1 or corners[1].max() > H - 1:
        ones = cv2.warpAffine(np.ones_like(gray), M, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        inside = float(ones.mean())
    std, top = patch_stats(patch, model.surface_m)
    std_ref, gz = model.surface_std, model.surface_gz
    if model.noise_sigma >= 0 and model.surface_texture >= 0:
        sn = estimate_noise(gray) if noise_sigma is None else float(noise_sigma)
        std_ref = max(math.hypot(model.surface_texture, NOISE_GAIN * sn), MIN_REF_STD)
        gz = model.surface_gz * std_ref / model.surface_std
    s, tg, tl = surface_score(std, top, std_ref, gz, model.tau_score, model.tau_grad)
    return s * inside, tg, tl
