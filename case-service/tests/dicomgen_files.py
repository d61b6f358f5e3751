"""Uploads that are not one clean series: zips (plain, with unsafe member names, a zip bomb, 20 000 members) and a
DICOMDIR whose record points outside the upload."""

from __future__ import annotations

import functools
import io
import struct
import zipfile
import zlib
from collections.abc import Sequence as Seq
from pathlib import Path

import numpy as np
from dicomgen_spec import encode, new_file_dataset
from pydicom import config, dcmread
from pydicom.dataelem import DataElement
from pydicom.dataset import Dataset
from pydicom.sequence import Sequence
from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, MediaStorageDirectoryStorage, generate_uid

BOMB_BYTES = 8 << 30  # what the bomb's one member inflates to
BOMB_CHUNK = 16 << 20
MANY_UID_ROOT = "1.2.826.0.1.3680043.99.7.1"  # + 6 digits, patched per copy


def zip_folder(paths: Seq[Path], zip_path: Path, arcnames: Seq[str] | None = None) -> Path:
    """Zip ``paths`` (deflated) under ``arcnames`` (default: each file's name); returns ``zip_path``."""
    names = list(arcnames) if arcnames is not None else [p.name for p in paths]
    with zipfile.ZipFile(zip_path, "w", zipfile.ZIP_DEFLATED) as z:
        for path, name in zip(paths, names, strict=True):
            z.write(path, name)
    return zip_path


def _crc32_combine(crc1: int, crc2: int, len2: int) -> int:
    """zlib's crc32_combine: the CRC-32 of A + B from crc(A), crc(B) and len(B), by GF(2) matrix powers."""

    def times(mat: list[int], vec: int) -> int:
        total, i = 0, 0
        while vec:
            if vec & 1:
                total ^= mat[i]
            vec, i = vec >> 1, i + 1
        return total

    def square(mat: list[int]) -> list[int]:
        return [times(mat, mat[n]) for n in range(32)]

    odd = [0xEDB88320] + [1 << n for n in range(31)]  # the operator for one zero bit
    even = square(odd)  # two zero bits
    odd = square(even)  # four zero bits
    while True:  # apply len2 zero bytes to crc1
        even = square(odd)
        if len2 & 1:
            crc1 = times(even, crc1)
        len2 >>= 1
        if not len2:
            break
        odd = square(even)
        if len2 & 1:
            crc1 = times(odd, crc1)
        len2 >>= 1
        if not len2:
            break
    return crc1 ^ crc2


def _zip64_member(name: str, data: bytes, crc: int, size: int) -> bytes:
    """A whole zip archive with one deflated member of ``size`` bytes, its sizes in ZIP64 extra fields."""
    raw_name = name.encode()
    local_extra = struct.pack("<HHQQ", 0x0001, 16, size, len(data))
    local = struct.pack("<IHHHHHIIIHH", 0x04034B50, 45, 0, 8, 0, 0x21, crc, 0xFFFFFFFF, 0xFFFFFFFF, len(raw_name), 20)
    central_extra = struct.pack("<HHQQ", 0x0001, 16, size, len(data))
    central = struct.pack(
        "<IHHHHHHIIIHHHHHII",
        *(0x02014B50, 45, 45, 0, 8, 0, 0x21, crc, 0xFFFFFFFF, 0xFFFFFFFF, len(raw_name), 20, 0, 0, 0, 0, 0),
    )
    body = local + raw_name + local_extra + data
    directory = central + raw_name + central_extra
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, 1, 1, len(directory), len(body), 0)
    return body + directory + end


