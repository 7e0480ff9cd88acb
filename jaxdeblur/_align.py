"""Alignment of restored neighbouring frames onto a reference, with a quality gate, and their
average (paper section 3.3; `fuse`).

For a reference frame `J` and a restored neighbour `I`, given the event-predicted shift from
`I` to `J` (`jaxdeblur.fusion.interframe_shift`):

1. **SIFT, matched around the prediction.** OpenCV SIFT keypoints in 8-bit conversions of both
   images; each keypoint of `I`, moved by the prediction, is matched only to keypoints of `J`
   within `radius` px (best descriptor distance, Lowe's ratio test among those candidates,
   one-to-one).
2. **Homography by RANSAC** (`cv2.findHomography`, seeded with `cv2.setRNGSeed`).
3. **Refinement** (not in the paper): the SIFT homography is refined by OpenCV's ECC image
   alignment (`cv2.findTransformECC`, homography model, started at the SIFT estimate): SIFT
   localisation alone leaves errors of about a pixel at the image corners, and averaging
   images misaligned by that much loses more than fusion gains.
4. **Warp** (`cv2.warpPerspective`, bicubic) with a validity mask (pixels whose bilinear
   footprint lies inside the neighbour), then the per-pixel **average** of the reference and
   the accepted neighbours that cover the pixel, the reference weighted `reference_weight`
   (default 2; the paper's plain average is 1). Why: no symmetric check tells which of two
   similar restorations is better; weighting the reference keeps most of the gain, and a
   neighbour `r` times worse than the reference stops helping only at `r^2 > 2 w + 1` (5)
   instead of 3 (docs/calibration.md#reference_weight).

**Quality gate.** The paper reports that fusion makes results worse when ringing is severe. A
neighbour is used only if every check passes, in this order (the first failure is the
reason reported): enough SIFT matches within the radius; a RANSAC homography with at least
`min_inliers` inliers and an inlier RMS reprojection error of at most
`max_reprojection_error`; ECC refinement converges and the refined homography still fits
the SIFT inliers (RMS at most `max_refinement` px); the homography's translation at the image
centre agrees with the event prediction within `max_prediction_error` px; the warped
neighbour covers at least `min_overlap` of the frame; and it agrees with the reference where
both are valid:

- *total variation ratio* `TV(neighbour) / TV(reference)` on the overlap within `tv_range`
  (default 0.95 to 1.05). Both images show the same aligned content, so a clearly higher TV
  means ringing or amplified noise the reference does not have, a clearly lower one a blurrier
  neighbour (e.g. a frame passed through undeblurred).
- *difference ratio* `rms(neighbour - reference) / rms(one-pixel differences of the
  reference)` on the overlap at most `max_difference` (0.55): a neighbour further from the
  reference than that is misaligned, shows other content, or restores it differently.
- *consensus*: when several neighbours pass, one whose difference ratio exceeds `consensus`
  (1.6) times the smallest is dropped.

The thresholds are conservative, not a guarantee; their calibration, the held-out validation
(`benchmarks/fusion.py --gate`) and the checks known to reject good neighbours:
`docs/calibration.md#fusion-gate`.

This is the imperative layer (OpenCV, host-side numpy).
"""

import dataclasses
import math
import time
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from ._errors import InputError
from ._image import as_float_image


