"""Read and check an NRRD header before anything is allocated: its lines sorted into fields, key/value pairs and
comments (only the fields the import uses are parsed, by pynrrd), then the voxel layout those fields declare, within
the service's limits. Key/value pairs, comments and free-text fields are counted, never decoded or kept."""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import PurePosixPath, PureWindowsPath
from typing import Any, BinaryIO

import nrrd
import numpy as np
from nrrd.errors import NRRDError
from nrrd.reader import _TYPEMAP_NRRD2NUMPY

from stereotax_proto.units import human_bytes

from ..checks import Report, error
from ..nifti.header import _frame
from ..settings import Settings

MAGIC = re.compile(rb"NRRD(\d{4})")
# The fields of the NRRD format (version 5), spelled as the format allows, mapped to one spelling.
ALIASES = {"datafile": "data file", "lineskip": "line skip", "byteskip": "byte skip", "oldmin": "old min",
           "oldmax": "old max", "axismins": "axis mins", "axismaxs": "axis maxs", "centers": "centerings",
           "blocksize": "block size", "sampleunits": "sample units", "spacedimension": "space dimension",
           "spacedirections": "space directions", "spaceorigin": "space origin", "spaceunits": "space units",
           "measurementframe": "measurement frame"}  # fmt: skip
PARSED = frozenset({"dimension", "type", "encoding", "sizes", "endian", "data file", "line skip", "byte skip",
                    "space", "space dimension", "space directions", "space origin", "space units", "spacings",
                    "kinds"})  # fmt: skip
FREE_TEXT = frozenset({"content", "labels", "units", "sample units"})  # may name the patient: dropped unread
IGNORED = frozenset({"min", "max", "old min", "old max", "number", "thicknesses", "axis mins", "axis maxs",
                     "centerings", "block size", "measurement frame"})  # fmt: skip
FIELDS = PARSED | FREE_TEXT | IGNORED
INTEGER = re.compile(r"[+-]?\d{1,18}")
INTEGERS = re.compile(r"\d{1,18}(\s+\d{1,18})*")
# Axis kinds whose samples are the components of one value per voxel, not volumes of their own.
COMPONENT_KINDS = frozenset({"vector", "covariant-vector", "normal", "complex", "2-vector", "3-color", "rgb-color",
                             "hsv-color", "xyz-color", "4-color", "rgba-color", "3-vector", "3-gradient", "3-normal",
                             "4-vector", "quaternion", "2d-symmetric-matrix", "2d-masked-symmetric-matrix",
                             "2d-matrix", "2d-masked-matrix", "3d-symmetric-matrix", "3d-masked-symmetric-matrix",
                             "3d-matrix", "3d-masked-matrix"})  # fmt: skip
FRAME_KINDS = frozenset({"list", "time", "point", "stub", "scalar"})
REFUSED_TYPES = {"i8": ("int64", "convert to int32 or float32"), "u8": ("uint64", "convert to int32 or float32"),
                 "V": ("block (opaque records)", "save the volume with a numeric voxel type")}  # fmt: skip
MAX_LINE_SKIP = 1024
FIX_SAVE = "save the volume again from 3D Slicer (File > Save, .nrrd)"


@dataclass
class Lines:
    """The header's lines sorted: field texts by name, and counts of what is dropped unread."""

    fields: dict[str, str] = field(default_factory=dict)
    comments: int = 0
    key_values: int = 0
    unknown: int = 0
    data_start: int = 0  # where attached voxel data begin: the byte after the blank line that ends the header


@dataclass(frozen=True)
class Layout:
    """Where the chosen volume's voxels lie in the data and how they are stored."""

    sizes: tuple[int, ...]  # every axis, fastest first
    spatial: tuple[int, int, int]  # the three spatial axes, in file order
    other: int | None  # the list or time axis of a 4D file
    dtype: np.dtype[Any]  # in the file's byte order
    compressed: bool
    frame: int
    line_skip: int
    byte_skip: int  # -1: the data are the file's last bytes
    data_file: str | None  # the detached data's name as the header gives it (checked, never opened here)

    @property
    def shape(self) -> tuple[int, int, int]:
        a, b, c = (self.sizes[i] for i in self.spatial)
        return a, b, c

    @property
    def frames(self) -> int:
        return 1 if self.other is None else self.sizes[self.other]

    @property
    def frame_bytes(self) -> int:
        return math.prod(self.shape) * self.dtype.itemsize

    @property
    def total_bytes(self) -> int:
        return math.prod(self.sizes) * self.dtype.itemsize

    @property
    def contiguous(self) -> bool:
        """Whether one volume's voxels are one run of bytes (no other axis, or the slowest one)."""
        return self.frames == 1 or self.other == len(self.sizes) - 1

    def describe(self) -> str:
        return f"{'×'.join(str(s) for s in self.sizes)} {self.dtype.name} ({human_bytes(self.total_bytes)})"