@functools.cache
def _bomb() -> bytes:
    """One member ``scan.dcm`` inflating to 8 GiB of zeros, about 8 MB compressed, built in well under a second:
    one fully flushed deflate block of 16 MiB of zeros repeated (each flush leaves no back-reference to the one
    before), then an empty final block; the CRC-32 of the whole member combined from the chunk's."""
    compressor = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = compressor.compress(bytes(BOMB_CHUNK)) + compressor.flush(zlib.Z_FULL_FLUSH)
    final = zlib.compressobj(9, zlib.DEFLATED, -15).flush(zlib.Z_FINISH)
    crc, length = zlib.crc32(bytes(BOMB_CHUNK)), BOMB_CHUNK
    while length < BOMB_BYTES:
        crc, length = _crc32_combine(crc, crc, length), 2 * length
    return _zip64_member("scan.dcm", block * (BOMB_BYTES // BOMB_CHUNK) + final, crc, BOMB_BYTES)


def malicious_zip(kind: str) -> bytes:
    """A zip meant to hurt: "traversal" (members ``../evil.dcm`` and ``a/../../evil.dcm``), "absolute"
    (``/tmp/evil.dcm``), each beside an ordinary member, or "bomb" (8 GiB from about 8 MB, cached)."""
    if kind == "bomb":
        return _bomb()
    names = {"traversal": ["../evil.dcm", "a/../../evil.dcm"], "absolute": ["/tmp/evil.dcm"]}[kind]
    content = encode(_tiny_slice(0))
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr(zipfile.ZipInfo("series/IM00000.dcm"), content)
        for name in names:
            z.writestr(zipfile.ZipInfo(name), content)
    return buffer.getvalue()


def _tiny_slice(n: int, size: int = 8) -> Dataset:
    """An 8×8 axial CT slice at z = n mm; SOP instance UID ``MANY_UID_ROOT`` + n in 6 digits and position written
    with fixed widths so copies can be made by patching bytes."""
    ds = new_file_dataset(CTImageStorage, ExplicitVRLittleEndian, f"{MANY_UID_ROOT}{n:06d}")
    ds.PatientName, ds.PatientID, ds.StudyDate, ds.StudyTime = "", "", "", ""
    ds.ReferringPhysicianName, ds.StudyID, ds.AccessionNumber = "", "", ""
    ds.StudyInstanceUID, ds.SeriesInstanceUID = "1.2.826.0.1.3680043.99.7.1", "1.2.826.0.1.3680043.99.7.2"
    ds.FrameOfReferenceUID, ds.Modality, ds.SeriesNumber = "1.2.826.0.1.3680043.99.7.3", "CT", 1
    ds.ImageType, ds.InstanceNumber = ["ORIGINAL", "PRIMARY", "AXIAL"], f"{n:06d}"
    ds.ImagePositionPatient = ["-10", "-10", f"{n:06d}"]
    ds.ImageOrientationPatient, ds.PixelSpacing, ds.SliceThickness = [1, 0, 0, 0, 1, 0], [1, 1], 1
    ds.SamplesPerPixel, ds.PhotometricInterpretation, ds.Rows, ds.Columns = 1, "MONOCHROME2", size, size
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
    ds.RescaleSlope, ds.RescaleIntercept = 1, 0
    ds.PixelData = np.arange(size * size, dtype="<i2").tobytes()
    return ds


@functools.cache
def many_files_zip(count: int = 20_000) -> bytes:
    """A zip of ``count`` 8×8 slices of one series, 1 mm apart (a valid 8×8×count stack), made fast by patching
    the SOP instance UID, instance number and z position of one encoded slice."""
    template = encode(_tiny_slice(0))
    uid, z = f"{MANY_UID_ROOT}000000".encode(), b"-10\\-10\\000000"
    number = b"IS\x06\x00000000"  # InstanceNumber's explicit-VR element: VR, length 6, value
    assert template.count(uid) == 2 and template.count(z) == 1 and template.count(number) == 1, "template changed"
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as archive:
        for n in range(count):
            digits = f"{n:06d}".encode()
            data = template.replace(uid, uid[:-6] + digits).replace(z, z[:-6] + digits)
            archive.writestr(f"many/IM{n:06d}.dcm", data.replace(number, number[:-6] + digits))
    return buffer.getvalue()


def _record(kind: str, **elements: object) -> Dataset:
    record = Dataset()
    record.OffsetOfTheNextDirectoryRecord = 0
    record.RecordInUseFlag = 0xFFFF
    record.OffsetOfReferencedLowerLevelDirectoryEntity = 0
    record.DirectoryRecordType = kind
    for keyword, value in elements.items():
        setattr(record, keyword, value)
    return record


def dicomdir_outside(folder: Path, target: Seq[str] = ("..", "..", "etc", "passwd")) -> Path:
    """Write ``folder/DICOMDIR``: PATIENT → STUDY → SERIES → IMAGE whose ReferencedFileID is ``target`` (outside
    the folder). Offsets are real: written once, positions read back, written again."""
    ds = new_file_dataset(MediaStorageDirectoryStorage, ExplicitVRLittleEndian)
    del ds.SOPClassUID, ds.SOPInstanceUID
    ds.FileSetID = "STEREOTAX"
    image = _record("IMAGE", ReferencedSOPClassUIDInFile=CTImageStorage, InstanceNumber=1)
    image.ReferencedSOPInstanceUIDInFile = generate_uid()
    image.ReferencedTransferSyntaxUIDInFile = ExplicitVRLittleEndian
    image["ReferencedFileID"] = DataElement(0x00041500, "CS", list(target), validation_mode=config.IGNORE)
    records = [
        _record("PATIENT", PatientID="ANON", PatientName=""),
        _record("STUDY", StudyDate="", StudyTime="", StudyID="", AccessionNumber="", StudyInstanceUID=generate_uid()),
        _record("SERIES", Modality="CT", SeriesInstanceUID=generate_uid(), SeriesNumber=1),
        image,
    ]
    ds.OffsetOfTheFirstDirectoryRecordOfTheRootDirectoryEntity = 0
    ds.OffsetOfTheLastDirectoryRecordOfTheRootDirectoryEntity = 0
    ds.FileSetConsistencyFlag = 0
    ds.DirectoryRecordSequence = Sequence(records)
    path = folder / "DICOMDIR"
    folder.mkdir(parents=True, exist_ok=True)
    with config.disable_value_validation():
        path.write_bytes(encode(ds))
        tells = [int(r.seq_item_tell) for r in dcmread(path).DirectoryRecordSequence]
        ds.OffsetOfTheFirstDirectoryRecordOfTheRootDirectoryEntity = tells[0]
        ds.OffsetOfTheLastDirectoryRecordOfTheRootDirectoryEntity = tells[0]
        for parent, child in zip(records, tells[1:], strict=False):
            parent.OffsetOfReferencedLowerLevelDirectoryEntity = child
        path.write_bytes(encode(ds))
    return path