@dataclasses.dataclass(frozen=True)
class FusionConfig:
    """Settings of `fuse`: SIFT matching, RANSAC, ECC refinement, the quality gate and the
    average (module docstring; calibration in `docs/calibration.md`).

    Attributes:
        radius: px; SIFT matches are searched within this distance of the predicted position.
        min_inliers: count; fewest SIFT matches and RANSAC inliers.
        max_reprojection_error: px; largest RMS inlier reprojection error of the SIFT
            homography.
        max_prediction_error: px; largest distance between the final homography's translation
            at the image centre and the prediction (None: `radius`).
        max_refinement: px; largest RMS distance of the ECC-refined homography from the SIFT
            inliers' matches.
        min_overlap: fraction of the frame, in [0, 1]; smallest area the warped neighbour
            must cover.
        tv_range: `(low, high)`, ratio (unitless); accepted range of the total-variation ratio
            (neighbour / reference) on the overlap.
        max_difference: ratio (unitless); largest rms difference from the reference, in units
            of the reference's rms one-pixel difference.
        consensus: ratio (unitless); with several neighbours passing every other check, one
            whose difference ratio exceeds `consensus` times the smallest is not used.
        ratio: ratio (unitless); Lowe's ratio test among the candidates within the radius.
        ransac_threshold: px; RANSAC inlier threshold.
        refine: refine the SIFT homography by ECC (False: the paper's SIFT-only alignment).
        gate: apply the quality gate (False: use every neighbour that has a homography, as in
            the paper; for comparison).
        reference_weight: weight (unitless, > 0) of the reference in the per-pixel average
            (each used neighbour weighs 1); 1 is the paper's plain average.
        seed: RANSAC seed (`cv2.setRNGSeed`), so results are reproducible.
    """

    radius: float = 10.0
    min_inliers: int = 10
    max_reprojection_error: float = 1.5
    max_prediction_error: float | None = None
    max_refinement: float = 2.0
    min_overlap: float = 0.25
    tv_range: tuple[float, float] = (0.95, 1.05)
    max_difference: float = 0.55
    consensus: float = 1.6
    ratio: float = 0.8
    ransac_threshold: float = 2.0
    refine: bool = True
    gate: bool = True
    reference_weight: float = 2.0
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class NeighbourReport:
    """What `fuse` did with one neighbour.

    Attributes:
        index: position in the `neighbours` argument.
        used: whether it entered the average.
        reason: "used", or the first check it failed, in words.
        predicted_shift: `(dx, dy)` px, the event prediction (neighbour -> reference).
        keypoints: SIFT keypoints in the neighbour (the reference's are in `FusionResult`).
        matches: matches within `radius` of the prediction.
        inliers: RANSAC inliers (0 without a homography).
        reprojection_error: RMS over the inliers of the SIFT homography, px (NaN without one).
        homography: `[3, 3]` SIFT + RANSAC homography, neighbour -> reference px (None if none).
        refined_homography: `[3, 3]` after ECC refinement (None if not refined).
        refinement: RMS error of the refined homography on the SIFT inliers, px (NaN if not
            refined).
        ecc: ECC correlation coefficient at convergence (NaN if not refined).
        measured_shift: `(dx, dy)` px, translation of the final homography at the image centre.
        prediction_error: `|measured_shift - predicted_shift|`, px.
        overlap: fraction of the frame the warped neighbour covers.
        tv_ratio: total variation of the warped neighbour over the reference's, on the overlap.
        difference_ratio: `rms(neighbour - reference)` over the rms one-pixel difference of the
            reference, on the overlap.
    """

    index: int
    used: bool
    reason: str
    predicted_shift: tuple[float, float]
    keypoints: int = 0
    matches: int = 0
    inliers: int = 0
    reprojection_error: float = math.nan
    homography: np.ndarray | None = None
    refined_homography: np.ndarray | None = None
    refinement: float = math.nan
    ecc: float = math.nan
    measured_shift: tuple[float, float] = (math.nan, math.nan)
    prediction_error: float = math.nan
    overlap: float = math.nan
    tv_ratio: float = math.nan
    difference_ratio: float = math.nan

    def to_report(self) -> dict[str, Any]:
        """JSON-able (NaN becomes None)."""

        def fl(v):
            return None if v is None or not np.isfinite(v) else float(v)

        def mat(h):
            return None if h is None else [[float(v) for v in row] for row in h]

        return {
            "index": self.index,
            "used": self.used,
            "reason": self.reason,
            "predicted_shift_px": [float(v) for v in self.predicted_shift],
            "keypoints": self.keypoints,
            "matches": self.matches,
            "inliers": self.inliers,
            "reprojection_error_px": fl(self.reprojection_error),
            "homography": mat(self.homography),
            "refined_homography": mat(self.refined_homography),
            "refinement_px": fl(self.refinement),
            "ecc": fl(self.ecc),
            "measured_shift_px": [fl(v) for v in self.measured_shift],
            "prediction_error_px": fl(self.prediction_error),
            "overlap": fl(self.overlap),
            "tv_ratio": fl(self.tv_ratio),
            "difference_ratio": fl(self.difference_ratio),
        }


