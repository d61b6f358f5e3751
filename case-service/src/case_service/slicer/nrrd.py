"""Import one NRRD volume, as 3D Slicer saves it: a ``.nrrd`` (header and voxels in one file) or a ``.nhdr`` with its
detached data file. The header is checked before anything is allocated; only the declared voxels are read (raw, or
gzip decompressed no further than they reach); the geometry is converted to RAS; the record is written by the
importer every volume takes. Comments, key/value pairs and free-text fields are dropped unread.

pynrrd parses the header fields; the voxels are read here rather than by its data reader, which decompresses a gzip
stream whole (a small file can declare a few voxels and inflate to gigabytes), opens the file the header's
``data file`` field names (a path chosen by whoever wrote the file), and reads a raw file whole before comparing its
size with the header's."""

from __future__ import annotations

import io
import os
import zlib
from pathlib import Path
from typing import Any, cast

import numpy as np
import numpy.typing as npt
from isal import igzip

from stereotax_proto.models.volumes import StoredVolume

from ..checks import Report, info
from ..importer import RecordIds, VolumeRequest, Voxels, check_modality, placed, store_volume
from ..nifti import reader
from ..nifti.header import DECOMPRESS_ERRORS, GZIP_MAGIC, read_exact, skip
from ..settings import Settings
from . import nrrd_header, nrrd_space
from .nrrd_header import Header, Layout

FORMAT = "NRRD"


def import_nrrd(header_file: Path, data_file: Path | None, request: VolumeRequest, settings: Settings, staged: Path,
                *, volume_id: str, case_id: str, created_by: str) -> StoredVolume:  # fmt: skip
    """Read ``header_file`` (a .nrrd, or a .nhdr whose detached data are ``data_file``) into ``staged``; returns the
    record. The header's ``data file`` field is only checked against ``data_file`` being given, never opened."""
    report = Report()
    modality = check_modality(request.modality, report)
    with header_file.open("rb") as raw:
        head = nrrd_header.read(raw, request.frame, settings, report)
        _check_pair(head.layout, data_file, report)
        geo = nrrd_space.geometry(head.fields, head.layout, report)
        if data_file is None:
            data = _voxels(raw, head.lines.data_start, head.layout, settings, report)
        else:
            with data_file.open("rb") as detached:
                data = _voxels(detached, 0, head.layout, settings, report)
    _drop(head, report)
    nans, infs = reader.mask_nonfinite(data, report)
    _check_range(data, report)
    data, affine, axcodes = reader.to_canonical(data, geo.affine, report)
    affine = placed(affine, request, report)
    voxels = Voxels(data, affine, 1.0, 0.0, nans, infs, geo.source, geo.space, geo.code)
    source = {
        "format": FORMAT,
        "compressed": head.layout.compressed,
        "big_endian": head.layout.dtype.byteorder == ">",
        "axcodes": axcodes,
        "frames": head.layout.frames,
        "frame": head.layout.frame,
        "bids_name": None,
    }
    ids = RecordIds(volume_id, case_id, created_by)
    return store_volume(voxels, modality, request.label, source, report, staged, ids)


def data_file_name(header_file: Path, settings: Settings) -> str | None:
    """The name a .nhdr gives its detached data (checked: relative, inside the upload, one file), or None when its
    voxels follow the header; refuses (ImportRefused) what ``import_nrrd`` would refuse in the header."""
    with header_file.open("rb") as raw:
        return nrrd_header.read(raw, None, settings, Report()).layout.data_file


def _check_pair(layout: Layout, data_file: Path | None, report: Report) -> None:
    if data_file is None and layout.data_file is not None:
        report.refuse("detached_data_missing", "this header's voxels are in a separate data file (its 'data file' "
                      "field), which was not given", "upload the .nhdr together with its data file, or save the "
                      "volume as a single .nrrd")  # fmt: skip
    if data_file is not None and layout.data_file is None:
        report.refuse("unexpected_data_file", "a data file was given, but this header names none: its voxels "
                      "follow the header", "upload the .nrrd file alone")  # fmt: skip


def _voxels(stream: io.BufferedIOBase, start: int, layout: Layout, settings: Settings,
            report: Report) -> npt.NDArray[np.generic]:  # fmt: skip
    """The chosen volume's voxels (Fortran order, native byte order, the stored type)."""
    stream.seek(start)
    for n in range(layout.line_skip):
        if not stream.readline(settings.max_extension_bytes):
            report.refuse("truncated", f"the data end within the {layout.line_skip} lines the header's line skip "
                          f"says precede the voxels (after {n})")  # fmt: skip
    buf = _gzip_bytes(stream, layout, report) if layout.compressed else _raw_bytes(stream, layout, report)
    if layout.contiguous:
        data = buf.view(layout.dtype).reshape(layout.shape, order="F")
    else:  # interleaved volumes: all were read, the chosen one is copied out
        every = buf.view(layout.dtype).reshape(layout.sizes, order="F")
        data = np.asfortranarray(np.take(every, layout.frame, axis=cast(int, layout.other)))
        del every, buf
    if not layout.dtype.isnative:
        data.byteswap(inplace=True)
        data = data.view(layout.dtype.newbyteorder("="))
        report.add(info("big_endian", "the file is big-endian; stored little-endian"))
    return data


def _span(layout: Layout) -> tuple[int, int]:
    """Bytes before the chosen volume's voxels (after the byte skip) and how many are read."""
    if layout.contiguous:
        return layout.frame * layout.frame_bytes, layout.frame_bytes
    return 0, layout.total_bytes


