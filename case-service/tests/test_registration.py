"""Rigid CT → MR registration: accuracy against the oracle's known transforms, hard cases, refusals, cancel.

Every accuracy case registers the demo's synthetic CT, moved by a known rigid transform (registration_oracle), onto
the real Colin27 T1 with the engine's default Options and checks the target registration error over the T1's brain
voxels and the 110 contacts: mean ≤ 0.5 mm, max ≤ 1 mm. The moving CT is the demo CT's 2×2×1 block mean
(1×1×1.5 mm, its first pyramid level, the engine's working resolution), resampled on a grid with the CT's 12° tilt
and voxel size; the metal contacts, wires, bolts and streaks stay in every case.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import pytest
import registration_oracle as ro

from case_service.demo_case import COLIN27, DemoSubject, build_demo_subject
from case_service.registration import images
from case_service.registration.engine import Grid, Options, Result, register, rotation_deg, to_ras
from stereotax_proto.errors import ImportRefused

pytestmark = pytest.mark.skipif(not COLIN27.exists(), reason=f"{COLIN27} missing (Debian mricron-data)")

MEAN_MM = 0.5
MAX_MM = 1.0


class Pair:
    """What every case needs: the fixed T1, the CT at working resolution, brain voxels, contacts, head centre."""

    def __init__(self, subject: DemoSubject) -> None:
        self.t1 = ro.load(COLIN27)
        self.ct = ro.block_mean(ro.load(subject.ct), (2, 2, 1))
        self.brain = ro.brain_points(self.t1)
        self.contacts = ro.contacts(subject.electrodes)
        self.centre = ro.world(self.t1.affine, [(np.array(self.t1.data.shape) - 1) / 2])[0]


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Pair:
    subject = build_demo_subject(tmp_path_factory.mktemp("bids"), duration_s=10, sfreq=300, seed=7)
    return Pair(subject)


def grid(v: ro.Volume, modality: str) -> Grid:
    return Grid(v.data, v.affine, v.slope, v.inter, modality)


def check(pair: Pair, fixed: ro.Volume, moving: ro.Volume, true: np.ndarray, **options: object) -> Result:
    """Register, measure the TRE and assert the targets, with TRE and seconds in the message."""
    result = register(grid(fixed, "MR"), grid(moving, "CT"), Options(**options))  # type: ignore[arg-type]
    err = ro.tre(result.matrix, true, pair.brain, pair.contacts)
    print(f"{err}; {result.seconds:.1f} s, {result.iterations} iterations, warnings {result.warnings}")
    assert err.ok(MEAN_MM, MAX_MM), f"{err} (targets: mean ≤ {MEAN_MM}, max ≤ {MAX_MM} mm); {result.seconds:.1f} s"
    assert 0.8 <= result.overlap <= 1.0, f"overlap {result.overlap:.2f}; {err}; {result.seconds:.1f} s"
    return result


# --------------------------------------------------------------------------------------------------------------
# Accuracy: the demo pair and the hard cases
# --------------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def default_moving(pair: Pair) -> tuple[ro.Volume, np.ndarray]:
    """25 mm / 20° about a skew axis: different resolutions (1×1×1.5 vs 1 mm), oblique CT grid, metal."""
    true = ro.about_axis((1.0, 1.0, 0.5), 20.0, (15.0, -12.0, 16.0), pair.centre)
    return ro.moving_case(pair.ct, true), true


@pytest.fixture(scope="module")
def default_case(pair: Pair, default_moving: tuple[ro.Volume, np.ndarray]) -> tuple[ro.Volume, np.ndarray, Result]:
    moving, true = default_moving
    return moving, true, check(pair, pair.t1, moving, true)


def test_demo_pair_25mm_20deg(default_case: tuple[ro.Volume, np.ndarray, Result]) -> None:
    result = default_case[2]
    assert result.metric < 0, "SimpleITK's Mattes MI is negative, lower is better"
    assert any("large rotation" in w for w in result.warnings), result.warnings
    assert result.iterations > 0


def test_same_seed_same_matrix(pair: Pair, default_case: tuple[ro.Volume, np.ndarray, Result]) -> None:
    moving, _, first = default_case
    again = register(grid(pair.t1, "MR"), grid(moving, "CT"))
    assert np.array_equal(again.matrix, first.matrix), np.abs(again.matrix - first.matrix).max()


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_40mm_30deg_about_each_axis(pair: Pair, axis: str) -> None:
    angles = {"x": (30.0, 0.0, 0.0), "y": (0.0, 30.0, 0.0), "z": (0.0, 0.0, 30.0)}[axis]
    shift = {"x": (0.0, 28.3, -28.3), "y": (28.3, 0.0, 28.3), "z": (-28.3, 28.3, 0.0)}[axis]  # 40 mm
    true = ro.rigid(angles, shift, pair.centre)
    check(pair, pair.t1, ro.moving_case(pair.ct, true), true)


def test_ct_of_the_upper_part_of_the_head(pair: Pair) -> None:
    true = ro.about_axis((0.2, 1.0, 0.3), 15.0, (10.0, 12.0, -15.0), pair.centre)
    moving = ro.moving_case(pair.ct, true, keep_upper=0.6)
    assert moving.data.shape[2] < 0.7 * ro.moving_case(pair.ct, true).data.shape[2]
    check(pair, pair.t1, moving, true)


def test_sheared_gantry_tilt_grid(pair: Pair) -> None:
    true = ro.about_axis((1.0, -0.5, 0.3), 20.0, (-15.0, 12.0, 16.0), pair.centre)
    moving = ro.moving_case(pair.ct, true, shear_deg=15.0)
    assert images.shear_of(moving.affine) > 0.2
    result = check(pair, pair.t1, moving, true)
    assert any("sheared grid" in w for w in result.warnings), result.warnings


def test_mr_intensity_inhomogeneity_and_no_data_slab(pair: Pair) -> None:
    """The T1 times a linear ±20 % bias field, as float with its lowest 10 slices NaN (no data)."""
    biased = ro.bias_field(pair.t1, 0.2)
    data = np.asarray(biased.data, dtype=np.float32)
    data[:, :, :10] = np.nan
    fixed = ro.Volume(data, biased.affine)
    true = ro.about_axis((-0.5, 1.0, 1.0), 20.0, (12.0, 15.0, -16.0), pair.centre)
    check(pair, fixed, ro.moving_case(pair.ct, true), true)


# --------------------------------------------------------------------------------------------------------------
# Refusals and cancellation
# --------------------------------------------------------------------------------------------------------------


def test_no_overlap_is_refused_without_a_matrix(pair: Pair) -> None:
    true = ro.rigid((0.0, 0.0, 0.0), (500.0, 0.0, 0.0), pair.centre)
    moving = ro.moving_case(pair.ct, true)
    started = time.perf_counter()
    with pytest.raises(ImportRefused) as info:
        register(grid(pair.t1, "MR"), grid(moving, "CT"))
    assert info.value.code == "no_overlap"
    assert info.value.extra["overlap"] < 0.01 and info.value.extra["min_overlap"] == Options().min_overlap
    assert "0%" in info.value.message and "30%" in info.value.message, info.value.message
    assert time.perf_counter() - started < 10.0


def cancel_after(reports: int) -> tuple[Callable[[float, str], None], Callable[[], bool], list[float]]:
    seen: list[float] = []

    def progress(fraction: float, message: str) -> None:
        seen.append(time.perf_counter())

    return progress, lambda: len(seen) >= reports, seen


@pytest.mark.realtime  # a wall-clock latency: ./dev.sh test runs it in the foreground
@pytest.mark.parametrize("reports", [1, 5])
def test_cancel_stops_promptly(pair: Pair, default_moving: tuple[ro.Volume, np.ndarray], reports: int) -> None:
    """Cancelled after the first report (before anything is optimised) and after the 5th (the first report from
    inside the coarsest level's descent, which StopRegistration ends)."""
    progress, cancelled, seen = cancel_after(reports)
    with pytest.raises(ImportRefused) as info:
        register(grid(pair.t1, "MR"), grid(default_moving[0], "CT"), progress=progress, cancelled=cancelled)
    latency = time.perf_counter() - seen[reports - 1]
    assert info.value.code == "registration_cancelled"
    assert latency < 2.0, f"stopped {latency:.2f} s after the cancel"


def test_progress_reports_every_level_and_ends_at_one(pair: Pair) -> None:
    true = ro.rigid((0.0, 0.0, 5.0), (5.0, 0.0, 0.0), pair.centre)
    reports: list[tuple[float, str]] = []
    result = register(grid(pair.t1, "MR"), grid(ro.moving_case(pair.ct, true), "CT"),
                      Options(shrink=(4, 2), smoothing_mm=(2.0, 1.0)),
                      progress=lambda f, m: reports.append((f, m)))  # fmt: skip
    fractions = [f for f, _ in reports]
    assert fractions == sorted(fractions) and fractions[0] == 0.0 and fractions[-1] == 1.0
    assert any("level 1 of 2" in m for _, m in reports) and any("level 2 of 2" in m for _, m in reports)
    assert len(reports) >= 3 + result.iterations // 10


def test_all_nan_volume_is_refused(pair: Pair) -> None:
    empty = np.full((20, 20, 20), np.nan, dtype=np.float32)
    with pytest.raises(ImportRefused) as info:
        register(grid(pair.t1, "MR"), Grid(empty, np.eye(4)))
    assert info.value.code in {"registration_failed", "no_overlap"}


def test_bad_options_are_refused(pair: Pair) -> None:
    with pytest.raises(ImportRefused) as info:
        register(grid(pair.t1, "MR"), grid(pair.t1, "MR"), Options(shrink=(4, 2), smoothing_mm=(1.0,)))
    assert info.value.code == "registration_failed"


# --------------------------------------------------------------------------------------------------------------
# Geometry of the conversions (no registration)
# --------------------------------------------------------------------------------------------------------------


def test_itk_transform_to_ras_matrix() -> None:
    """A fixed → moving LPS translation (ITK's terms) gives the moving → fixed RAS inverse, x and y negated."""
    lps = np.eye(4)
    lps[:3, 3] = (1.0, 2.0, 3.0)
    ras = to_ras(lps, inverse=True)
    assert np.allclose(ras[:3, 3], (1.0, 2.0, -3.0))
    assert np.allclose(to_ras(lps, inverse=False)[:3, 3], (-1.0, -2.0, 3.0))
    assert rotation_deg(ro.rigid((0.0, 0.0, 30.0), (0.0, 0.0, 0.0), np.zeros(3))) == pytest.approx(30.0)


def test_oblique_image_keeps_world_positions() -> None:
    affine = ro.rigid((12.0, -5.0, 3.0), (-90.0, -100.0, -70.0), np.zeros(3)) @ np.diag([0.5, 0.7, 1.5, 1.0])
    data = np.random.default_rng(0).random((6, 7, 8)).astype(np.float32)
    image, mask = images.to_sitk(data, affine)
    assert mask is None
    for ijk in [(0, 0, 0), (5, 6, 7), (2, 3, 1)]:
        lps = np.asarray(image.TransformIndexToPhysicalPoint(ijk))
        assert np.allclose(lps * (-1, -1, 1), ro.world(affine, [ijk])[0])
        assert image[ijk] == pytest.approx(float(data[ijk]))


def test_shear_removed_onto_orthogonal_grid_keeps_world_values() -> None:
    """A sheared grid resampled onto its orthogonal one: a linear world-space ramp keeps its values."""
    affine = np.diag([1.0, 1.0, 2.0, 1.0])
    affine[1, 2] = 2.0 * np.tan(np.radians(20.0))  # gantry tilt: each slice shifted along y
    ijk = np.indices((20, 22, 12)).reshape(3, -1).T
    xyz = ro.world(affine, ijk)
    ramp = (xyz @ np.array([0.3, -0.2, 0.5])).reshape(20, 22, 12).astype(np.float32)
    target, shape = images.orthogonal_grid(affine, ramp.shape)
    assert images.shear_of(target) < 1e-9
    out = images.resample_to(ramp, affine, target, shape)
    inside = ~np.isnan(out)
    assert inside.mean() > 0.5
    expected = (ro.world(target, np.indices(shape).reshape(3, -1).T) @ np.array([0.3, -0.2, 0.5])).reshape(shape)
    assert np.allclose(out[inside], expected[inside], atol=1e-3)


def test_working_resolution_block_mean_keeps_centres() -> None:
    affine = np.diag([0.5, 0.5, 1.5, 1.0])
    values = np.indices((8, 6, 4))[0].astype(np.float32)  # value = i
    out, a, factors = images.to_working_resolution(values, affine, 1.0)
    assert factors == (2, 2, 1) and out.shape == (4, 3, 4)
    assert np.allclose(a[:3, :3], np.diag([1.0, 1.0, 1.5]))
    # block i' averages i = 2i', 2i'+1: its value 2i' + 0.5 sits at world x = 0.5 (2i' + 0.5)
    assert np.allclose(out[:, 0, 0], [0.5, 2.5, 4.5, 6.5])
    assert np.allclose(ro.world(a, [(1, 0, 0)])[0][0], 0.5 * 2.5)