@dataclasses.dataclass(frozen=True)
class FusionResult:
    """Result of `fuse`.

    Attributes:
        image: `[h, w]` or `[h, w, 3]` float32 in [0, 1], the fused frame (equal to the
            reference, as float32, when no neighbour is used).
        count: `[h, w]` int32, frames averaged at each pixel (1 = the reference alone).
        neighbours: one `NeighbourReport` per neighbour, in input order.
        reference_keypoints: SIFT keypoints found in the reference.
        timings: s per stage (`sift`, `match`, `homography`, `refine`, `warp`, `gate`, `total`).
        neighbour_frames: frame numbers of the neighbours (`fuse_sequence`), else None.
    """

    image: np.ndarray
    count: np.ndarray
    neighbours: tuple[NeighbourReport, ...]
    reference_keypoints: int
    timings: dict[str, float]
    neighbour_frames: tuple[int, ...] | None = None

    @property
    def used(self) -> tuple[int, ...]:
        """Indices of the neighbours that entered the average."""
        return tuple(r.index for r in self.neighbours if r.used)

    def to_report(self) -> dict[str, Any]:
        frames = self.neighbour_frames
        return {
            "used": list(self.used),
            "neighbour_frames": None if frames is None else list(frames),
            "used_frames": None if frames is None else [frames[i] for i in self.used],
            "reference_keypoints": self.reference_keypoints,
            "neighbours": [r.to_report() for r in self.neighbours],
            "mean_frames_per_pixel": float(self.count.mean()),
            "timings_s": {k: float(v) for k, v in self.timings.items()},
        }


def _fusion_image(img, what: str) -> np.ndarray:
    """`[h, w]` or `[h, w, 3]` float32 image for fusion (at least 8 px a side: SIFT needs room)."""
    return as_float_image(img, f"fuse: {what}", channels=(3,), min_side=8, check_range=False)


