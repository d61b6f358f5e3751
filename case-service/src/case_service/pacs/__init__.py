"""The PACS client over DICOMweb: QIDO-RS search of studies and their series, WADO-RS retrieval of series to files.
Synchronous (``requests`` through ``dicomweb-client``): the callers run these functions in a worker thread or a job.

What a PACS answers is identifying (patient names and ids, accession numbers, dates, UIDs). It is returned to the
caller and never logged: log lines and error messages name the PACS host, HTTP statuses and counts only, and the
errors are raised without the ``requests`` exception chained (its message holds the request URL with the query's
values). ``dicomweb-client`` logs UIDs and each request's URL at INFO and DEBUG, urllib3 each request's URL at DEBUG,
and ``retrying`` (under ``dicomweb-client``) a traceback per failed request: those loggers are held at WARNING.

Retrieval asks for any transfer syntax (``transfer-syntax=*``): the PACS sends each instance as stored, so a
compressed study arrives compressed and is decoded by the importer. (The DICOMweb default, Explicit VR Little Endian,
makes Orthanc transcode, which its Debian build cannot do for JPEG 2000: it answers 500.)
"""

from .retrieve import retrieve
from .search import search

__all__ = ["retrieve", "search"]
