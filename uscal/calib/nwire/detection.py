"""N-fiducial detection: the wire dots of an N-wire phantom in B-mode images, labelled.

Three stages, after PLUS's ``PlusFidPatternRecognition`` (see
:mod:`uscal.calib.nwire._dots`, :mod:`uscal.calib.nwire._lines`,
:mod:`uscal.calib.nwire._labelling`):

1. **Dots.** Four directional line top-hats remove anything longer than a wire
   echo, a disk opening removes speckle; threshold, 8-connected clusters,
   intensity-weighted centroids, strongest first.
2. **Lines and line sets.** Triples of dots whose end-to-end distance fits a
   pattern's side-wire distance and whose middle dot fits the diagonal; then
   one line per pattern, pairwise parallel, at the distances the phantom's
   plane spacing allows and not shifted too far along each other.
3. **Labels from the geometry.** Every assignment of lines to patterns and of
   line ends to wire 1 is tested by fitting one affine, orthogonal-axis map
   from the image into the Phantom frame that puts every dot on its wire;
   the best one wins if it fits and no other comes close. Unlike PLUS, which
   sorts by image position and so assumes one way of holding the probe, a
   probe turned round (image mirrored) or a phantom scanned from its other
   side is labelled correctly. ``labelling="image-position"`` gives PLUS's rule;
   a symmetric phantom, whose labellings fit alike (the iCal 1.0 and fCal 1.0
   double-Ns), gets PLUS's labels when they are among those that fit. A
   double-N leaves the image plane's tilt about the wires' axis to the two
   diagonal dots: the fit then has two solutions that fit alike, and the one
   whose spacing is plausible is taken (:mod:`uscal.calib.nwire._labelling`).

A frame whose dots do not give a line set is tried again with a smaller disk
(the disk opening can erase a small wire echo). Every frame gets a status:
``"ok"`` or the reason it failed ("7 candidate dots, need 9", "no pair of
lines 9-22 mm apart", ...).

All tolerances are in mm; :func:`segmentation_parameters_from_config` reads
them from a PLUS device-set config's ``<Segmentation>`` element. PLUS converts
them to pixels with one approximate spacing, which fails when the pixels are
not square (``sx != sy`` by more than about 15 %); here the geometric checks
are done on dot coordinates scaled per axis, ``(x sx, y sy)``, at the spacing
``SegmentationParameters.spacing_mm_per_px``, which :func:`detect_capture`
estimates from the capture itself (:func:`estimate_pixel_spacing`); the
approximate spacing is tried as well, and the spacing that segments more frames
is kept (:class:`SpacingChoice`).
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError
from uscal.calib.nwire import _dots, _labelling, _lines
from uscal.calib.nwire.segmentation import SegmentationParameters
from uscal.phantoms.model import PhantomDefinition

log = logging.getLogger(__name__)

__all__ = [
    "FrameFiducials",
    "detect_fiducials",
]

END_DISTANCE_TOLERANCE_MM = 4.0
"""Tolerance on the side-wire-to-side-wire distance of a line (PLUS, hard-coded)."""

MIDDLE_DISTANCE_TOLERANCE_MM = 15.0
"""Tolerance on the distance of the diagonal's dot from a side-wire dot (PLUS, hard-coded)."""

MAX_LINES = 60
"""Only the strongest candidate lines enter the search for line sets (bounds time on clutter)."""

MAX_LINE_SETS = 16
"""At most this many valid line sets (strongest first) are labelled; the best fit is kept."""


SPACING_SEARCH_FACTORS = (1.0, 1.2, 1 / 1.2, 1.44, 1 / 1.44)
"""Factors on the approximate spacing, per axis, tried when the pixel spacing is unknown.

The geometric checks accept a scale error of about +-10 % (the plane-spacing
slack; the side-wire distance allows +-4 mm of 21-34 mm), so steps of 1.2
cover sx, sy within 0.63..1.6 times the approximate spacing without a gap."""

MAX_SEARCH_ASPECT = 1.8
"""Spacing hypotheses with sx / sy beyond this (or below its inverse) are not tried."""