@dataclass(frozen=True)
class Header:
    lines: Lines
    fields: dict[str, Any]  # the parsed fields (pynrrd's values)
    layout: Layout


def read(stream: BinaryIO, frame: int | None, settings: Settings, report: Report) -> Header:
    """The header at the start of ``stream``: lines, fields and layout, each checked."""
    lines = scan(stream, settings.max_extension_bytes, report)
    fields = parse(lines, report)
    return Header(lines, fields, layout(fields, frame, settings, report))


def scan(stream: BinaryIO, limit: int, report: Report) -> Lines:
    """Sort the header's lines until the blank line that ends it (or the end of a detached header)."""
    magic = stream.readline(64)
    if not magic:
        report.refuse("empty_file", "file is empty (0 bytes)")
    found = MAGIC.fullmatch(magic.rstrip())
    if found is None:
        report.refuse("not_nrrd", "not an NRRD file: it does not start with the NRRD000N magic line", FIX_SAVE)
    if not 1 <= int(found.group(1)) <= 5:
        report.refuse("unsupported_version", f"NRRD format version {int(found.group(1))}: versions 1 to 5 are read")
    lines, used = Lines(), len(magic)
    for number in range(2, limit + 2):
        line = stream.readline(limit - used + 1)
        used += len(line)
        if used > limit:
            report.add(error("header_too_large", f"the NRRD header is longer than the {human_bytes(limit)} "
                             "accepted (STEREOTAX_MAX_EXTENSION_BYTES)", too_large=True))  # fmt: skip
        text = line.rstrip()
        if not text:
            break  # a blank line, or the end of a detached header
        _sort(text, number, lines, report)
    lines.data_start = used
    return lines


def _sort(text: bytes, number: int, lines: Lines, report: Report) -> None:
    if text.startswith(b"#"):
        lines.comments += 1
        return
    colon = text.find(b":")
    if colon < 0:
        report.refuse("bad_header", f"header line {number} is neither a field ('name: value'), a key/value pair "
                      "('key:=value') nor a comment ('#')", FIX_SAVE)  # fmt: skip
    if text[colon : colon + 2] == b":=":
        lines.key_values += 1
        return
    try:
        name = text[:colon].decode("ascii").strip().lower()
    except UnicodeDecodeError:
        name = ""
    name = ALIASES.get(name, name)
    if name not in FIELDS:
        lines.unknown += 1
        return
    if name in lines.fields:
        report.refuse("bad_header", f"the header gives the {name!r} field twice", FIX_SAVE)
    value = b"" if name in FREE_TEXT else text[colon + 1 :]
    try:
        lines.fields[name] = value.decode("ascii").strip()
    except UnicodeDecodeError:
        report.refuse("bad_header", f"the {name!r} field holds characters that are not ASCII", FIX_SAVE)


def parse(lines: Lines, report: Report) -> dict[str, Any]:
    """The fields the import uses, parsed by pynrrd one by one (so that a refusal names the field)."""
    fields = {name: _parse(name, text, report) for name, text in lines.fields.items() if name in PARSED}
    for name in ("dimension", "type", "encoding", "sizes"):
        if name not in fields:
            report.refuse("bad_header", f"the header has no {name!r} field (the NRRD format requires it)", FIX_SAVE)
    return fields


def _parse(name: str, text: str, report: Report) -> Any:
    pattern = INTEGERS if name == "sizes" else INTEGER if name in ("dimension", "line skip", "byte skip",
                                                                  "space dimension") else None  # fmt: skip
    if pattern is not None and not pattern.fullmatch(text):
        report.refuse("bad_header", f"the {name!r} field is not " + ("a list of sizes" if name == "sizes" else
                      "a whole number"), FIX_SAVE)  # fmt: skip
    try:
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return nrrd.read_header(["NRRD0005", f"{name}: {text}"])[name]
    except NRRDError as exc:
        why = str(exc)[:200]
    except (ValueError, IndexError, TypeError, OverflowError, KeyError):
        why = "it holds something else where the format expects numbers"
    report.refuse("bad_header", f"the {name!r} field cannot be read: {why}", FIX_SAVE)


