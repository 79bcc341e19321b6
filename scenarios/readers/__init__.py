"""Readers of real sensor metadata: each turns a vendor product into pbcal's ImageModel.

One module per product (``pleiades``, ``spot5``, ``spot6``, ``worldview``); each returns a
``MetadataImage``: the ImageModel (a parameter-free ``MetadataPlatform`` and a
``LookAngleInterior`` or focal-plane interior), the conversions between the vendor's pixel
convention and pbcal's (0-based, integers at pixel centres), the time scale, and the
independent truth the product carries (vendor RPC, frame corners).

What the readers share is in ``metadata`` (TimeScale, sampled_ephemeris,
check_coverage, single_array_camera, MetadataImage); ``read_product`` dispatches on the
file's root element.
"""

from ..xmldoc import XmlDoc
from .pleiades import read_pleiades
from .spot5 import read_spot5
from .spot6 import read_spot6
from .worldview import read_worldview


def read_product(path):
    """Dispatch on the file's root element: Pleiades DIMAP v1, SPOT5 DIMAP, SPOT6 DIMAP v2,
    DigitalGlobe ISD XML."""
    doc = XmlDoc(path)
    tag = doc.root.tag
    if tag == "PHR_Dimap_Document":
        return read_pleiades(path)
    if tag == "Dimap_Document":
        profile = doc.root.findtext("Metadata_Id/METADATA_PROFILE") or ""
        if profile.startswith("SPOTSCENE"):
            return read_spot5(path)
        return read_spot6(path)
    if tag == "isd":
        return read_worldview(path)
    raise ValueError(f"{path}: unknown product (root element <{tag}>)")
