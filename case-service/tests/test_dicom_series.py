"""Uploads with several things in them: series told apart (and echoes), localizers, dose reports and secondary
captures skipped with a reason, non-DICOM and broken files skipped without stopping the rest, burned-in
annotations refused unless forced, a series imported twice refused the second time."""

from __future__ import annotations

import numpy as np
from dicom_helpers import (
    assert_values,
    imported,
    in_source_order,
    one_volume,
    parts,
    post_dicom,
    reasons,
    refused,
    world,
)
from dicom_oracle import planes_of, source_affine
from dicomgen import SeriesSpec, dose_sr, encode, series_datasets, world_values
from fastapi.testclient import TestClient

CORONAL = (1.0, 0.0, 0.0, 0.0, 0.0, -1.0)


def test_several_series_with_a_localizer_a_dose_report_and_a_secondary_capture(
    client: TestClient, case_id: str
) -> None:
    """One upload: a CT series, an MR series, a CT localizer (ImageType LOCALIZER), an X-Ray dose SR and a
    2-file secondary capture, interleaved: two volumes (CT and MR); the others skipped ``localizer``,
    ``non_image`` and ``secondary_capture``, each with its file count."""
    ct = series_datasets(SeriesSpec(shuffle=True))
    mr = series_datasets(SeriesSpec(modality="MR", signed=False, shape=(12, 10, 5), shuffle=True))
    scout_spec = SeriesSpec(shape=(16, 12, 1), orientation=CORONAL, image_type=["ORIGINAL", "PRIMARY", "LOCALIZER"])
    scout = series_datasets(scout_spec)
    sc = series_datasets(SeriesSpec(modality="OT", shape=(10, 8, 2), image_type=["DERIVED", "SECONDARY"]))
    mixed = [x for pair in zip(ct, mr, strict=False) for x in pair] + ct[len(mr) :] + scout + [dose_sr()] + sc
    body = imported(client, case_id, parts(mixed))
    assert sorted(v["modality"] for v in body["volumes"]) == ["CT", "MR"], [v["modality"] for v in body["volumes"]]
    by_reason = {s["reason"]: s for s in body["skipped"]}
    assert {"localizer", "non_image", "secondary_capture"} <= set(by_reason), body["skipped"]
    counts = {r: by_reason[r]["files"] for r in ("localizer", "non_image", "secondary_capture")}
    assert counts == {"localizer": 1, "non_image": 1, "secondary_capture": 2}, counts


def test_mr_series_differing_only_in_echo_become_two_volumes(client: TestClient, case_id: str) -> None:
    """One SeriesInstanceUID, two echoes at the same positions (EchoNumbers 1 and 2): two volumes, one holding
    each echo's values exactly (1e-6 relative)."""
    spec = SeriesSpec(modality="MR", signed=False, echo_numbers=[1, 2], shuffle=True)
    datasets = series_datasets(spec)
    body = imported(client, case_id, parts(datasets))
    assert len(body["volumes"]) == 2, f"expected one volume per echo; got {len(body['volumes'])}: {body['skipped']}"
    grid = source_affine(planes_of([d for d in datasets if int(d.EchoNumbers) == 1]))
    got = [in_source_order(world(client, v), v, grid, spec.shape) for v in body["volumes"]]
    expected = [world_values(spec, echo=e) for e in (0, 1)]
    if not np.array_equal(got[0], expected[0]):
        got.reverse()
    for g, e, echo in zip(got, expected, (1, 2), strict=True):
        assert_values(g, e, what=f"echo {echo}")


def test_burned_in_annotation_is_refused_unless_forced(client: TestClient, case_id: str) -> None:
    """BurnedInAnnotation YES: refused ``burned_in_annotation``; with ``force_burned_in=true`` imported."""
    files = parts(series_datasets(SeriesSpec(burned_in_annotation="YES")))
    refused(client, case_id, files, "burned_in_annotation")
    one_volume(client, case_id, files, force_burned_in="true")


def test_the_same_series_twice_is_refused_the_second_time(client: TestClient, case_id: str) -> None:
    """Uploading the same files into a case again: the second time ``already_imported`` (422 with one series)."""
    files = parts(series_datasets(SeriesSpec()))
    one_volume(client, case_id, files)
    detail = refused(client, case_id, files, "already_imported")
    assert reasons(detail["skipped"]) == ["already_imported"], detail


def test_non_dicom_and_header_cut_files_are_skipped_not_fatal(client: TestClient, case_id: str) -> None:
    """Random bytes, a .txt and a DICOM file cut inside its header beside a good series: the series imports, the
    three are skipped ``not_dicom`` (3 files in all)."""
    good = parts(series_datasets(SeriesSpec()))
    cut = encode(series_datasets(SeriesSpec())[0])[:200]  # inside the file meta / first elements
    junk = [("noise.dcm", np.random.default_rng(0).bytes(4096)), ("notes.txt", b"scanner notes\n"), ("cut.dcm", cut)]
    body = imported(client, case_id, good + junk)
    assert len(body["volumes"]) == 1, body
    not_dicom = [s for s in body["skipped"] if s["reason"] == "not_dicom"]
    assert sum(s["files"] for s in not_dicom) == 3, body["skipped"]


def test_pixel_data_cut_short_is_skipped_truncated(client: TestClient, case_id: str) -> None:
    """A second series with one slice cut 100 bytes short inside its pixel data: ``truncated`` among the skips;
    only the intact series becomes a volume."""
    good = parts(series_datasets(SeriesSpec()))
    broken = parts(series_datasets(SeriesSpec(shape=(10, 8, 4))), prefix="BRK")
    broken[1] = (broken[1][0], broken[1][1][:-100])
    body = imported(client, case_id, good + broken)
    assert "truncated" in reasons(body["skipped"]), body["skipped"]
    assert len(body["volumes"]) == 1, f"only the intact series may import; got {len(body['volumes'])} volumes"


def test_a_single_truncated_file_is_refused_truncated(client: TestClient, case_id: str) -> None:
    """One single-file series whose pixel data is cut: 422 ``truncated``."""
    data = encode(series_datasets(SeriesSpec(shape=(10, 8, 1)))[0])[:-60]
    refused(client, case_id, [("cut.dcm", data)], "truncated")


def test_nothing_but_non_images_is_no_image_series(client: TestClient, case_id: str) -> None:
    """A dose report and a text file only: 422 ``no_image_series``, the skips listed in the detail."""
    detail = refused(client, case_id, [("dose.dcm", encode(dose_sr())), ("a.txt", b"x")], "no_image_series")
    assert {"non_image", "not_dicom"} <= set(reasons(detail["skipped"])), detail


def test_an_upload_without_files_is_a_clear_4xx(client: TestClient, case_id: str) -> None:
    """No ``files`` part at all: a 4xx answer, never a 5xx."""
    r = post_dicom(client, case_id, [])
    assert 400 <= r.status_code < 500, r.text
