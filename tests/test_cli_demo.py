"""The stereotax CLI against a real case service on loopback, and the README's demo command."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import nibabel as nib
import numpy as np
import pytest
from ieeggen import Recording, noise, shaft
from stack import free_port, wait_healthy

# Not realtime, but heavy (the README demo imports the real head MRI): in the foreground it balances the two sides
# of ./dev.sh test (the background ended 1.7 min after the foreground).
pytestmark = pytest.mark.realtime

ROOT = Path(__file__).resolve().parents[1]
ADMIN = "cli-test-admin-token-0123456789"
COLIN27 = Path("/usr/share/mricron/templates/ch2.nii.gz")


@pytest.fixture
def service(tmp_path: Path, redis_url: str) -> Iterator[str]:
    """The case service under uvicorn, as ops would start it by hand."""
    port = free_port()
    env = os.environ | {
        "STEREOTAX_REDIS_URL": redis_url,
        "STEREOTAX_DATA_DIR": str(tmp_path / "data"),
        "STEREOTAX_ADMIN_TOKEN": ADMIN,
        "STEREOTAX_KEY_PREFIX": f"cli{port}",
    }
    cmd = [sys.executable, "-m", "uvicorn", "case_service.app:app", "--host", "127.0.0.1", "--port", str(port)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(url, proc)
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def stereotax(*args: str, url: str) -> subprocess.CompletedProcess[str]:
    env = os.environ | {"STEREOTAX_URL": url, "STEREOTAX_TOKEN": ADMIN}
    return subprocess.run(
        [sys.executable, "-m", "case_service.cli", *args], env=env, capture_output=True, text=True, timeout=120
    )


def test_cli_imports_a_folder_into_a_new_case(service: str, tmp_path: Path) -> None:
    folder = tmp_path / "sub-01"
    (folder / "anat").mkdir(parents=True)
    (folder / "anat" / "sub-01_T1w.nii.gz").write_bytes(COLIN27.read_bytes())
    ct = nib.Nifti1Image(np.full((8, 8, 8), -1000, np.int16), np.diag([0.5, 0.5, 1.0, 1.0]))
    ct.header.set_sform(ct.affine, 1)
    nib.save(ct, folder / "anat" / "sub-01_ct.nii")
    pair = nib.Nifti1Pair(np.ones((4, 4, 4), np.uint8), np.eye(4))
    pair.header.set_sform(np.eye(4), 2)
    nib.save(pair, folder / "pair.hdr")
    (folder / "broken.nii").write_bytes(b"not a nifti at all" * 30)
    rec = Recording(
        electrodes=shaft("LA", (-20.0, -5.0, -15.0), (-1, 0, 0), 4),
        signals={f"LA{i}": noise(4, i) for i in range(1, 5)},
    )
    rec.coordsystem |= {"IntendedFor": "bids::sub-01/anat/sub-01_T1w.nii.gz"}
    rec.write(folder / "ieeg", prefix="sub-01_task-rest")
    done = stereotax("import", str(folder), "--label", "CLI study", url=service)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    status = {f["file"]: f["status"] for f in out["files"]}
    assert status == {
        "anat/sub-01_T1w.nii.gz": "imported",
        "anat/sub-01_ct.nii": "imported",
        "pair.hdr": "imported",
        "broken.nii": "refused",
        "ieeg/sub-01_task-rest_ieeg.edf": "imported",
    }
    assert "not_nifti" in next(f["error"] for f in out["files"] if f["file"] == "broken.nii")
    assert "refused" in done.stderr
    case = httpx.get(f"{service}/api/v1/cases/{out['case']['id']}", headers={"Authorization": f"Bearer {ADMIN}"}).json()
    assert case["label"] == "CLI study"
    assert sorted(v["modality"] for v in case["volumes"]) == ["CT", "MR", "MR"]
    t1 = next(v for v in case["volumes"] if v["source"]["bids_name"] == "sub-01_T1w.nii.gz")
    (ieeg,) = case["ieeg"]
    assert ieeg["space_volume_id"] == t1["id"], "IntendedFor named the T1"
    assert [e["channels"] for e in ieeg["electrodes"]] == [["LA1"], ["LA2"], ["LA3"], ["LA4"]]


def test_cli_import_prints_the_case_as_it_is_after_the_import(service: str, tmp_path: Path) -> None:
    """The printed case lists what was imported (it was the case as created: "volumes": [])."""
    folder = tmp_path / "two"
    folder.mkdir()
    for name, value in (("a_ct.nii", -1000), ("b_T1w.nii", 80)):
        img = nib.Nifti1Image(np.full((6, 6, 6), value, np.int16), np.eye(4))
        img.header.set_sform(np.eye(4), 1)
        nib.save(img, folder / name)
    done = stereotax("import", str(folder), url=service)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    ids = [f["volume_id"] for f in out["files"]]
    assert len(ids) == 2
    assert sorted(v["id"] for v in out["case"]["volumes"]) == sorted(ids)
    assert sorted(v["modality"] for v in out["case"]["volumes"]) == ["CT", "MR"]
    assert out["case"]["storage"]["used_bytes"] > 0


def test_cli_imports_a_dicom_export_folder(service: str, tmp_path: Path) -> None:
    """A CD-export-like folder: a CT series as extension-less files in nested folders, an MR series zipped, a
    localizer and a text file. The CLI shows the series it found (no names or ids), sends everything in one request,
    and reports two volumes and the skipped files; no original file name reaches the service."""
    sys.path.insert(0, str(ROOT / "case-service" / "tests"))
    from dicomgen import SeriesSpec, write_series, zip_folder

    folder = tmp_path / "CD-export"
    write_series(SeriesSpec(shape=(12, 10, 6), modality="CT", series_description="DOE^JOHN head"), folder / "A" / "B")
    for p in (folder / "A" / "B").iterdir():
        p.rename(p.with_name(f"IM{p.stem[-4:]}"))  # as exported: no extension
    mr = write_series(SeriesSpec(shape=(10, 8, 5), modality="MR"), tmp_path / "mr")
    zip_folder(mr, folder / "MR.zip")
    write_series(SeriesSpec(shape=(10, 10, 1), image_type=["ORIGINAL", "PRIMARY", "LOCALIZER"]), folder / "scout")
    (folder / "readme.txt").write_text("exported by the PACS viewer")
    done = stereotax("import", str(folder), "--label", "DICOM study", url=service)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    imported = [f for f in out["files"] if f["status"] == "imported"]
    assert sorted(f["modality"] for f in imported) == ["CT", "MR"], out["files"]
    skipped = [f for f in out["files"] if f["status"] == "skipped"]
    assert any("localizer" in f["error"] for f in skipped), skipped
    assert "CT" in done.stderr and "6 file(s)" in done.stderr, done.stderr  # the series summary
    assert "DOE" not in done.stderr + done.stdout, "a header's description was printed"
    shapes = sorted(v["shape"] for v in out["case"]["volumes"])
    assert shapes == [[10, 8, 5], [12, 10, 6]], shapes


def test_cli_imports_3d_slicer_scenes_bundles_and_loose_markups(service: str, tmp_path: Path) -> None:
    """A folder with a saved scene (.mrml + Data/, a CT under a transform with its contacts), a .mrb bundle, and a
    loose NRRD with a .fcsv of its contacts: the scene's files are sent once, as the scene (not again as loose
    volumes), each reports its volumes, contact sets and skipped nodes; the loose markups land on the loose volume."""
    sys.path.insert(0, str(ROOT / "case-service" / "tests"))
    from nrrdgen import header, write
    from slicergen import Scene, fcsv, itk_transform, mrk_json, point, rigid

    data = tmp_path / "src"
    data.mkdir()
    ct, _ = write(data / "ct.nrrd", np.full((8, 8, 8), 40, np.int16), header())
    scene = Scene()
    tr = scene.stored("LinearTransform", "t1", "TransformStorage", "Data/reg.h5",
                      itk_transform(data / "reg.h5", rigid((10, 0, 0), (5, 0, 0))).read_bytes())  # fmt: skip
    scene.stored("Volume", "v1", "VolumeArchetypeStorage", "Data/CT.nrrd", ct.read_bytes(), {"transform": tr},
                 name="CT")  # fmt: skip
    scene.stored("MarkupsFiducial", "m1", "MarkupsJsonStorage", "Data/LA.mrk.json",
                 mrk_json([point("LA1", (1, 2, 3), node="v1")]), {"transform": tr})  # fmt: skip
    scene.stored("Model", "mod1", "ModelStorage", "Data/skin.vtk", b"# vtk")
    folder = tmp_path / "study"
    scene.folder(folder / "planning")
    scene.mrb(folder / "second.mrb", base="second")
    (folder / "loose").mkdir()
    write(folder / "loose" / "t1.nrrd", np.full((8, 8, 8), 9, np.int16), header())
    (folder / "loose" / "RH.fcsv").write_bytes(fcsv([("RH1", (0, 0, 0)), ("RH2", (0, 3, 0))]))
    done = stereotax("import", str(folder), "--contacts-volume", "loose/t1.nrrd", url=service)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    status = sorted((f["status"], "volume_id" in f, "contacts_id" in f) for f in out["files"])
    assert status == sorted([("imported", True, False)] * 3 + [("imported", False, True)] * 3
                            + [("skipped", False, False)] * 2), out["files"]  # fmt: skip
    case = out["case"]
    assert len(case["volumes"]) == 3 and len(case["contacts"]) == 3
    loose = next(c for c in case["contacts"] if c["source_format"] == "fcsv")
    t1 = next(f["volume_id"] for f in out["files"] if f["file"] == "loose/t1.nrrd")
    assert loose["space_volume_id"] == t1 and [e["name"] for e in loose["electrodes"]] == ["RH1", "RH2"]
    assert "Model node" in done.stderr, done.stderr


def test_cli_token_commands(service: str) -> None:
    created = stereotax("token", "create", "--name", "reader", "--role", "viewer", url=service)
    assert created.returncode == 0, created.stderr
    token = json.loads(created.stdout)
    listed = json.loads(stereotax("token", "list", url=service).stdout)
    assert [t["id"] for t in listed] == [token["id"]]
    assert stereotax("token", "revoke", token["id"], url=service).returncode == 0
    assert (
        httpx.get(f"{service}/api/v1/cases", headers={"Authorization": f"Bearer {token['token']}"}).status_code == 401
    )
    missing = stereotax("token", "revoke", "nope", url=service)
    assert missing.returncode == 1
    assert "token_not_found" in missing.stderr


def test_readme_demo_imports_a_real_head_mri(tmp_path: Path) -> None:
    """`./dev.sh demo` runs `stereotax demo`; --once stops after the import summary."""
    env = os.environ | {"STEREOTAX_DEMO_HOME": str(tmp_path / "demo")}
    env.pop("STEREOTAX_REDIS_URL", None)
    port = str(free_port())
    run = subprocess.run([sys.executable, "-m", "case_service.cli", "demo", "--once", "--port", port], env=env,
                         capture_output=True, text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "T1 (real: Colin27) — MR 181×217×181 uint8" in run.stderr
    assert "CT (synthetic, derived from the T1) — CT" in run.stderr
    assert "sEEG seizure (synthetic) — 110 contacts, 180 s, seizure onset at 60.0 s" in run.stderr
    assert "CT, misaligned (synthetic): register it onto the T1 — CT" in run.stderr
    assert "try the DICOM import (the demo CT as 139 DICOM files)" in run.stderr
    again = subprocess.run([sys.executable, "-m", "case_service.cli", "demo", "--once", "--port", port], env=env,
                           capture_output=True, text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert again.returncode == 0, again.stderr
    case_lines = [line for line in (run.stderr, again.stderr) if "case " in line]
    first_id = run.stderr.split("case ")[1].split(":")[0]
    assert first_id in again.stderr, "a second demo start reuses the persisted case instead of importing again"
    assert len(case_lines) == 2
    assert io.StringIO(run.stderr)
