"""The command line's side of 3D Slicer imports: scenes (a folder with a .mrml, sent whole with the paths its nodes
name; a .mrb bundle as it is) and loose markups files (.mrk.json, .fcsv) as a contact set of the folder's volume."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
from rich.progress import Progress

from .dicomfolder import Body

MARKUPS = (".mrk.json", ".fcsv")


@dataclass(frozen=True)
class SceneFiles:
    """One scene to send: its files and the name of each in the scene (relative to the .mrml's folder)."""

    label: str
    files: list[Path]
    names: list[str]


def find_scenes(folder: Path) -> list[SceneFiles]:
    """Every .mrb below ``folder``, and every .mrml with the files of its folder (a .mrml below another scene's
    folder is part of that scene, e.g. a sequence's)."""
    files = sorted(p for p in folder.rglob("*") if p.is_file() and not p.name.startswith("."))
    out = [SceneFiles(p.name, [p], [p.name]) for p in files if p.name.lower().endswith(".mrb")]
    roots: list[Path] = []
    for mrml in sorted((p for p in files if p.suffix.lower() == ".mrml"), key=lambda p: len(p.parts)):
        if any(root in mrml.parents for root in roots):
            continue
        roots.append(mrml.parent)
        inside = [p for p in files if mrml.parent in p.parents and not p.name.lower().endswith(".mrb")]
        out.append(SceneFiles(str(mrml.relative_to(folder)), inside,
                              [p.relative_to(mrml.parent).as_posix() for p in inside]))  # fmt: skip
    return out


def taken(scenes: list[SceneFiles]) -> set[Path]:
    """Files a scene sends (not to be imported again on their own)."""
    return {p for s in scenes for p in s.files}


def find_markups(folder: Path, exclude: set[Path]) -> list[Path]:
    return [p for p in sorted(folder.rglob("*")) if p.is_file() and p not in exclude
            and p.name.lower().endswith(MARKUPS)]  # fmt: skip


def send_scene(http: httpx.Client, case_id: str, scene: SceneFiles, progress: Progress) -> list[dict[str, Any]]:
    """One scene in one streamed request; an entry per volume, contact set and skipped node."""
    body = Body(scene.files, {}, scene.names)
    task = progress.add_task(f"3D Slicer scene {scene.label}", total=body.total)
    r = http.post(f"/api/v1/cases/{case_id}/slicer", content=body.parts(lambda n: progress.advance(task, n)),
                  headers={"Content-Type": body.content_type})  # fmt: skip
    progress.update(task, completed=body.total)
    if r.status_code != 201:
        progress.console.print(f"  [red]refused[/] {scene.label}: {detail(r)}")
        return [{"file": scene.label, "status": "refused", "error": detail(r)}]
    out: list[dict[str, Any]] = []
    for vol in r.json()["volumes"]:
        out.append({"file": f"{scene.label}: {vol['label']}", "status": "imported", "volume_id": vol["id"],
                    "modality": vol["modality"], "warnings": vol["warnings"]})  # fmt: skip
    for found in r.json()["contacts"]:
        out.append({"file": f"{scene.label}: {found['label']}", "status": "imported", "contacts_id": found["id"],
                    "warnings": found["warnings"]})  # fmt: skip
    for s in r.json()["skipped"]:
        out.append({"file": f"{scene.label}: {s['node']} node", "status": "skipped",
                    "error": f"{s['reason']}: {s['message']}"})  # fmt: skip
        progress.console.print(f"  [yellow]skipped[/] {s['node']} node of {scene.label}: {s['message']}")
    return out


def send_markups(http: httpx.Client, case_id: str, folder: Path, paths: list[Path], on: str | None,
                 results: list[dict[str, Any]]) -> list[dict[str, Any]]:  # fmt: skip
    """Loose markups files as one contact set, in the world of the volume imported from ``on`` (a file of the
    folder), or of the case's only volume."""
    names = ", ".join(str(p.relative_to(folder)) for p in paths)
    volumes = [r for r in results if "volume_id" in r]
    chosen = [r for r in volumes if on is None or r["file"] == on]
    if len(chosen) != 1:
        why = (f"{on} is not an imported volume of this folder" if on is not None
               else f"the folder gave {len(volumes)} volumes: name the one the points were placed on with "
               "--contacts-volume FILE")  # fmt: skip
        return [{"file": names, "status": "refused", "error": f"space_volume_needed: {why}"}]
    files = [("files", (p.name, p.read_bytes())) for p in paths]
    r = http.post(f"/api/v1/cases/{case_id}/contacts", files=files, data={"space_volume_id": chosen[0]["volume_id"]})
    if r.status_code != 201:
        return [{"file": names, "status": "refused", "error": detail(r)}]
    return [{"file": names, "status": "imported", "contacts_id": r.json()["id"], "warnings": r.json()["warnings"]}]


def detail(r: httpx.Response) -> str:
    try:
        d = r.json()["detail"]
        return f"{d['code']}: {d['message']}" if isinstance(d, dict) else str(d)
    except (ValueError, KeyError, TypeError):
        return r.text[:300]
