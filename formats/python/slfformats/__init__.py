"""Readers and writers for the shadow light field pipeline's files.

    from slfformats import read_samples, write_samples, read_raydb_header
    from slfformats import read_receivers, write_receivers   # needs OpenEXR

The specs are formats/SAMPLES.md, formats/RAYDB.md and formats/RECEIVERS.md
in the project; this package is written from them and checked against the
C++ tools' files (formats/python/tests).
"""

from .errors import FormatError
from .light import Light, warp_to_light, same_light, encode_light_block, decode_light_block
from .samples import (SAMPLE_DTYPE, UNOCCLUDED, SampleFile, empty_records, read_samples, write_samples)
from .raydb import RayDbHeader, read_raydb_header
from .receivers import Receivers, read_receivers, write_receivers, read_exr_channels, write_exr_channels

__all__ = ["FormatError", "Light", "warp_to_light", "same_light", "encode_light_block", "decode_light_block",
           "SAMPLE_DTYPE", "UNOCCLUDED", "SampleFile", "empty_records", "read_samples", "write_samples",
           "RayDbHeader", "read_raydb_header", "Receivers", "read_receivers", "write_receivers",
           "read_exr_channels", "write_exr_channels"]
__version__ = "1.0.0"
