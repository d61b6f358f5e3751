"""The PACS client (case_service.pacs) against a real Orthanc PACS with its DICOMweb plugin.

Synthetic CT series are made with pydicom, loaded through Orthanc's REST API, then searched (QIDO-RS) and retrieved
(WADO-RS) through DICOMweb. Identifiers are unique per run: the Orthanc server is shared by the whole test session.
"""

from __future__ import annotations

import io
import logging
import socket
import traceback
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pydicom
import pytest
from pydicom.data import get_testdata_file
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid

from case_service import pacs
from stereotax_proto import orthanc_server
from stereotax_proto.errors import InputTooLarge, InvalidParameter, NotFound, StereotaxError, UpstreamUnavailable
from stereotax_proto.orthanc_server import OrthancServer

RUN = uuid.uuid4().hex[:8].upper()
PATIENT_ID = f"STX-{RUN}"
PATIENT_NAME = f"Testpatient^{RUN}"
ACCESSION = f"A{RUN}"
STUDY_DATE = "20240315"


@dataclass
class Series:
    uid: str
    pixels: dict[str, np.ndarray]  # SOPInstanceUID → the slice's stored values


@dataclass
class Study:
    uid: str
    axial: Series  # 6 slices
    bone: Series  # 3 slices


def ct_slice(study_uid: str, series_uid: str, number: int, index: int, pixels: np.ndarray, description: str) -> bytes:
    """One CT image (16-bit signed, 1 mm pixels, 2 mm apart) as a DICOM Part 10 file."""
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = CTImageStorage
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID, ds.SOPInstanceUID = CTImageStorage, meta.MediaStorageSOPInstanceUID
    ds.PatientID, ds.PatientName, ds.AccessionNumber = PATIENT_ID, PATIENT_NAME, ACCESSION
    ds.StudyDate, ds.StudyTime, ds.StudyDescription = STUDY_DATE, "101500", "Head CT"
    ds.StudyInstanceUID, ds.SeriesInstanceUID, ds.StudyID = study_uid, series_uid, "1"
    ds.Modality, ds.SeriesNumber, ds.SeriesDescription, ds.InstanceNumber = "CT", number, description, index + 1
    ds.ImagePositionPatient, ds.ImageOrientationPatient = [-8.0, -8.0, 2.0 * index], [1, 0, 0, 0, 1, 0]
    ds.PixelSpacing, ds.SliceThickness = [1.0, 1.0], 2.0
    ds.Rows, ds.Columns = pixels.shape
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
    ds.RescaleSlope, ds.RescaleIntercept = 1, -1024
    ds.PixelData = pixels.astype("<i2").tobytes()
    out = io.BytesIO()
    ds.save_as(out, enforce_file_format=True)
    return out.getvalue()


def upload_series(orthanc: OrthancServer, study_uid: str, number: int, slices: int, description: str) -> Series:
    rng = np.random.default_rng(number)
    series = Series(generate_uid(), {})
    for index in range(slices):
        pixels = rng.integers(-1024, 3000, size=(16, 16), dtype=np.int16)
        data = ct_slice(study_uid, series.uid, number, index, pixels, description)
        orthanc.upload(data)
        series.pixels[pydicom.dcmread(io.BytesIO(data)).SOPInstanceUID] = pixels
    return series


@pytest.fixture(scope="module")
def study(orthanc: OrthancServer) -> Study:
    uid = generate_uid()
    bone = upload_series(orthanc, uid, 3, 3, "Bone")  # uploaded first: the search lists series by number
    axial = upload_series(orthanc, uid, 2, 6, "Axial")
    return Study(uid, axial, bone)


def read_dir(dest: Path) -> list[pydicom.FileDataset]:
    return [pydicom.dcmread(p) for p in sorted(dest.iterdir())]


