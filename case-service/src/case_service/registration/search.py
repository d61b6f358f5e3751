"""The initial transform: centres of intensity mass, then a coarse search over rotations with short refinements.

Both run on the coarse (about 4 mm) copies made for the overlap check, so they cost about a second or two.

* ``moments_start``: ITK's ``CenteredTransformInitializer`` in MOMENTS mode on copies shifted so that their minimum
  is 0 (a CT's air at −1000 HU would otherwise weigh negatively). It sets the rotation centre at the centre of mass
  of the sampled volume and the translation between the two centres; the rotation stays zero.
* ``best_rotation``: ITK's exhaustive optimiser scores Mattes MI on a grid of rotations about the three axes
  (±``search_deg`` in steps of ``search_step_deg``; 5×5×5 = 125 rotations by default) with the translation held;
  the ``CANDIDATES`` best then each get a short regular-step descent of all six parameters on the same copies, and
  the best of those is the start. Without it, a descent started 30° away ends in a wrong optimum (measured on the
  demo pair: 10 mm mean error at 40 mm / 30°); the refinement matters when the centres of mass disagree, e.g. a CT
  of the upper part of the head, whose centre lies 20-odd mm above the MR's.
"""

from __future__ import annotations

import math
from typing import Protocol

import SimpleITK as sitk  # noqa: N813 (the name SimpleITK's own documentation uses)

SEARCH_BINS = 32
SEARCH_SAMPLING = 0.25
SEARCH_SEED = 1
CANDIDATES = 4  # best grid rotations refined by a short descent
REFINE_ITERATIONS = 60


class _Stoppable(Protocol):
    def wants_stop(self) -> bool: ...

    def report(self, fraction: float, message: str) -> None: ...


def moments_start(fixed_small: sitk.Image, moving_small: sitk.Image) -> sitk.Euler3DTransform:
    """Euler3D transform with its centre at the fixed centre of mass and the translation between the centres."""

    def shifted(image: sitk.Image) -> sitk.Image:
        stats = sitk.MinimumMaximumImageFilter()
        stats.Execute(image)
        out: sitk.Image = image - stats.GetMinimum()
        return out

    init = sitk.CenteredTransformInitializer(
        shifted(fixed_small),
        shifted(moving_small),
        sitk.Euler3DTransform(),
        sitk.CenteredTransformInitializerFilter.MOMENTS,
    )
    return sitk.Euler3DTransform(init)


def _method(sampling: float) -> sitk.ImageRegistrationMethod:
    """Mattes MI on the coarse copies with a fixed sample set (seeded, one work unit: the same start every time)."""
    r = sitk.ImageRegistrationMethod()
    r.SetMetricAsMattesMutualInformation(numberOfHistogramBins=SEARCH_BINS)
    r.SetMetricSamplingStrategy(r.RANDOM)
    r.SetMetricSamplingPercentage(sampling, SEARCH_SEED)
    r.SetMetricUseFixedImageGradientFilter(False)
    r.SetMetricUseMovingImageGradientFilter(False)
    r.SetInterpolator(sitk.sitkLinear)
    r.SetNumberOfWorkUnits(1)
    return r


def _grid(fixed_small: sitk.Image, moving_small: sitk.Image, transform: sitk.Euler3DTransform, steps: int,
          step_deg: float, run: _Stoppable) -> list[tuple[float, tuple[float, ...]]]:  # fmt: skip
    """(metric, parameters) of every rotation of the grid, translation held, best first."""
    r = _method(SEARCH_SAMPLING)
    r.SetOptimizerAsExhaustive([steps, steps, steps, 0, 0, 0], stepLength=math.radians(step_deg))
    r.SetOptimizerScales([1.0] * 6)
    probe = sitk.Euler3DTransform(transform)
    r.SetInitialTransform(probe, inPlace=True)
    seen: list[tuple[float, tuple[float, ...]]] = []

    def on_iteration() -> None:
        if run.wants_stop():
            r.StopRegistration()
            return
        seen.append((float(r.GetMetricValue()), tuple(r.GetOptimizerPosition())))

    r.AddCommand(sitk.sitkIterationEvent, on_iteration)
    r.Execute(fixed_small, moving_small)
    return sorted(seen)


def _refine(fixed_small: sitk.Image, moving_small: sitk.Image, candidate: sitk.Euler3DTransform,
            run: _Stoppable) -> float:  # fmt: skip
    """A short 6-parameter descent of candidate (in place) on the coarse copies; returns its final metric."""
    r = _method(SEARCH_SAMPLING)
    r.SetOptimizerAsRegularStepGradientDescent(
        learningRate=4.0, minStep=0.05, numberOfIterations=REFINE_ITERATIONS, relaxationFactor=0.5
    )
    r.SetOptimizerScalesFromPhysicalShift()
    r.SetInitialTransform(candidate, inPlace=True)

    def on_iteration() -> None:
        if run.wants_stop():
            r.StopRegistration()

    r.AddCommand(sitk.sitkIterationEvent, on_iteration)
    r.Execute(fixed_small, moving_small)
    return float(r.MetricEvaluate(fixed_small, moving_small))


def best_rotation(fixed_small: sitk.Image, moving_small: sitk.Image, transform: sitk.Euler3DTransform,
                  search_deg: float, step_deg: float, run: _Stoppable) -> None:  # fmt: skip
    """Set transform to the best start: the grid of rotations is scored with the translation held, then the
    CANDIDATES best rotations each get a short descent of all six parameters on the coarse copies (the moments'
    translation can be tens of mm off when one volume covers only part of the head) and the best result wins."""
    steps = math.floor(search_deg / step_deg + 1e-9)
    if steps < 1:
        return
    ranked = _grid(fixed_small, moving_small, transform, steps, step_deg, run)
    best: tuple[float, tuple[float, ...]] | None = None
    for k, (_, parameters) in enumerate(ranked[:CANDIDATES]):
        if run.wants_stop():
            return
        run.report(0.06 + 0.01 * k, f"rotation search: {len(ranked)} rotations scored, refining start {k + 1}")
        candidate = sitk.Euler3DTransform(transform)
        candidate.SetParameters(parameters)
        value = _refine(fixed_small, moving_small, candidate, run)
        if best is None or value < best[0]:
            best = (value, tuple(candidate.GetParameters()))
    if best is not None:
        transform.SetParameters(best[1])
