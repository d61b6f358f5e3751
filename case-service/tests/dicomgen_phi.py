"""Planted identifying data: a distinct marker in every text element kind a DICOM file carries (PN, LO, SH, DA, TM,
DT, UI, AE, ST, LT, private LO/UN, nested sequences), so a test can scan everything the service keeps for them."""

from __future__ import annotations

import hashlib

from pydicom.dataset import Dataset, FileDataset
from pydicom.sequence import Sequence
from pydicom.uid import UID, CTImageStorage

UID_ROOT = "1.2.826.0.1."


def _item(**elements: object) -> Dataset:
    item = Dataset()
    for keyword, value in elements.items():
        setattr(item, keyword, value)
    return item


def uid_digits(marker_prefix: str) -> str:
    """A UID component (no leading zero) that is a function of the prefix: the same for every slice."""
    return str(int.from_bytes(hashlib.sha256(marker_prefix.encode()).digest()[:6], "big") | (1 << 47))


def _names(ds: Dataset, p: str) -> list[str]:
    """Person names (PN) with three components each; returns the whole values and every component."""
    planted: list[str] = []
    for keyword, code in (
        ("PatientName", "PN"),
        ("ReferringPhysicianName", "RP"),
        ("PerformingPhysicianName", "PF"),
        ("OperatorsName", "OP"),
        ("PhysiciansOfRecord", "PR"),
        ("NameOfPhysiciansReadingStudy", "RD"),
    ):
        parts = [f"{p}{code}fam", f"{p}{code}giv", f"{p}{code}mid"]
        setattr(ds, keyword, "^".join(parts))
        planted += ["^".join(parts), *parts]
    return planted


def _strings(ds: Dataset, p: str) -> list[str]:
    """LO, SH, ST, LT and AE elements, each its own marker (SH and AE at most 16 characters)."""
    values = {
        "PatientID": f"{p}PatID",
        "IssuerOfPatientID": f"{p}Issuer",
        "InstitutionName": f"{p}Institution",
        "InstitutionalDepartmentName": f"{p}Department",
        "StudyDescription": f"{p}StudyDesc",
        "SeriesDescription": f"{p}SeriesDesc",
        "ProtocolName": f"{p}Protocol",
        "DeviceSerialNumber": f"{p}Serial",
        "PatientAddress": f"{p}Address",
        "AccessionNumber": f"{p}Acc",
        "StationName": f"{p}Station",
        "StudyID": f"{p}StudyID",
        "InstitutionAddress": f"{p}InstAddress 12 Harbour Road",
        "ImageComments": f"{p}ImageComment",
        "PatientComments": f"{p}PatientComment",
        "RetrieveAETitle": f"{p}AERET",
        "StationAETitle": f"{p}AESTN",
    }
    for keyword, value in values.items():
        setattr(ds, keyword, value)
    return list(values.values())


def _dates(ds: Dataset) -> list[str]:
    """DA, TM and DT values that occur nowhere by chance (birth date, study/series/acquisition/content)."""
    values = {
        "PatientBirthDate": "19470312",
        "StudyDate": "20110623",
        "SeriesDate": "20110624",
        "AcquisitionDate": "20110625",
        "ContentDate": "20110626",
        "StudyTime": "134729.918273",
        "SeriesTime": "134812.527364",
        "AcquisitionTime": "135001.736451",
        "ContentTime": "135102.645372",
        "AcquisitionDateTime": "20110625135001.736451",
    }
    for keyword, value in values.items():
        setattr(ds, keyword, value)
    return list(values.values())


def _uids(ds: Dataset, p: str) -> list[str]:
    """Study, series and frame-of-reference UIDs from the prefix (shared by the slices), the SOP instance UID from
    the prefix and the instance number (one per slice); the file meta follows."""
    root = UID_ROOT + uid_digits(p)
    uids = {
        "StudyInstanceUID": f"{root}.1",
        "SeriesInstanceUID": f"{root}.2",
        "FrameOfReferenceUID": f"{root}.3",
        "SOPInstanceUID": f"{root}.4.{int(ds.get('InstanceNumber', 1))}",
    }
    for keyword, value in uids.items():
        setattr(ds, keyword, value)
    if isinstance(ds, FileDataset) and ds.file_meta is not None:
        ds.file_meta.MediaStorageSOPInstanceUID = UID(uids["SOPInstanceUID"])
        ds.file_meta.SourceApplicationEntityTitle = f"{p}AESRC"
    return [*uids.values(), f"{p}AESRC"]


def _private(ds: Dataset, p: str) -> list[str]:
    """Two private creator blocks: private LO and UN values and the creators themselves."""
    planted = [f"{p}Creator A", f"{p}PrivLO", f"{p}PrivUN", f"{p}Creator B", f"{p}PrivLO2"]
    block = ds.private_block(0x0009, planted[0], create=True)
    block.add_new(0x01, "LO", planted[1])
    block.add_new(0x02, "UN", planted[2].encode())
    other = ds.private_block(0x0029, planted[3], create=True)
    other.add_new(0x10, "LO", planted[4])
    return planted


def _nested(ds: Dataset, p: str) -> list[str]:
    """Markers inside sequence items, two levels deep."""
    root = UID_ROOT + uid_digits(p)
    planted = [f"{root}.5", f"{p}ReqProc", f"{p}SPS", f"{p}ReqID", f"{p}OtherID", f"{p}NestPNfam", f"{root}.6"]
    ds.ReferencedStudySequence = Sequence(
        [_item(ReferencedSOPClassUID=CTImageStorage, ReferencedSOPInstanceUID=planted[0])]
    )
    inner = _item(ReferencedSOPClassUID=CTImageStorage, ReferencedSOPInstanceUID=planted[6])
    ds.RequestAttributesSequence = Sequence(
        [
            _item(
                RequestedProcedureDescription=planted[1],
                ScheduledProcedureStepID=planted[2],
                RequestedProcedureID=planted[3],
                ReferencedStudySequence=Sequence([inner]),
            )
        ]
    )
    ds.OtherPatientIDsSequence = Sequence([_item(PatientID=planted[4], IssuerOfPatientID=f"{p}Issuer")])
    ds.ContentCreatorName = planted[5]
    return planted


def plant_phi(ds: Dataset, marker_prefix: str) -> list[str]:
    """Fill every identifying element kind of ``ds`` with a distinct marker (``marker_prefix`` leads every text
    marker; keep it ≤ 8 characters so SH and AE values fit); returns every planted string exactly as written, and
    for person names each component too."""
    p = marker_prefix
    return _names(ds, p) + _strings(ds, p) + _dates(ds) + _uids(ds, p) + _private(ds, p) + _nested(ds, p)
