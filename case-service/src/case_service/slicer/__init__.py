"""What 3D Slicer saves, read into the project's records: NRRD volumes (``.nrrd``, and ``.nhdr`` with its detached
data), checked before anything is allocated and stored through the importer every volume takes."""