def _raw_bytes(stream: io.BufferedIOBase, layout: Layout, report: Report) -> npt.NDArray[np.uint8]:
    """Uncompressed data: the file's size tells before any allocation whether the voxels are all there."""
    here, size = stream.tell(), os.fstat(stream.fileno()).st_size
    begin = size - layout.total_bytes if layout.byte_skip == -1 else here + layout.byte_skip
    before, need = _span(layout)
    have = size - begin if begin >= here else 0
    if have < before + need:
        _truncated(layout, have - before, need, report)
    stream.seek(begin + before)
    buf, got = _fill(stream, need)
    if got < need:
        _truncated(layout, got, need, report)
    if layout.byte_skip != -1 and have > layout.total_bytes:
        report.add(info("trailing_data", "the file holds data after the declared voxels; ignored"))
    return buf


def _gzip_bytes(stream: io.BufferedIOBase, layout: Layout, report: Report) -> npt.NDArray[np.uint8]:
    """gzip data: decompressed only as far as the declared voxels reach, whatever the stream would inflate to."""
    begin = stream.tell()
    if stream.read(2) != GZIP_MAGIC:
        report.refuse("bad_gzip", "the header says the data are gzip-compressed, but they do not start like gzip",
                      "save the volume again from 3D Slicer")  # fmt: skip
    stream.seek(begin)
    # ISA-L's gzip reader decompresses about 2.4× faster than zlib (same format, same results).
    gz = cast(io.BufferedIOBase, igzip.IGzipFile(fileobj=stream, mode="rb"))
    before, need = _span(layout)
    before += layout.byte_skip
    if skip(cast(Any, gz), before, compressed=True) < before:
        _truncated(layout, _inflatable(stream, begin, before) - before, need, report)
    buf, got = _fill(gz, need)
    if got < need:
        _truncated(layout, _inflatable(stream, begin, before + need) - before, need, report)
    if (not layout.contiguous or layout.frame == layout.frames - 1) and read_exact(cast(Any, gz), 1):
        report.add(info("trailing_data", "the file holds data after the declared voxels; ignored"))
    return buf


def _inflatable(stream: io.BufferedIOBase, begin: int, limit: int) -> int:
    """How many bytes (up to ``limit``) a cut or damaged gzip stream yields before it breaks off: counted again from
    its start, since a reader that meets the break drops what it had decompressed in that read."""
    stream.seek(begin)
    inflate, total = zlib.decompressobj(zlib.MAX_WBITS | 16), 0
    while total < limit and not inflate.eof:
        pending = stream.read(1 << 20)
        if not pending:
            break
        while pending and total < limit:
            try:
                total += len(inflate.decompress(pending, min(limit - total, 1 << 20)))
            except zlib.error:
                return total
            pending = inflate.unconsumed_tail
    return total


def _fill(stream: io.BufferedIOBase, need: int) -> tuple[npt.NDArray[np.uint8], int]:
    """Read up to ``need`` bytes into a new buffer; a damaged gzip stream ends the data."""
    # np.empty reserves address space only: pages are committed as data arrive, so a short stream costs only what
    # it really holds before it is refused.
    buf = np.empty(need, dtype=np.uint8)
    view, got = buf.data, 0
    while got < need:
        try:
            n = stream.readinto(view[got : got + reader.CHUNK])
        except DECOMPRESS_ERRORS:
            break
        if not n:
            break
        got += n
    del view
    return buf, got


def _truncated(layout: Layout, got: int, need: int, report: Report) -> None:
    upto = "" if layout.frames == 1 else f" for volume {layout.frame}"
    report.refuse("truncated", f"the data are truncated: the header declares {layout.describe()}, so {need:,} bytes "
                  f"of voxel data are needed{upto}; only {max(got, 0):,} follow",
                  "the upload or copy was interrupted: copy the file(s) again from their source")  # fmt: skip


def _check_range(data: npt.NDArray[np.generic], report: Report) -> None:
    """float64 voxels must fit the 32-bit floats the views, the statistics and the stored header's display window use
    (as scaled NIfTI values must); NaN left out, no copy of the volume made."""
    if data.dtype != np.float64:
        return
    flat = data.ravel(order="K")
    top = max(abs(float(np.fmin.reduce(flat))), abs(float(np.fmax.reduce(flat)))) if flat.size else 0.0
    if top > reader.FLOAT32_MAX:
        report.refuse("values_out_of_range", f"voxel values reach {top:.3g}, beyond the largest 32-bit float "
                      f"({reader.FLOAT32_MAX:.3g}) that the views and statistics use")  # fmt: skip


def _drop(head: Header, report: Report) -> None:
    """Name what was not kept (kinds of things and counts, never their text)."""
    lines = head.lines
    report.drop("original file name (not stored)")
    if head.layout.data_file is not None:
        report.drop("the data file's name in the header (not stored)")
    if lines.comments:
        report.drop(f"{lines.comments} NRRD comment line(s)")
    if lines.key_values:
        report.drop(f"{lines.key_values} NRRD key/value pair(s)")
    for name in sorted(nrrd_header.FREE_TEXT & lines.fields.keys()):
        report.drop(f"NRRD field '{name}' (free text)")
    if lines.unknown:
        report.drop(f"{lines.unknown} unrecognised NRRD header line(s)")
    ignored = sorted(nrrd_header.IGNORED & lines.fields.keys())
    if ignored:
        report.add(info("nrrd_fields_ignored", f"NRRD fields not used for a scalar volume: {', '.join(ignored)}"))
