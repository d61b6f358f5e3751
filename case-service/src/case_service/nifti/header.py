"""Read and check a NIfTI header from a (possibly gzip-compressed) stream, before any allocation."""

from __future__ import annotations

import gzip
import io
import math
import struct
import zlib
from dataclasses import dataclass
from typing import BinaryIO, cast

import nibabel as nib
import numpy as np
from isal import igzip, isal_zlib

from stereotax_proto.units import human_bytes

from ..checks import Report, error, info, warning

GZIP_MAGIC = b"\x1f\x8b"
# What a damaged or cut gzip stream raises while being read.
ISAL_ERROR = cast(type[BaseException], isal_zlib.error)  # a class at run time; its stub says otherwise
DECOMPRESS_ERRORS: tuple[type[BaseException], ...] = (EOFError, zlib.error, ISAL_ERROR, gzip.BadGzipFile, OSError)
N1_SIZE, N2_SIZE = 348, 540

# Voxel types an intensity volume can be imported from (NIfTI datatype codes).
SUPPORTED = {
    2: "uint8",
    4: "int16",
    8: "int32",
    16: "float32",
    64: "float64",
    256: "int8",
    512: "uint16",
    768: "uint32",
}
REFUSED = {
    1: ("binary (1 bit per voxel)", "convert to uint8"),
    32: ("complex64", "import the magnitude image instead"),
    128: ("RGB colour (RGB24)", "import a greyscale intensity image, not a colour rendering"),
    1024: ("int64", "convert to int32 or float32"),
    1280: ("uint64", "convert to int32 or float32"),
    1536: ("float128", "convert to float64"),
    1792: ("complex128", "import the magnitude image instead"),
    2048: ("complex256", "import the magnitude image instead"),
    2304: ("RGBA colour (RGBA32)", "import a greyscale intensity image, not a colour rendering"),
}


@dataclass(frozen=True)
class Limits:
    """Size limits checked against what a header declares, before reading voxels."""

    max_voxels: int
    max_volume_bytes: int
    max_file_bytes: int
    max_extension_bytes: int


@dataclass
class ParsedHeader:
    """A checked header and the layout of the voxel data that follows it."""

    header: nib.Nifti1Header
    version: int
    compressed: bool
    shape: tuple[int, int, int]
    n_frames: int
    frame: int
    dtype: np.dtype[np.generic]
    vox_offset: int
    header_size: int

    @property
    def frame_bytes(self) -> int:
        return math.prod(self.shape) * self.dtype.itemsize  # Python ints: NIfTI-2 dims cannot overflow

    def describe(self) -> str:
        """'256×256×256 float64 (128 MiB)' — how the declared volume reads to a person."""
        dims = "×".join(str(d) for d in self.shape)
        return f"{dims} {self.dtype.name} ({human_bytes(self.frame_bytes)})"


def open_stream(raw: BinaryIO) -> tuple[BinaryIO, bool]:
    """Wrap ``raw`` in a gzip reader when it starts with the gzip magic (whatever its name)."""
    start = raw.read(2)
    raw.seek(0)
    if start == GZIP_MAGIC:
        # ISA-L's gzip reader decompresses about 2.4× faster than zlib (same format, same results).
        return igzip.IGzipFile(fileobj=raw, mode="rb"), True  # type: ignore[return-value]
    return raw, False


def read_exact(stream: BinaryIO, n: int) -> bytes:
    """Read up to ``n`` bytes, treating a broken gzip stream as end of data."""
    chunks, got = [], 0
    while got < n:
        try:
            chunk = stream.read(n - got)
        except DECOMPRESS_ERRORS:
            break
        if not chunk:
            break
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def parse_header(
    stream: BinaryIO, compressed: bool, report: Report, limits: Limits, frame: int | None, *, paired_image: bool = False
) -> ParsedHeader:
    """Read the header, run the header checks and return the voxel layout."""
    hdr, version, sizeof = _read_header(stream, compressed, report, paired_image)
    dims, n_frames = _dimensions(hdr, report)
    dtype = _voxel_type(hdr, report)
    chosen = _frame(n_frames, frame, report)
    offset = float(hdr["vox_offset"])
    if not math.isfinite(offset) or offset < 0 or offset != int(offset):
        report.refuse("bad_vox_offset", f"header vox_offset {offset!r} is not a byte position")
    parsed = ParsedHeader(
        hdr, version, compressed, (dims[0], dims[1], dims[2]), n_frames, chosen, dtype, int(offset), sizeof
    )
    _check_sizes(parsed, report, limits, paired_image)
    return parsed


