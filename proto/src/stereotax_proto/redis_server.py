"""Start a real, private Redis server for tests and the demo when no STEREOTAX_REDIS_URL is given.

The server listens on a Unix socket only (``--port 0``), so parallel runs never collide on a
TCP port and nothing is reachable from outside the machine.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import redis

from .serverprocess import ServerProcess


class RedisServer(ServerProcess):
    """A ``redis-server`` child process on a Unix socket in a private directory."""

    def __init__(self, directory: Path | None = None, *, persistent: bool = False) -> None:
        binary = shutil.which("redis-server")
        if binary is None:
            raise RuntimeError(
                "redis-server is not installed: run ./dev.sh setup (installs the redis-server "
                "OS package) or set STEREOTAX_REDIS_URL to an existing server"
            )
        self._binary = binary
        self._own_dir = directory is None
        self.directory = Path(tempfile.mkdtemp(prefix="stx-redis-")) if directory is None else directory
        self.directory.mkdir(parents=True, exist_ok=True)
        self.socket = self.directory / "redis.sock"
        self.persistent = persistent
        self._proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"unix://{self.socket}"

    def start(self) -> RedisServer:
        args = [
            self._binary,
            "--port",
            "0",
            "--unixsocket",
            str(self.socket),
            "--unixsocketperm",
            "700",
            "--dir",
            str(self.directory),
            "--save",
            "",
            "--appendonly",
            "yes" if self.persistent else "no",
            "--loglevel",
            "warning",
        ]
        self._proc = subprocess.Popen(
            args,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                err = self._proc.stderr.read().decode() if self._proc.stderr else ""
                raise RuntimeError(f"redis-server exited at start: {err.strip()}")
            if self.socket.exists():
                try:
                    redis.Redis(unix_socket_path=str(self.socket)).ping()
                    return self
                except redis.ConnectionError:
                    pass
            time.sleep(0.02)
        self.stop()
        raise RuntimeError("redis-server did not accept connections within 10 s")

    def stop(self) -> None:
        self._end_process()
        if self._own_dir:
            shutil.rmtree(self.directory, ignore_errors=True)
