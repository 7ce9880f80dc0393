"""Classical power line detector (OpenCV + numpy, no trained weights).

Built for what a conductor looks like in a UAV photo, not for edges:

1. **Ridge filter.** Multi-scale Hessian of the gray image at the expected
   conductor half-widths ``sigmas_px`` (px at a 649-px diagonal, scaled with
   the image). The sigma^2-normalised response of a bar of width w peaks at
   sigma = w / 2. Conductors are dark against sky and dark *or* bright
   against ground, so both polarities are scored: ``sigma^2 (max(+-l, 0) -
   |l_small|)`` with l the Hessian eigenvalue of largest magnitude (curvature
   across the line) and l_small the other (none along it).
2. **Edges and side lobes rejected.** Next to a step edge the intensity
   curves too, but there the gradient is large while on a line's axis it
   vanishes: ``edge_weight * sigma |grad|`` is subtracted (weight 1 cancels
   a step edge's lobe exactly). A line's flanks curve the other way (side
   lobes of opposite polarity, about 0.45 of the peak): a response counts
   only where the opposite polarity is not stronger within 2 sigma + 1.
3. **Orientation coherence.** The structure tensor integrated over a few
   conductor widths is one-directional along a conductor and isotropic in
   foliage or gravel; the response is weighted by its coherence
   ``(t1 - t2) / (t1 + t2)``. The same filter runs on the chroma channel
   (max - min of B, G, R), dark lines only: conductors are bare, achromatic
   metal, so against foliage or soil of similar brightness they are still
   a low-chroma line; per pixel the stronger of the two responses is kept.
4. **Centrelines.** Non-maximum suppression across the ridge direction and
   a minimum response give 1-px ridge pixels: ``contrast``, or for a thin
   scale (at most ``grow_max_sigma_px``) ``SEED_SNR`` x the local mean
   response, at least ``SEED_FLOOR`` (camera effects leave a thin
   conductor at 2-3 gray levels, under ``contrast``, on plain ground and
   stubble alike).
5. **Grouping.** Probabilistic Hough per orientation bin (only ridge pixels
   whose own direction agrees with the bin vote, so clutter of random
   orientation cannot line up by chance) finds near-straight segments;
   collinear segments (angle and offset within a conductor width) are
   merged; the ridge pixels along a merged line (same direction, within the
   offset) are fitted with a quadratic across it (a sagging span). Its width
   is the half-maximum width of its median cross profile, at most
   ``HW_PER_SIGMA`` x its ridge scale (crop rows spoil the profile).
   **Following.** Blur, JPEG and noise halve a thin conductor's ridge
   response, so over texture its ridge pixels (above ``contrast``) break up
   and the Hough extent is a fragment. A thin line (median ridge scale at
   most ``grow_max_sigma_px``: wide crop rows are not followed) is followed
   on the dense response along its curve, continued straight: a step
   counts where the response within 1 px exceeds ``grow_snr`` x the mean
   response of its quieter flank (4-8 px off: the local texture level; a
   crop row beside it raises one side) and ``GROW_FLOOR``; the line grows over such steps while half of a window
   supports it, bridging ``max_gap``, and is refitted (a second pass along
   the refitted curve where the first grew and did not reach the border).
   **Siblings.** Conductors of a span run side by side: the mean response
   along the longest followed line's curve, shifted across the image,
   peaks at each neighbour whose ridge pixels never made a Hough segment;
   a peak over ``SIB_SNR`` x the profile's median is followed from the
   shifted curve and kept if it beats its flanks (``grow_snr``), has at
   least ``SIB_REL`` of the template's response (same cable, same range)
   and evidence along ``SIB_COVER`` of the curve (it runs as far as its
   neighbour does).
6. **Clutter rejection.** Confidence = min(L, 1) with L = supported length /
   (``full_length`` x diagonal) (conductors cross much of the frame, clutter
   is short) x ``1 - exp(-(median response / contrast_ref) sqrt(L))`` (the
   evidence for a line of contrast A seen over a length L in noise grows as
   A sqrt(L): faint short texture ridges score low, a faint conductor that
   crosses the whole frame, as against the ground in the lower pair, does
   not) x a Gaussian in the angle to the dominant direction of the long
   lines (``parallel_deg``: conductors run nearly parallel). The contrast
   term is A / ``contrast_ref`` (fixed gray levels), or for a followed line
   its response over its flanks' level (+ ``SNR_FLOOR``) / ``snr_ref``: a
   faint conductor on plain ground is sure, the same ridge inside texture
   as strong as itself is not (nor a roof edge of fair contrast). A line at
   the widest scale searched is wider than any conductor the scales expect:
   its confidence is scaled by its response over its quieter flank's
   (``WIDE_FLANK_SIGMAS`` of its scale off) / ``snr_ref``, at most 1 (a dark
   band on sky keeps it, a crop row among crop rows does not). A weaker line
   parallel to a stronger one inside its band over most
   (``DUPLICATE_OVERLAP_PCT``) of their overlap is dropped (the same
   conductor seen twice; a 2-conductor bundle seen nearly end-on, a few px
   apart, comes out as one line at the bundle centre).
7. **Output.** Each line is drawn as a band of its measured width valued by
   its confidence (the probability map); lines of at least
   ``centre_confidence`` are drawn 1 px wide and thinned
   (``cv2.ximgproc.thinning``) into the centreline mask.

Images above ``work_diag_px`` are processed downscaled and the lines scaled
back, so a 1280x960 frame costs about what a 640x480 one does. For speed the
ridge scales above ``HALF_RES_SIGMA_PX`` and the structure tensor
integration run on a half-resolution copy, directions (Hessian
eigenvectors) are read only at the seed pixels, from each scale's kept
blurred image (:func:`sparse_hessian`), the element-wise work uses OpenCV
kernels writing into per-thread scratch arrays kept between calls
(:class:`_Scratch`: fresh frame-sized arrays cost page faults, a third of
the CPU on glibc's default heap; the onboard run keeps its heap warm, where
the rewrite saves 6 % of a call), and the centreline mask is thinned sparsely
(:func:`clearance_engine.evaluation.metrics_detection.thin`). The responses
are bit for bit the plain formulation's and the directions equal to float
rounding: the same lines (session 18: on the development families' frames
one centreline pixel of 619k moved).

Tuning record (PLD-UAV, Zhang et al. 2019; both subsets, ODS-F of the
outline maps): only ``contrast_ref`` and ``full_length`` were swept
(contrast_ref 4 / 8 / 16 / 32 x full_length 0.25 / 0.4 / 0.6 / 0.9); the
ranking of the settings agreed on PLDU and PLDM. The other values are the
physical choices written next to them, set once and not swept. The sqrt(L)
length evidence (``length_evidence`` = 1; 0 = the contrast term alone) was
added for faint conductors over cluttered ground (synthetic lower-pair
frames, where without it full-length conductors scored 0.46-0.47, under
``centre_confidence``); on PLD-UAV it moved ODS-F (greedy matching) by
-0.013 / -0.010 on the even / odd halves of PLDU and 0.000 / 0.000 on PLDM;
contrast_ref 10 / 16 / 24 re-checked with it on PLDU's even half (0.740 /
0.761 / 0.761), 16 kept.
Following and the texture-relative contrast (session 16) were chosen on the
development families' frames of benchmarks/detection_families.py (survey,
``--effects random``; recall pooled over the 9 families, precision 1.000
throughout): grow_snr 4 / 3 / 2 / 1.5 -> 0.866 / 0.882 / 0.897 / 0.905
(2 kept: a line that grows over steps near the texture level can run past
a conductor's end, which these frames, crossed end to end, do not test);
grow_max_sigma_px 1.0 / 1.6: 0.778 / 0.832 (with crop rows followed too,
croprows-parallel's precision fell to 0.66); snr_ref 0 / 12 / 8 / 5 / 3:
0.832 / 0.844 / 0.868 / 0.882 / 0.882 (5 kept). PLD-UAV only checked it
(ODS-F PLDU / PLDM 0.781 / 0.974 before, 0.792 / 0.982 after); with the
median-offset duplicate rule, followed lines took PLDM to 0.972 (two
converging conductors taken for one), hence the 80 % rule.
Seeding, the quieter flank, GROW_FLOOR 2 -> 0.5, siblings and the width
bound (session 17) were chosen the same way (10 families): pooled recall
0.902 -> 0.993, precision 1.000; SEED_SNR 5 / 5.5 / 6 / 6.5 / 7: 0.986 /
0.986 / 0.993 / 0.983 / 0.981 (stubble 0.89-0.97, precision 1.000 once
siblings need SIB_COVER; before that 6.5 took crop rows to 0.93). PLD-UAV
checked it only: ODS-F PLDU / PLDM 0.792 / 0.982 -> 0.808 / 0.987.
The wide-line flank test (session 18) was added for one frame of survey
croprows-parallel with pair-drawn camera effects (precision 0.917 -> 1.000;
every other development cell the same to three decimals but survey
plain-roofs with effects, recall 0.996 -> 0.995); its flank distances
were set once, not swept; PLD-UAV checked it only: 0.808 / 0.987 -> 0.811 /
0.987.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass, replace
from typing import NamedTuple

import cv2
import numpy as np

from clearance_engine.backends import LINE_DETECTOR, BackendSpec
from clearance_engine.errors import ShapeError
from clearance_engine.evaluation.metrics_detection import thin
from clearance_engine.hookspecs import hookimpl

REF_DIAG_PX = 649.0     # diagonal of a 540x360 PLD-UAV photo: the unit of the px values below
# Seeding (issue 21): camera effects leave a thin conductor at 2-3 gray levels
# of ridge response, under ``contrast``, over plain ground as over stubble.
SEED_SNR = 6.0     # a thin-scale ridge pixel counts above this x the local mean response ...
SEED_BOX = 8.0     # ... (box of 2 x this px, x k) ...
SEED_FLOOR = 2.0   # ... and this many gray levels (``contrast`` where the texture is strong)
# Siblings: conductors of a span run side by side; one followed line finds the others.
SIB_SNR = 2.0      # a sibling's mean response along the template over the profile's median (0: off)
SIB_REL = 0.25     # ... and at least this share of the template's response (same cable, same range)
SIB_MAX = 6        # most siblings followed per image
SIB_STEP = 4.0     # px between the samples along the template
SIB_COVER = 0.8    # a sibling has evidence along this share of the template's curve shifted onto it
SIB_MIN_OFFSET = 4.0  # px (x k): nearer than this (or inside a sure line's band) is not a sibling
HW_PER_SIGMA = 2.0    # half width at most this x the line's ridge scale (crop rows spoil its profile)
HALF_RES_SIGMA_PX = 2.2  # ridge scales above this (px) are filtered at half resolution
SCALE_TOL = 1.0 + 1e-6   # ridge scales are float32: one equal to a bound must compare as equal


@dataclass(frozen=True)
class ClassicalParams:
    """Parameters; ``*_px`` values are px at a 649-px image diagonal and scale
    with the diagonal of the processed image.

    work_diag_px:    images larger than this are processed downscaled to it.
    sigmas_px:       Hessian scales = expected conductor half-widths.
    edge_weight:     how much gradient (step-edge evidence) cancels ridge.
    coherence_px:    structure tensor integration scale.
    contrast:        minimum ridge response (gray levels) of a ridge pixel;
                     a line of contrast A gives about 0.48 A at its scale.
    contrast_ref:    median ridge response along a line at which its
                     contrast term is 1 - 1/e (weak texture ridges score low).
    min_length:      shortest Hough segment, fraction of the diagonal.
    max_gap:         largest gap bridged in a segment, fraction of the diagonal.
    merge_angle_deg: collinear segments merge within this angle ...
    merge_offset_px: ... and this perpendicular offset.
    full_length:     supported length (fraction of the diagonal) that gives
                     confidence 1; conductors cross the frame.
    parallel_deg:    angular spread of a conductor family (perspective and
                     several spans); farther lines are down-weighted.
    min_half_width_px: narrowest drawn half band.
    centre_confidence: lines at least this confident go into the centreline
                     mask (all go into the probability map). 0.35, chosen
                     on the development families' frames (results page,
                     "Line detection per family"): at 0.5 thin conductors
                     over crop rows, roofs or under a low sun, at 0.48-0.49,
                     were left out.
    bin_deg:         orientation bin of the Hough voting.
    max_half_width_px: widest conductor half width measured.
    chroma_weight:   weight of the chroma (max - min of B, G, R) channel, on
                     which a grey conductor is a dark line; 0 = gray only.
    length_evidence: exponent of sqrt(L) in the contrast evidence (1: A sqrt(L),
                     noise averaged along the line; 0: contrast alone).
    reference_gray:  a dark image (median gray below this) is brightened to
                     it before detection, so contrast thresholds act on
                     relative (Weber) contrast: under-exposure or a low sun
                     scales every contrast down alike. 0 disables.
    max_gain:        the most a dark image is brightened.
    grow_snr:        a followed step's response over its flanks' level
                     (module docstring, "Following"); 0 disables following.
    grow_max_sigma_px: lines whose median ridge scale is above this are
                     not followed (crop rows and other wide stripes).
    snr_ref:         a followed line's response over its flanks' level at
                     which its contrast term is 1 - 1/e (with the length
                     term); 0: the fixed contrast_ref alone.
    """

    work_diag_px: float = 800.0
    sigmas_px: tuple[float, ...] = (1.0, 1.6, 2.5, 4.0)
    edge_weight: float = 1.0
    coherence_px: float = 4.0
    contrast: float = 4.0
    contrast_ref: float = 16.0
    min_length: float = 0.08
    max_gap: float = 0.02
    merge_angle_deg: float = 2.0
    merge_offset_px: float = 2.5
    full_length: float = 0.4
    parallel_deg: float = 12.0
    min_half_width_px: float = 0.5
    centre_confidence: float = 0.35
    bin_deg: float = 10.0
    max_half_width_px: float = 8.0
    chroma_weight: float = 1.0
    length_evidence: float = 1.0
    reference_gray: float = 70.0
    max_gain: float = 4.0
    grow_snr: float = 2.0
    grow_max_sigma_px: float = 1.6
    snr_ref: float = 5.0



def exposure_gain(image: np.ndarray, reference_gray: float, max_gain: float) -> float:
    """The factor that lifts a dark image's median gray to ``reference_gray``
    (1 for an image at or above it, or with the reference 0; at most
    ``max_gain``). An 8-pixel grid sample keeps it cheap."""
    if reference_gray <= 0:
        return 1.0
    sample = np.asarray(image)[::8, ::8]
    gray = sample.mean(axis=2) if sample.ndim == 3 else sample
    median = float(np.median(gray))
    if median >= reference_gray:
        return 1.0
    return float(min(max_gain, reference_gray / max(median, 1.0)))

@dataclass
class DetectedLine:
    """One conductor hypothesis in image px (x right, y down).

    points_px:  (M, 2) float64 polyline (x, y) along the fitted centreline.
    half_width_px: float, px, half the estimated conductor width.
    confidence: float in [0, 1].
    angle_rad:  float, direction in [0, pi).
    """

    points_px: np.ndarray
    half_width_px: float
    confidence: float
    angle_rad: float


def _check_image(image: np.ndarray) -> None:
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 \
            or image.dtype != np.uint8:
        raise ShapeError(f"image must be (H, W, 3) uint8 BGR, got "
                         f"{getattr(image, 'shape', None)} {getattr(image, 'dtype', None)}")


class _Scratch:
    """Named scratch arrays kept between calls, one set per thread (the
    pipeline runs a pair's two images on two threads). Fresh frame-sized
    arrays cost page faults: 5k minor faults per 1280x960 image, ~30 % of
    the detector's CPU on glibc's default heap (measured; onboard.run's
    keep_heap_warm already avoids most of them). A buffer grows to the largest size asked
    of it (35 arrays, 25 MB per thread at the 640x480 work size) and is
    handed out as a contiguous view of the size asked; a view holds until
    its name is asked for again, so nothing that leaves a call may live in
    one."""

    def __init__(self):
        self._bufs: dict[str, np.ndarray] = {}

    def get(self, name: str, shape: tuple[int, ...], dtype=np.float32) -> np.ndarray:
        dtype = np.dtype(dtype)
        n = math.prod(shape)
        buf = self._bufs.get(name)
        if buf is None or buf.size < n or buf.dtype != dtype:
            buf = self._bufs[name] = np.empty(max(n, 1), dtype)
        return buf[:n].reshape(shape)


_THREAD = threading.local()


def _scratch() -> _Scratch:
    """This thread's scratch arrays."""
    ws = getattr(_THREAD, "scratch", None)
    if ws is None:
        ws = _THREAD.scratch = _Scratch()
    return ws


def _scale_response(g: np.ndarray, s: float, edge_weight: float, dark_only: bool,
                    ws: _Scratch, tag: str = ""):
    """Dark and bright line response of one scale on image ``g`` (already at
    the resolution where ``s`` px is the scale): ``(blurred, dark, bright)``,
    (H, W) float32 scratch views (``bright`` None with ``dark_only``);
    ``blurred`` (named by ``tag``) is kept for the directions
    (:func:`sparse_hessian`), the others are reused by the next scale.

    With l_big, l_small the Hessian eigenvalues h +- disc of larger and
    smaller magnitude, |l_big| - |l_small| = 2 min(|h|, disc); of a dark
    line (h > 0) that is min(2h, 2 disc), of a bright one min(-2h, 2 disc),
    and a min below 0 is the other polarity, so each polarity is
    ``s^2 max(min(+-2h, 2 disc) - edge_weight |grad| / s, 0)`` without a
    mask. Temporaries are written in place (dst=; element-wise cv2 ops
    allow dst to alias a source); the values are bit for bit those of the
    masked formulation (tests/onboard/test_speed_equivalence.py)."""
    sh = g.shape
    G = cv2.GaussianBlur(g, (0, 0), s, dst=ws.get(tag + "blur", sh))
    # 3x3 Sobel kernels are 4x (second) and 8x (first) the derivatives
    a = cv2.Sobel(G, cv2.CV_32F, 2, 0, dst=ws.get("a", sh), ksize=3, scale=0.25)
    b = cv2.Sobel(G, cv2.CV_32F, 0, 2, dst=ws.get("b", sh), ksize=3, scale=0.25)
    c = cv2.Sobel(G, cv2.CV_32F, 1, 1, dst=ws.get("c", sh), ksize=3, scale=0.5)    # 2 dxy
    h = cv2.add(a, b, dst=ws.get("h", sh))                                         # 2 h
    disc = cv2.magnitude(cv2.subtract(a, b, dst=a), c, b)                          # 2 disc
    gx = cv2.Sobel(G, cv2.CV_32F, 1, 0, dst=a, ksize=3, scale=0.125)
    gy = cv2.Sobel(G, cv2.CV_32F, 0, 1, dst=c, ksize=3, scale=0.125)
    grad = cv2.magnitude(gx, gy, a)
    s2 = np.float32(s * s)

    def polarity(curv, dst):
        r = cv2.min(curv, disc, dst=dst)
        r = cv2.scaleAdd(grad, -edge_weight * s / (s * s), r, dst=r)
        r = cv2.max(r, 0.0, dst=r)
        r *= s2
        return r

    dark = polarity(h, ws.get("dark", sh))
    if dark_only:
        return G, dark, None
    return G, dark, polarity(np.negative(h, out=h), disc)


def _nonzero(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ys, xs) int64 of the nonzero pixels of a uint8 mask (cv2: much
    faster than numpy on large sparse masks), in row-major order."""
    pts = cv2.findNonZero(mask)
    if pts is None:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    pts = pts.reshape(-1, 2).astype(np.int64)
    return pts[:, 1], pts[:, 0]


def sparse_hessian(blurred: np.ndarray, ys: np.ndarray, xs: np.ndarray):
    """``(dxx, dxy, dyy)`` (N,) float32 of ``blurred`` at pixels (ys, xs): the
    3x3 Sobel derivatives (scale 1/4, reflected border) that the dense
    filter would give there, read only where a direction is needed."""
    H, W = blurred.shape
    ys, xs = np.asarray(ys, np.int64), np.asarray(xs, np.int64)
    # reflect-101 border: row -1 is row 1, row H is row H - 2
    rows = np.stack([np.minimum(np.abs(ys - 1), H - 1), ys, np.maximum((H - 1) - np.abs(H - 2 - ys), 0)])
    cols = np.stack([np.minimum(np.abs(xs - 1), W - 1), xs, np.maximum((W - 1) - np.abs(W - 2 - xs), 0)])
    v = blurred.ravel().take((rows * W)[:, None, :] + cols[None, :, :])      # (row, col, N)
    two, quarter = np.float32(2), np.float32(0.25)
    d2x = v[:, 0] - two * v[:, 1] + v[:, 2]                 # [1, -2, 1] along each row
    sx = v[:, 0] + two * v[:, 1] + v[:, 2]                  # [1, 2, 1] along each row
    dxx = (d2x[0] + two * d2x[1] + d2x[2]) * quarter
    dxy = ((v[2, 2] - v[2, 0]) - (v[0, 2] - v[0, 0])) * quarter
    dyy = (sx[0] - two * sx[1] + sx[2]) * quarter
    return dxx, dxy, dyy


class _Ridge:
    """Multi-scale ridge response of one channel.

    response:  (H, W) float32, the strongest response over the scales.
    index:     (H, W) uint8, the scale that gives it (the first of equals).
    levels:    per scale ``(factor, blurred)``: its blurred image at its own
               resolution (full / ``factor``), whose Hessian gives the
               directions; only the direction is used, so half-resolution
               components are not rescaled.
    """

    def __init__(self, response, index, levels, sigmas):
        self.response, self.index, self.levels = response, index, levels
        self.sigmas = np.asarray(sigmas, np.float32)

    def at(self, ys: np.ndarray, xs: np.ndarray):
        """``(hxx, hxy, hyy, sigma)`` at pixels (ys, xs) of the scale that
        responds most there, (N,) float32 each."""
        idx = self.index.take(ys * self.index.shape[1] + xs) if ys.size else np.zeros(0, np.uint8)
        out = np.zeros((3, ys.size), np.float32)
        for i, (f, blurred) in enumerate(self.levels):
            sel = np.nonzero(idx == i)[0]
            if sel.size == 0:
                continue
            hy, hx = ys[sel], xs[sel]
            if f != 1:
                hy = np.minimum(hy // f, blurred.shape[0] - 1)
                hx = np.minimum(hx // f, blurred.shape[1] - 1)
            out[:, sel] = sparse_hessian(blurred, hy, hx)
        return out[0], out[1], out[2], self.sigmas[idx]


def _ridge_parts(gray: np.ndarray, sigmas: tuple[float, ...], edge_weight: float,
                 dark_only: bool = False, ws: _Scratch | None = None, tag: str = "") -> _Ridge:
    """The multi-scale response of :func:`ridge_response`, directions kept
    sparse-readable (:class:`_Ridge`); its arrays are ``ws`` views named
    by ``tag`` (a fresh scratch set when None)."""
    ws = ws if ws is not None else _Scratch()
    H, W = gray.shape
    best = ws.get(tag + "best", (H, W))
    index = ws.get(tag + "index", (H, W), np.uint8)
    levels = []
    half = None
    for i, s in enumerate(sigmas):
        if s > HALF_RES_SIGMA_PX:
            if half is None:
                # 2x2 area averaging is a blur of variance 1/3 px^2 at full resolution
                hs = ((H + 1) // 2, (W + 1) // 2)
                half = cv2.resize(gray, hs[::-1], dst=ws.get("half", hs), interpolation=cv2.INTER_AREA)
            f, src, s_here = 2, half, math.sqrt(s * s - 1.0 / 3.0) / 2
        else:
            f, src, s_here = 1, gray, s
        sh = src.shape
        blurred, dark, bright = _scale_response(src, s_here, edge_weight, dark_only, ws, f"{tag}{i}")
        # a line's flanks curve the other way (side lobes, ~0.45 of the
        # peak): a response counts only where the opposite polarity is not
        # stronger nearby (square window: separable, fast). Each pixel is
        # dark or bright, so the winners of both polarities share one map.
        if dark_only:
            r = dark
        else:
            rad = int(math.ceil(2 * s_here + 1))
            ker = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * rad + 1, 2 * rad + 1))
            near = cv2.dilate(bright, ker, dst=ws.get("c", sh))
            dark_wins = cv2.compare(dark, near, cv2.CMP_GE, dst=ws.get("m1", sh, np.uint8))
            near = cv2.dilate(dark, ker, dst=near)
            bright_wins = cv2.compare(bright, near, cv2.CMP_GE, dst=ws.get("m2", sh, np.uint8))
            r = ws.get("h", sh)              # free once bright is made
            r.fill(0)
            cv2.copyTo(dark, dark_wins, r)
            cv2.copyTo(bright, bright_wins, r)
        if f != 1:
            r = cv2.resize(r, (W, H), dst=ws.get("a", (H, W)), interpolation=cv2.INTER_LINEAR)
        if i == 0:
            np.copyto(best, r)
            index.fill(0)
        else:
            # index = i where this scale is stronger (scales come in order, so
            # i is above every earlier index)
            wins = cv2.compare(r, best, cv2.CMP_GT, dst=ws.get("m1", (H, W), np.uint8))
            cv2.max(index, cv2.min(wins, i, dst=wins), dst=index)
            cv2.max(best, r, dst=best)
        levels.append((f, blurred))
    return _Ridge(best, index, levels, sigmas)


def hessian_normal(hxx, hxy, hyy) -> np.ndarray:
    """Across-line direction (rad), same shape as the inputs: the
    eigenvector (dxy, l - dxx) of the Hessian eigenvalue of larger magnitude."""
    hxx, hxy, hyy = (np.asarray(a, np.float64) for a in (hxx, hxy, hyy))
    h = 0.5 * (hxx + hyy)
    disc = np.sqrt(0.25 * (hxx - hyy) ** 2 + hxy * hxy)
    lam = h + np.where(h >= 0, disc, -disc)
    normal = np.arctan2(lam - hxx, hxy)
    normal = np.where(np.abs(hxy) < 1e-9, np.where(np.abs(hxx) >= np.abs(hyy), 0.0, np.pi / 2),
                      normal)
    return normal.astype(np.float32)


def ridge_response(gray: np.ndarray, sigmas: tuple[float, ...], edge_weight: float,
                   dark_only: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Multi-scale line response, dark and bright lines alike.

    Scales above ``HALF_RES_SIGMA_PX`` are filtered on a half-resolution
    copy (the sigma^2-normalised response does not depend on the pixel
    size; 4x fewer pixels) and brought back by bilinear interpolation; a
    line centre between half-resolution samples (up to 1 px away) then
    responds up to ~20 % less (measured: a bar 8 px wide, scale 4 px).

    :param gray: (H, W) float32 gray levels 0..255.
    :param sigmas: scales in px.
    :param dark_only: score only lines darker than their surround.
    :returns: ``(response, normal_angle, best_sigma)``: (H, W) float32 each;
        response in gray levels, normal_angle (rad) the direction across the
        line, best_sigma (px) the scale of the strongest response.
    """
    rd = _ridge_parts(gray, sigmas, edge_weight, dark_only)
    ys, xs = np.indices(gray.shape).reshape(2, -1)
    hxx, hxy, hyy, sig = rd.at(ys, xs)
    return (rd.response, hessian_normal(hxx, hxy, hyy).reshape(gray.shape),
            sig.reshape(gray.shape))


def coherence(gray: np.ndarray, sigma_int: float, ws: _Scratch | None = None) -> np.ndarray:
    """Structure tensor coherence (t1 - t2) / (t1 + t2), (H, W) float32 in [0, 1]
    (a ``ws`` view, reused by the next ridge scale; fresh when ``ws`` is None).

    The gradient products are taken at full resolution (thin lines keep
    their gradients) and integrated on a half-resolution copy (the
    integration blur is wide and smooth).

    :param gray: (H, W) float32 image; sigma_int: px, integration scale.
    """
    ws = ws if ws is not None else _Scratch()
    H, W = gray.shape
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, dst=ws.get("a", (H, W)), ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, dst=ws.get("b", (H, W)), ksize=3)
    size = ((W + 1) // 2, (H + 1) // 2)
    hs = (size[1], size[0])
    s = math.sqrt(max(sigma_int * sigma_int - 1.0 / 3.0, 0.25)) / 2
    prod, small = ws.get("c", (H, W)), ws.get("half", hs)
    j = [cv2.GaussianBlur(cv2.resize(cv2.multiply(a, b, dst=prod), size, dst=small,
                                     interpolation=cv2.INTER_AREA), (0, 0), s, dst=ws.get(f"j{n}", hs))
         for n, (a, b) in enumerate(((gx, gx), (gy, gy), (gx, gy)))]
    # coh = magnitude(j0 - j1, 2 j2) / (j0 + j1 + 1e-6)
    num = cv2.magnitude(cv2.subtract(j[0], j[1], dst=small), np.multiply(j[2], 2.0, out=j[2]), small)
    den = np.add(j[0], j[1], out=j[0])
    den += np.float32(1e-6)
    coh = np.divide(num, den, out=num)
    return cv2.resize(coh, (W, H), dst=ws.get("a", (H, W)), interpolation=cv2.INTER_LINEAR)


def _nms_sparse(response, ys, xs, normal_c, rad) -> np.ndarray:
    """Which candidate pixels (ys, xs) with across-line direction normal_c
    and radius rad (px) are maxima along their normal: (N,) bool."""
    h, w = response.shape
    flat = response.ravel()                 # flat take: cheaper than 2-D indexing
    r = flat.take(ys * w + xs)
    c, s_ = np.cos(normal_c), np.sin(normal_c)
    ok = np.ones(ys.size, bool)
    act = np.arange(ys.size)
    for step in range(1, int(math.ceil(float(rad.max(initial=1.0)))) + 1):
        # within the radius, inclusive (float-safe); only those still standing
        # (both only shrink as the step grows)
        act = act[ok[act] & (rad[act] >= step - 1e-3)]
        if act.size == 0:
            break
        ya, xa, ra = ys[act], xs[act], r[act]
        dy, dx = step * s_[act], step * c[act]
        lost = np.zeros(act.size, bool)
        for sgn in (1, -1):
            ny = np.rint(ya + (dy if sgn == 1 else -dy)).astype(np.int64)
            nx = np.rint(xa + (dx if sgn == 1 else -dx)).astype(np.int64)
            np.minimum(np.maximum(ny, 0, out=ny), h - 1, out=ny)     # clip, without np.clip's overhead
            np.minimum(np.maximum(nx, 0, out=nx), w - 1, out=nx)
            # strict on one side so a flat top keeps exactly one pixel
            nb = flat.take(ny * w + nx)
            beaten = (nb > ra) if sgn == 1 else (nb >= ra)
            lost |= beaten & ((ny != ya) | (nx != xa))
        ok[act[lost]] = False
    return ok


HOUGH_THETA_RAD = np.pi / 360   # Hough angle step


def _segments(shape: tuple[int, int], ys: np.ndarray, xs: np.ndarray, dirs: np.ndarray,
              diag: float, p: ClassicalParams) -> np.ndarray:
    """Near-straight segments, (N, 4) float64 x1, y1, x2, y2.

    Probabilistic Hough per orientation bin: only ridge pixels whose own
    direction agrees with the bin vote, so dense clutter of random
    orientation (foliage, gravel) cannot line up by chance.
    """
    nbins = int(round(180.0 / p.bin_deg))
    ws = _scratch()
    half = math.radians(p.bin_deg)          # window: one bin each side, overlapping
    out = []
    # sorted by direction, a bin's pixels are one or two index ranges: the
    # exact window test runs on those only (the mask voted is the same)
    order = np.argsort(dirs)
    d_s = dirs[order]
    pad = 1e-4

    def window(lo, hi):
        parts = []
        if lo < 0:
            parts.append(np.arange(np.searchsorted(d_s, lo + math.pi), d_s.size))
        if hi > math.pi:
            parts.append(np.arange(np.searchsorted(d_s, hi - math.pi, "right")))
        parts.append(np.arange(np.searchsorted(d_s, max(lo, 0.0)),
                               np.searchsorted(d_s, min(hi, math.pi), "right")))
        return order[np.concatenate(parts)]

    for b in range(nbins):
        phi = b * math.pi / nbins
        idx = window(phi - half - pad, phi + half + pad)
        idx = idx[np.abs(((dirs[idx] - phi) + math.pi / 2) % math.pi - math.pi / 2) <= half]
        if idx.size < p.min_length * diag * 0.5:
            continue
        # the image up to the bin's last row and column: the origin (so every
        # rho and the vote order) stays, the accumulator shrinks with it
        by, bx = ys[idx], xs[idx]
        m = ws.get("hough", (int(by.max()) + 1, int(bx.max()) + 1), np.uint8)
        m.fill(0)
        m[by, bx] = 255
        lines = cv2.HoughLinesP(m, 1, HOUGH_THETA_RAD,
                                threshold=max(int(p.min_length * diag * 0.5), 5),
                                minLineLength=p.min_length * diag, maxLineGap=p.max_gap * diag)
        if lines is None:
            continue
        seg = lines.reshape(-1, 4).astype(np.float64)
        ang = np.mod(np.arctan2(seg[:, 3] - seg[:, 1], seg[:, 2] - seg[:, 0]), np.pi)
        da = np.abs(((ang - phi) + math.pi / 2) % math.pi - math.pi / 2)
        out.append(seg[da <= 0.5 * math.pi / nbins])
    return np.concatenate(out) if out else np.zeros((0, 4), np.float64)


def _merge(segs: np.ndarray, angle_tol: float, offset_tol: float) -> list[list[int]]:
    n = len(segs)
    parent = list(range(n))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    d = segs[:, 2:] - segs[:, :2]
    ang = np.mod(np.arctan2(d[:, 1], d[:, 0]), np.pi)
    nrm = np.stack([-np.sin(ang), np.cos(ang)], 1)
    for i in range(n):
        for j in range(i + 1, n):
            da = abs(ang[i] - ang[j])
            da = min(da, np.pi - da)
            if da > angle_tol:
                continue
            # both endpoints of j close to line i and vice versa
            oi = np.abs((segs[j].reshape(2, 2) - segs[i, :2]) @ nrm[i]).max()
            oj = np.abs((segs[i].reshape(2, 2) - segs[j, :2]) @ nrm[j]).max()
            if min(oi, oj) <= offset_tol:
                parent[find(i)] = find(j)
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(find(i), []).append(i)
    return list(groups.values())


def profile_half_width(gray: np.ndarray, poly: np.ndarray, max_half: float) -> float:
    """Half the conductor width from its cross profile (half-maximum width).

    :param gray: (H, W) float32 gray levels.
    :param poly: (M, 2) float64 centreline polyline (x, y) px.
    :param max_half: px, largest half width considered.
    :returns: px, >= 0.5.
    """
    seg = np.diff(poly, axis=0)
    seglen = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seglen)])
    if cum[-1] <= 0:
        return 0.5
    along = np.linspace(0.05, 0.95, 24) * cum[-1]
    x = np.interp(along, cum, poly[:, 0])
    y = np.interp(along, cum, poly[:, 1])
    d = poly[-1] - poly[0]
    d = d / max(np.linalg.norm(d), 1e-9)
    nx, ny = -d[1], d[0]
    step = 0.25
    offs = np.arange(-3 * max_half, 3 * max_half + step / 2, step, dtype=np.float32)
    mx = (x[:, None] + offs[None, :] * nx).astype(np.float32)
    my = (y[:, None] + offs[None, :] * ny).astype(np.float32)
    prof = cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    prof = np.median(prof, axis=0)
    outer = np.abs(offs) >= 2 * max_half
    bg = float(np.median(prof[outer]))
    centre = np.abs(offs) <= 1.5
    dev = prof - bg
    i0 = int(np.nonzero(centre)[0][np.argmax(np.abs(dev[centre]))])
    peak = dev[i0]
    if peak == 0:
        return 0.5
    above = np.sign(peak) * dev >= 0.5 * abs(peak)
    lo = i0
    while lo > 0 and above[lo - 1]:
        lo -= 1
    hi = i0
    while hi < above.size - 1 and above[hi + 1]:
        hi += 1
    return float(np.clip(0.5 * (hi - lo + 1) * step, 0.5, max_half))