def fetch(
    orthanc: OrthancServer,
    study_uid: str,
    series: list[str] | None,
    dest: Path,
    calls: list[tuple[int, int]] | None = None,
    *,
    max_bytes: int = 2**30,
    max_files: int = 1000,
) -> int:
    """pacs.retrieve from the test PACS, recording the progress calls in ``calls``."""
    seen = [] if calls is None else calls
    return pacs.retrieve(
        orthanc.dicomweb_url,
        orthanc.auth,
        study_uid,
        series,
        dest,
        lambda done, total: seen.append((done, total)),
        max_bytes=max_bytes,
        max_files=max_files,
    )


def refusal(call: Callable[..., object], *args: object, **kwargs: object) -> StereotaxError:
    with pytest.raises(StereotaxError) as err:
        call(*args, **kwargs)
    return err.value


def ignore(done: int, total: int) -> None:
    pass


@pytest.mark.parametrize(
    "query",
    [
        {"patient_id": PATIENT_ID},
        {"accession_number": ACCESSION},
        {"study_date": STUDY_DATE, "modality": "CT"},
        {"study_date": "2024-03-15"},
        {"study_date": "20240301-20240331"},
        {"study_date": "-20240315"},
        {"patient_id": PATIENT_ID, "modality": "ct"},
    ],
)
def test_search_finds_the_study(orthanc: OrthancServer, study: Study, query: dict[str, Any]) -> None:
    found = {s.study_instance_uid: s for s in pacs.search(orthanc.dicomweb_url, orthanc.auth, **query)}
    assert study.uid in found
    s = found[study.uid]
    assert (s.patient_id, s.patient_name, s.accession_number) == (PATIENT_ID, PATIENT_NAME, ACCESSION)
    assert (s.study_date, s.description, s.modalities) == ("2024-03-15", "Head CT", ["CT"])
    listed = [(x.series_instance_uid, x.modality, x.description, x.number, x.images) for x in s.series]
    assert listed == [(study.axial.uid, "CT", "Axial", 2, 6), (study.bone.uid, "CT", "Bone", 3, 3)]


@pytest.mark.parametrize(
    "query",
    [
        {"patient_id": f"OTHER-{RUN}"},
        {"accession_number": f"B{RUN}"},
        {"patient_id": PATIENT_ID, "modality": "MR"},
        {"patient_id": PATIENT_ID, "study_date": "20240316"},
        {"patient_id": PATIENT_ID, "study_date": "20240316-"},
    ],
)
def test_search_without_match_is_empty(orthanc: OrthancServer, study: Study, query: dict[str, Any]) -> None:
    assert pacs.search(orthanc.dicomweb_url, orthanc.auth, **query) == []


@pytest.mark.parametrize(
    "query",
    [
        {"study_date": "15/03/2024"},
        {"study_date": "20240230"},
        {"study_date": "-"},
        {"modality": "C T"},
        {"patient_id": "a\\b"},
        {"accession_number": "x" * 65},
        {"limit": 0},
    ],
)
def test_search_refuses_a_malformed_query(orthanc: OrthancServer, query: dict[str, Any]) -> None:
    with pytest.raises(InvalidParameter) as err:
        pacs.search(orthanc.dicomweb_url, orthanc.auth, **query)
    assert err.value.code == "pacs_bad_query"


def test_search_honours_the_limit(orthanc: OrthancServer, study: Study) -> None:
    upload_series(orthanc, generate_uid(), 1, 1, "Scout")  # a second study of the patient
    assert len(pacs.search(orthanc.dicomweb_url, orthanc.auth, patient_id=PATIENT_ID)) >= 2
    assert len(pacs.search(orthanc.dicomweb_url, orthanc.auth, patient_id=PATIENT_ID, limit=1)) == 1


def test_retrieve_one_series_writes_its_files(orthanc: OrthancServer, study: Study, tmp_path: Path) -> None:
    calls: list[tuple[int, int]] = []
    assert fetch(orthanc, study.uid, [study.axial.uid], tmp_path, calls) == 6
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"{i:06d}.dcm" for i in range(1, 7)]
    assert calls == [(k, 6) for k in range(1, 7)]
    datasets = read_dir(tmp_path)
    assert {ds.SOPInstanceUID for ds in datasets} == set(study.axial.pixels)
    for ds in datasets:
        assert ds.SeriesInstanceUID == study.axial.uid
        assert ds.file_meta.TransferSyntaxUID == ExplicitVRLittleEndian
        np.testing.assert_array_equal(ds.pixel_array, study.axial.pixels[ds.SOPInstanceUID])


