"""Which DICOM storage classes hold image volumes Stereotax can stack, and which are something else."""

from __future__ import annotations

# Cross-sectional image storage classes (single-frame and enhanced/legacy-converted multi-frame).
VOLUME_CLASSES = {
    "1.2.840.10008.5.1.4.1.1.2": "CT Image",
    "1.2.840.10008.5.1.4.1.1.2.1": "Enhanced CT Image",
    "1.2.840.10008.5.1.4.1.1.2.2": "Legacy Converted Enhanced CT Image",
    "1.2.840.10008.5.1.4.1.1.4": "MR Image",
    "1.2.840.10008.5.1.4.1.1.4.1": "Enhanced MR Image",
    "1.2.840.10008.5.1.4.1.1.4.4": "Legacy Converted Enhanced MR Image",
    "1.2.840.10008.5.1.4.1.1.128": "PET Image",
    "1.2.840.10008.5.1.4.1.1.128.1": "Legacy Converted Enhanced PET Image",
    "1.2.840.10008.5.1.4.1.1.130": "Enhanced PET Image",
    "1.2.840.10008.5.1.4.1.1.20": "Nuclear Medicine Image",
}
SECONDARY_CAPTURE_PREFIX = "1.2.840.10008.5.1.4.1.1.7"  # .7 and the multi-frame .7.1-.7.4
DICOMDIR_CLASS = "1.2.840.10008.1.3.10"  # Media Storage Directory
# Image classes that are pictures, not volumes (projection radiography, ultrasound, angiography, endoscopy…).
PICTURE_PREFIXES = (
    "1.2.840.10008.5.1.4.1.1.1",  # CR, DX, mammography, intra-oral
    "1.2.840.10008.5.1.4.1.1.3",  # ultrasound multi-frame
    "1.2.840.10008.5.1.4.1.1.6",  # ultrasound
    "1.2.840.10008.5.1.4.1.1.12",  # X-ray angiography, fluoroscopy
    "1.2.840.10008.5.1.4.1.1.77",  # visible light
    "1.2.840.10008.5.1.4.1.1.13",  # breast tomosynthesis, X-ray 3D
)
NON_IMAGE_PREFIXES = {
    "1.2.840.10008.5.1.4.1.1.88": "structured report",
    "1.2.840.10008.5.1.4.1.1.11": "presentation state",
    "1.2.840.10008.5.1.4.1.1.481": "RT object",
    "1.2.840.10008.5.1.4.1.1.66": "raw data, registration, segmentation or fiducials",
    "1.2.840.10008.5.1.4.1.1.9": "waveform",
    "1.2.840.10008.5.1.4.1.1.104": "encapsulated document",
    "1.2.840.10008.5.1.4.1.1.4.2": "MR spectroscopy",
    "1.2.840.10008.5.1.4.1.1.4.3": "colour MR image",
    "1.2.840.10008.5.1.4.1.1.67": "real world value map",
    "1.2.840.10008.5.1.4.1.1.68": "surface",
}
MODALITIES = {"CT": "CT", "MR": "MR", "PT": "PET"}


def kind(sop_class: str) -> tuple[str, str]:
    """(category, name): category is volume, secondary_capture, dicomdir, picture or non_image."""
    if sop_class in VOLUME_CLASSES:
        return "volume", VOLUME_CLASSES[sop_class]
    if sop_class == DICOMDIR_CLASS:
        return "dicomdir", "DICOMDIR"
    if sop_class.startswith(SECONDARY_CAPTURE_PREFIX + ".") or sop_class == SECONDARY_CAPTURE_PREFIX:
        return "secondary_capture", "secondary capture"
    for prefix, name in sorted(NON_IMAGE_PREFIXES.items(), key=lambda kv: -len(kv[0])):
        if sop_class == prefix or sop_class.startswith(prefix + "."):
            return "non_image", name
    for prefix in PICTURE_PREFIXES:
        if sop_class == prefix or sop_class.startswith(prefix + "."):
            return "picture", "projection or video image"
    return "non_image", "an object that is not a cross-sectional image"