GROW_PASSES = 2          # grow, refit, grow again along the refitted curve
GROW_ON = (-1.0, -0.5, 0.0, 0.5, 1.0)   # px (x k) across the curve: on the line ...
GROW_FLANK = (4.0, 5.0, 6.0, 7.0, 8.0)  # ... and its flanks, each side
SNR_FLOOR = 0.5          # gray levels added to the flanks' level: plain ground is not noise-free
GROW_FLOOR = 0.5         # gray levels: the least response a followed step has
GROW_DENSITY = 0.5       # share of supported steps within a window that extends a line


def _moving_mean(v: np.ndarray, win: int) -> np.ndarray:
    """Mean of ``v`` over a centred window of ``win`` samples (shrunk at the ends)."""
    cs = np.concatenate([[0.0], np.cumsum(v, dtype=np.float64)])
    i = np.arange(v.size)
    lo, hi = np.maximum(i - win // 2, 0), np.minimum(i + win // 2 + 1, v.size)
    return (cs[hi] - cs[lo]) / (hi - lo)


def _extend(ok: np.ndarray, a: int, b: int, gap: int) -> tuple[int, int]:
    """Grow the index span [a, b] over the ``ok`` steps beyond it, bridging
    at most ``gap`` steps without one."""
    def reach(idx, start):
        if idx.size == 0:
            return start
        d = np.abs(np.diff(np.concatenate([[start], idx])))
        brk = np.flatnonzero(d > gap)
        if brk.size == 0:
            return int(idx[-1])
        return int(idx[brk[0] - 1]) if brk[0] > 0 else start
    right = np.flatnonzero(ok[b + 1:]) + b + 1
    left = (np.flatnonzero(ok[:a]))[::-1]
    return reach(left, a), reach(right, b)


def _sample_curve(resp, c, u, nrm, ss, tco):
    """The response at the points ``c + s u + t nrm`` for the positions
    ``ss`` (S,) along and ``tco`` (O, S) across (bilinear, 0 beyond the
    image): ``(samples, inside)``, (O, S) float32 and bool."""
    H, W = resp.shape
    mx = (c[0] + ss * u[0] + tco * nrm[0]).astype(np.float32)
    my = (c[1] + ss * u[1] + tco * nrm[1]).astype(np.float32)
    inside = (mx >= 0) & (mx <= W - 1) & (my >= 0) & (my <= H - 1)
    return cv2.remap(resp, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0), inside


def _grow(resp, c, u, nrm, s_n, t_n, coef, diag, k, p):
    """Follow a line beyond (and through the gaps of) its ridge pixels on the
    dense response: a step along the curve counts where the strongest
    response within 1 px of it exceeds ``grow_snr`` times the mean response
    of its flanks (4-8 px off, both sides, averaged over the bridging
    window: the local texture level) and ``GROW_FLOOR``, and the line
    grows over such steps while at least ``GROW_DENSITY`` of a window
    supports it. Noise-aware: the same faint ridge counts on plain ground
    and not inside texture of its own strength.

    :returns: ``(s, coef, snr, r_med)``: the along-line positions with
        evidence (the ridge pixels' and the followed steps'), the refitted
        curve, the line's median response over its flanks' mean response
        plus ``SNR_FLOOR`` (its contrast against the local texture), and
        that median response.
    """
    H, W = resp.shape
    corners = np.array([[0, 0], [W - 1, 0], [0, H - 1], [W - 1, H - 1]], float) - c
    sc = corners @ u
    ss = np.arange(math.floor(sc.min()), math.ceil(sc.max()) + 1, 1.0)
    on = np.asarray(GROW_ON) * k
    fl = np.asarray(GROW_FLANK) * k
    offs = np.concatenate([on, fl, -fl])[:, None]
    gap = max(int(round(p.max_gap * diag)), 1)
    win = 2 * gap + 1
    s_all = s_n
    for _ in range(GROW_PASSES):
        a_s, b_s = float(s_all.min()), float(s_all.max())
        # the curve, continued straight beyond its data (a quadratic would swing off)
        cl = np.clip(ss, a_s, b_s)
        tc = np.polyval(coef, cl) + np.polyval(np.polyder(coef), cl) * (ss - cl)
        smp, inside = _sample_curve(resp, c, u, nrm, ss, tc + offs)
        inside = inside[0]
        n_on = on.size
        r_on = smp[:n_on].max(0)
        t_on = tc + on[np.argmax(smp[:n_on], axis=0)]
        # the quieter flank: a crop row or roof edge beside a conductor
        # raises one side only
        nf = fl.size
        bg = np.minimum(_moving_mean(smp[n_on:n_on + nf].mean(0), win),
                        _moving_mean(smp[n_on + nf:].mean(0), win))
        sup = inside & (r_on > np.maximum(GROW_FLOOR, p.grow_snr * bg))
        ok = sup & (_moving_mean(sup.astype(np.float64), win) >= GROW_DENSITY)
        ia0 = int(np.searchsorted(ss, a_s))
        ib0 = min(int(np.searchsorted(ss, b_s)), ss.size - 1)
        ia, ib = _extend(ok, ia0, ib0, gap)
        span = np.zeros(ss.size, bool)
        span[ia:ib + 1] = True
        grown = sup & span
        s_new = np.concatenate([s_n, ss[grown]])
        t_new = np.concatenate([t_n, t_on[grown]])
        deg = 2 if np.ptp(s_new) > 0.2 * diag else 1
        coef = np.polyfit(s_new, t_new, deg)
        good = np.abs(t_new - np.polyval(coef, s_new)) <= 1.5 * k
        s_all = s_new[good]
        ins = np.flatnonzero(inside)
        if (ia == ia0 and ib == ib0) or ins.size == 0 or (ia <= ins[0] and ib >= ins[-1]):
            break                   # not grown, or across the whole image: no further to go
    on_line = sup & span
    level = float(np.mean(smp[n_on:][:, span & inside])) if (span & inside).any() else 0.0
    r_med = float(np.median(r_on[on_line])) if on_line.any() else 0.0
    return s_all, coef, r_med / (level + SNR_FLOOR), r_med


class _Candidate(NamedTuple):
    """A line hypothesis before its confidence: its supported length (a
    fraction of the diagonal), polyline (work px), half width, angle (rad),
    median ridge response, the followed line's response over its flanks (0:
    not followed) and the wide-line weight (:func:`_wide_snr`; 1: not wide)."""

    frac: float
    poly: np.ndarray
    half_width: float
    angle: float
    contrast: float
    snr: float
    wide_weight: float = 1.0


WIDE_FLANK_SIGMAS = (3.0, 3.5, 4.0, 4.5)   # a wide line's flanks, in its ridge scales off its centre


def _wide_snr(resp, c, u, nrm, s_n, coef, sig_px: float) -> float:
    """A wide line's median response (the strongest within 1 px of its
    curve, over its extent) over the mean response of its quieter flank
    ``WIDE_FLANK_SIGMAS`` x its scale ``sig_px`` (work px) off, plus
    ``SNR_FLOOR``: a dark band on sky stands out of its flanks, a crop row
    among crop rows (both polarities respond) does not."""
    ss = np.arange(math.floor(s_n.min()), math.ceil(s_n.max()) + 1, 1.0)
    on = np.asarray(GROW_ON)
    fl = sig_px * np.asarray(WIDE_FLANK_SIGMAS)
    smp, inside = _sample_curve(resp, c, u, nrm, ss, np.polyval(coef, ss) + np.concatenate([on, fl, -fl])[:, None])
    on_line = inside[0]
    if not on_line.any():
        return math.inf
    n_on, nf = on.size, fl.size
    r_on = float(np.median(smp[:n_on, on_line].max(0)))
    # a flank beyond the image border says nothing (zeros there): the other one decides
    flanks = [float(smp[rows][inside[rows]].mean()) for rows in (slice(n_on, n_on + nf), slice(n_on + nf, None))
              if inside[rows].any()]
    return r_on / (min(flanks) + SNR_FLOOR) if flanks else math.inf


DUPLICATE_OVERLAP_PCT = 80.0  # % of the overlap within reach that makes a line a duplicate
WEAK_DUPLICATE_RATIO = 0.5     # a line under half a parallel neighbour's confidence ...
WEAK_DUPLICATE_WIDTHS = 3.0    # ... within 3 times their half widths of it is the same conductor


def _suppress_duplicates(lines: list[DetectedLine], angle_tol: float, gap_px: float
                         ) -> list[DetectedLine]:
    """One line per conductor: a wide conductor (or one with a highlight
    stripe) can give parallel ridges; a weaker line that runs parallel to a
    stronger one and overlaps its band (within ``gap_px``) is dropped. The
    stronger line keeps its centre and width (its own measurements).""" 
    kept: list[DetectedLine] = []
    for ln in sorted(lines, key=lambda ln: -ln.confidence):
        absorbed = False
        for big in kept:
            da = abs(ln.angle_rad - big.angle_rad)
            if min(da, math.pi - da) > angle_tol:
                continue
            d = big.points_px[-1] - big.points_px[0]
            d = d / max(np.linalg.norm(d), 1e-9)
            nrm = np.array([-d[1], d[0]])
            along = (ln.points_px - big.points_px[0]) @ d
            span = (big.points_px - big.points_px[0]) @ d
            inside = (along >= span.min()) & (along <= span.max())
            if inside.mean() < 0.5:
                continue
            # signed offset of ln from big's polyline at ln's samples
            off_ln = (ln.points_px[inside] - big.points_px[0]) @ nrm
            off_big = np.interp(along[inside], span, (big.points_px - big.points_px[0]) @ nrm)
            # most of the overlap, not its median: two conductors that
            # converge (perspective) meet at one end and are not one
            off = float(np.percentile(np.abs(off_ln - off_big), DUPLICATE_OVERLAP_PCT))
            reach = big.half_width_px + ln.half_width_px
            # a much weaker parallel ridge a few widths off a strong line is
            # its side lobe (a thick bundle's edge), not another conductor
            if ln.confidence < WEAK_DUPLICATE_RATIO * big.confidence:
                reach *= WEAK_DUPLICATE_WIDTHS
            if abs(off) > reach + gap_px:
                continue
            absorbed = True                 # the same conductor seen twice
            break
        if not absorbed:
            kept.append(ln)
    return kept


def _runs(mask: np.ndarray, merge_gap: int = 0) -> list[tuple[int, int]]:
    """Half-open index intervals [a, b) of the True runs of a 1-D bool mask;
    runs less than ``merge_gap`` apart are joined (one strip is cheaper than
    two whose context rows overlap)."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    out: list[tuple[int, int]] = []
    for a, b in zip(starts.tolist(), ends.tolist()):
        if out and a - out[-1][1] < merge_gap:
            out[-1] = (out[-1][0], b)
        else:
            out.append((a, b))
    return out


class ClassicalLineDetector:
    """Ridge + grouping power line detector; see the module docstring.

    Options are the fields of :class:`ClassicalParams`.
    """

    def __init__(self, **options):
        try:
            self.params = replace(ClassicalParams(), **options)
        except TypeError as exc:
            from clearance_engine.errors import PluginError
            raise PluginError(f"classical line detector: {exc}") from exc

    # -- the LineDetector protocol ---------------------------------------
    def detect(self, image: np.ndarray, rows: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Detect conductors.

        :param image: (H, W, 3) uint8 BGR.
        :param rows: optional (H,) bool, the image rows to search (e.g. the
            rows where the other image of a rectified pair has conductors);
            outside them prob is 0 and there is no centreline. None: all.
        :returns: ``(prob, centreline)``: (H, W) float32 in [0, 1] (bands of
            the estimated conductor width, valued by confidence) and (H, W)
            bool 1-px centrelines.
        """
        lines, shape = self.detect_lines(image, rows)
        prob, centre = render(lines, shape, self.params.centre_confidence)
        if rows is not None:
            off = ~np.asarray(rows, bool)
            # Rows where nothing was drawn are zero already: writing zeros
            # there would fault in every page of the lazily zeroed maps.
            lo, hi = _drawn_rows(lines, shape[0])
            off[:lo] = False
            off[hi:] = False
            prob[off] = 0.0
            centre[off] = False
        return prob, centre

    def detect_lines(self, image: np.ndarray, rows: np.ndarray | None = None
                     ) -> tuple[list[DetectedLine], tuple[int, int]]:
        """Conductor hypotheses in full-image px, and the image (H, W).

        With ``rows`` ((H,) bool) only ridge pixels in those rows are found:
        the filters run on row strips around them with enough context that
        inside the rows the ridge pixels are those of the whole image, and
        lengths are still fractions of the whole image's diagonal, so a line
        inside the rows scores as it does on the whole image."""
        p = self.params
        _check_image(image)
        ws = _scratch()
        h0, w0 = image.shape[:2]
        diag0 = math.hypot(h0, w0)
        scale = min(1.0, p.work_diag_px / diag0)
        img = image
        if scale != 1.0:
            size = (round(w0 * scale), round(h0 * scale))
            img = cv2.resize(image, size, dst=ws.get("img", (size[1], size[0], 3), np.uint8),
                             interpolation=cv2.INTER_AREA)
        gain = exposure_gain(img, p.reference_gray, p.max_gain)
        if gain != 1.0:
            # in place on the downscaled copy, never on the caller's image
            dst = img if img is not image else ws.get("img", img.shape, np.uint8)
            img = cv2.convertScaleAbs(img, dst=dst, alpha=gain)
        if rows is None:
            gray, resp, ys, xs, dirs, sig = self._ridge_pixels(img)
            strength = resp[ys, xs]
        else:
            rows = np.asarray(rows, bool)
            if rows.shape != (h0,):
                raise ShapeError(f"rows must be ({h0},) bool, got {rows.shape}")
            gray, resp, ys, xs, dirs, strength, sig = self._ridge_pixels_in_rows(img, rows, h0)
        diag = math.hypot(*gray.shape)
        k = diag / REF_DIAG_PX
        segs = _segments(gray.shape, ys, xs, dirs, diag, p)
        lines = self._group(segs, ys, xs, dirs, strength, sig / k, gray, resp, diag, k)
        if scale != 1.0:
            for ln in lines:
                ln.points_px = ln.points_px / scale
                ln.half_width_px /= scale
        return lines, (h0, w0)

    def _context_px(self, k: float) -> int:
        """Rows of context a strip needs (work px) so that the ridge pixels
        of its inner rows are the whole image's: the support of the widest
        scale's blur (~4 sigma) and side-lobe window (2 sigma + 1, at half
        resolution), the coherence integration, the NMS reach (2 sigma) and
        a few px for the Sobel and resampling steps."""
        p = self.params
        s = max(p.sigmas_px) * k
        return int(math.ceil(max(6 * s + 6, 4 * p.coherence_px * k + 4) + 2 * s + 4))

    def _channels(self, img: np.ndarray, ws: _Scratch):
        """``(gray, chroma)`` (H, W) float32 scratch arrays of a BGR image
        (chroma: max - min of B, G, R, x ``chroma_weight``; None when 0)."""
        p = self.params
        sh = img.shape[:2]
        gray = ws.get("gray", sh)
        np.copyto(gray, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY, dst=ws.get("gray8", sh, np.uint8)))
        if p.chroma_weight <= 0:
            return gray, None
        # conductors are bare metal, achromatic: against foliage or soil
        # of similar brightness they still are a low-chroma line
        b_, g_, r_ = (cv2.extractChannel(img, i, dst=ws.get(f"ch{i}", sh, np.uint8)) for i in range(3))
        hi = ws.get("chi", sh, np.uint8)
        hi = cv2.max(cv2.max(b_, g_, dst=hi), r_, dst=hi)
        lo = cv2.min(cv2.min(b_, g_, dst=b_), r_, dst=b_)
        chroma = ws.get("chroma", sh)
        np.copyto(chroma, cv2.subtract(hi, lo, dst=hi))
        if p.chroma_weight != 1.0:
            chroma *= np.float32(p.chroma_weight)
        return gray, chroma

    def _ridge_pixels_in_rows(self, img: np.ndarray, rows: np.ndarray, h0: int):
        """``(gray, resp, ys, xs, dirs, strength, sig)`` of the ridge pixels in
        ``rows`` (full-image rows) of the work image ``img``; ``resp`` is the
        response in the work rows that hold them, 0 elsewhere."""
        # gray of the whole image (the lines' profiles), apart from the
        # strips' scratch arrays
        ws = _scratch()
        gray = ws.get("gray_all", img.shape[:2])
        np.copyto(gray, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY, dst=ws.get("gray8", img.shape[:2], np.uint8)))
        H = gray.shape[0]
        diag = math.hypot(*gray.shape)
        k = diag / REF_DIAG_PX
        # work row r holds full rows [r h0 / H, (r + 1) h0 / H)
        edges = np.rint(np.arange(H + 1) * (h0 / H)).astype(np.int64)
        cum = np.concatenate([[0], np.cumsum(rows)])
        inside = cum[np.maximum(edges[1:], edges[:-1] + 1).clip(max=h0)] - cum[edges[:-1]] > 0
        ctx = self._context_px(k)
        parts = []
        resp_all = ws.get("resp_all", gray.shape)
        resp_all.fill(0)
        for a, b in _runs(inside, merge_gap=2 * ctx):
            # even start and height: the half-resolution copies (exact 2x2
            # means) keep the whole image's grid
            s0 = max((a - ctx) // 2 * 2, 0)
            s1 = min(s0 + (b + ctx - s0 + 1) // 2 * 2, H)
            _, resp, ys, xs, dirs, sig = self._ridge_pixels(img[s0:s1], diag)
            ys = ys + s0
            keep = inside[ys]
            rin = inside[s0:s1]
            resp_all[s0:s1][rin] = resp[rin]
            parts.append((ys[keep], xs[keep], dirs[keep], resp[ys[keep] - s0, xs[keep]], sig[keep]))
        if not parts:
            e = np.zeros(0, np.int64)
            f = np.zeros(0, np.float32)
            return gray, resp_all, e, e, f, f, f
        ys, xs, dirs, strength, sig = (np.concatenate(a) for a in zip(*parts))
        return gray, resp_all, ys, xs, dirs, strength, sig

    def _ridge_pixels(self, img: np.ndarray, diag: float | None = None):
        """``(gray, response, ys, xs, dirs, sig)`` of a work-resolution BGR
        image: the combined ridge response and its 1-px ridge pixels with
        their line directions (rad, [0, pi)) and scales (px, of the strongest
        response); gray and response are this thread's scratch arrays
        (:class:`_Scratch`). ``diag``: px, the diagonal the scales follow (a
        strip's is the whole image's; None: img's own)."""
        p = self.params
        ws = _scratch()
        gray, chroma = self._channels(img, ws)
        sh = gray.shape
        diag = math.hypot(*sh) if diag is None else diag
        k = diag / REF_DIAG_PX
        sigmas = tuple(s * k for s in p.sigmas_px)
        rd = _ridge_parts(gray, sigmas, p.edge_weight, ws=ws, tag="g")
        resp = cv2.multiply(rd.response, coherence(gray, p.coherence_px * k, ws), dst=rd.response)
        rc = None
        if chroma is not None:
            rc = _ridge_parts(chroma, sigmas, p.edge_weight, dark_only=True, ws=ws, tag="c")
            cv2.multiply(rc.response, coherence(chroma, p.coherence_px * k, ws), dst=rc.response)
            resp = cv2.max(rd.response, rc.response, dst=ws.get("resp", sh))
        # directions only where a ridge can be (sparse: most pixels are below)
        seeds = ws.get("m1", sh, np.uint8)
        if SEED_SNR > 0:
            r = 2 * int(round(SEED_BOX * k)) + 1
            thr = cv2.blur(resp, (r, r), dst=ws.get("a", sh))
            thr *= np.float32(SEED_SNR)
            thr = cv2.min(cv2.max(thr, SEED_FLOOR, dst=thr), float(p.contrast), dst=thr)
            ys, xs = _nonzero(cv2.compare(resp, thr, cv2.CMP_GT, dst=seeds))
        else:
            ys, xs = _nonzero(cv2.compare(resp, float(p.contrast), cv2.CMP_GT, dst=seeds))
        hxx, hxy, hyy, sig = rd.at(ys, xs)
        if rc is not None:
            sel = np.nonzero(rc.response[ys, xs] > rd.response[ys, xs])[0]
            for dst, v in zip((hxx, hxy, hyy, sig), rc.at(ys[sel], xs[sel])):
                dst[sel] = v
        if SEED_SNR > 0:
            # only thin lines are seeded below ``contrast``
            keep = (sig <= p.grow_max_sigma_px * k * SCALE_TOL) | (resp[ys, xs] > p.contrast)
            ys, xs, hxx, hxy, hyy, sig = ys[keep], xs[keep], hxx[keep], hxy[keep], hyy[keep], sig[keep]
        normal_c = hessian_normal(hxx, hxy, hyy)
        ok = _nms_sparse(resp, ys, xs, normal_c, 2.0 * sig)
        ys, xs = ys[ok], xs[ok]
        dirs = np.mod(normal_c[ok] + np.pi / 2, np.pi)
        return gray, resp, ys, xs, dirs, sig[ok]

    def _candidate(self, gray, c, u, nrm, s_n, coef, ang, contrast, snr, sig_med, diag, k) -> _Candidate:
        """The :class:`_Candidate` of the line along ``coef`` over the
        positions ``s_n`` with evidence."""
        p = self.params
        support = np.unique(np.rint(s_n)).size          # px of length with ridge evidence
        ss = np.linspace(s_n.min(), s_n.max(), max(int(np.ptp(s_n) / 4) + 2, 2))
        tt = np.polyval(coef, ss)
        poly = c + ss[:, None] * u + tt[:, None] * nrm
        hw = profile_half_width(gray, poly, p.max_half_width_px * k)
        if HW_PER_SIGMA > 0:
            hw = min(hw, HW_PER_SIGMA * sig_med * k)
        return _Candidate(support / diag, poly, hw, ang, contrast, snr)

    def _siblings(self, resp, gray, template, cands, diag, k):
        """Conductors parallel to a followed line whose own ridge pixels never
        made a Hough segment: the mean response along the template's curve,
        shifted across, peaks where another conductor runs beside it; each
        peak well above that profile's median is followed (:func:`_grow`)
        from the shifted curve and judged like any followed line."""
        p = self.params
        H, W = resp.shape
        _, c, u, nrm, s_n, coef, sig_med, r_med = template
        ss = np.arange(s_n.min(), s_n.max() + 1.0, SIB_STEP)
        tc = np.polyval(coef, ss)
        # offsets that keep some of the curve in the image
        t_img = (np.array([[0, 0], [W - 1, 0], [0, H - 1], [W - 1, H - 1]], float) - c) @ nrm
        offs = np.arange(math.floor(t_img.min() - tc.max()), math.ceil(t_img.max() - tc.min()) + 1.0)[:, None]
        smp, inside = _sample_curve(resp, c, u, nrm, ss, tc + offs)
        n_in = inside.sum(1)
        ok = n_in >= 0.5 * ss.size
        if not ok.any():
            return []
        prof = np.where(ok, smp.sum(1) / np.maximum(n_in, 1), 0.0)
        # the level of the texture along such curves (a conductor is a
        # narrow peak across; crop rows and texture raise the median)
        level = np.full(prof.shape, float(np.median(prof[ok])) + SNR_FLOOR)
        r = max(int(round(2 * k)), 1)
        peak = ok & (prof >= cv2.dilate(prof.astype(np.float32)[:, None], np.ones((2 * r + 1, 1), np.uint8))[:, 0]) \
            & (prof > SIB_SNR * level) & (np.abs(offs[:, 0]) > SIB_MIN_OFFSET * k)
        # the sure lines found already (a wide conductor's edge is not a sibling)
        taken = []
        for cand in cands:
            if cand.contrast < p.contrast_ref and cand.snr < p.grow_snr:
                continue                # a faint fragment, maybe of the sibling itself
            rel = cand.poly - c
            taken.append((float(np.median(rel @ nrm - np.polyval(coef, rel @ u))), cand.half_width))
        out = []
        for i in np.flatnonzero(peak)[np.argsort(-prof[peak])][:SIB_MAX]:
            t_i = float(offs[i, 0])
            # beside a sure line's axis, within its band: its edge; on its
            # axis: the same conductor, maybe followed further (duplicates
            # are resolved below)
            if any(1.5 * k < abs(t_i - t) <= 2 * hw + SIB_MIN_OFFSET * k for t, hw in taken):
                continue
            seed = inside[i] & (smp[i] > SIB_SNR * level[i])
            if seed.sum() < 5:
                continue
            cf = coef.copy()
            cf[-1] += t_i
            s_i, cf, snr, r_i = _grow(resp, c, u, nrm, ss[seed], tc[seed] + t_i, cf, diag, k, p)
            # a conductor of the same span runs as far as its neighbour does,
            # with evidence along most of it
            support = np.unique(np.rint(s_i)).size
            if snr < p.grow_snr or r_i < SIB_REL * r_med or support < SIB_COVER * n_in[i] * SIB_STEP:
                continue
            ang = math.atan2(u[1], u[0]) % math.pi
            out.append(self._candidate(gray, c, u, nrm, s_i, cf, ang, 0.0, snr, sig_med, diag, k))
        return out

    def _group(self, segs, ys, xs, dirs, strength, scale, gray, resp, diag, k) -> list[DetectedLine]:
        """``scale``: each ridge pixel's scale, px at the reference diagonal."""
        p = self.params
        if len(segs) == 0:
            return []
        groups = _merge(segs, math.radians(p.merge_angle_deg), p.merge_offset_px * k)
        pts = np.stack([xs, ys], 1).astype(np.float64)
        cands, followed = [], []
        for g in groups:
            ends = segs[g].reshape(-1, 2)
            c = ends.mean(0)
            _, _, vt = np.linalg.svd(ends - c)
            u = vt[0]
            nrm = np.array([-u[1], u[0]])
            s_ends = (ends - c) @ u
            s_lo, s_hi = s_ends.min(), s_ends.max()
            rel = pts - c
            s = rel @ u
            t = rel @ nrm
            ang = math.atan2(u[1], u[0]) % math.pi
            dang = np.abs(((dirs - ang) + math.pi / 2) % math.pi - math.pi / 2)
            near = (np.abs(t) <= p.merge_offset_px * k) & (s >= s_lo - p.max_gap * diag) \
                & (s <= s_hi + p.max_gap * diag) & (dang <= math.radians(p.bin_deg))
            if near.sum() < 5:
                continue
            s_n, t_n = s[near], t[near]
            deg = 2 if np.ptp(s_n) > 0.2 * diag else 1
            coef = np.polyfit(s_n, t_n, deg)
            resid = t_n - np.polyval(coef, s_n)
            keep = np.abs(resid) <= 1.5 * k
            s_n = s_n[keep]
            if s_n.size < 5:
                continue
            contrast = float(np.median(strength[near][keep]))
            sig_med = float(np.median(scale[near][keep]))
            snr, wide_weight = 0.0, 1.0
            if p.grow_snr > 0 and sig_med <= p.grow_max_sigma_px * SCALE_TOL:
                # the Hough extent of a faint line is where its ridge stayed
                # above ``contrast``; the line goes on where its response
                # still stands out of its flanks
                s_n, coef, snr, r_med = _grow(resp, c, u, nrm, s_n, t_n[keep], coef, diag, k, p)
                if snr >= p.grow_snr:       # a template for its siblings: it stands out of its flanks
                    followed.append((np.ptp(s_n), c, u, nrm, s_n, coef, sig_med, r_med))
            elif sig_med >= max(p.sigmas_px) / SCALE_TOL and p.snr_ref > 0:
                # as wide as the widest scale searched, or wider: a crop row
                # or a field's stripe unless it stands out of its flanks
                wide_weight = min(1.0, _wide_snr(resp, c, u, nrm, s_n, coef, sig_med * k) / p.snr_ref)
            cand = self._candidate(gray, c, u, nrm, s_n, coef, ang, contrast, snr, sig_med, diag, k)
            cands.append(cand._replace(wide_weight=wide_weight))
        if SIB_SNR > 0 and followed:
            cands += self._siblings(resp, gray, max(followed, key=lambda f: f[0]), cands, diag, k)
        if not cands:
            return []
        # dominant direction of the long lines (length-weighted, doubled angles)
        wts = np.array([cand.frac for cand in cands]) ** 2
        angs = np.array([cand.angle for cand in cands])
        dom = 0.5 * math.atan2((wts * np.sin(2 * angs)).sum(), (wts * np.cos(2 * angs)).sum())
        out = []
        for frac, poly, hw, ang, contrast, snr, wide in cands:
            d = abs(((ang - dom) + math.pi / 2) % math.pi - math.pi / 2)
            par = math.exp(-0.5 * (math.degrees(d) / p.parallel_deg) ** 2)
            # evidence of a line of contrast A seen over length L in noise
            # grows as A sqrt(L) (the noise averages out along it): a long
            # faint conductor is as sure as a short strong one
            # a followed line is judged against its own texture only (a roof
            # edge of fair contrast inside texture as strong is not sure)
            rel = snr / p.snr_ref if snr > 0 and p.snr_ref > 0 else contrast / p.contrast_ref
            con = 1.0 - math.exp(-rel * math.sqrt(frac / p.full_length) ** p.length_evidence)
            conf = min(frac / p.full_length, 1.0) * par * con * wide
            out.append(DetectedLine(poly, max(hw, p.min_half_width_px * k), float(conf), ang))
        return _suppress_duplicates(out, math.radians(p.merge_angle_deg), 1.0 * k)


def _drawn_rows(lines: list[DetectedLine], height: int) -> tuple[int, int]:
    """[lo, hi): rows that :func:`render` can draw on for ``lines`` (their
    rounded vertices' rows widened by a full band thickness + 2 px)."""
    if not lines:
        return 0, 0
    ys = np.concatenate([ln.points_px[:, 1] for ln in lines])
    if not np.all(np.isfinite(ys)):
        return 0, height
    pad = max(max(int(round(2 * ln.half_width_px)), 1) for ln in lines) + 2
    return max(0, int(np.rint(ys.min())) - pad), min(height, int(np.rint(ys.max())) + pad + 1)


def render(lines: list[DetectedLine], shape: tuple[int, int], centre_confidence: float = 0.5
           ) -> tuple[np.ndarray, np.ndarray]:
    """Probability bands of all detected lines and 1-px centrelines of those
    with at least ``centre_confidence``.

    :returns: prob (H, W) float32 in [0, 1], centreline (H, W) bool.
    """
    prob = np.zeros(shape, np.float32)
    centre = np.zeros(shape, np.uint8)
    for ln in sorted(lines, key=lambda ln: ln.confidence):   # stronger drawn last: max
        pts = np.rint(ln.points_px).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(prob, [pts], False, float(ln.confidence),
                      thickness=max(int(round(2 * ln.half_width_px)), 1))
        if ln.confidence >= centre_confidence:
            cv2.polylines(centre, [pts], False, 255, thickness=1)
    # polylines can touch where lines cross or a vertex turns: thin (sparse,
    # cost grows with the drawn pixels, not the image), within the drawn
    # pixels' bounding box (zeros around it stay zeros)
    out = np.zeros(shape, bool)
    x, y, w, h = cv2.boundingRect(centre)
    if w > 0 and h > 0:
        box = (slice(y, y + h), slice(x, x + w))
        pts = cv2.findNonZero(centre[box]).reshape(-1, 2)   # row-major, as np.nonzero
        out[box] = thin(centre[box] > 0, points=(pts[:, 1], pts[:, 0])) & (prob[box] > 0)
    return prob, out


def outline(lines: list[DetectedLine], shape: tuple[int, int]) -> np.ndarray:
    """Conductor outlines: the boundary of each line's band, valued by confidence.

    The PLD-UAV masks annotate each conductor's outline (one curve where it
    is 1-2 px wide), so the boundary metric scores this map, as BSDS scores
    a segmentation by its region boundaries.

    :returns: (H, W) float32 in [0, 1].
    """
    out = np.zeros(shape, np.float32)
    kernel = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    for ln in sorted(lines, key=lambda ln: ln.confidence):
        pts = np.rint(ln.points_px).astype(np.int32).reshape(-1, 1, 2)
        band = np.zeros(shape, np.uint8)
        cv2.polylines(band, [pts], False, 255, thickness=max(int(round(2 * ln.half_width_px)), 1))
        edge = (band > 0) & (cv2.erode(band, kernel, borderType=cv2.BORDER_REPLICATE) == 0)
        np.maximum(out, edge * np.float32(ln.confidence), out=out)
    return out


@hookimpl
def clearance_register_line_detectors() -> list[BackendSpec]:
    return [BackendSpec(LINE_DETECTOR, "classical", ClassicalLineDetector,
                        "multi-scale ridge filter + collinear grouping (OpenCV, no weights)",
                        priority=0)]
