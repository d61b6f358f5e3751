"""DICOM import: files and zips scanned, grouped into series, each image series stacked into one volume, nothing
identifying kept."""