def _read_header(
    stream: BinaryIO, compressed: bool, report: Report, paired_image: bool
) -> tuple[nib.Nifti1Header, int, int]:
    """The header block (NIfTI-1 or -2, either byte order), its version and size; refuses what is not NIfTI."""
    try:
        head = stream.read(4)
    except DECOMPRESS_ERRORS as exc:
        report.refuse("bad_gzip", f"file starts like gzip but cannot be decompressed ({exc})")
    if len(head) == 0:
        report.refuse("empty_file", "file is empty (0 bytes)" + (" after decompression" if compressed else ""))
    if len(head) < 4:
        report.refuse(
            "truncated_header",
            f"file is truncated: only {len(head)} bytes, a NIfTI header needs 348",
        )
    size_le, size_be = struct.unpack("<i", head)[0], struct.unpack(">i", head)[0]
    sizeof = size_le if size_le in (N1_SIZE, N2_SIZE) else size_be
    if sizeof not in (N1_SIZE, N2_SIZE):
        report.refuse(
            "not_nifti",
            f"not a NIfTI file: the header-size field is {size_le} (expected 348 for NIfTI-1 or 540 for NIfTI-2)",
            "export the image as NIfTI (.nii or .nii.gz), e.g. with dcm2niix for DICOM",
        )
    body = read_exact(stream, sizeof - 4)
    block = head + body
    if len(block) < sizeof:
        report.refuse(
            "truncated_header",
            f"file is truncated: the header needs {sizeof} bytes, only {len(block)} present",
        )
    version = 1 if sizeof == N1_SIZE else 2
    cls = nib.Nifti1Header if version == 1 else nib.Nifti2Header
    magic = block[344:348] if version == 1 else block[4:12]
    single, pair = (b"n+1\0", b"ni1\0") if version == 1 else (b"n+2\0\r\n\x1a\n", b"ni2\0\r\n\x1a\n")
    if magic == pair and not paired_image:
        report.refuse(
            "header_without_image",
            "this is the .hdr half of a .hdr/.img pair; its voxel data live in the matching .img file",
            "upload a single-file .nii/.nii.gz (e.g. nibabel.save(nibabel.load('x.hdr'), 'x.nii.gz')), "
            "or send the .img file too (form field image), as the stereotax CLI does for a folder",
        )
    if magic not in (single, pair):
        report.refuse(
            "analyze_header",
            "this is an Analyze 7.5 header (no NIfTI magic): it carries no reliable orientation",
            "convert it to NIfTI with an orientation set, e.g. with FSL's fslchfiletype",
        )
    hdr = cls(binaryblock=block, check=False)

    return hdr, version, sizeof


def _dimensions(hdr: nib.Nifti1Header, report: Report) -> tuple[list[int], int]:
    """The sizes (at least 3, each at least 1) and the number of volumes; refuses vector data."""
    dim = [int(d) for d in hdr["dim"]]
    ndim = dim[0]
    if not 1 <= ndim <= 7:
        report.refuse("bad_dimensions", f"header declares {ndim} dimensions (NIfTI allows 1 to 7)")
    dims = dim[1 : ndim + 1]
    for axis, d in enumerate(dims, start=1):
        if d < 0:
            report.refuse(
                "bad_dimensions",
                f"header declares size {d} along dimension {axis}; sizes must be at least 1",
            )
        if d == 0:
            if axis <= 3:
                report.refuse(
                    "bad_dimensions", f"header declares size 0 along spatial dimension {axis}: the image is empty"
                )
            report.add(
                warning(
                    "zero_dimension", f"dimension {axis} has size 0; read as 1 (as the NIfTI reference library does)"
                )
            )
    dims = [max(d, 1) for d in dims]
    while len(dims) < 3:
        dims.append(1)
    if ndim < 3 or dims[2] == 1:
        report.add(info("single_slice", "the volume has a single slice"))
    extra = dims[4:]
    if any(d > 1 for d in extra):
        sizes = "×".join(str(d) for d in dims)
        intent = int(hdr["intent_code"])
        report.refuse(
            "vector_data",
            f"the image holds several values per voxel ({sizes}, intent code {intent}): vector, tensor or "
            "colour data cannot be shown as an intensity volume",
            "import one scalar component as a 3D file",
        )
    n_frames = dims[3] if len(dims) > 3 else 1
    if ndim > 3 and all(d == 1 for d in dims[3:]):
        report.add(info("singleton_dims", f"trailing singleton dimensions dropped ({ndim}D header, 3D data)"))

    return dims, n_frames


def _voxel_type(hdr: nib.Nifti1Header, report: Report) -> np.dtype[np.generic]:
    """The stored voxel type in the file's byte order; refuses types that cannot be shown as intensities."""
    code = int(hdr["datatype"])
    if code in REFUSED:
        what, fix = REFUSED[code]
        report.refuse("unsupported_dtype", f"voxel type {what} (datatype {code}) cannot be imported", fix)
    if code not in SUPPORTED:
        report.refuse("unsupported_dtype", f"unknown voxel datatype code {code} in the header")
    dtype = np.dtype(SUPPORTED[code]).newbyteorder(hdr.endianness)
    if int(hdr["bitpix"]) != dtype.itemsize * 8:
        report.add(
            warning(
                "bitpix_mismatch",
                f"header bitpix {int(hdr['bitpix'])} disagrees with datatype {dtype.name}; the datatype was used",
            )
        )

    return dtype


