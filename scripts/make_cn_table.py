"""Build the project's colour-name table ``tracker/data/cn_table.npy`` (kaot-spec.md §3.4).

Our own 11-colour-name table, made from public-domain data only (the classic van de Weijer
``w2c``/``CNnorm`` table is neither used nor copied):

1. **Training colours**: the XKCD colour-survey names and sRGB values that ship inside
   matplotlib (``matplotlib._color_data.XKCD_COLORS``, CC0 1.0). Each name is mapped to one of
   the 11 basic terms by its head word (the last word: "dark sky blue" → blue, "blue green" →
   green) or by a plain synonym of a basic term (:data:`SYNONYMS`: "crimson" → red, "lilac" →
   purple, …). Names whose head word is none of these ("teal", "olive", "beige", "salmon", …)
   or that name two colours ("green/blue") are left out.
2. **Achromatic axis**: the 256 grey levels R = G = B, labelled softly by CIE lightness L*
   (:func:`achromatic_labels`): black fading linearly from L* 20 to 35, white growing from
   L* 78 to 96, grey in between. The labels are soft (mixed) so that the achromatic region
   is soft; with equal class weights the few white samples weigh a lot, so white takes over
   the grey axis from L* ≈ 79 (RGB ≈ 190) up: a wide white range, as real-video whites are
   dull. "cream"/"ivory" are not mapped to white (the survey's creams are yellowish).
3. **Classifier**: a Gaussian-kernel (Parzen) classifier in CIELab (D65). Every class is
   weighted equally: ``p(c | x) ∝ (1/N_c) Σ_s y_sc·K_s(x − x_s)`` with ``N_c = Σ_s y_sc``,
   ``K_s`` a Gaussian of bandwidth 12 L*a*b* units (:data:`BANDWIDTH`), evaluated in the log
   domain so that far-away colours still get the nearest class.
4. **Softening** (:data:`TEMPERATURE`, ``--temperature``): the posteriors are tempered,
   ``p_c ∝ d_c^(1/T)`` with T = 2, which keeps every colour's top name and ranking. The plain
   Parzen posteriors (T = 1) are near one-hot over most of colour space (mean top probability
   0.70 on the pixels of real tracker samples), much sharper than the classic table (≈ 0.43,
   kaot-spec.md §3.4); as the tracker normalises no feature, that made the 10 colour-name
   channels carry 1.6× the per-channel energy of FHOG (34 % of all feature energy) and the
   filter leaned on colour-name edges. See ``tracker/data/README.md`` for the measurements.
5. **Colour-noise smoothing** (:data:`BLUR_RGB`, ``--blur-rgb``): the probabilities of the
   32×32×32 bins are averaged under Gaussian sRGB noise of 8 levels per channel (about the
   chroma noise of JPEG video), i.e. the table gives the expected names of a pixel whose
   colour is known to ±8 levels. With T = 2 this brings the mean top probability on real
   tracker pixels to 0.44, the classic table's softness.
6. **Table**: evaluated at the centre of each 32×32×32 RGB bin (value ``8k + 3.5``), row index
   ``(R >> 3) + 32·(G >> 3) + 1024·(B >> 3)``; the probabilities ``p`` are centred
   (``p − 1/11``) and written in the Helmert basis (``tracker.features.colornames.cn_basis``),
   giving float32 (32768, 10).

Deterministic: no randomness; re-running gives the same table up to floating-point
differences of exp/log between machines (≤ 1e-6; ``tests/test_features_cn.py`` checks it).

Usage::

    python scripts/make_cn_table.py            # write tracker/data/cn_table.npy, print summary
    python scripts/make_cn_table.py --check    # compare with the shipped table, write nothing
    python scripts/make_cn_table.py --temperature 1 --blur-rgb 0 --out /tmp/sharp.npy  # variant
"""

from __future__ import annotations

import argparse
import hashlib
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
OUT = ROOT / "tracker" / "data" / "cn_table.npy"

COLOR_NAMES = (
    "black", "blue", "brown", "grey", "green", "orange",
    "pink", "purple", "red", "white", "yellow",
)  # fmt: skip