def layout(fields: dict[str, Any], frame: int | None, settings: Settings, report: Report) -> Layout:
    """The layout the fields declare, refused when unsupported or beyond the service's limits."""
    sizes = _sizes(fields, report)
    compressed = _encoding(fields, report)
    dtype = _voxel_type(fields, report)
    spatial, other = _axes(fields, sizes, report)
    chosen = _frame(1 if other is None else sizes[other], frame, report)
    line_skip, byte_skip = _skips(fields, compressed, report)
    data_file = _data_file(fields.get("data file"), report)
    found = Layout(sizes, spatial, other, dtype, compressed, chosen, line_skip, byte_skip, data_file)
    _check_sizes(found, settings, report)
    return found


def _sizes(fields: dict[str, Any], report: Report) -> tuple[int, ...]:
    dimension = int(fields["dimension"])
    sizes = tuple(int(s) for s in fields["sizes"])
    if not 1 <= dimension <= 16 or len(sizes) != dimension:
        report.refuse("bad_dimensions", f"the header declares dimension {dimension} and {len(sizes)} sizes "
                      "(the format allows 1 to 16, one size per axis)")  # fmt: skip
    if 0 in sizes:
        report.refuse("bad_dimensions", f"the header declares size 0 along axis {sizes.index(0)}: the image is empty")
    if dimension < 3:
        report.refuse("not_3d", f"the image has {dimension} axis/axes ({'×'.join(map(str, sizes))}): a volume "
                      "needs 3, and a 2D image has no slice direction or thickness to place it in the patient",
                      "save it as a 3D volume (a single slice is a volume one slice deep)")  # fmt: skip
    if dimension > 4:
        report.refuse("vector_data", f"the image has {dimension} axes ({'×'.join(map(str, sizes))}): vector, "
                      "tensor or colour data cannot be shown as an intensity volume",
                      "import one scalar component as a 3D volume")  # fmt: skip
    return sizes


def _voxel_type(fields: dict[str, Any], report: Report) -> np.dtype[Any]:
    name = str(fields["type"]).strip().lower()
    code = _TYPEMAP_NRRD2NUMPY.get(name)
    if code is None:
        report.refuse("unsupported_dtype", f"unknown NRRD voxel type {name[:40]!r}")
    if code in REFUSED_TYPES:
        what, fix = REFUSED_TYPES[code]
        report.refuse("unsupported_dtype", f"voxel type {what} cannot be imported", fix)
    dtype: np.dtype[Any] = np.dtype(code)
    if dtype.itemsize == 1:
        return dtype
    endian = str(fields.get("endian", "")).strip().lower()
    if endian not in ("little", "big"):
        said = f"endian {endian[:20]!r} is neither little nor big" if endian else "the header has no endian field"
        report.refuse("bad_header", f"{said}: the byte order of {dtype.itemsize}-byte voxels is unknown", FIX_SAVE)
    return dtype.newbyteorder("<" if endian == "little" else ">")


def _encoding(fields: dict[str, Any], report: Report) -> bool:
    """Whether the data are gzip-compressed; refuses every encoding but raw and gzip."""
    encoding = str(fields["encoding"]).strip().lower()
    if encoding in ("raw", "gzip", "gz"):
        return encoding != "raw"
    fix = "save the volume with gzip compression (3D Slicer's default) or uncompressed (raw)"
    if encoding in ("bzip2", "bz2"):
        report.refuse("unsupported_encoding", "bzip2-compressed NRRD data are not read", fix)
    if encoding in ("ascii", "text", "txt", "hex"):
        report.refuse("unsupported_encoding", f"NRRD data written as {encoding} text are not read", fix)
    report.refuse("unsupported_encoding", f"unknown NRRD encoding {encoding[:40]!r}", fix)