def _frame(n_frames: int, frame: int | None, report: Report) -> int:
    """Which volume of a 4D file is imported (the first unless ``frame`` names one)."""
    chosen = 0 if frame is None else frame
    if n_frames > 1:
        if frame is None:
            report.add(
                warning(
                    "4d_first_frame",
                    f"the file holds {n_frames} volumes (4D); the first was imported",
                    "pass frame=N to import another one",
                )
            )
        else:
            report.add(info("4d_frame", f"volume {frame} of {n_frames} imported from a 4D file"))
    if not 0 <= chosen < n_frames:
        report.refuse(
            "bad_frame",
            f"frame={chosen} is out of range: the file holds {n_frames} volume(s), numbered 0 to {n_frames - 1}",
        )

    return chosen


def _check_sizes(p: ParsedHeader, report: Report, limits: Limits, paired: bool) -> None:
    voxels = math.prod(p.shape)
    if voxels > limits.max_voxels:
        report.add(
            error(
                "too_many_voxels",
                f"header declares {p.describe()} = {voxels:,} voxels; the limit is "
                f"{limits.max_voxels:,} (STEREOTAX_MAX_VOXELS)",
                too_large=True,
            )
        )
    if p.frame_bytes > limits.max_volume_bytes:
        report.add(
            error(
                "volume_too_large",
                f"header declares {p.describe()}; the limit is "
                f"{human_bytes(limits.max_volume_bytes)} (STEREOTAX_MAX_VOLUME_BYTES)",
                too_large=True,
            )
        )
    end = p.vox_offset + (p.frame + 1) * p.frame_bytes
    if end > limits.max_file_bytes:
        report.add(
            error(
                "file_too_large",
                f"reaching volume {p.frame} means reading {human_bytes(end)}; the limit is "
                f"{human_bytes(limits.max_file_bytes)} (STEREOTAX_MAX_FILE_BYTES)",
                too_large=True,
            )
        )
    if paired:
        return  # vox_offset is a position in the .img file, not after this header
    if p.vox_offset < p.header_size:
        report.refuse(
            "bad_vox_offset",
            f"header says voxel data start at byte {p.vox_offset}, inside the {p.header_size}-byte header",
        )
    ext_bytes = p.vox_offset - p.header_size
    if ext_bytes > limits.max_extension_bytes:
        report.add(
            error(
                "extensions_too_large",
                f"header extensions declare {human_bytes(ext_bytes)} before the voxel data; "
                f"the limit is {human_bytes(limits.max_extension_bytes)}",
                too_large=True,
            )
        )


def describe_extensions(block: bytes, report: Report) -> None:
    """Name the header extensions (by code and size, never content) that are dropped."""
    if len(block) < 4 or block[0] == 0:
        return
    pos, found = 4, []
    while pos + 8 <= len(block):
        esize, ecode = struct.unpack("<ii", block[pos : pos + 8])
        if esize < 8 or esize % 16 or pos + esize > len(block):
            esize, ecode = struct.unpack(">ii", block[pos : pos + 8])
            if esize < 8 or pos + esize > len(block):
                break
        found.append(f"{_ECODES.get(ecode, f'code {ecode}')} ({esize} bytes)")
        pos += esize
    if found:
        report.drop(f"{len(found)} header extension(s): " + ", ".join(found))
    elif len(block) > 4:
        report.drop(f"{len(block) - 4} bytes of unparsed header-extension data")


_ECODES = {
    2: "DICOM",
    4: "AFNI",
    6: "comment",
    8: "XCEDE",
    10: "JIM",
    12: "fMRIDEZ",
    14: "MIND",
    16: "SMART",
    18: "FreeSurfer",
    20: "PyPicker",
    22: "NiftiTaxonomy",
    24: "CIFTI",
    26: "BIDS",
    30: "MRS",
    32: "TrackVis",
}


def skip(stream: BinaryIO, n: int, *, compressed: bool) -> int:
    """Advance ``n`` bytes (seeking in plain files, reading through gzip); returns how many were skipped."""
    if n <= 0:
        return 0
    if not compressed and stream.seekable():
        here = stream.tell()
        end = stream.seek(0, io.SEEK_END)
        target = min(here + n, end)
        stream.seek(target)
        return target - here
    done = 0
    while done < n:
        try:
            chunk = stream.read(min(n - done, 1 << 22))
        except DECOMPRESS_ERRORS:
            break
        if not chunk:
            break
        done += len(chunk)
    return done