BANDWIDTH = 12.0
"""Gaussian kernel bandwidth (standard deviation) in L*a*b* units, for survey colours."""

ACHROMATIC_BANDWIDTH = 10.0
"""Kernel bandwidth of the grey-axis samples (narrower than 12: wider lets white and grey
swallow pastels such as CSS pink)."""

TEMPERATURE = 2.0
"""Softening temperature T of the posteriors, ``p_c ∝ d_c^(1/T)`` (1: none)."""

BLUR_RGB = 8.0
"""Standard deviation (sRGB levels) of the Gaussian smoothing of the table over RGB bins."""

SYNONYMS = {
    "gray": "grey", "silver": "grey",
    "tan": "brown", "chocolate": "brown", "umber": "brown", "sienna": "brown",
    "siena": "brown", "chestnut": "brown", "cocoa": "brown", "coffee": "brown",
    "mocha": "brown", "sepia": "brown",
    "lime": "green", "mint": "green", "emerald": "green", "fern": "green",
    "shamrock": "green",
    "navy": "blue", "azure": "blue", "azul": "blue", "sapphire": "blue", "cobalt": "blue",
    "cerulean": "blue", "ultramarine": "blue", "denim": "blue",
    "tangerine": "orange", "pumpkin": "orange", "mango": "orange",
    "rose": "pink", "rosa": "pink", "bubblegum": "pink", "carnation": "pink",
    "violet": "purple", "lavender": "purple", "lavendar": "purple", "lilac": "purple",
    "liliac": "purple", "plum": "purple", "eggplant": "purple", "aubergine": "purple",
    "amethyst": "purple", "grape": "purple", "wisteria": "purple", "heliotrope": "purple",
    "crimson": "red", "scarlet": "red", "carmine": "red", "ruby": "red", "cherry": "red",
    "tomato": "red", "strawberry": "red", "blood": "red", "maroon": "red", "burgundy": "red",
    "gold": "yellow", "mustard": "yellow", "lemon": "yellow", "canary": "yellow",
    "sunflower": "yellow", "dandelion": "yellow", "butter": "yellow", "banana": "yellow",
    "maize": "yellow",
}  # fmt: skip
"""Plain synonyms of the basic terms, used as head words."""

# Canonical colours (RGB) and the name each must get with the highest probability.
CANONICAL = {
    "red": [(255, 0, 0), (200, 30, 30)],
    "green": [(0, 255, 0), (30, 150, 40)],
    "blue": [(0, 0, 255), (30, 60, 200)],
    "yellow": [(255, 255, 0), (240, 220, 40)],
    "orange": [(255, 165, 0), (240, 120, 20)],
    "purple": [(128, 0, 128), (120, 50, 170)],
    "pink": [(255, 192, 203), (240, 120, 180)],
    "brown": [(139, 69, 19), (120, 80, 40)],
    "black": [(0, 0, 0), (20, 20, 20)],
    "white": [(255, 255, 255), (235, 235, 235)],
    "grey": [(128, 128, 128), (100, 100, 100)],
}


# --------------------------------------------------------------------------------- colour space