SPACING_SAMPLE_FRAMES = 30
"""At most this many frames, spread over the sequence, are used to estimate the spacing."""

SPACING_ENOUGH_FRAMES = 10
"""The spacing estimate stops once this many sample frames are labelled."""

MIN_SPACING_FRAMES = 3
"""Fewer labelled sample frames than this give no spacing estimate."""

KNOWN_SPACING_FACTOR = 1.15
"""With ``spacing_mm_per_px`` given, a labelling whose fitted spacing is off it by more
than this factor on either axis is rejected (a wrong labelling can fit the wires with
a wrong spacing); with the approximate spacing only, the factor is 2."""


@dataclass(frozen=True, slots=True)
class FrameFiducials:
    """The labelled N-wire dots of one image.

    Attributes
    ----------
    points_px : (3K, 2) ndarray of float, px
        Dot of each wire (x = column, y = row) in ``phantom.wire_names`` order;
        NaN rows for wires not found (all rows when ``ok`` is False).
    ok : bool
        True when every wire was found and labelled.
    status : str
        ``"ok"`` or why the frame failed.
    candidates_px : (M, 2) ndarray of float, px
        All candidate dots, strongest first.
    candidate_scores : (M,) ndarray of float
        Their scores (sum of processed intensity / 255).
    line_fits : (K, 4) ndarray of float
        Per pattern, the total-least-squares line of its three dots: centre
        x, y (px; the midpoint of the side-wire dots) and unit direction
        dx, dy (dx >= 0). NaN when not found.
    labelling_score_mm : float
        RMS distance (mm) of the dots from their wires under the best-fitting
        map into the Phantom frame (orthogonal image axes, free spacings);
        NaN when not reached or when labelled by image position.
    labelling_runner_up_mm : float
        The same for the second-best labelling (inf when there is none).
    image_to_phantom : (4, 4) ndarray of float
        The fitted map from pixels (u, v, 0, 1) into the Phantom frame (mm): a
        rough pose and spacing from this image alone (columns 0, 1 in mm/px,
        column 2 a unit normal). NaN when not labelled by geometry.
    labelled_by : str
        How the wires were named: "geometry"; "image-position" (asked for, or
        a single-pattern phantom); "geometry+image-position" (several
        labellings fit a symmetric phantom alike and PLUS's image-position one
        is among them); "" when the frame failed.
    """

    points_px: NDArray[np.float64]
    ok: bool
    status: str
    candidates_px: NDArray[np.float64]
    candidate_scores: NDArray[np.float64]
    line_fits: NDArray[np.float64]
    labelling_score_mm: float = math.nan
    labelling_runner_up_mm: float = math.nan
    image_to_phantom: NDArray[np.float64] = field(default_factory=lambda: np.full((4, 4), np.nan))
    labelled_by: str = ""

    def __post_init__(self) -> None:
        for name in _ARRAY_FIELDS:
            value = getattr(self, name)
            if isinstance(value, np.ndarray):
                value.flags.writeable = False


_ARRAY_FIELDS = tuple(f.name for f in fields(FrameFiducials) if "NDArray" in str(f.type))
"""The array fields of :class:`FrameFiducials`, made read-only (looked up once)."""


def _fmt(value: float) -> str:
    """Short number for messages: 9, 22, 0.6, 12.5."""
    return f"{value:.3g}"


