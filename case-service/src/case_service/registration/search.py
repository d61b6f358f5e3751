"""The initial transform: centres of intensity mass, then a coarse exhaustive search over rotations.

Both run on the coarse (about 4 mm) copies made for the overlap check, so they cost well under a second.

* ``moments_start``: ITK's ``CenteredTransformInitializer`` in MOMENTS mode on copies shifted so that their minimum
  is 0 (a CT's air at −1000 HU would otherwise weigh negatively). It sets the rotation centre at the fixed volume's
  centre of mass and the translation between the two centres; the rotation stays zero.
* ``best_rotation``: ITK's exhaustive optimiser evaluates Mattes MI on a grid of rotations about the three axes
  (±``search_deg`` in steps of ``search_step_deg``; 5×5×5 = 125 rotations by default), the translation held. The
  transform keeps the best one. A gradient descent started 30° away can fall into a wrong optimum; started within
  half a step (7.5°) of the answer it does not.
"""

from __future__ import annotations

import math
from typing import Protocol

import SimpleITK as sitk  # noqa: N813 (the name SimpleITK's own documentation uses)

SEARCH_BINS = 32
SEARCH_SAMPLING = 0.25
SEARCH_SEED = 1


class _Stoppable(Protocol):
    def wants_stop(self) -> bool: ...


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


def best_rotation(fixed_small: sitk.Image, moving_small: sitk.Image, transform: sitk.Euler3DTransform,
                  search_deg: float, step_deg: float, run: _Stoppable) -> None:  # fmt: skip
    """Set transform's rotation to the best of the grid of rotations (translation and centre kept)."""
    steps = math.floor(search_deg / step_deg + 1e-9)
    if steps < 1:
        return
    r = sitk.ImageRegistrationMethod()
    r.SetMetricAsMattesMutualInformation(numberOfHistogramBins=SEARCH_BINS)
    r.SetMetricSamplingStrategy(r.RANDOM)
    r.SetMetricSamplingPercentage(SEARCH_SAMPLING, SEARCH_SEED)
    r.SetInterpolator(sitk.sitkLinear)
    r.SetNumberOfWorkUnits(1)  # a fixed summation order: the same inputs give the same start (see engine.method)
    r.SetOptimizerAsExhaustive([steps, steps, steps, 0, 0, 0], stepLength=math.radians(step_deg))
    r.SetOptimizerScales([1.0] * 6)
    r.SetInitialTransform(transform, inPlace=True)

    def on_iteration() -> None:
        if run.wants_stop():
            r.StopRegistration()

    r.AddCommand(sitk.sitkIterationEvent, on_iteration)
    r.Execute(fixed_small, moving_small)
