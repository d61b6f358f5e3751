"""The ``stereotax`` command: import a folder (NIfTI, NRRD, DICOM, 3D Slicer scenes) into a new case, search and
retrieve from the PACS, manage tokens, run the demo.

It talks to a running case service over HTTP (``--url`` / ``STEREOTAX_URL``) with a bearer token
(``--token`` / ``STEREOTAX_TOKEN``, else ``STEREOTAX_ADMIN_TOKEN``), so imports go through the
same checks, access control and atomic writes as any other client.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import httpx

from . import pacscli
from .uploader import Client, CliError, console, import_folder


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="stereotax", description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument(
        "--url", default=os.environ.get("STEREOTAX_URL", "http://127.0.0.1:8000"), help="case service URL"
    )
    parser.add_argument(
        "--token",
        default=os.environ.get("STEREOTAX_TOKEN") or os.environ.get("STEREOTAX_ADMIN_TOKEN"),
        help="bearer token",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    imp = sub.add_parser(
        "import",
        help="import a folder (NIfTI, NRRD or DICOM files or zips of them; 3D Slicer scenes, .mrb bundles and markups; a "
        "BIDS subject folder with its iEEG) into a new case",
    )
    imp.add_argument("folder", type=Path)
    imp.add_argument("--label", help="case label (default: the folder name)")
    imp.add_argument("--modality", choices=["CT", "MR", "PET", "OTHER"], help="default: guessed from each file name")
    imp.add_argument("--frame", type=int, help="volume of 4D files to import (default: the first)")
    imp.add_argument("--contacts-volume", metavar="FILE", help="the volume file (relative to the folder) that loose "
                     "markups (.mrk.json, .fcsv) were placed on; default: the folder's only volume")  # fmt: skip

    tok = sub.add_parser("token", help="create, list or revoke access tokens (admin)")
    tsub = tok.add_subparsers(dest="action", required=True)
    create = tsub.add_parser("create")
    create.add_argument("--name", required=True)
    create.add_argument("--role", required=True, choices=["admin", "importer", "viewer"])
    create.add_argument(
        "--case", action="append", dest="cases", help="limit to this case (repeatable); default every case"
    )
    tsub.add_parser("list")
    revoke = tsub.add_parser("revoke")
    revoke.add_argument("token_id")

    pacscli.add_parser(sub)

    demo = sub.add_parser("demo", help="start Redis and the case service locally and import a real head MRI")
    demo.add_argument("--once", action="store_true", help="import, print the summary and stop (for tests)")
    demo.add_argument("--port", type=int, default=8000)

    args = parser.parse_args(argv)
    try:
        if args.command == "demo":
            from .demo import run_demo

            return run_demo(port=args.port, once=args.once)
        if not args.token:
            raise CliError("no token: pass --token or set STEREOTAX_TOKEN")
        client = Client(args.url, args.token)
        if args.command == "pacs":
            return pacscli.run(client, args)
        if args.command == "import":
            out = import_folder(client, args.folder, args.label, args.modality, args.frame,
                                contacts_volume=args.contacts_volume)  # fmt: skip
            refused = [f for f in out["files"] if f["status"] == "refused"]
            print(json.dumps(out, indent=1))
            return 1 if refused and len(refused) == len(out["files"]) else 0
        if args.action == "create":
            print(
                json.dumps(
                    client.call(
                        "POST", "/api/v1/tokens", json={"name": args.name, "role": args.role, "cases": args.cases}
                    ),
                    indent=1,
                )
            )
        elif args.action == "list":
            print(json.dumps(client.call("GET", "/api/v1/tokens"), indent=1))
        else:
            client.call("DELETE", f"/api/v1/tokens/{args.token_id}")
        return 0
    except (CliError, httpx.HTTPError) as exc:
        console.print(f"[red]error:[/] {exc}")
        return 1


if __name__ == "__main__":
    sys.exit(main())