@dataclass(frozen=True, slots=True)
class _Detector:
    """Everything :func:`detect_fiducials` derives from the phantom and parameters, once."""

    params: SegmentationParameters
    n_patterns: int
    limits: _lines.LineLimits
    geometry: _labelling.WireGeometry
    hypotheses: _labelling.Hypotheses
    identity: _labelling.Hypotheses
    bar_half_length_px: int
    disk_radius_px: int
    retry_disk_radius_px: int
    end_span_mm: tuple[float, float]
    pair_distance_mm: tuple[float, float]
    spacing_mm_per_px: NDArray[np.float64]
    max_spacing_factor: float

    def with_spacing(self, spacing_mm_per_px: tuple[float, float]) -> _Detector:
        """The same detector with the geometric checks done at a hypothetical pixel spacing."""
        return dataclasses.replace(
            self,
            spacing_mm_per_px=np.array(spacing_mm_per_px, dtype=np.float64),
            max_spacing_factor=_labelling.MAX_SPACING_FACTOR,
        )

    @classmethod
    def prepare(cls, phantom: PhantomDefinition, params: SegmentationParameters) -> _Detector:
        if not isinstance(phantom, PhantomDefinition) or not phantom.patterns:
            raise InputError("phantom must be a PhantomDefinition with at least one N-wire pattern")
        spacing = params.approximate_spacing_mm_per_pixel
        end_mm, mid_mm, planes = [], [], []
        for pattern in phantom.patterns:
            w1, w2, w3 = pattern.wires
            d1 = w1.direction
            offset = w3.front_mm - w1.front_mm
            across = offset - (offset @ d1) * d1  # wire 1 -> wire 3, perpendicular to wire 1
            end = float(np.linalg.norm(across))
            unit = across / end
            middle = 0.5 * (w2.front_mm + w2.back_mm)
            end_mm.append(end)
            mid_mm.append(float((middle - w1.front_mm) @ unit))
            planes.append((pattern.plane_normal, w1.front_mm))
        k = len(phantom.patterns)
        geometry = _labelling.WireGeometry.from_phantom(phantom)
        distances = [
            abs(float(planes[a][0] @ (planes[b][1] - planes[a][1])))
            for a in range(k)
            for b in range(a + 1, k)
        ]
        p = params.max_line_pair_distance_error_percent / 100.0
        pair_mm = (min(distances) * (1 - p), max(distances) * (1 + p)) if distances else (0.0, 0.0)
        limits = _lines.LineLimits(
            end_distance_mm=np.array(end_mm),
            end_tolerance_mm=END_DISTANCE_TOLERANCE_MM,
            middle_distance_mm=np.array(mid_mm),
            middle_tolerance_mm=MIDDLE_DISTANCE_TOLERANCE_MM,
            collinear_mm=params.collinear_points_max_distance_from_line_mm,
            theta_range_rad=(
                math.radians(params.min_theta_degrees),
                math.radians(params.max_theta_degrees),
            ),
            parallel_tolerance_rad=math.radians(params.angle_tolerance_degrees),
            pair_distance_mm=pair_mm,
            max_shift_mm=params.max_line_shift_mm,
        )
        axes = params.spacing_mm_per_px or (spacing, spacing)
        return cls(
            params=params,
            n_patterns=k,
            limits=limits,
            geometry=geometry,
            hypotheses=geometry.hypotheses(),
            identity=_labelling.Hypotheses.identity(k),
            bar_half_length_px=round(params.morphological_opening_bar_size_mm / spacing),
            disk_radius_px=round(params.morphological_opening_circle_radius_mm / spacing),
            retry_disk_radius_px=round(
                params.morphological_opening_circle_radius_mm
                * params.retry_circle_radius_factor
                / spacing
            ),
            end_span_mm=(
                min(end_mm) - END_DISTANCE_TOLERANCE_MM,
                max(end_mm) + END_DISTANCE_TOLERANCE_MM,
            ),
            pair_distance_mm=pair_mm,
            spacing_mm_per_px=np.array(axes, dtype=np.float64),
            max_spacing_factor=(
                _labelling.MAX_SPACING_FACTOR
                if params.spacing_mm_per_px is None
                else KNOWN_SPACING_FACTOR
            ),
        )

    def detect(
        self,
        image: NDArray[np.uint8] | None,
        cache: dict[int, _dots.DotCandidates] | None = None,
    ) -> FrameFiducials:
        """Detect one image; ``cache`` keeps its dots per disk radius for another pass.

        The morphology does not depend on the spacing of the geometric checks
        (it always uses the approximate one), so a second detector at another
        spacing can reuse the dots of the first.
        """

        def dots(radius: int) -> _dots.DotCandidates:
            return self.cached_dots(image, cache, radius)

        result, labelled = self._attempt(dots(self.disk_radius_px))
        if result.ok or labelled or self.retry_disk_radius_px == self.disk_radius_px:
            return result
        # the disk may have erased a small wire echo: try again with a smaller one
        retry, _ = self._attempt(dots(self.retry_disk_radius_px))
        if retry.ok:
            log.debug(
                "found the dots with a %g px disk after: %s",
                self.retry_disk_radius_px,
                result.status,
            )
            return retry
        return result

    def cached_dots(
        self,
        image: NDArray[np.uint8] | None,
        cache: dict[int, _dots.DotCandidates] | None,
        radius: int,
    ) -> _dots.DotCandidates:
        """The dots of ``image`` with a disk of ``radius`` px, from ``cache`` when there.

        ``image`` may be None when ``cache`` holds every radius asked for (the
        frame's pixels are no longer held: ``detect_capture(low_memory=True)``).
        """
        if cache is not None and radius in cache:
            return cache[radius]
        assert image is not None, "the frame's dots were not kept for this disk"
        found = self._dots(image, (radius,))[radius]
        if cache is not None:
            cache[radius] = found
        return found

    def all_dots(self, image: NDArray[np.uint8]) -> dict[int, _dots.DotCandidates]:
        """The dots of ``image`` for every disk a frame may need (:attr:`disk_radii_px`), the
        line top-hats computed once: a cache with which the frame's pixels can be dropped."""
        return self._dots(image, self.disk_radii_px)

    @property
    def disk_radii_px(self) -> tuple[int, ...]:
        """The disk radii a frame may need: the first one, then the retry's (when different)."""
        return tuple(dict.fromkeys((self.disk_radius_px, self.retry_disk_radius_px)))

    def detect_any_spacing(
        self,
        image: NDArray[np.uint8] | None,
        variants: list[_Detector],
        cache: dict[int, _dots.DotCandidates] | None = None,
    ) -> FrameFiducials:
        """:meth:`detect` trying the geometric checks at each spacing of ``variants`` in turn.

        The dots are found once per disk (the morphology does not depend on
        the spacing variants) and kept in ``cache`` when given; the first
        variant whose dots give a labelled line set wins. The status of a
        frame that fails them all is that of the first variant.
        """
        first: FrameFiducials | None = None
        for radius in self.disk_radii_px:
            dots = self.cached_dots(image, cache, radius)
            for variant in variants:
                result, _ = variant._attempt(dots)
                if result.ok:
                    return result
                first = result if first is None else first
        assert first is not None
        return first

    def _dots(
        self, image: NDArray[np.uint8], radii: tuple[int, ...]
    ) -> dict[int, _dots.DotCandidates]:
        """Candidate dots of ``image`` for each disk of ``radii``.

        The openings see the image up to ``b`` + the largest disk a frame may need beyond
        the region of interest, whichever disk is asked for, so that the dots of one
        disk are the same whether or not the other one is found with them.
        """
        params = self.params
        roi = _dots.roi_bounds(
            image.shape, params.clip_rectangle_origin_px, params.clip_rectangle_size_px
        )
        return _dots.find_dots_radii(
            image,
            bar_half_length_px=self.bar_half_length_px,
            disk_radii_px=radii,
            roi=roi,
            threshold_percent=params.threshold_image_percent,
            max_candidates=params.number_of_maximum_fiducial_point_candidates,
            use_original_intensity=params.use_original_image_intensity_for_dot_intensity_score,
            margin_px=self.bar_half_length_px + max(self.disk_radii_px),
        )

    def _attempt(self, dots: _dots.DotCandidates) -> tuple[FrameFiducials, bool]:
        """Lines, line sets and labels from the dots; also says whether labelling was reached."""
        k = self.n_patterns
        centres = dots.centres_px

        def failed(status: str, **extra: object) -> FrameFiducials:
            return FrameFiducials(
                points_px=np.full((3 * k, 2), np.nan),
                ok=False,
                status=status,
                candidates_px=centres,
                candidate_scores=dots.scores,
                line_fits=np.full((k, 4), np.nan),
                **extra,  # type: ignore[arg-type]
            )

        if len(centres) < 3 * k:
            return failed(f"{len(centres)} candidate dots, need {3 * k}"), False
        # every geometric check in mm: scale the pixel coordinates per axis
        centres_mm = centres * self.spacing_mm_per_px
        lines = _lines.find_lines(centres_mm, dots.scores, self.limits).strongest(MAX_LINES)
        if len(lines) == 0:
            lo, hi = self.end_span_mm
            return failed(f"no 3 collinear dots spanning {_fmt(lo)}-{_fmt(hi)} mm"), False
        if len(lines) < k:
            plural = "s" if len(lines) > 1 else ""
            return failed(f"{len(lines)} line{plural} of 3 dots, need {k}"), False
        if k == 1:
            sets: list[tuple[int, ...]] = [(i,) for i in range(len(lines))]
        else:
            checks = _lines.pair_checks(lines, self.limits)
            sets = list(itertools.islice(_lines.line_sets(checks.compatible, k), MAX_LINE_SETS))
            if not sets:
                return failed(self._pair_failure(checks)), False
        return self._label(centres, dots, lines, sets, failed), True

    def _label(
        self,
        centres: NDArray[np.float64],
        dots: _dots.DotCandidates,
        lines: _lines.Lines,
        sets: list[tuple[int, ...]],
        failed: Callable[..., FrameFiducials],
    ) -> FrameFiducials:
        """Label the best line set (or the first, by image position)."""
        params = self.params
        k = self.n_patterns
        if params.labelling == "image-position" or k == 1:
            chosen = sets[0]  # strongest first, as PLUS
            points = _labelling.label_by_image_position(centres[lines.dots[list(chosen)]])
            return self._result(points, lines, _by_image_position(lines, centres, chosen), dots)
        # sort each set's lines by their offset across the image (the hypotheses assume it)
        sets = [_sorted_across(lines, candidate) for candidate in sets]
        spacing = self.spacing_mm_per_px
        labelled = [
            _labelling.label_lines(
                centres[lines.dots[list(candidate)]],
                self.geometry,
                self.hypotheses,
                spacing,
                max_spacing_factor=self.max_spacing_factor,
                max_score_mm=params.max_labelling_score_mm,
            )
            for candidate in sets
        ]
        pick = min(range(len(sets)), key=lambda i: labelled[i].score_mm)
        best, best_set = labelled[pick], sets[pick]
        extra: dict[str, object] = {
            "labelling_score_mm": best.score_mm,
            "labelling_runner_up_mm": best.runner_up_mm,
        }
        if not best.score_mm <= params.max_labelling_score_mm:
            return failed(
                f"no labelling fits the phantom (best {best.score_mm:.2f} mm from the wires, "
                f"limit {_fmt(params.max_labelling_score_mm)} mm)",
                **extra,
            )
        tie = params.min_labelling_margin_ratio * best.score_mm
        if best.runner_up_mm >= tie:
            return self._result(
                best.points_px,
                lines,
                tuple(best_set[i] for i in best.line_of),
                dots,
                image_to_phantom=best.image_to_phantom,
                labelled_by="geometry",
                **extra,
            )
        # Several labellings fit alike: the phantom is symmetric (fCal 1.0's two
        # N-wires are, under a half turn). Take PLUS's image-position labels if
        # they are among those that fit, else give up.
        points = _labelling.label_by_image_position(centres[lines.dots[list(best_set)]])
        by_position = _labelling.label_lines(
            points,
            self.geometry,
            self.identity,
            spacing,
            max_spacing_factor=self.max_spacing_factor,
            max_score_mm=params.max_labelling_score_mm,
        )
        if by_position.score_mm < tie:
            return self._result(
                points,
                lines,
                _by_image_position(lines, centres, best_set),
                dots,
                image_to_phantom=by_position.image_to_phantom,
                labelled_by="geometry+image-position",
                **extra,
            )
        return failed(
            f"ambiguous labelling ({best.score_mm:.2f} mm vs {best.runner_up_mm:.2f} mm)",
            **extra,
        )

    def _pair_failure(self, checks: _lines.PairChecks) -> str:
        """Why no set of lines passed the pair checks: the first check no pair passes."""
        lo, hi = self.pair_distance_mm
        tol = _fmt(self.params.angle_tolerance_degrees)
        if not checks.parallel.any():
            return f"no pair of parallel lines (within {tol} deg)"
        passed = checks.parallel & checks.distance
        if not passed.any():
            return f"no pair of lines {_fmt(lo)}-{_fmt(hi)} mm apart"
        if not (passed & checks.shift).any():
            return (
                f"no pair of lines {_fmt(lo)}-{_fmt(hi)} mm apart and shifted by at most "
                f"{_fmt(self.params.max_line_shift_mm)} mm"
            )
        return (
            f"no {self.n_patterns} lines pairwise parallel, {_fmt(lo)}-{_fmt(hi)} mm apart "
            f"and shifted by at most {_fmt(self.params.max_line_shift_mm)} mm"
        )

    def _result(
        self,
        points: NDArray[np.float64],
        lines: _lines.Lines,
        line_of_pattern: tuple[int, ...],
        dots: _dots.DotCandidates,
        **extra: object,
    ) -> FrameFiducials:
        """The successful result; ``line_of_pattern[k]`` = the line labelled as pattern k."""
        k = self.n_patterns
        idx = np.asarray(line_of_pattern)
        # the lines were fitted in mm: back to px
        direction_px = lines.directions[idx] / self.spacing_mm_per_px
        direction_px /= np.linalg.norm(direction_px, axis=1, keepdims=True)
        fits = np.column_stack([lines.centres_mm[idx] / self.spacing_mm_per_px, direction_px])
        extra.setdefault("labelled_by", "image-position")
        return FrameFiducials(
            points_px=np.ascontiguousarray(points.reshape(3 * k, 2), dtype=np.float64),
            ok=True,
            status="ok",
            candidates_px=dots.centres_px,
            candidate_scores=dots.scores,
            line_fits=fits,
            **extra,  # type: ignore[arg-type]
        )


