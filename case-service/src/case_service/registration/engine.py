"""Rigid (6 degrees of freedom) registration of one volume onto another with SimpleITK.

``register(fixed, moving)`` returns the 4×4 matrix that carries world RAS mm of the moving volume into the world of
the fixed one. The method is ITK's registration framework, used as documented:

1. Both volumes become float32 ITK images of their world values (``images.prepare``: working resolution, shear
   removed, NaN masked, RAS → LPS).
2. Overlap check in the stored worlds (``overlap``): volumes that do not overlap enough are refused (``no_overlap``)
   before anything is optimised; registration refines a placement, it does not search the whole space.
3. Initial transform (``search``): ``CenteredTransformInitializer`` in MOMENTS mode (centres of intensity mass),
   then ITK's exhaustive optimiser over rotations of ±30° about each axis; the four best rotations get a short
   six-parameter descent on 4 mm copies and the best of them is the start.
4. Mattes mutual information (``Options.bins`` bins, ``Options.sampling`` random samples, seeded), linear
   interpolation, regular-step gradient descent with scales from physical shift, one ITK Execute per level of the
   pyramid (``Options.shrink``, ``Options.smoothing_mm`` in mm). ITK samples the volume with the coarser voxels and
   interpolates the finer one (whichever of fixed and moving that is; the transform is inverted as needed).
5. The overlap under the result is checked again; a result below ``Options.min_overlap`` is refused.

The same inputs and seed give the same matrix, bit for bit: the sampling is seeded, the initial search is a fixed
grid and the metric sums in a fixed order (one work unit).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import SimpleITK as sitk  # noqa: N813 (the name SimpleITK's own documentation uses)

from stereotax_proto.errors import ImportRefused

from ..nifti.geometry import rotation_deg
from . import images, search
from .images import RAS_TO_LPS, Prepared
from .overlap import coarse, overlap

F64 = npt.NDArray[np.float64]
Progress = Callable[[float, str], None]
Cancelled = Callable[[], bool]

LEARNING_RATE = 2.0  # first step of the gradient descent, in mm (rotations scaled to mm by physical shift)
MIN_STEP = 1e-3  # the descent of a level ends when its step falls below this
RELAXATION = 0.7  # step kept at 70 % when the gradient turns back (0.5 crawled: coarse levels hit 200 iterations)
LARGE_ROTATION_DEG = 15.0
LARGE_TRANSLATION_MM = 50.0
FEW_SAMPLES = 2000
PROGRESS_EVERY = 10  # iterations between progress reports


@dataclass(frozen=True)
class Grid:
    """A volume as the store keeps it: stored values, voxel → world RAS affine, scaling and modality."""

    data: np.ndarray  # 3D stored values, any numeric dtype; NaN = no data
    affine: np.ndarray  # 4×4 voxel → world RAS mm (may be oblique or sheared)
    slope: float = 1.0  # world value = slope × stored + inter
    inter: float = 0.0
    modality: str = "OTHER"  # "CT", "MR", …


@dataclass(frozen=True)
class Options:
    """Registration settings. ``min_overlap`` is compared with ``overlap.overlap``: the volume where the two heads
    (voxels above each volume's Otsu threshold) meet, divided by the smaller head's volume, 0..1; it is checked in
    the stored worlds before registering and under the result after. ``working_mm``: axes finer than this are
    block-averaged first (the store's pyramid rule), so a 0.5×0.5×1.5 mm CT is registered at 1×1×1.5 mm.
    ``search_deg``: rotations tried about each axis before the descent (0 = none), in steps of ``search_step_deg``.
    """

    shrink: tuple[int, ...] = (4, 2, 1)
    smoothing_mm: tuple[float, ...] = (2.0, 1.0, 0.0)
    sampling: float = 0.02
    bins: int = 50
    max_iterations: int = 200
    min_overlap: float = 0.3
    seed: int = 1
    working_mm: float = 1.0
    search_deg: float = 30.0
    search_step_deg: float = 15.0


@dataclass(frozen=True)
class Result:
    """A registration: ``matrix`` carries world RAS mm of the moving volume into the fixed one's world (4×4).
    ``metric`` is Mattes mutual information at the last iteration of the finest level, with SimpleITK's sign:
    negative, lower is better (about −1 for the demo CT on its MR). ``overlap``: see ``Options``."""

    matrix: np.ndarray
    metric: float
    iterations: int
    seconds: float
    overlap: float
    warnings: list[str] = field(default_factory=list)


class _Run:
    """Progress reports and cancellation for one registration (called from the registering thread)."""

    def __init__(self, progress: Progress | None, cancelled: Cancelled | None) -> None:
        self._progress = progress
        self._cancelled = cancelled
        self.stopped = False

    def report(self, fraction: float, message: str) -> None:
        if self._progress is not None:
            self._progress(min(1.0, max(0.0, fraction)), message)

    def wants_stop(self) -> bool:
        if not self.stopped and self._cancelled is not None and self._cancelled():
            self.stopped = True
        return self.stopped

    def check(self) -> None:
        """Raise registration_cancelled if cancellation was asked for."""
        if self.wants_stop():
            raise ImportRefused("registration_cancelled", "the registration was cancelled; nothing was changed")


def _failed(message: str) -> ImportRefused:
    return ImportRefused("registration_failed", message)


def _check_options(o: Options) -> None:
    if not o.shrink or len(o.shrink) != len(o.smoothing_mm):
        raise _failed("the shrink factors and smoothing sigmas must be given for the same levels")
    if any(s < 1 for s in o.shrink) or any(not math.isfinite(s) or s < 0 for s in o.smoothing_mm):
        raise _failed("shrink factors must be ≥ 1 and smoothing sigmas finite and ≥ 0")
    if not 0.0 < o.sampling <= 1.0 or not 8 <= o.bins <= 256 or o.max_iterations < 1:
        raise _failed("sampling must be in (0, 1], bins in 8..256 and max_iterations ≥ 1")
    if not 0.0 <= o.min_overlap <= 1.0 or o.working_mm <= 0 or o.search_deg < 0 or o.search_step_deg <= 0:
        raise _failed("min_overlap must be in 0..1, working_mm and search_step_deg > 0, search_deg ≥ 0")


def _prepare(grid: Grid, which: str, working_mm: float) -> Prepared:
    try:
        return images.prepare(grid.data, grid.affine, grid.slope, grid.inter, working_mm)
    except ValueError as e:
        raise _failed(f"the {which} volume cannot be registered: {e}") from None
    except RuntimeError:
        raise _failed(f"the {which} volume could not be converted for registration") from None


def register(fixed: Grid, moving: Grid, options: Options = Options(),
             progress: Progress | None = None, cancelled: Cancelled | None = None) -> Result:  # fmt: skip
    """Rigidly register moving onto fixed; raises ImportRefused (registration_failed, no_overlap,
    registration_cancelled). progress(fraction, message) is called at least once per level and every ~10
    iterations; cancelled() is polled at every iteration and stops the optimiser at once."""
    started = time.perf_counter()
    run = _Run(progress, cancelled)
    _check_options(options)
    run.report(0.0, "preparing the volumes")
    run.check()
    f = _prepare(fixed, "fixed", options.working_mm)
    run.check()
    m = _prepare(moving, "moving", options.working_mm)
    run.check()
    # ITK samples its fixed image and interpolates its moving one: sample the coarser volume, interpolate the finer
    a, b = (m, f) if _sample_moving(f, m) else (f, m)
    try:
        transform, start_overlap, fg = _start(a, b, options, run)
        iterations, last_level_iterations, samples, metric = _descend(a, b, transform, options, run)
        final = overlap(fg[0], fg[1], transform)
    except RuntimeError:
        run.check()
        raise _failed(
            "SimpleITK could not complete the registration (e.g. too few samples of one volume fell inside the other)"
        ) from None
    _refuse_bad(transform, metric, final, options)
    matrix = to_ras(itk_matrix(transform), inverse=a is f)
    warnings = [*f.notes, *m.notes, *_warnings(matrix, _centre_ras(m), final, last_level_iterations, options)]
    if samples < FEW_SAMPLES:
        warnings.append(f"few samples were compared at the finest level ({samples}): the result may be imprecise")
    if start_overlap < 0.6:
        warnings.append(f"the volumes overlapped little before registration ({start_overlap:.0%} of the smaller head)")
    seconds = time.perf_counter() - started
    run.report(1.0, f"registered in {seconds:.1f} s")
    return Result(matrix, metric, iterations, seconds, final, warnings)


def _start(a: Prepared, b: Prepared, options: Options,
           run: _Run) -> tuple[sitk.Euler3DTransform, float, tuple[sitk.Image, sitk.Image]]:  # fmt: skip
    """Overlap check in the stored worlds, then the initial transform (moments, then the rotation search); a is the
    volume ITK samples, b the one it interpolates."""
    run.report(0.02, "checking the overlap")
    f_small, f_fg = coarse(a.image, a.mask)
    m_small, m_fg = coarse(b.image, b.mask)
    start_overlap = overlap(f_fg, m_fg, sitk.Euler3DTransform())
    if start_overlap < options.min_overlap:
        raise ImportRefused(
            "no_overlap",
            f"the volumes do not overlap enough in their stored positions to be registered: {start_overlap:.0%} "
            f"of the smaller head lies inside the other, at least {options.min_overlap:.0%} is needed",
            overlap=round(start_overlap, 4),
            min_overlap=options.min_overlap,
        )
    run.check()
    transform = search.moments_start(f_small, m_small)
    run.report(0.05, "initial alignment by centres of mass")
    if options.search_deg > 0:
        search.best_rotation(f_small, m_small, transform, options.search_deg, options.search_step_deg, run)
        run.check()
    return transform, start_overlap, (f_fg, m_fg)


def method(f: Prepared, m: Prepared, options: Options, level: int | None = None) -> sitk.ImageRegistrationMethod:
    """The configured ITK registration (metric, sampling, masks, interpolator, optimiser, pyramid); with a level,
    only that level of the pyramid."""
    r = sitk.ImageRegistrationMethod()
    r.SetMetricAsMattesMutualInformation(numberOfHistogramBins=options.bins)
    r.SetMetricSamplingStrategy(r.RANDOM)
    r.SetMetricSamplingPercentage(options.sampling, options.seed)
    if f.mask is not None:
        r.SetMetricFixedMask(f.mask)
    if m.mask is not None:
        r.SetMetricMovingMask(m.mask)
    r.SetInterpolator(sitk.sitkLinear)
    # One work unit for the metric: with more, Mattes MI's joint histogram sums in a varying order and the same seed
    # gives matrices that differ by ~1e-5 mm between runs. Costs ~25 % of the time here (the pyramid stays threaded).
    r.SetNumberOfWorkUnits(1)
    # image gradients by central differences at the samples, not a Gaussian gradient filter over both whole images
    # at every level: measured 4.5 s less per registration of the demo pair, the same TRE
    r.SetMetricUseFixedImageGradientFilter(False)
    r.SetMetricUseMovingImageGradientFilter(False)
    r.SetOptimizerAsRegularStepGradientDescent(
        learningRate=LEARNING_RATE,
        minStep=MIN_STEP,
        numberOfIterations=options.max_iterations,
        relaxationFactor=RELAXATION,
        gradientMagnitudeTolerance=1e-8,
    )
    r.SetOptimizerScalesFromPhysicalShift()
    levels = range(len(options.shrink)) if level is None else [level]
    r.SetShrinkFactorsPerLevel([options.shrink[i] for i in levels])
    r.SetSmoothingSigmasPerLevel([options.smoothing_mm[i] for i in levels])
    r.SmoothingSigmasAreSpecifiedInPhysicalUnitsOn()
    return r


def _descend(f: Prepared, m: Prepared, transform: sitk.Euler3DTransform, options: Options,
             run: _Run) -> tuple[int, int, int, float]:  # fmt: skip
    """Multi-resolution gradient descent from transform (updated in place); returns the iterations (all, on the last
    level), the number of valid metric samples and the metric at the last iteration of the finest level. Each level is its own ITK Execute (the same work as
    ITK's own level loop), so that a cancellation seen during a level ends that level's optimiser at once through
    StopRegistration and no further level starts."""
    levels = len(options.shrink)
    total = in_level = samples = 0
    metric = math.nan
    for level in range(levels):
        run.report(0.1 + 0.9 * level / levels, f"level {level + 1} of {levels} (shrink {options.shrink[level]})")
        run.check()
        r = method(f, m, options, level)
        r.SetInitialTransform(transform, inPlace=True)
        counter = [0]
        r.AddCommand(sitk.sitkIterationEvent, _observer(r, run, counter, (level, levels, options.max_iterations)))
        r.Execute(f.image, m.image)
        run.check()
        total += counter[0]
        in_level = counter[0]
        samples = int(r.GetMetricNumberOfValidPoints())
        metric = float(r.GetMetricValue())
    return total, in_level, samples, metric


def _observer(r: sitk.ImageRegistrationMethod, run: _Run, counter: list[int],
              where: tuple[int, int, int]) -> Callable[[], None]:  # fmt: skip
    """The iteration observer of one level: counts, reports every PROGRESS_EVERY iterations, stops on cancel."""
    level, levels, max_iterations = where

    def on_iteration() -> None:
        counter[0] += 1
        if run.wants_stop():
            r.StopRegistration()
            return
        if counter[0] % PROGRESS_EVERY == 0:
            part = min(1.0, counter[0] / max_iterations)
            run.report(
                0.1 + 0.9 * (level + part) / levels,
                f"level {level + 1} of {levels}, iteration {counter[0]}, metric {r.GetMetricValue():.4f}",
            )

    return on_iteration


def _refuse_bad(transform: sitk.Euler3DTransform, metric: float, final: float, options: Options) -> None:
    if not all(math.isfinite(p) for p in transform.GetParameters()) or not math.isfinite(metric):
        raise _failed("the optimiser diverged (the transform or metric is not a finite number)")
    if final < options.min_overlap:
        raise ImportRefused(
            "no_overlap",
            f"the registration result was refused: under it only {final:.0%} of the smaller head lies inside the "
            f"other, at least {options.min_overlap:.0%} is needed (final metric {metric:.4f})",
            overlap=round(final, 4),
            min_overlap=options.min_overlap,
            metric=metric,
        )


def itk_matrix(transform: sitk.Euler3DTransform) -> F64:
    """The 4×4 of an ITK rigid transform, x ↦ R (x − c) + c + t, in its own (LPS, fixed → moving) terms."""
    rot = np.asarray(transform.GetMatrix(), dtype=np.float64).reshape(3, 3)
    centre = np.asarray(transform.GetCenter(), dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = centre + np.asarray(transform.GetTranslation(), dtype=np.float64) - rot @ centre
    return out


def to_ras(lps: F64, *, inverse: bool) -> F64:
    """An LPS 4×4 in RAS terms, F · T · F with F = diag(−1, −1, 1), inverted first when asked: ITK's transform maps
    the points of the image it samples onto the one it interpolates, so with the fixed volume sampled it runs
    fixed → moving and is inverted to give moving → fixed."""
    t = np.linalg.inv(lps) if inverse else lps
    return np.asarray(RAS_TO_LPS @ t @ RAS_TO_LPS, dtype=np.float64)


def _sample_moving(f: Prepared, m: Prepared) -> bool:
    """Whether the moving volume should be the one ITK samples: it has the coarser voxels (largest edge, then volume).
    Interpolating the coarse, anisotropic one (e.g. 1.5 mm CT slices) biases mutual information towards positions
    where the grids line up; measured on the demo pair: 0.4 mm along the slices when sampling the 1 mm MR, 0.1 mm
    when sampling the CT."""
    fe, me = max(f.spacing), max(m.spacing)
    if abs(me - fe) > 0.05 * fe:
        return me > fe
    return math.prod(m.spacing) > math.prod(f.spacing) * 1.05


def _centre_ras(p: Prepared) -> F64:
    """World RAS position of the centre of a prepared volume's grid."""
    size = p.image.GetSize()
    lps = p.image.TransformContinuousIndexToPhysicalPoint([(n - 1) / 2.0 for n in size])
    return np.array([-lps[0], -lps[1], lps[2]], dtype=np.float64)


def _warnings(matrix: F64, centre: F64, final: float, last_iterations: int, options: Options) -> list[str]:
    out: list[str] = []
    angle = rotation_deg(matrix)
    shift = float(np.linalg.norm(matrix[:3, :3] @ centre + matrix[:3, 3] - centre))
    if angle > LARGE_ROTATION_DEG:
        out.append(f"a large rotation was found ({angle:.1f}°): check the overlay before accepting")
    if shift > LARGE_TRANSLATION_MM:
        out.append(f"the moving volume's centre moved {shift:.0f} mm: check the overlay before accepting")
    if last_iterations >= options.max_iterations:
        out.append(f"the finest level stopped at the iteration limit ({options.max_iterations}) before converging")
    if final < 0.6:
        out.append(f"the registered volumes overlap little ({final:.0%} of the smaller head)")
    return out
