"""Set-up geometry of KAOT: sizes, support mask, label, window, scales, context (§2, §5).

All functions are pure. Positions are (row, col) in 0-based pixels, float64; sizes are
(rows, cols) = (h, w). Section numbers refer to kaot-spec.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "round_half_up",
    "Geometry",
    "setup_geometry",
    "signed_fft_index",
    "gaussian_label",
    "hann_window",
    "support_mask",
    "scale_factors",
    "scale_limits",
    "context_scores",
    "context_centres",
    "is_context_frame",
    "is_keyfilter_frame",
]

# Relative slack of round⁺: the sqrt chain of §2.2 lands on exact halves (S_raw/cell = 62.5
# for the canonical 40×80 box) only up to a few ulps; MATLAB's exact arithmetic rounds those up.
_HALF_SLACK = 1e-9


def round_half_up(x):
    """round⁺(x) = ⌊x + 0.5⌋ (MATLAB ``round`` for positive values, §0, pitfall 7).

    Works on scalars (returns int) and arrays (returns int64). A relative slack of 1e-9
    absorbs floating-point error so that values that are halves in exact arithmetic round up.
    """
    if np.isscalar(x):
        xf = float(x)
        return int(math.floor(xf + 0.5 + _HALF_SLACK * max(1.0, abs(xf))))
    a = np.asarray(x, dtype=np.float64)
    return np.floor(a + 0.5 + _HALF_SLACK * np.maximum(1.0, np.abs(a))).astype(np.int64)


@dataclass(frozen=True)
class Geometry:
    """Everything fixed on frame 1 (§2.2).

    Attributes
    ----------
    pos : tuple of float
        Initial centre (row, col), 0-based px.
    target_sz : tuple of float
        Initial (h, w), px.
    csf : float
        Initial scale factor (image px per resampled px).
    base_sz : tuple of float
        Target (h, w) in resampled px; fixed for the sequence.
    window_px : int
        Side S of the resampled square window, a multiple of ``cell``.
    grid : int
        F = S / cell; the feature grid is F×F, N = F².
    support : tuple of int
        m = (m_r, m_c), filter support in cells, clamped to [1, F].
    support_origin : tuple of int
        (r0, c0), first row and column of the support Ω in the F×F grid.
    sigma_cells : float
        Label σ in cells.
    cell : int
        Cell size, px.
    """

    pos: tuple[float, float]
    target_sz: tuple[float, float]
    csf: float
    base_sz: tuple[float, float]
    window_px: int
    grid: int
    support: tuple[int, int]
    support_origin: tuple[int, int]
    sigma_cells: float
    cell: int

    @property
    def n_cells(self) -> int:
        return self.grid * self.grid

    @property
    def support_rows(self) -> slice:
        return slice(self.support_origin[0], self.support_origin[0] + self.support[0])

    @property
    def support_cols(self) -> slice:
        return slice(self.support_origin[1], self.support_origin[1] + self.support[1])


def setup_geometry(
    box_xywh: tuple[float, float, float, float],
    cell: int = 4,
    search_area_scale: float = 4.5,
    min_area_px2: float = 200.0**2,
    max_area_px2: float = 250.0**2,
    output_sigma_factor: float = 1.0 / 16.0,
    size_rule: str = "kaot",
    filter_max_area_cells: float = 2500.0,
    cell_selection_thresh: float = 0.75**2,
) -> Geometry:
    """Initial state from a box (§2.2, steps 1–8).

    Parameters
    ----------
    box_xywh : (x, y, w, h)
        The initial box, 0-based top-left corner, px.
    cell, search_area_scale, min_area_px2, max_area_px2, output_sigma_factor
        See ``KaotParams``.
    size_rule : {"kaot", "bacf_iccv17"}
        "kaot": the resampled window area is kept in [min_area_px2, max_area_px2] (§2.2.3).
        "bacf_iccv17": the original BACF rule (§7.2): the window area in *cells* is capped at
        ``filter_max_area_cells`` (no lower bound); below ``cell_selection_thresh`` of it the
        cell shrinks to ⌈√(A_px/(thresh·max))⌉, made even (2 for 1 or 3: the FHOG needs even
        cells, our deviation); the box is floored and its centre is ⌊y + ⌊h/2⌋⌋, ⌊x + ⌊w/2⌋⌋.
    filter_max_area_cells, cell_selection_thresh
        Parameters of the BACF rule ([B]: 50², 0.75²).

    Returns
    -------
    Geometry
    """
    x, y, w, h = (float(v) for v in box_xywh)
    if size_rule == "bacf_iccv17":
        h, w = float(max(math.floor(h), 1)), float(max(math.floor(w), 1))
        pos = (float(math.floor(y + math.floor(h / 2.0))), float(math.floor(x + math.floor(w / 2.0))))
        area_px = h * w * search_area_scale**2
        area_cells = area_px / cell**2
        if area_cells < cell_selection_thresh * filter_max_area_cells:
            c = min(cell, max(1, math.ceil(math.sqrt(area_px / (cell_selection_thresh * filter_max_area_cells)))))
            cell = max(2, c - c % 2)
            area_cells = area_px / cell**2
        csf = math.sqrt(area_cells / filter_max_area_cells) if area_cells > filter_max_area_cells else 1.0
    elif size_rule == "kaot":
        pos = (y + (h - 1.0) / 2.0, x + (w - 1.0) / 2.0)
        area = h * w * search_area_scale**2
        if area > max_area_px2:
            csf = math.sqrt(area / max_area_px2)
        elif area < min_area_px2:
            csf = math.sqrt(area / min_area_px2)
        else:
            csf = 1.0
    else:
        raise ValueError(f"unknown size_rule {size_rule!r}")
    base_h, base_w = h / csf, w / csf
    s_raw = math.sqrt(base_h * base_w * search_area_scale**2)
    window_px = cell * max(1, round_half_up(s_raw / cell))
    grid = window_px // cell
    m_r = min(max(int(math.floor(base_h / cell)), 1), grid)
    m_c = min(max(int(math.floor(base_w / cell)), 1), grid)
    r0 = min(max(grid // 2 - m_r // 2, 0), grid - m_r)
    c0 = min(max(grid // 2 - m_c // 2, 0), grid - m_c)
    sigma = math.sqrt(m_r * m_c) * output_sigma_factor
    return Geometry(
        pos=pos,
        target_sz=(h, w),
        csf=csf,
        base_sz=(base_h, base_w),
        window_px=window_px,
        grid=grid,
        support=(m_r, m_c),
        support_origin=(r0, c0),
        sigma_cells=sigma,
        cell=cell,
    )


def signed_fft_index(n: int) -> np.ndarray:
    """[0, 1, …, ⌈(n−1)/2⌉, −⌊(n−1)/2⌋, …, −1] (§0); contains +n/2 for even n. float64."""
    idx = np.arange(n, dtype=np.float64)
    half = (n - 1) // 2
    upper = n - 1 - half  # = ⌈(n−1)/2⌉
    idx[upper + 1 :] -= n
    return idx


def gaussian_label(grid: int, sigma_cells: float) -> np.ndarray:
    """Label y(i,j) = exp(−(ρ_i² + κ_j²)/(2σ²)) with the peak 1 at index (0,0) (§2.2.8).

    Returns
    -------
    ndarray, (F, F) float64
        Exactly even (y = y reversed modulo F on both axes), so its DFT is real.
    """
    rho = signed_fft_index(grid)
    g = np.exp(-(rho**2) / (2.0 * sigma_cells**2))
    return np.outer(g, g)


def hann_window(grid: int) -> np.ndarray:
    """Symmetric 2-D Hann window hann(F) ⊗ hann(F), zero on the border (§2.2.9). (F, F) float64."""
    if grid == 1:
        return np.ones((1, 1))
    v = np.hanning(grid)
    return np.outer(v, v)


def support_mask(geom: Geometry) -> np.ndarray:
    """Boolean (F, F) mask of the filter support Ω (§2.2.7), in the middle of the grid."""
    mask = np.zeros((geom.grid, geom.grid), dtype=bool)
    mask[geom.support_rows, geom.support_cols] = True
    return mask


def scale_factors(n_scales: int = 5, step: float = 1.01) -> np.ndarray:
    """sf_i = step^e_i with e = −(n−1)/2 … (n−1)/2 (§2.2.10). float64."""
    e = np.arange(n_scales, dtype=np.float64) - (n_scales - 1) // 2
    return step**e


def scale_limits(
    window_px: int, base_sz: tuple[float, float], image_shape: tuple[int, int], step: float = 1.01
) -> tuple[float, float]:
    """(csf_min, csf_max) of §2.2.10: the window may shrink to ~5 px, the target grow to the image."""
    if step <= 1.0:
        return (0.0, math.inf)
    ls = math.log(step)
    csf_min = step ** math.ceil(math.log(5.0 / window_px) / ls)
    ratio = min(image_shape[0] / base_sz[0], image_shape[1] / base_sz[1])
    csf_max = step ** math.floor(math.log(ratio) / ls)
    return (csf_min, csf_max)


def context_scores(w: float, h: float, base_score: float = 0.28) -> np.ndarray:
    """Context weights S_p = s·min(w,h)/|OO_p| for the 8 neighbours (§5.4, [P] eq. 10).

    Order matches :func:`context_centres`: (−h,0), (+h,0), (0,−w), (0,+w), then the four
    corners. Returns (8,) float64.
    """
    mn = min(w, h)
    s_vert = base_score * mn / h
    s_horz = base_score * mn / w
    s_diag = base_score * mn / math.hypot(w, h)
    return np.array([s_vert, s_vert, s_horz, s_horz, s_diag, s_diag, s_diag, s_diag])


def context_centres(
    pos: tuple[float, float], target_sz: tuple[float, float], offset_factor: float = 1.0
) -> np.ndarray:
    """The 8 context centres round⁺(pos + offset) (§5.3, D5/D6 as fixed). (8, 2) int64 (row, col)."""
    ht, wt = target_sz[0] * offset_factor, target_sz[1] * offset_factor
    offsets = np.array(
        [(-ht, 0.0), (ht, 0.0), (0.0, -wt), (0.0, wt), (-ht, -wt), (-ht, wt), (ht, -wt), (ht, wt)]
    )
    return round_half_up(np.asarray(pos, dtype=np.float64)[None, :] + offsets)


def is_context_frame(k: int, period: int = 16) -> bool:
    """Context is learned on frame k = 1 and when k mod period = 0 (§5.1; k counts from 1)."""
    return k == 1 or k % period == 0


def is_keyfilter_frame(k: int, period: int = 8) -> bool:
    """The keyfilter is replaced after training on k = 1 and when k mod period = 0 (§5.1)."""
    return k == 1 or k % period == 0
