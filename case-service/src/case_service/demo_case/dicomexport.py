"""The demo CT also as a DICOM series (one file per axial slice, int16 with the rescale of the NIfTI), so a user
can try the DICOM import at once: ``stereotax import .stereotax/demo/dicom-ct``. Synthetic, with no identifying
value; the geometry is the NIfTI's, written as DICOM patient coordinates (LPS)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import nibabel as nib
import numpy as np
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid

RAS_TO_LPS = np.diag([-1.0, -1.0, 1.0, 1.0])


def export_ct(nifti: Path, folder: Path) -> list[Path]:
    """Write ``nifti`` (a 3D int16 CT) as a CT Image Storage series in ``folder``; returns the files."""
    img: Any = nib.load(nifti)
    proxy = img.dataobj
    data = np.asarray(proxy.get_unscaled()).astype(np.int16)  # the stored values; the rescale carries the HU
    slope, inter = float(proxy.slope), float(proxy.inter)
    lps = RAS_TO_LPS @ img.affine
    row, col = lps[:3, 0], lps[:3, 1]
    study, series, frame = generate_uid(), generate_uid(), generate_uid()
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for k in range(data.shape[2]):
        ds = ct_slice(data[:, :, k].T, k, (study, series, frame))
        ds.ImageOrientationPatient = [*(row / np.linalg.norm(row)), *(col / np.linalg.norm(col))]
        ds.PixelSpacing = [float(np.linalg.norm(col)), float(np.linalg.norm(row))]
        ds.ImagePositionPatient = [float(v) for v in (lps @ [0, 0, k, 1])[:3]]
        ds.SliceThickness = float(np.linalg.norm(lps[:3, 2]))
        ds.RescaleSlope, ds.RescaleIntercept, ds.RescaleType = slope, inter, "HU"
        path = folder / f"CT{k + 1:04d}.dcm"
        ds.save_as(path, enforce_file_format=True)
        out.append(path)
    return out


def ct_slice(pixels: np.ndarray, k: int, uids: tuple[str, str, str]) -> Dataset:
    """Slice ``k`` (rows × columns int16) of a synthetic CT series (study, series, frame of reference UIDs); the
    caller sets its geometry and rescale."""
    ds = Dataset()
    ds.file_meta = FileMetaDataset()
    ds.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds.file_meta.MediaStorageSOPClassUID = ds.SOPClassUID = CTImageStorage
    ds.file_meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID = generate_uid()
    ds.StudyInstanceUID, ds.SeriesInstanceUID, ds.FrameOfReferenceUID = uids
    ds.Modality, ds.PatientName, ds.PatientID = "CT", "Demo^Synthetic", "STEREOTAX-DEMO"
    ds.ImageType, ds.InstanceNumber, ds.SeriesNumber = ["ORIGINAL", "PRIMARY", "AXIAL"], k + 1, 2
    ds.Rows, ds.Columns = pixels.shape
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
    ds.PixelData = np.ascontiguousarray(pixels).tobytes()
    return ds
