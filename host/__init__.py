"""odoscope.host: flash-image format, writer and reader, decoding and analysis on the
analyst's laptop.

Imports without amaranth or cocotb.
"""

from .curvature import curvature
from .format import FormatError, SessionHeader
from .reader import Image, read_image, scan_image

__version__ = "0.1.0"
__all__ = [
    "FormatError",
    "Image",
    "SessionHeader",
    "__version__",
    "curvature",
    "read_image",
    "scan_image",
]