def test_retrieve_whole_study_and_the_other_series(orthanc: OrthancServer, study: Study, tmp_path: Path) -> None:
    calls: list[tuple[int, int]] = []
    assert fetch(orthanc, study.uid, None, tmp_path / "all", calls) == 9
    assert {ds.SOPInstanceUID for ds in read_dir(tmp_path / "all")} == set(study.axial.pixels) | set(study.bone.pixels)
    assert calls == [(k, 9) for k in range(1, 10)]
    assert fetch(orthanc, study.uid, [study.bone.uid], tmp_path / "bone") == 3
    assert {ds.SeriesInstanceUID for ds in read_dir(tmp_path / "bone")} == {study.bone.uid}


@pytest.mark.parametrize("name", ["MR2_J2KR.dcm", "JPEG-LL.dcm", "MR_small_RLE.dcm", "MR_small_jpeg_ls_lossless.dcm"])
def test_retrieve_keeps_a_compressed_file_compressed(orthanc: OrthancServer, tmp_path: Path, name: str) -> None:
    """A real compressed file (pydicom's test data) comes back in its own transfer syntax, its pixel data unchanged
    byte for byte and decoding to the same values. Its UIDs are renewed: other tests may load the same file."""
    path = get_testdata_file(name)
    assert isinstance(path, str)
    original = pydicom.dcmread(path)
    original.StudyInstanceUID, original.SeriesInstanceUID = generate_uid(), generate_uid()
    original.SOPInstanceUID = original.file_meta.MediaStorageSOPInstanceUID = generate_uid()
    original.PatientID = PATIENT_ID
    out = io.BytesIO()
    original.save_as(out, enforce_file_format=True)
    orthanc.upload(out.getvalue())
    assert fetch(orthanc, original.StudyInstanceUID, None, tmp_path) == 1
    (got,) = read_dir(tmp_path)
    assert got.file_meta.TransferSyntaxUID == original.file_meta.TransferSyntaxUID
    assert got.file_meta.TransferSyntaxUID.is_compressed
    assert got.PixelData == original.PixelData
    np.testing.assert_array_equal(got.pixel_array, original.pixel_array)


@pytest.mark.parametrize("auth", [("stereotax", "wrong"), ("nobody", "x"), None])
def test_wrong_credentials_are_pacs_unauthorized(
    orthanc: OrthancServer, study: Study, tmp_path: Path, auth: tuple[str, str] | None
) -> None:
    for err in (
        refusal(pacs.search, orthanc.dicomweb_url, auth, patient_id=PATIENT_ID),
        refusal(pacs.retrieve, orthanc.dicomweb_url, auth, study.uid, None, tmp_path, ignore, max_bytes=1, max_files=1),
    ):
        assert isinstance(err, UpstreamUnavailable)
        assert err.code == "pacs_unauthorized"
        assert f"127.0.0.1:{orthanc.port}" in err.message


def test_unknown_study_or_series_is_pacs_not_found(orthanc: OrthancServer, study: Study, tmp_path: Path) -> None:
    for study_uid, series in (
        (generate_uid(), None),
        (study.uid, [generate_uid()]),
        (study.uid, [study.axial.uid, generate_uid()]),
    ):
        err = refusal(fetch, orthanc, study_uid, series, tmp_path)
        assert isinstance(err, NotFound)
        assert err.code == "pacs_not_found"
        assert f"127.0.0.1:{orthanc.port}" in err.message
    assert list(tmp_path.iterdir()) == []  # every series is listed before the first file is fetched


