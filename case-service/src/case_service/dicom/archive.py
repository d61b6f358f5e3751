"""Zip files of an upload inflated safely: members written under counter names (never the names inside the zip),
paths that would leave the archive refused, sizes bounded by declaration and again while inflating."""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path, PurePosixPath, PureWindowsPath

from stereotax_proto.errors import ImportRefused, InputTooLarge
from stereotax_proto.units import human_bytes

MAGIC = b"PK\x03\x04"
CHUNK = 1 << 20
BOMB_RATIO = 200  # a member inflating this many times over (and past BOMB_MIN bytes) is a zip bomb
BOMB_MIN = 64 << 20


def is_zip(path: Path) -> bool:
    with path.open("rb") as f:
        return f.read(4) == MAGIC and zipfile.is_zipfile(path)


def expand(files: list[Path], dest: Path, max_files: int, max_bytes: int) -> list[Path]:
    """The upload's files with every zip replaced by its members (inflated into ``dest``)."""
    out: list[Path] = []
    budget = [max_bytes]
    for path in files:
        if is_zip(path):
            out += [p for _, p in _inflate(path, dest, max_files - len(out), budget)]
            path.unlink()
        else:
            out.append(path)
        too_many(len(out), max_files)
    return out


def named_members(path: Path, dest: Path, max_files: int, max_bytes: int) -> dict[str, Path]:
    """A zip's files inflated into ``dest`` under counter names, by their (checked, relative) names in the zip."""
    return dict(_inflate(path, dest, max_files, [max_bytes]))


def too_many(count: int, max_files: int) -> None:
    if count > max_files:
        raise InputTooLarge("too_many_files", f"the upload holds more than {max_files:,} files (zip members "
                            f"included): over STEREOTAX_MAX_DICOM_FILES={max_files}",
                            fix="send one study or a few series at a time, or raise STEREOTAX_MAX_DICOM_FILES")  # fmt: skip


def unsafe(name: str) -> bool:
    for path in (PurePosixPath(name), PureWindowsPath(name)):
        if path.is_absolute() or path.drive or ".." in path.parts or name.startswith(("/", "\\")):
            return True
    return False


def _inflate(path: Path, dest: Path, room: int, budget: list[int]) -> list[tuple[str, Path]]:
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError, NotImplementedError) as exc:  # names that do not decode too
        raise ImportRefused("bad_zip", "a zip file of the upload is damaged or of an unsupported kind (its index "
                            "does not read)") from exc  # fmt: skip
    with archive:
        members = [m for m in archive.infolist() if not m.filename.endswith(("/", "\\"))]
        too_many(len(members), room)
        bad = sum(unsafe(m.filename) for m in archive.infolist())
        if bad:
            raise ImportRefused("zip_unsafe", f"{bad} member(s) of a zip file have paths that leave the archive "
                                "('..' or absolute): refused, nothing was extracted",
                                fix="zip the folder itself, with paths relative to it")  # fmt: skip
        declared = sum(m.file_size for m in members)
        if declared > budget[0] or any(_bomb(m) for m in members):
            raise InputTooLarge("zip_bomb", f"a zip file declares {human_bytes(declared)} once inflated "
                                f"(STEREOTAX_MAX_UNZIPPED_BYTES allows {human_bytes(budget[0])} more, and no member may "
                                f"inflate over {BOMB_RATIO}×): refused, nothing was extracted")  # fmt: skip
        if any(m.flag_bits & 0x1 for m in members):
            raise ImportRefused("zip_encrypted", "a zip file is encrypted: the service cannot read it",
                                fix="zip the folder without a password")  # fmt: skip
        return [(m.filename.replace("\\", "/"), _member(archive, m, dest / f"{path.name}-{n:06d}", budget))
                for n, m in enumerate(members)]  # fmt: skip


def _bomb(m: zipfile.ZipInfo) -> bool:
    return m.file_size > BOMB_MIN and m.file_size > BOMB_RATIO * max(m.compress_size, 1)


def _member(archive: zipfile.ZipFile, m: zipfile.ZipInfo, target: Path, budget: list[int]) -> Path:
    written = 0
    try:
        with archive.open(m) as src, target.open("wb") as out:
            while chunk := src.read(CHUNK):
                written += len(chunk)
                if written > m.file_size or written > budget[0]:
                    raise InputTooLarge("zip_bomb", "a zip member inflates past its declared size: refused")
                out.write(chunk)
    except (zipfile.BadZipFile, EOFError, OSError, NotImplementedError, zlib.error, UnicodeDecodeError) as exc:
        raise ImportRefused("bad_zip", "a zip member does not inflate (damaged, or an unsupported method)") from exc
    budget[0] -= written
    return target