def srgb_to_lab(rgb: np.ndarray) -> np.ndarray:
    """CIELab (D65 white) of sRGB values in [0, 255] (float or int), shape (..., 3) → (..., 3)."""
    c = np.asarray(rgb, dtype=np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    m = np.array(
        [
            [0.4124564, 0.3575761, 0.1804375],
            [0.2126729, 0.7151522, 0.0721750],
            [0.0193339, 0.1191920, 0.9503041],
        ]
    )
    xyz = lin @ m.T / np.array([0.95047, 1.0, 1.08883])
    d = 6.0 / 29.0
    f = np.where(xyz > d**3, np.cbrt(xyz), xyz / (3 * d * d) + 4.0 / 29.0)
    return np.stack(
        [
            116.0 * f[..., 1] - 16.0,
            500.0 * (f[..., 0] - f[..., 1]),
            200.0 * (f[..., 1] - f[..., 2]),
        ],
        axis=-1,
    )


# --------------------------------------------------------------------------------- training data


def basic_term(name: str) -> str | None:
    """The basic colour term of an XKCD name, or None when it has none (or two)."""
    if "/" in name:
        return None
    head = name.split()[-1]
    if head in COLOR_NAMES:
        return head
    if head in SYNONYMS:
        return SYNONYMS[head]
    # single-word compounds ("darkgreen", "bluegrey", "orangered"): the term they end with
    for term in sorted(COLOR_NAMES + tuple(SYNONYMS), key=len, reverse=True):
        if head.endswith(term) and len(head) > len(term) and not head.endswith("ish" + term):
            return SYNONYMS.get(term, term)
    return None


def xkcd_samples() -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Survey colours with a basic term: RGB (m, 3) float, class index (m,), names."""
    from matplotlib import _color_data

    rgb, cls, names = [], [], []
    for key in sorted(_color_data.XKCD_COLORS):
        name = key.removeprefix("xkcd:")
        term = basic_term(name)
        if term is None:
            continue
        hexv = _color_data.XKCD_COLORS[key].lstrip("#")
        rgb.append([int(hexv[k : k + 2], 16) for k in (0, 2, 4)])
        cls.append(COLOR_NAMES.index(term))
        names.append(name)
    return np.asarray(rgb, dtype=np.float64), np.asarray(cls), names


def achromatic_labels(lightness: np.ndarray) -> np.ndarray:
    """Soft black/grey/white labels (m, 11) of grey-axis colours of CIE lightness L*."""
    black = np.clip((35.0 - lightness) / (35.0 - 20.0), 0.0, 1.0)
    white = np.clip((lightness - 78.0) / (96.0 - 78.0), 0.0, 1.0)
    y = np.zeros((lightness.size, len(COLOR_NAMES)))
    y[:, COLOR_NAMES.index("black")] = black
    y[:, COLOR_NAMES.index("white")] = white
    y[:, COLOR_NAMES.index("grey")] = 1.0 - black - white
    return y


def training_set(
    bandwidth: float = BANDWIDTH, achromatic_bandwidth: float = ACHROMATIC_BANDWIDTH
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All samples: Lab (m, 3), soft labels (m, 11), bandwidth (m,)."""
    rgb, cls, _ = xkcd_samples()
    y_survey = np.eye(len(COLOR_NAMES))[cls]
    levels = np.arange(256, dtype=np.float64)
    grey_rgb = np.repeat(levels[:, None], 3, axis=1)
    lab = np.concatenate([srgb_to_lab(rgb), srgb_to_lab(grey_rgb)])
    y = np.concatenate([y_survey, achromatic_labels(srgb_to_lab(grey_rgb)[:, 0])])
    bw = np.concatenate(
        [np.full(len(rgb), float(bandwidth)), np.full(len(levels), float(achromatic_bandwidth))]
    )
    return lab, y, bw


# --------------------------------------------------------------------------------- classifier


def class_probabilities(
    query_lab: np.ndarray,
    lab: np.ndarray,
    y: np.ndarray,
    bandwidth: np.ndarray,
    exclude_self: bool = False,
    temperature: float = 1.0,
) -> np.ndarray:
    """Equal-class-weight Gaussian-kernel posteriors at ``query_lab`` (q, 3) → (q, 11).

    ``exclude_self`` (query = training set) drops each sample's own kernel (leave-one-out).
    ``temperature`` T softens the posteriors: ``p_c ∝ d_c^(1/T)`` with ``d_c`` the class
    densities (T = 1: the plain classifier; T → ∞: uniform). It keeps each colour's ranking
    of the names, so the top name of every colour is unchanged.
    """
    weight = y / y.sum(axis=0)  # (m, 11): each class sums to 1
    log_norm = -3.0 * np.log(bandwidth)  # Gaussian normalisation in 3-d (constants cancel)
    out = np.empty((len(query_lab), y.shape[1]))
    for start in range(0, len(query_lab), 2048):
        q = query_lab[start : start + 2048]
        d2 = np.zeros((len(q), len(lab)))
        for k in range(3):
            d2 += (q[:, k, None] - lab[None, :, k]) ** 2
        logk = log_norm[None, :] - 0.5 * d2 / (bandwidth[None, :] ** 2)
        if exclude_self:
            idx = np.arange(start, start + len(q))
            logk[np.arange(len(q)), idx] = -np.inf
        shift = logk.max(axis=1, keepdims=True)
        dens = np.exp(logk - shift) @ weight  # (q, 11), scaled by exp(-shift) per row
        with np.errstate(divide="ignore"):
            logd = np.log(dens)
        logd -= logd.max(axis=1, keepdims=True)
        p = np.exp(logd / temperature)
        out[start : start + len(q)] = p / p.sum(axis=1, keepdims=True)
    return out


def bin_centres_rgb() -> np.ndarray:
    """RGB centre of every table row, (32768, 3), row = r + 32·g + 1024·b (bin indices)."""
    k = np.arange(32 * 32 * 32)
    r, g, b = k % 32, (k // 32) % 32, k // 1024
    return np.stack([r, g, b], axis=1) * 8.0 + 3.5


def helmert_basis() -> np.ndarray:
    """The (11, 10) orthonormal basis of the table (same as ``colornames.cn_basis``)."""
    sys.path.insert(0, str(ROOT))
    from tracker.features.colornames import cn_basis

    return np.asarray(cn_basis())


def rgb_blur(probs: np.ndarray, sigma_rgb: float) -> np.ndarray:
    """Expected probabilities under Gaussian sRGB noise of ``sigma_rgb`` levels per channel.

    ``probs`` (32768, 11) per bin is treated as a 32×32×32 volume and smoothed with a Gaussian
    of ``sigma_rgb / 8`` bins along R, G and B (edges replicated); rows still sum to 1.
    """
    if sigma_rgb <= 0:
        return probs
    from scipy.ndimage import gaussian_filter

    vol = probs.reshape(32, 32, 32, -1)  # axes (b, g, r, name): row = r + 32 g + 1024 b
    out = gaussian_filter(vol, sigma=(sigma_rgb / 8.0,) * 3 + (0.0,), mode="nearest")
    out = out.reshape(probs.shape)
    return out / out.sum(axis=1, keepdims=True)


def build_table(
    bandwidth: float = BANDWIDTH,
    achromatic_bandwidth: float = ACHROMATIC_BANDWIDTH,
    temperature: float = TEMPERATURE,
    blur_rgb: float = BLUR_RGB,
) -> tuple[np.ndarray, np.ndarray]:
    """Return (table float32 (32768, 10), probabilities float64 (32768, 11))."""
    lab, y, bw = training_set(bandwidth, achromatic_bandwidth)
    probs = class_probabilities(srgb_to_lab(bin_centres_rgb()), lab, y, bw, temperature=temperature)
    probs = rgb_blur(probs, blur_rgb)
    table = ((probs - 1.0 / len(COLOR_NAMES)) @ helmert_basis()).astype(np.float32)
    return np.ascontiguousarray(table), probs


# --------------------------------------------------------------------------------- summary


def css_agreement(probs: np.ndarray) -> tuple[int, int, list[str]]:
    """Held-out check on the CSS4/X11 colour names in matplotlib that contain a basic term.

    Each CSS colour is looked up in the table's probabilities ``probs`` (32768, 11) at its bin.
    """
    from matplotlib import _color_data

    hits, total, misses = 0, 0, []
    for name, hexv in sorted(_color_data.CSS4_COLORS.items()):
        term = basic_term(name)
        if term is None:
            continue
        h = hexv.lstrip("#")
        q = np.array([int(h[k : k + 2], 16) for k in (0, 2, 4)]) >> 3
        p = probs[int(q[0] + 32 * q[1] + 1024 * q[2])]
        total += 1
        if COLOR_NAMES[int(np.argmax(p))] == term:
            hits += 1
        else:
            misses.append(f"{name}→{COLOR_NAMES[int(np.argmax(p))]}")
    return hits, total, misses


def summary(
    table: np.ndarray,
    probs: np.ndarray,
    bandwidth: float = BANDWIDTH,
    achromatic_bandwidth: float = ACHROMATIC_BANDWIDTH,
) -> str:
    lab, y, bw = training_set(bandwidth, achromatic_bandwidth)
    rgb, cls, _ = xkcd_samples()
    lines = [f"training: {len(rgb)} XKCD colours + 256 grey-axis samples"]
    counts = np.bincount(cls, minlength=11)
    lines.append(
        "  per class: " + ", ".join(f"{n} {c}" for n, c in zip(COLOR_NAMES, counts, strict=True))
    )
    loo = class_probabilities(lab[: len(rgb)], lab, y, bw, exclude_self=True)
    loo_acc = np.mean(np.argmax(loo, axis=1) == cls)
    lines.append(f"leave-one-out top-name accuracy on the XKCD colours: {100 * loo_acc:.1f} %")
    hits, total, misses = css_agreement(probs)
    lines.append(f"held-out CSS4 names with a basic term: {hits}/{total} top-name agreement")
    lines.append("  misses: " + (", ".join(misses) if misses else "none"))
    top = np.argmax(probs, axis=1)
    share = np.bincount(top, minlength=11) / len(top)
    lines.append(
        "share of RGB bins by top name: "
        + ", ".join(f"{n} {100 * s:.1f}%" for n, s in zip(COLOR_NAMES, share, strict=True))
    )
    lines.append(
        f"top probability over bins: mean {probs.max(axis=1).mean():.3f}, "
        f"median {np.median(probs.max(axis=1)):.3f}"
    )
    grey_bins = np.arange(32) * (1 + 32 + 1024)
    lines.append(
        f"top probability on the grey axis: mean {probs[grey_bins].max(axis=1).mean():.3f}"
    )
    norms = np.linalg.norm(table.astype(np.float64), axis=1)
    lines.append(f"row norm max {norms.max():.5f} (bound √(10/11) = {np.sqrt(10 / 11):.5f})")
    ok = 0
    canon = []
    for name, colours in CANONICAL.items():
        for rgb_c in colours:
            q = np.asarray(rgb_c) >> 3
            row = int(q[0] + 32 * q[1] + 1024 * q[2])
            got = COLOR_NAMES[int(np.argmax(probs[row]))]
            ok += got == name
            canon.append(f"{name}{rgb_c}→{got} {probs[row].max():.2f}")
    lines.append(f"canonical colours named correctly: {ok}/{sum(map(len, CANONICAL.values()))}")
    lines.append("  " + "; ".join(canon))
    lines.append(
        f"sha256 of the float32 table bytes: {hashlib.sha256(table.tobytes()).hexdigest()}"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true", help="compare with the shipped table")
    parser.add_argument("--out", type=pathlib.Path, default=OUT, help="output .npy path")
    parser.add_argument(
        "--bandwidth",
        type=float,
        default=BANDWIDTH,
        help="kernel bandwidth of the survey colours, L*a*b* units",
    )
    parser.add_argument(
        "--achromatic-bandwidth",
        type=float,
        default=ACHROMATIC_BANDWIDTH,
        help="kernel bandwidth of the grey-axis samples, L*a*b* units",
    )
    parser.add_argument(
        "--temperature",
        type=float,
        default=TEMPERATURE,
        help="softening temperature T of the posteriors (1: none)",
    )
    parser.add_argument(
        "--blur-rgb",
        type=float,
        default=BLUR_RGB,
        help="Gaussian smoothing of the table over RGB bins, sRGB levels (0: none)",
    )
    args = parser.parse_args(argv)
    table, probs = build_table(
        args.bandwidth, args.achromatic_bandwidth, args.temperature, args.blur_rgb
    )
    print(summary(table, probs, args.bandwidth, args.achromatic_bandwidth))
    if args.check:
        shipped = np.load(args.out, allow_pickle=False)
        diff = float(np.max(np.abs(shipped.astype(np.float64) - table)))
        print(f"max |shipped − rebuilt| = {diff:.3g}")
        return 0 if diff <= 1e-6 else 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.save(args.out, table, allow_pickle=False)
    print(f"wrote {args.out} ({table.nbytes / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