def test_nothing_listening_is_pacs_unreachable(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound, never listening: connections are refused
        url = f"http://127.0.0.1:{port}/dicom-web"
        for err in (
            refusal(pacs.search, url, ("u", "p"), patient_id=PATIENT_ID),
            refusal(pacs.retrieve, url, None, "1.2.3", None, tmp_path, ignore, max_bytes=1, max_files=1),
        ):
            assert isinstance(err, UpstreamUnavailable)
            assert (err.code, err.message) == ("pacs_unreachable", f"the PACS at 127.0.0.1:{port} cannot be reached")
    assert refusal(pacs.search, "ftp://pacs.example/dicom-web", None).code == "pacs_unreachable"


@pytest.mark.parametrize(("study_uid", "series"), [("1.2.abc", None), ("1.2.3", ["1..2"]), ("1." * 40 + "1", None)])
def test_bad_uids_are_refused_before_asking(tmp_path: Path, study_uid: str, series: list[str] | None) -> None:
    url = "http://127.0.0.1:9/dicom-web"  # nothing is asked: a request would fail as pacs_unreachable
    err = refusal(pacs.retrieve, url, None, study_uid, series, tmp_path, ignore, max_bytes=1, max_files=1)
    assert err.code == "pacs_bad_uid"


@pytest.mark.parametrize(("max_files", "fit"), [(5, None), (1000, 0), (1000, 2)])
def test_limits_refuse_and_leave_nothing(
    orthanc: OrthancServer, study: Study, tmp_path: Path, max_files: int, fit: int | None
) -> None:
    """Too many files (refused before any is fetched); a byte limit the first file, or the third, would cross."""
    fetch(orthanc, study.uid, [study.axial.uid], tmp_path / "ref")
    sizes = [p.stat().st_size for p in sorted((tmp_path / "ref").iterdir())]
    max_bytes = 2**30 if fit is None else sum(sizes[:fit]) + sizes[fit] // 2
    calls: list[tuple[int, int]] = []
    err = refusal(
        fetch, orthanc, study.uid, [study.axial.uid], tmp_path / "dest", calls, max_bytes=max_bytes, max_files=max_files
    )
    assert isinstance(err, InputTooLarge)
    assert err.code == "pacs_too_large"
    assert list((tmp_path / "dest").iterdir()) == []
    assert calls == [(k, 6) for k in range(1, (fit or 0) + 1)]


def test_no_identifying_value_in_logs_or_errors(
    orthanc: OrthancServer, study: Study, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Nothing from the PACS or the query in any log line (DEBUG included), error message or printed traceback."""
    caplog.set_level(logging.DEBUG)
    assert pacs.search(orthanc.dicomweb_url, orthanc.auth, patient_id=PATIENT_ID, accession_number=ACCESSION)
    assert fetch(orthanc, study.uid, [study.bone.uid], tmp_path / "ok") == 3
    errors = [
        refusal(fetch, orthanc, study.uid, [generate_uid()], tmp_path / "unknown"),
        refusal(fetch, orthanc, study.uid, [study.bone.uid], tmp_path / "large", max_bytes=100),
        refusal(pacs.search, orthanc.dicomweb_url, ("stereotax", "wrong"), patient_id=PATIENT_ID),
    ]
    assert any(r.name == "case_service.pacs" for r in caplog.records)
    text = caplog.text + "".join("".join(traceback.format_exception(e)) for e in errors)
    for value in (RUN, study.uid, study.axial.uid, study.bone.uid, *study.bone.pixels, orthanc.password):
        assert value not in text


def test_orthanc_server_without_orthanc_says_how_to_install(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(orthanc_server, "ORTHANC_BINARY", tmp_path / "Orthanc")
    with pytest.raises(RuntimeError, match=r"run ./dev.sh setup"):
        OrthancServer()


def test_orthanc_server_answers_only_with_credentials(orthanc: OrthancServer) -> None:
    assert httpx.get(f"{orthanc.url}/system").status_code == 401
    assert httpx.get(f"{orthanc.dicomweb_url}/studies", auth=(orthanc.username, "wrong")).status_code == 401
    assert httpx.get(f"{orthanc.dicomweb_url}/studies", auth=orthanc.auth).status_code == 200
