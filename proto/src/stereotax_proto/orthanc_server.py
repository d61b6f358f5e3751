"""Start a real, private Orthanc PACS (with its DICOMweb plugin) for tests and benchmarks.

Orthanc listens on a free HTTP port of 127.0.0.1 only, with remote access refused, HTTP basic
authentication on (a user and password generated per server, so clients exercise their
credentials path), the DICOM (DIMSE) network server off, and its database and storage in a
private temporary directory removed on exit. Test series are loaded through the REST API
(:meth:`OrthancServer.upload`) and read back through DICOMweb (:attr:`OrthancServer.dicomweb_url`).
"""

from __future__ import annotations

import json
import secrets
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from .serverprocess import ServerProcess

ORTHANC_BINARY = Path("/usr/sbin/Orthanc")
# Where Debian's orthanc-dicomweb package puts the plugin (the versioned library the symlink names).
DICOMWEB_PLUGIN = Path("/usr/share/orthanc/plugins/libOrthancDicomWeb.so")
START_TIMEOUT_S = 30.0
NAME = "stereotax-test-pacs"


def _free_port() -> int:
    """A TCP port of 127.0.0.1 nothing listens on now (Orthanc binds it a moment later)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class OrthancServer(ServerProcess):
    """An ``Orthanc`` child process with the DICOMweb plugin, on a free port, in a private directory."""

    def __init__(self) -> None:
        missing = [str(p) for p in (ORTHANC_BINARY, DICOMWEB_PLUGIN) if not p.exists()]
        if missing:
            raise RuntimeError(
                f"Orthanc is not installed ({', '.join(missing)} missing): run ./dev.sh setup "
                "(installs the orthanc and orthanc-dicomweb OS packages)"
            )
        self.directory = Path(tempfile.mkdtemp(prefix="stx-orthanc-"))
        self.username = "stereotax"
        self.password = secrets.token_urlsafe(16)
        self.port = 0
        self.start_seconds = 0.0
        self._proc: subprocess.Popen[bytes] | None = None
        self._http: httpx.Client | None = None

    @property
    def url(self) -> str:
        """Base URL of the REST API (``/system``, ``/instances``, …)."""
        return f"http://127.0.0.1:{self.port}"

    @property
    def dicomweb_url(self) -> str:
        """Base URL of the DICOMweb services (QIDO-RS, WADO-RS, STOW-RS)."""
        return f"{self.url}/dicom-web"

    @property
    def auth(self) -> tuple[str, str]:
        return (self.username, self.password)

    @property
    def log_file(self) -> Path:
        return self.directory / "orthanc.log"

    def _configuration(self) -> dict[str, Any]:
        return {
            "Name": NAME,
            "StorageDirectory": str(self.directory / "storage"),
            "IndexDirectory": str(self.directory / "index"),
            "Plugins": [str(DICOMWEB_PLUGIN)],
            "HttpPort": self.port,
            "RemoteAccessAllowed": False,
            "AuthenticationEnabled": True,
            "RegisteredUsers": {self.username: self.password},
            "DicomServerEnabled": False,
            "OrthancExplorerEnabled": False,
            "WebDavEnabled": False,
            "HttpCompressionEnabled": False,
            "HttpThreadsCount": 8,
            "ConcurrentJobs": 1,
            "SaveJobs": False,
            "StableAge": 1,
            "DicomWeb": {"Enable": True, "Root": "/dicom-web/", "EnableWado": False},
        }

    def start(self) -> OrthancServer:
        started = time.monotonic()
        for _attempt in range(3):  # the free port may be taken between choosing and binding it
            self.port = _free_port()
            config = self.directory / "orthanc.json"
            config.write_text(json.dumps(self._configuration(), indent=2))
            self._proc = subprocess.Popen(
                [str(ORTHANC_BINARY), f"--logfile={self.log_file}", str(config)],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            self._http = httpx.Client(base_url=self.url, auth=self.auth, timeout=30.0)
            if self._wait_ready(self._proc, self._http):
                self.start_seconds = time.monotonic() - started
                return self
            self._stop_process()
        log = self.log_file.read_text(errors="replace")[-2000:] if self.log_file.exists() else ""
        self.stop()
        raise RuntimeError(f"Orthanc did not start: {log.strip()}")

    @staticmethod
    def _wait_ready(proc: subprocess.Popen[bytes], http: httpx.Client) -> bool:
        """True once ``/system`` answers as this server; False when the process exited (e.g. the port was taken)."""
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                return False
            try:
                answer = http.get("/system")
                if answer.status_code == 200 and answer.json().get("Name") == NAME:
                    return proc.poll() is None
            except httpx.TransportError:
                pass
            time.sleep(0.05)
        return False

    def upload(self, dicom: Path | bytes) -> str:
        """Store one DICOM file through the REST API (``POST /instances``); returns Orthanc's instance id."""
        if self._http is None:
            raise RuntimeError("the Orthanc server is not running")
        body = dicom.read_bytes() if isinstance(dicom, Path) else dicom
        answer = self._http.post("/instances", content=body, headers={"Content-Type": "application/dicom"})
        answer.raise_for_status()
        result = answer.json()
        if result.get("Status") not in ("Success", "AlreadyStored"):
            raise RuntimeError(f"Orthanc did not store the instance: {result.get('Status')}")
        return str(result["ID"])

    def _stop_process(self) -> None:
        if self._http is not None:
            self._http.close()
            self._http = None
        self._end_process()

    def stop(self) -> None:
        self._stop_process()
        shutil.rmtree(self.directory, ignore_errors=True)
