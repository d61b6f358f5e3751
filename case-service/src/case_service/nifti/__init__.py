"""NIfTI-1/NIfTI-2 import: header checks, geometry, voxel reading and de-identified writing."""