def _by_image_position(
    lines: _lines.Lines, centres: NDArray[np.float64], chosen: tuple[int, ...]
) -> tuple[int, ...]:
    """The lines ``chosen`` in PLUS's pattern order: by the mean y of their dots."""
    mean_y = [float(centres[lines.dots[i], 1].mean()) for i in chosen]
    return tuple(chosen[i] for i in np.argsort(mean_y, kind="stable"))


def _sorted_across(lines: _lines.Lines, chosen: tuple[int, ...]) -> tuple[int, ...]:
    """The lines ``chosen`` sorted by the offset of their centres across the first line."""
    dx, dy = lines.directions[chosen[0]]
    offsets = [float(lines.centres_mm[i] @ (-dy, dx)) for i in chosen]
    return tuple(chosen[i] for i in np.argsort(offsets, kind="stable"))


def _check_image(image: ArrayLike, name: str = "image") -> NDArray[np.uint8]:
    arr = np.asarray(image)
    if arr.ndim != 2 or arr.dtype != np.uint8:
        raise InputError(f"{name} must be a 2-D uint8 array (H, W), got {arr.dtype} {arr.shape}")
    return np.ascontiguousarray(arr)


def _spacing_variants(detector: _Detector) -> list[_Detector]:
    """The detector at every spacing hypothesis of the search, most plausible first."""
    s = detector.params.approximate_spacing_mm_per_pixel
    pairs = [
        (fx, fy)
        for fx in SPACING_SEARCH_FACTORS
        for fy in SPACING_SEARCH_FACTORS
        if 1 / MAX_SEARCH_ASPECT <= fx / fy <= MAX_SEARCH_ASPECT
    ]
    pairs.sort(key=lambda f: (abs(math.log(f[0])) + abs(math.log(f[1])), -f[0], -f[1]))
    return [detector.with_spacing((s * fx, s * fy)) for fx, fy in pairs]


