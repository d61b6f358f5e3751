"""Enhanced (multi-frame) CT/MR images from a ``SeriesSpec``, with their geometry in functional groups, and an
X-Ray Radiation Dose SR (a non-image object that arrives in the same study as the images)."""

from __future__ import annotations

import random
from typing import Any

import numpy as np
from dicomgen_spec import UNCOMPRESSED, SeriesSpec, new_file_dataset, raw_frame, slice_position, stored_values
from pydicom.dataset import Dataset, FileDataset
from pydicom.sequence import Sequence
from pydicom.tag import Tag
from pydicom.uid import (
    EnhancedCTImageStorage,
    EnhancedMRImageStorage,
    ExplicitVRBigEndian,
    ExplicitVRLittleEndian,
    XRayRadiationDoseSRStorage,
    generate_uid,
)


def _file(sop_class: str, transfer_syntax: str) -> FileDataset:
    ds = new_file_dataset(sop_class, transfer_syntax)
    ds.PatientName, ds.PatientID, ds.PatientBirthDate, ds.PatientSex = "", "", "", ""
    ds.StudyDate, ds.StudyTime, ds.ReferringPhysicianName, ds.StudyID, ds.AccessionNumber = "", "", "", "", ""
    ds.StudyInstanceUID, ds.SeriesInstanceUID, ds.SeriesNumber, ds.InstanceNumber = generate_uid(), generate_uid(), 1, 1
    return ds


def _item(**elements: Any) -> Dataset:
    item = Dataset()
    for keyword, value in elements.items():
        setattr(item, keyword, value)
    return item


def _transformation(spec: SeriesSpec, k: int) -> Sequence:
    return Sequence([_item(RescaleSlope=spec.slope(k), RescaleIntercept=spec.intercept(k), RescaleType="US")])


def _shared_groups(spec: SeriesSpec) -> Dataset:
    shared = _item(
        PixelMeasuresSequence=Sequence(
            [_item(PixelSpacing=list(spec.pixel_spacing), SliceThickness=abs(spec.slice_step_mm))]
        ),
        PlaneOrientationSequence=Sequence([_item(ImageOrientationPatient=[round(x, 8) for x in spec.orientation])]),
    )
    if not isinstance(spec.rescale_slope, list) and not isinstance(spec.rescale_intercept, list):
        shared.PixelValueTransformationSequence = _transformation(spec, 0)
    return shared


def _frame_groups(spec: SeriesSpec, k: int, t: int) -> Dataset:
    content = _item(StackID="1", InStackPositionNumber=k + 1)
    if spec.temporal_positions > 1:
        content.TemporalPositionIndex = t + 1
        content.DimensionIndexValues = [t + 1, k + 1]
    else:
        content.DimensionIndexValues = [k + 1]
    frame = _item(
        FrameContentSequence=Sequence([content]),
        PlanePositionSequence=Sequence(
            [_item(ImagePositionPatient=[round(float(x), 6) for x in slice_position(spec, k)])]
        ),
    )
    if isinstance(spec.rescale_slope, list) or isinstance(spec.rescale_intercept, list):
        frame.PixelValueTransformationSequence = _transformation(spec, k)
    return frame


def _dimensions(ds: Dataset, spec: SeriesSpec) -> None:
    organisation = generate_uid()
    ds.DimensionOrganizationSequence = Sequence([_item(DimensionOrganizationUID=organisation)])
    pointers = ([Tag("TemporalPositionIndex")] if spec.temporal_positions > 1 else []) + [Tag("InStackPositionNumber")]
    ds.DimensionIndexSequence = Sequence(
        [
            _item(
                DimensionOrganizationUID=organisation,
                DimensionIndexPointer=pointer,
                FunctionalGroupPointer=Tag("FrameContentSequence"),
            )
            for pointer in pointers
        ]
    )


def enhanced_multiframe(spec: SeriesSpec) -> Dataset:
    """One Enhanced CT (or MR) Image Storage object holding the spec's stack (all temporal positions), frames in
    stacking order or shuffled; geometry and rescale only in the functional groups; missing slices left out."""
    sop = EnhancedMRImageStorage if spec.modality == "MR" else EnhancedCTImageStorage
    ds = _file(sop, spec.transfer_syntax)
    ds.Modality, ds.SeriesDescription = spec.modality, spec.series_description
    ds.ImageType = list(spec.image_type) + ["NONE"] * (4 - len(spec.image_type))
    ds.FrameOfReferenceUID, ds.PositionReferenceIndicator = spec.frame_of_reference_uid or generate_uid(), ""
    ds.ContentQualification, ds.BurnedInAnnotation = "PRODUCT", spec.burned_in_annotation or "NO"
    order = [(t, k) for t in range(spec.temporal_positions) for k in range(spec.slices) if k not in spec.missing]
    if spec.shuffle:
        random.Random(spec.seed).shuffle(order)
    ds.SharedFunctionalGroupsSequence = Sequence([_shared_groups(spec)])
    ds.PerFrameFunctionalGroupsSequence = Sequence([_frame_groups(spec, k, t) for t, k in order])
    _dimensions(ds, spec)
    ds.NumberOfFrames = len(order)
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, spec.photometric
    ds.Rows, ds.Columns = spec.rows, spec.cols
    ds.BitsAllocated, ds.BitsStored, ds.HighBit = spec.bits_allocated(), spec.bits, spec.bits - 1
    ds.PixelRepresentation = 1 if spec.signed else 0
    frames = np.stack([raw_frame(spec, stored_values(spec, t), k) for t, k in order])
    if spec.transfer_syntax not in UNCOMPRESSED:
        ds.compress(spec.transfer_syntax, frames, generate_instance_uid=False)
    else:
        wire = frames.dtype.newbyteorder(">" if spec.transfer_syntax == ExplicitVRBigEndian else "<")
        ds.PixelData = frames.astype(wire).tobytes()
        ds["PixelData"].VR = "OW" if spec.bits_allocated() == 16 else "OB"
    return ds


def dose_sr() -> Dataset:
    """An X-Ray Radiation Dose SR: a structured report with no pixel data, modality SR."""
    ds = _file(XRayRadiationDoseSRStorage, ExplicitVRLittleEndian)
    ds.Modality, ds.SeriesDescription = "SR", "Dose Report"
    ds.ValueType, ds.ContinuityOfContent = "CONTAINER", "SEPARATE"
    ds.CompletionFlag, ds.VerificationFlag = "COMPLETE", "UNVERIFIED"
    ds.ContentDate, ds.ContentTime = "", ""
    ds.ConceptNameCodeSequence = Sequence(
        [_item(CodeValue="113701", CodingSchemeDesignator="DCM", CodeMeaning="X-Ray Radiation Dose Report")]
    )
    ds.ContentSequence = Sequence(
        [
            _item(
                RelationshipType="CONTAINS",
                ValueType="TEXT",
                ConceptNameCodeSequence=Sequence(
                    [_item(CodeValue="121106", CodingSchemeDesignator="DCM", CodeMeaning="Comment")]
                ),
                TextValue="synthetic dose report",
            )
        ]
    )
    return ds
