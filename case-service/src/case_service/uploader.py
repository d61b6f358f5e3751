"""Upload a folder to a running case service over HTTP: DICOM, 3D Slicer scenes, NIfTI and NRRD files, each BIDS
iEEG recording with its sidecars, then loose markups, with progress on stderr. Used by the ``stereotax`` command and
by ``stereotax demo``."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import httpx
import nrrd
from rich.console import Console
from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TimeRemainingColumn, TransferSpeedColumn

from .bidsfolder import RecordingFiles, find_recordings
from .dicomfolder import Body, find_dicom, series_summary
from .importer import guess_modality
from .slicerfolder import detail as _detail
from .slicerfolder import find_markups, find_scenes, send_markups, send_scene, taken

console = Console(stderr=True, soft_wrap=True)  # long lines stay whole (logs, tests, copy-paste)


@dataclass(frozen=True)
class Upload:
    """One volume to send: the file, and the .img of a .hdr/.img pair."""

    path: Path
    image: Path | None = None

    @property
    def size(self) -> int:
        return self.path.stat().st_size + (self.image.stat().st_size if self.image else 0)


def find_volumes(folder: Path) -> list[Upload]:
    """NIfTI and NRRD files under ``folder`` (recursively, sorted); a .hdr is paired with its .img, a .nhdr with the
    data file it names."""
    found = []
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        name = path.name.lower()
        if name.endswith((".nii", ".nii.gz")):
            found.append(Upload(path))
        elif name.endswith(".hdr"):
            img = next((c for c in (path.with_suffix(".img"), path.with_suffix(".IMG")) if c.exists()), None)
            found.append(Upload(path, img))
        elif name.endswith(".nrrd"):
            found.append(Upload(path))
        elif name.endswith(".nhdr"):
            found.append(Upload(path, _nhdr_data(path)))
    return found


def _nhdr_data(header: Path) -> Path | None:
    """The detached data a .nhdr names, when it is a file beside it (the service checks the header itself)."""
    try:
        name = str(nrrd.read_header(str(header)).get("data file") or "")
    except Exception:  # the service refuses the header with the reason
        return None
    candidate = (header.parent / name).resolve()
    return candidate if name and candidate.is_file() and header.parent.resolve() in candidate.parents else None


class _Progressed:
    """A read-only file that advances a progress bar as the HTTP client reads it."""

    def __init__(self, f: IO[bytes], progress: Progress, task: Any) -> None:
        self._f, self._progress, self._task = f, progress, task

    def read(self, n: int = -1) -> bytes:
        chunk = self._f.read(n)
        self._progress.advance(self._task, len(chunk))
        return chunk

    def __iter__(self) -> Iterator[bytes]:
        while chunk := self.read(1 << 20):
            yield chunk


class Client:
    """Thin HTTP client for the case service API."""

    def __init__(self, url: str, token: str) -> None:
        self.http = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=600)

    def call(self, method: str, path: str, **kw: Any) -> Any:
        r = self.http.request(method, path, **kw)
        if r.status_code >= 400:
            detail = _detail(r)
            raise CliError(f"{method} {path}: {r.status_code} {detail}")
        return r.json() if r.content else None

    def upload(
        self, case_id: str, item: Upload, modality: str, progress: Progress, frame: int | None, label: str | None = None
    ) -> httpx.Response:
        task = progress.add_task(item.path.name, total=item.size)
        with ExitStack() as stack:
            files: dict[str, Any] = {
                "file": (item.path.name, _Progressed(stack.enter_context(item.path.open("rb")), progress, task))
            }
            if item.image is not None:
                files["image"] = (
                    item.image.name,
                    _Progressed(stack.enter_context(item.image.open("rb")), progress, task),
                )
            data = {"modality": modality} | ({"frame": str(frame)} if frame is not None else {})
            data |= {"label": label} if label else {}
            response = self.http.post(f"/api/v1/cases/{case_id}/volumes", files=files, data=data)
        progress.update(task, completed=item.size)
        return response

    def upload_recording(
        self, case_id: str, rec: RecordingFiles, progress: Progress, label: str | None = None
    ) -> httpx.Response:
        total = sum(p.stat().st_size for p in rec.files)
        task = progress.add_task(rec.key, total=total)
        with ExitStack() as stack:
            files: list[tuple[str, Any]] = [
                ("files", (p.name, _Progressed(stack.enter_context(p.open("rb")), progress, task))) for p in rec.files
            ]
            response = self.http.post(f"/api/v1/cases/{case_id}/ieeg", files=files, data={"label": label or rec.key})
        progress.update(task, completed=total)
        return response

    def upload_dicom(self, case_id: str, files: list[Path], progress: Progress,
                     fields: dict[str, str]) -> httpx.Response:  # fmt: skip
        body = Body(files, fields)
        task = progress.add_task(f"DICOM: {len(files)} file(s)", total=body.total)
        response = self.http.post(f"/api/v1/cases/{case_id}/dicom", content=body.parts(lambda n: progress.advance(task, n)),
                                  headers={"Content-Type": body.content_type})  # fmt: skip
        progress.update(task, completed=body.total)
        return response


class CliError(Exception):
    """A failure to report in one line and exit 1."""


def _dicom_results(r: httpx.Response, files: int, progress: Progress) -> list[dict[str, Any]]:
    """One entry per volume made of the DICOM files and one per group of skipped files."""
    if r.status_code != 201:
        progress.console.print(f"  [red]refused[/] DICOM ({files} files): {_detail(r)}")
        return [{"file": f"DICOM ({files} files)", "status": "refused", "error": _detail(r)}]
    out: list[dict[str, Any]] = []
    for vol in r.json()["volumes"]:
        out.append({"file": f"DICOM series ({vol['source']['files']} files)", "status": "imported",
                    "volume_id": vol["id"], "modality": vol["modality"], "warnings": vol["warnings"]})  # fmt: skip
        progress.console.print(f"  [green]imported[/] {vol['label']} ({vol['source']['files']} files)")
        for w in vol["warnings"]:
            progress.console.print(f"  [yellow]warning[/] {vol['label']}: {w['message']}")
    for s in r.json()["skipped"]:
        out.append(
            {"file": f"DICOM ({s['files']} files)", "status": "skipped", "error": f"{s['reason']}: {s['message']}"}
        )
        progress.console.print(f"  [yellow]skipped[/] {s['files']} file(s): {s['message']}")
    return out


def import_folder(
    client: Client,
    folder: Path,
    label: str | None,
    modality: str | None,
    frame: int | None = None,
    description: str | None = None,
    labels: dict[str, str] | None = None,
    contacts_volume: str | None = None,
) -> dict[str, Any]:
    """Create a case from a folder: DICOM series, 3D Slicer scenes, every NIfTI and NRRD file, every BIDS iEEG
    recording, then loose markups files; returns the case after the import and a per-file report."""
    if not folder.is_dir():
        raise CliError(f"{folder} is not a folder")
    scenes = find_scenes(folder)
    in_scenes = taken(scenes)
    items = [item for item in find_volumes(folder) if item.path not in in_scenes]
    recordings = find_recordings(folder)
    dicom = [p for p in find_dicom(folder) if p not in in_scenes]
    markups = find_markups(folder, in_scenes)
    if not items and not dicom and not scenes:
        raise CliError(f"no NIfTI, NRRD, DICOM or 3D Slicer scene files found under {folder}")
    for line in series_summary(dicom) if dicom else []:
        console.print(f"  {line}")
    body = {"label": label or folder.name} | ({"description": description} if description else {})
    case = client.call("POST", "/api/v1/cases", json=body)
    results = []
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        DownloadColumn(),
        TransferSpeedColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=console, transient=False) as progress:
        if dicom:
            fields = {"frame": str(frame)} if frame is not None else {}
            results += _dicom_results(client.upload_dicom(case["id"], dicom, progress, fields), len(dicom), progress)
        for scene in scenes:
            results += send_scene(client.http, case["id"], scene, progress)
        for item in items:
            mod = modality or guess_modality(item.path.name)
            rel = str(item.path.relative_to(folder))
            r = client.upload(case["id"], item, mod, progress, frame, (labels or {}).get(rel))
            if r.status_code == 201:
                vol = r.json()
                results.append(
                    {
                        "file": rel,
                        "status": "imported",
                        "volume_id": vol["id"],
                        "modality": mod,
                        "warnings": vol["warnings"],
                    }
                )
                for w in vol["warnings"]:
                    progress.console.print(f"  [yellow]warning[/] {rel}: {w['message']}")
            else:
                results.append({"file": rel, "status": "refused", "error": _detail(r)})
                progress.console.print(f"  [red]refused[/] {rel}: {_detail(r)}")
        for rec in recordings:
            rel = str(rec.files[0].relative_to(folder))
            r = client.upload_recording(case["id"], rec, progress, (labels or {}).get(rel))
            if r.status_code == 201:
                ieeg = r.json()
                results.append({"file": rel, "status": "imported", "ieeg_id": ieeg["id"], "warnings": ieeg["warnings"]})
                for w in ieeg["warnings"]:
                    progress.console.print(f"  [yellow]warning[/] {rel}: {w['message']}")
            else:
                results.append({"file": rel, "status": "refused", "error": _detail(r)})
                progress.console.print(f"  [red]refused[/] {rel}: {_detail(r)}")
        if markups:
            results += send_markups(client.http, case["id"], folder, markups, contacts_volume, results)
    # The case as it is now, with what was imported (the POST's answer is the case before any import).
    return {"case": client.call("GET", f"/api/v1/cases/{case['id']}"), "files": results}