def detect_fiducials(
    image: ArrayLike,
    phantom: PhantomDefinition,
    params: SegmentationParameters | None = None,
    *,
    search_spacing: bool = False,
) -> FrameFiducials:
    """Find and label the N-wire dots of one B-mode image.

    Parameters
    ----------
    image : (H, W) ndarray of uint8
        B-mode image in MF orientation (x = column, y = row; first pixel centre (0, 0)).
    phantom : PhantomDefinition
        The phantom's N-wire patterns, Phantom frame, mm.
    params : SegmentationParameters, optional
        Defaults to ``SegmentationParameters()`` (PLUS's defaults, whole image).
        The geometric checks use ``params.spacing_mm_per_px``, or the
        approximate spacing on both axes when it is None.
    search_spacing : bool
        When the pixel spacing is not known (``params.spacing_mm_per_px`` is
        None) and the frame fails at the approximate spacing, try the
        geometric checks with ``sx``, ``sy`` each 1.2 or 1.44 times larger or
        smaller (:data:`SPACING_SEARCH_FACTORS`), most plausible first: an
        image whose pixels are not square, or a config whose approximate
        spacing is that of one axis. The spacing of the labelled frame is
        then in the columns of ``image_to_phantom``.

    Returns
    -------
    FrameFiducials
        ``points_px`` in ``phantom.wire_names`` order; ``ok`` and ``status``
        say whether and why not.

    Raises
    ------
    InputError
        ``image`` is not a 2-D uint8 array, or ``phantom`` has no pattern.

    Notes
    -----
    Dots: PLUS ``PlusFidSegmentation`` (line top-hats at 0/45/90/135 deg, disk
    opening, threshold, 8-connected clusters, intensity-weighted centroids).
    Lines and line sets: PLUS ``PlusFidLineFinder`` and ``FindPattern``, except
    that every valid line set is labelled and the best-fitting one is kept
    (PLUS keeps the first). Labels: the labelling hypothesis (which line is
    which pattern, which end is wire 1) whose affine map into the Phantom
    frame puts all dots on their wires with the smallest RMS distance and
    orthogonal image axes (:mod:`uscal.calib.nwire._labelling`); the middle-wire
    point ``A + alpha (B - A)`` of PLUS ``AddPositionsPerImage`` and of the
    seed thesis (eqs. 4.8-4.9) follows from the same model.

    Examples
    --------
    >>> import numpy as np
    >>> from uscal.phantoms.model import NWirePattern, PhantomDefinition, Wire
    >>> def wire(name, x0, x1, z):
    ...     return Wire(name, np.array([x0, 0.0, z]), np.array([x1, 40.0, z]))
    >>> phantom = PhantomDefinition((
    ...     NWirePattern((wire("a1", 30, 30, 20), wire("a2", 55, 35, 20), wire("a3", 60, 60, 20))),
    ...     NWirePattern((wire("b1", 30, 30, 10), wire("b2", 35, 55, 10), wire("b3", 60, 60, 10))),
    ...     NWirePattern((wire("c1", 35, 35, 0), wire("c2", 55, 40, 0), wire("c3", 60, 60, 0)))))
    >>> image = np.zeros((480, 640), np.uint8)
    >>> # the image plane y = 20 mm, 0.1 mm/px: u = 10 x - 50... mirrored so x grows leftwards
    >>> for x, z in [(30, 20), (45, 20), (60, 20), (30, 10), (45, 10), (60, 10),
    ...              (35, 0), (47.5, 0), (60, 0)]:
    ...     u, v = int(round(700 - 10 * x)), int(round(40 + 10 * (20 - z)))
    ...     image[v - 3:v + 4, u - 3:u + 4] = 200
    >>> found = detect_fiducials(image, phantom, SegmentationParameters(
    ...     approximate_spacing_mm_per_pixel=0.1))
    >>> found.status
    'ok'
    >>> found.points_px[:3].round(1).tolist()
    [[400.0, 40.0], [250.0, 40.0], [100.0, 40.0]]
    """
    detector = _Detector.prepare(phantom, SegmentationParameters() if params is None else params)
    frame = _check_image(image)
    if not search_spacing or detector.params.spacing_mm_per_px is not None:
        return detector.detect(frame)
    return detector.detect_any_spacing(frame, _spacing_variants(detector))