def luminance(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img


def _to_8bit(grey: np.ndarray) -> np.ndarray:
    return np.round(np.clip(grey, 0.0, 1.0) * 255.0).astype(np.uint8)


def _sift(img8: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`[n, 2]` keypoint positions (x, y) px and `[n, 128]` float32 descriptors."""
    kp, des = cv2.SIFT_create().detectAndCompute(img8, None)
    pts = np.array([k.pt for k in kp], np.float64).reshape(-1, 2)
    des = np.zeros((0, 128), np.float32) if des is None else des.astype(np.float32)
    return pts, des


def _match(pn, dn, pr, dr, shift, radius: float, ratio: float) -> np.ndarray:
    """`[m, 2]` index pairs (neighbour, reference): for each neighbour keypoint moved by
    `shift`, the reference keypoint within `radius` px with the nearest descriptor, kept if
    it passes the ratio test against the second nearest within the radius (or is the only
    candidate) and no other neighbour keypoint claims it with a nearer descriptor."""
    if len(pn) == 0 or len(pr) == 0:
        return np.zeros((0, 2), np.int64)
    q = pn + np.asarray(shift, np.float64)[None]
    near = np.sum((q[:, None, :] - pr[None, :, :]) ** 2, axis=-1) <= radius**2
    d2 = np.sum(dn**2, 1)[:, None] + np.sum(dr**2, 1)[None] - 2.0 * (dn @ dr.T)
    dist = np.where(near, np.sqrt(np.maximum(d2, 0.0)), np.inf)
    order = np.argsort(dist, axis=1, kind="stable")
    rows = np.arange(len(pn))
    best = order[:, 0]
    d1 = dist[rows, best]
    second = dist[rows, order[:, 1]] if dist.shape[1] > 1 else np.full(len(pn), np.inf)
    ok = np.isfinite(d1) & ((d1 < ratio * second) | ~np.isfinite(second))
    cand = np.flatnonzero(ok)
    # One-to-one: a reference keypoint goes to the neighbour keypoint nearest in descriptor.
    cand = cand[np.lexsort((cand, d1[cand]))]
    _, first = np.unique(best[cand], return_index=True)
    keep = np.sort(cand[first])
    return np.stack([keep, best[keep]], axis=1)


def apply_homography(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """`[n, 2]` points `pts` (x, y px) mapped by the `[3, 3]` homography `h`, px."""
    p = np.concatenate([pts, np.ones((len(pts), 1))], axis=1) @ h.T
    return p[:, :2] / p[:, 2:3]


def _tv(g: np.ndarray, mask: np.ndarray) -> float:
    gx = np.diff(g, axis=1)[:-1, :]
    gy = np.diff(g, axis=0)[:, :-1]
    return float(np.sum(np.sqrt(gx**2 + gy**2)[mask[:-1, :-1]]))


def fuse(
    reference,
    neighbours: Sequence,
    predicted_shifts: Sequence,
    *,
    config: FusionConfig = FusionConfig(),
) -> FusionResult:
    """Fuse restored neighbouring frames onto a restored reference frame.

    Args:
        reference: `[h, w]` or `[h, w, 3]` float in [0, 1] (uint8/uint16 are scaled).
        neighbours: images of the reference's shape (restored neighbouring frames).
        predicted_shifts: per neighbour, `(dx, dy)` px, the event-predicted displacement of the
            content from the neighbour to the reference (content at `x` in the neighbour is at
            `x + shift` in the reference): `interframe_shift(events, t_mid_neighbour,
            t_mid_reference)`.
        config: the alignment and gate settings (`FusionConfig`).

    Returns:
        A `FusionResult` (image, per-pixel frame count, one report per neighbour).

    Raises:
        InputError: images of the wrong type or shape, or a shift count that does not match.
    """
    # The settings as local names, so the checks below read as the module docstring's list.
    radius, min_inliers = config.radius, config.min_inliers
    max_reprojection_error, max_prediction_error = config.max_reprojection_error, config.max_prediction_error
    max_refinement, min_overlap, tv_range = config.max_refinement, config.min_overlap, config.tv_range
    max_difference, consensus, ratio = config.max_difference, config.consensus, config.ratio
    ransac_threshold, refine, gate = config.ransac_threshold, config.refine, config.gate
    reference_weight, seed = config.reference_weight, config.seed
    clock = time.perf_counter
    t_start = clock()
    ref = _fusion_image(reference, "reference")
    nbs = [_fusion_image(n, f"neighbour {i}") for i, n in enumerate(neighbours)]
    shifts = np.asarray(predicted_shifts, np.float64).reshape(-1, 2) if len(nbs) else np.zeros((0, 2))
    if len(shifts) != len(nbs):
        raise InputError(f"fuse: {len(nbs)} neighbours but {len(shifts)} predicted shifts")
    if not np.all(np.isfinite(shifts)):
        raise InputError("fuse: predicted shifts must be finite")
    for i, n in enumerate(nbs):
        if n.shape != ref.shape:
            raise InputError(f"fuse: neighbour {i} has shape {n.shape}, the reference {ref.shape}")
    if max_prediction_error is None:
        max_prediction_error = radius
    h, w = ref.shape[:2]
    timings = dict.fromkeys(("sift", "match", "homography", "refine", "warp", "gate"), 0.0)

    t0 = clock()
    g_ref = luminance(ref)
    p_ref, d_ref = _sift(_to_8bit(g_ref))
    timings["sift"] += clock() - t0
    ones = np.ones((h, w), np.float32)
    centre = np.array([[(w - 1) / 2.0, (h - 1) / 2.0]])
    # Reference one-pixel differences (the scale of the difference check).
    dx_ref = np.diff(g_ref, axis=1)[:-1, :]
    dy_ref = np.diff(g_ref, axis=0)[:, :-1]
    if not reference_weight > 0:
        raise InputError(f"fuse: reference_weight must be > 0, got {reference_weight}")
    acc = float(reference_weight) * ref.astype(np.float64)
    count = np.ones((h, w), np.int32)
    reports: list[NeighbourReport] = []
    candidates = []  # (report position, warped image, valid mask, difference ratio)
    for i, (nb, shift) in enumerate(zip(nbs, shifts)):
        pred = (float(shift[0]), float(shift[1]))
        info: dict[str, Any] = {"index": i, "predicted_shift": pred}

        def done(reason, used=False, **kw):
            reports.append(NeighbourReport(used=used, reason=reason, **{**info, **kw}))

        t0 = clock()
        g_nb = luminance(nb)
        p_nb, d_nb = _sift(_to_8bit(g_nb))
        t1 = clock()
        m = _match(p_nb, d_nb, p_ref, d_ref, shift, radius, ratio)
        t2 = clock()
        timings["sift"] += t1 - t0
        timings["match"] += t2 - t1
        info.update(keypoints=len(p_nb), matches=len(m))
        if len(m) < max(4, min_inliers if gate else 4):
            done(f"too few SIFT matches within {radius:g} px of the event prediction "
                 f"({len(m)} < {max(4, min_inliers if gate else 4)})")
            continue
        src, dst = p_nb[m[:, 0]], p_ref[m[:, 1]]
        cv2.setRNGSeed(int(seed))
        H, inl = cv2.findHomography(
            src.astype(np.float32), dst.astype(np.float32), cv2.RANSAC, ransac_threshold,
            maxIters=2000, confidence=0.999,
        )
        timings["homography"] += clock() - t2
        if H is None or not np.all(np.isfinite(H)):
            done("RANSAC found no homography")
            continue
        if np.linalg.matrix_rank(H) < 3:  # degenerate matches (e.g. collinear): no inverse to refine or warp by
            done("RANSAC's homography is singular (degenerate matches)")
            continue
        inl = inl.ravel().astype(bool)
        rep = float(np.sqrt(np.mean(np.sum((apply_homography(H, src[inl]) - dst[inl]) ** 2, axis=1))))
        info.update(inliers=int(inl.sum()), reprojection_error=rep, homography=H)
        if gate and inl.sum() < min_inliers:
            done(f"too few RANSAC inliers ({int(inl.sum())} < {min_inliers})")
            continue
        if gate and rep > max_reprojection_error:
            done(f"reprojection error {rep:.2f} px > {max_reprojection_error:g} px")
            continue
        final = H
        if refine:
            t3 = clock()
            try:
                # ECC estimates the map from reference to neighbour coordinates.
                cc, W = cv2.findTransformECC(
                    g_ref.astype(np.float32), g_nb.astype(np.float32),
                    np.linalg.inv(H).astype(np.float32), cv2.MOTION_HOMOGRAPHY,
                    (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-6), None, 3,
                )
                refined = np.linalg.inv(W.astype(np.float64))
                refined /= refined[2, 2]
                ok = bool(np.all(np.isfinite(refined)))
            except (cv2.error, np.linalg.LinAlgError):  # ECC failed, or its map is singular
                ok, cc = False, math.nan
            timings["refine"] += clock() - t3
            if not ok:
                if gate:
                    done("ECC refinement did not converge")
                    continue
            else:
                # The refinement must stay consistent with the SIFT inliers (it corrects the
                # SIFT homography's extrapolation, which can be several px off at the corners;
                # an ECC run that slid into another optimum no longer fits the inliers).
                move = float(np.sqrt(np.mean(np.sum((apply_homography(refined, src[inl]) - dst[inl]) ** 2, axis=1))))
                info.update(refined_homography=refined, refinement=move, ecc=float(cc))
                if gate and move > max_refinement:
                    done(f"the ECC-refined homography misses the SIFT inliers by {move:.2f} px RMS "
                         f"(> {max_refinement:g} px)")
                    continue
                final = refined
        measured = apply_homography(final, centre)[0] - centre[0]
        err = float(np.hypot(*(measured - np.asarray(pred))))
        info.update(measured_shift=(float(measured[0]), float(measured[1])), prediction_error=err)
        if gate and err > max_prediction_error:
            done(f"homography translation is {err:.2f} px from the event prediction "
                 f"(> {max_prediction_error:g} px)")
            continue
        t4 = clock()
        warped = cv2.warpPerspective(nb, final, (w, h), flags=cv2.INTER_CUBIC,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        support = cv2.warpPerspective(ones, final, (w, h), flags=cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        # Bicubic reaches one pixel further than bilinear: keep pixels whose whole footprint
        # lies inside the neighbour.
        valid = cv2.erode((support > 0.999).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        timings["warp"] += clock() - t4
        t5 = clock()
        overlap = float(valid.mean())
        info.update(overlap=overlap)
        if gate and overlap < min_overlap:
            done(f"the warped neighbour covers {overlap:.0%} of the frame (< {min_overlap:.0%})")
            continue
        g_w = luminance(warped)
        inner = valid[:-1, :-1] & valid[1:, :-1] & valid[:-1, 1:]
        tv_ref = _tv(g_ref, valid)
        tv_r = _tv(g_w, valid) / tv_ref if tv_ref > 0 else math.inf
        scale = float(np.sqrt(0.5 * np.mean((dx_ref**2 + dy_ref**2)[inner]))) if inner.any() else 0.0
        diff = float(np.sqrt(np.mean((g_w - g_ref)[valid] ** 2))) if valid.any() else math.inf
        diff_r = diff / scale if scale > 0 else math.inf
        info.update(tv_ratio=tv_r, difference_ratio=diff_r)
        timings["gate"] += clock() - t5
        if gate and not (tv_range[0] <= tv_r <= tv_range[1]):
            what = "ringing or noise" if tv_r > tv_range[1] else "blur"
            done(f"total variation {tv_r:.3f}x the reference's, outside [{tv_range[0]:g}, "
                 f"{tv_range[1]:g}] (the neighbour shows {what} the reference does not)")
            continue
        if gate and diff_r > max_difference:
            done(f"differs from the reference by {diff_r:.2f}x its one-pixel difference "
                 f"(> {max_difference:g}): misaligned or other content")
            continue
        candidates.append((len(reports), warped, valid, diff_r))
        done("used", used=True)

    if gate and len(candidates) > 1:
        # Consensus: good neighbours differ from the reference by similar amounts; one much
        # further off than the closest is worse.
        d_min = min(c[3] for c in candidates)
        closest = next(reports[c[0]].index for c in candidates if c[3] == d_min)
        for c in candidates:
            if c[3] > consensus * d_min:
                reports[c[0]] = dataclasses.replace(
                    reports[c[0]], used=False,
                    reason=f"differs from the reference {c[3] / d_min:.2f}x as much as neighbour "
                    f"{closest} does (> {consensus:g}x)",
                )
        candidates = [c for c in candidates if reports[c[0]].used]
    for _, warped, valid, _ in candidates:
        vm = valid if warped.ndim == 2 else valid[..., None]
        acc += np.where(vm, warped, 0.0)
        count += valid

    weight = (count - 1) + float(reference_weight)
    weight = weight if ref.ndim == 2 else weight[..., None]
    image = ref.copy() if not candidates else np.clip(acc / weight, 0.0, 1.0).astype(np.float32)
    timings["total"] = clock() - t_start
    return FusionResult(
        image=image, count=count, neighbours=tuple(reports), reference_keypoints=len(p_ref),
        timings=timings,
    )
