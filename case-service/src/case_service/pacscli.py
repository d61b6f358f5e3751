"""``stereotax pacs``: search the hospital PACS through the case service, and retrieve a study into a case as a job
whose progress is shown until it ends."""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from .uploader import Client, CliError, console

POLL_S = 0.5


def add_parser(sub: Any) -> None:
    pacs = sub.add_parser("pacs", help="search the PACS, or retrieve a study into a case (admin, importer)")
    psub = pacs.add_subparsers(dest="action", required=True)
    search = psub.add_parser("search", help="list studies and their series (shown here, never stored)")
    for name in ("patient-id", "accession-number", "study-date", "modality"):
        search.add_argument(f"--{name}")
    get = psub.add_parser("retrieve", help="retrieve a study's series and import them into a case")
    get.add_argument("--case", required=True, help="the case to import into")
    get.add_argument("--study", required=True, help="StudyInstanceUID (from pacs search)")
    get.add_argument("--series", action="append", help="only this SeriesInstanceUID (repeatable)")


def run(client: Client, args: argparse.Namespace) -> int:
    if args.action == "search":
        params = {k: v for k in ("patient_id", "accession_number", "study_date", "modality")
                  if (v := getattr(args, k)) is not None}  # fmt: skip
        print(json.dumps(client.call("GET", "/api/v1/pacs/studies", params=params), indent=1))
        return 0
    body = {"study_instance_uid": args.study} | ({"series_instance_uids": args.series} if args.series else {})
    job_id = client.call("POST", f"/api/v1/cases/{args.case}/pacs", json=body)["job_id"]
    job = follow(client, job_id)
    print(json.dumps(job, indent=1))
    return 0 if job["state"] == "done" else 1


def follow(client: Client, job_id: str, timeout_s: float = 3600.0) -> dict[str, Any]:
    """Poll the job, with a progress bar, until it is done or failed."""
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TimeElapsedColumn(),
    )
    deadline = time.monotonic() + timeout_s
    with Progress(*columns, console=console, transient=False) as progress:
        task = progress.add_task("queued", total=1.0)
        while True:
            job: dict[str, Any] = client.call("GET", f"/api/v1/jobs/{job_id}")
            progress.update(task, completed=job["progress"], description=job["message"][:60])
            if job["state"] in ("done", "failed"):
                break
            if time.monotonic() > deadline:
                raise CliError(f"job {job_id} still {job['state']} after {timeout_s:.0f} s")
            time.sleep(POLL_S)
    if job["state"] == "failed" and job.get("error"):
        console.print(f"[red]failed[/] {job['error']['code']}: {job['error']['message']}")
    return job
