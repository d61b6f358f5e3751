"""A multipart DICOM upload streamed to disk part by part (bounded memory, no limit of the form parser on the
number of files): file parts under counter names, the few form fields kept, anything else refused."""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import anyio
from python_multipart.multipart import MultipartParser, parse_options_header

from stereotax_proto.errors import InvalidParameter, StereotaxError

from .archive import too_many

FIELDS = frozenset({"frame", "force_burned_in", "label"})
FIELD_BYTES = 1024
BATCH = 1 << 20  # bytes handed to the parser (in a worker thread) at a time


@dataclass
class Received:
    files: list[Path] = field(default_factory=list)
    fields: dict[str, str] = field(default_factory=dict)
    names: list[str] = field(default_factory=list)  # each file part's file name as sent (never used on disk)


class _Receiver:
    def __init__(self, dest: Path, max_files: int, fields: frozenset[str]) -> None:
        self.dest, self.max_files, self.fields = dest, max_files, fields
        self.out = Received()
        self.headers: dict[bytes, bytes] = {}
        self.header = b""
        self.value = b""
        self.file: IO[bytes] | None = None
        self.name: str | None = None
        self.buffer = bytearray()

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self.header += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self.value += data[start:end]

    def on_header_end(self) -> None:
        self.headers[self.header.lower()] = self.value
        self.header = self.value = b""

    def on_headers_finished(self) -> None:
        _, options = parse_options_header(self.headers.get(b"content-disposition", b""))
        self.headers = {}
        name = options.get(b"name", b"").decode("latin-1")
        if b"filename" in options:
            if name != "files":
                raise InvalidParameter("bad_field", f"file part {name[:40]!r}: files go in parts named 'files'")
            too_many(len(self.out.files) + 1, self.max_files)
            path = self.dest / f"u{len(self.out.files):06d}"
            self.out.files.append(path)
            self.out.names.append(options[b"filename"].decode("utf-8", "replace")[:1024])
            self.file, self.name = path.open("wb"), None
        elif name in self.fields:
            self.file, self.name = None, name
            self.buffer = bytearray()
        else:
            allowed = ", ".join(sorted(self.fields))
            raise InvalidParameter("bad_field", f"form field {name[:40]!r} is not one of files, {allowed}")

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        if self.file is not None:
            self.file.write(data[start:end])
            return
        self.buffer += data[start:end]
        if len(self.buffer) > FIELD_BYTES:
            raise InvalidParameter("bad_field", f"form field {self.name!r} is longer than {FIELD_BYTES} bytes")

    def on_part_end(self) -> None:
        if self.file is not None:
            self.file.close()
            self.file = None
        elif self.name is not None:
            self.out.fields[self.name] = self.buffer.decode("utf-8", "replace")

    def close(self) -> None:
        if self.file is not None:
            self.file.close()


async def receive(content_type: str, body: AsyncIterator[bytes], dest: Path, max_files: int,
                  fields: frozenset[str] = FIELDS) -> Received:  # fmt: skip
    """Write the upload's file parts into ``dest``; refuses a body that is not multipart/form-data."""
    kind, options = parse_options_header(content_type)
    if kind != b"multipart/form-data" or b"boundary" not in options:
        raise InvalidParameter("bad_content_type", "the upload must be multipart/form-data with parts named 'files'")
    receiver = _Receiver(dest, max_files, fields)
    callbacks = {k: getattr(receiver, k) for k in dir(receiver) if k.startswith("on_")}
    parser = MultipartParser(options[b"boundary"], callbacks)  # type: ignore[arg-type]
    pending = bytearray()
    try:
        async for chunk in body:
            pending += chunk
            if len(pending) >= BATCH:
                await anyio.to_thread.run_sync(parser.write, bytes(pending))
                pending.clear()
        await anyio.to_thread.run_sync(parser.write, bytes(pending))
        parser.finalize()
    except StereotaxError:
        raise
    except Exception as exc:  # the parser's own errors: a malformed body
        raise InvalidParameter("bad_multipart", "the multipart body does not parse") from exc
    finally:
        receiver.close()
    if not receiver.out.files:
        raise InvalidParameter("no_files", "the upload holds no file part named 'files'")
    return receiver.out