def _axes(fields: dict[str, Any], sizes: tuple[int, ...], report: Report) -> tuple[tuple[int, int, int], int | None]:
    """The three spatial axes and the list/time axis of a 4D file, from the space directions ('none' marks an axis
    that is not spatial), else from the kinds, else the last axis; refuses components (colour, vectors, tensors)."""
    dim = len(sizes)
    kinds = [str(k).lower() for k in fields.get("kinds", ["???"] * dim)]
    if len(kinds) != dim:
        report.refuse("bad_header", f"the kinds field names {len(kinds)} kinds for {dim} axes", FIX_SAVE)
    if "space directions" in fields:
        rows = np.asarray(fields["space directions"], dtype=np.float64)
        if rows.ndim != 2 or rows.shape[0] != dim:
            report.refuse("bad_geometry", f"space directions gives {len(rows)} vectors for {dim} axes", FIX_SAVE)
        others = [i for i in range(dim) if np.isnan(rows[i]).all()]
    else:
        others = [i for i, k in enumerate(kinds) if k in COMPONENT_KINDS | FRAME_KINDS]
        others = others or ([dim - 1] if dim == 4 else [])
    for i in range(dim):
        if kinds[i] in COMPONENT_KINDS and sizes[i] > 1:
            what = "complex numbers" if kinds[i] == "complex" else f"{sizes[i]} values of kind {kinds[i]!r}"
            fix = "import the magnitude image instead" if kinds[i] == "complex" else (
                "import one scalar component (e.g. with 3D Slicer's Vector to Scalar Volume module)")  # fmt: skip
            report.refuse("vector_data", f"axis {i} holds {what} per voxel: vector, colour or tensor data cannot "
                          "be shown as an intensity volume", fix)  # fmt: skip
    if len(others) != dim - 3:
        report.refuse("not_3d", f"the image has {dim - len(others)} spatial axes ({'×'.join(map(str, sizes))}, "
                      f"{len(others)} without a space direction): a volume needs 3",
                      "save it as a 3D scalar volume")  # fmt: skip
    a, b, c = (i for i in range(dim) if i not in others)
    return (a, b, c), (others[0] if others else None)


def _skips(fields: dict[str, Any], compressed: bool, report: Report) -> tuple[int, int]:
    line_skip, byte_skip = int(fields.get("line skip", 0)), int(fields.get("byte skip", 0))
    if not 0 <= line_skip <= MAX_LINE_SKIP:
        report.refuse("bad_header", f"line skip {line_skip} is outside 0 to {MAX_LINE_SKIP}")
    if byte_skip < -1 or (byte_skip == -1 and compressed):
        report.refuse("bad_header", f"byte skip {byte_skip} is not a byte count (-1, 'the data end the file', is "
                      "allowed only for raw data)")  # fmt: skip
    return line_skip, byte_skip


def _data_file(value: Any, report: Report) -> str | None:
    """The detached data's name, checked: one file, a relative path inside the upload. It is never opened here."""
    if value is None:
        return None
    text = str(value).strip()
    parts = text.split()
    if not parts:
        report.refuse("bad_header", "the data file field is empty", FIX_SAVE)
    if parts[0] == "LIST" or (len(parts) >= 4 and "%" in parts[0]):
        report.refuse("unsupported_data_file", "the header spreads the voxel data over several files",
                      "save the volume as a single .nrrd file")  # fmt: skip
    posix, windows = PurePosixPath(text.replace("\\", "/")), PureWindowsPath(text)
    if (posix.is_absolute() or windows.is_absolute() or windows.drive or ".." in posix.parts or not posix.name
            or any(ord(ch) < 32 for ch in text)):  # fmt: skip
        report.refuse("unsafe_data_file", "the header's data file field points outside the upload (an absolute path "
                      "or '..'); it is never followed", "keep the data file beside the .nhdr and name it there "
                      "without a folder (as 3D Slicer does)")  # fmt: skip
    return posix.as_posix()


def _check_sizes(lay: Layout, settings: Settings, report: Report) -> None:
    voxels = math.prod(lay.shape)
    if voxels > settings.max_voxels:
        report.add(error("too_many_voxels", f"header declares {lay.describe()}: {voxels:,} voxels per volume; the "
                         f"limit is {settings.max_voxels:,} (STEREOTAX_MAX_VOXELS)", too_large=True))  # fmt: skip
    held = lay.frame_bytes if lay.contiguous else lay.total_bytes
    if held > settings.max_volume_bytes:
        why = "" if lay.contiguous else f" (its volumes are interleaved along axis {lay.other}: all are read at once)"
        report.add(error("volume_too_large", f"header declares {lay.describe()}{why}; the limit is "
                         f"{human_bytes(settings.max_volume_bytes)} (STEREOTAX_MAX_VOLUME_BYTES)",
                         too_large=True))  # fmt: skip
    end = max(lay.byte_skip, 0) + ((lay.frame + 1) * lay.frame_bytes if lay.contiguous else lay.total_bytes)
    if end > settings.max_file_bytes:
        report.add(error("file_too_large", f"reaching volume {lay.frame} means reading {human_bytes(end)}; the limit "
                         f"is {human_bytes(settings.max_file_bytes)} (STEREOTAX_MAX_FILE_BYTES)", too_large=True))  # fmt: skip
