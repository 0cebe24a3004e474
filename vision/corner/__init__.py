"""Hybrid corner matcher for diffuser plates (seed 001): shape-based matching fused
with the texture-less gray-scale surface score.

Image frame everywhere: x right, y down, pixels; a positive angle turns +x toward +y.

>>> model = teach_corner(img, corner_xy=(812.0, 604.0), shape_roi=(800, 592, 1220, 1012))
>>> m = find_corner(model, other_img, angle_range_deg=(-10, 10))
"""

from vision.corner.image import to_gray
from vision.corner.model import POLARITIES, CornerModel, corner_rois
from vision.corner.teach import teach_corner
from vision.corner.search import (DEFAULT_MIN_SCORE, CornerMatch, find_corner, find_corners,
                                  surface_at)
from vision.corner.window import search_window  # noqa: F401

__all__ = ["CornerModel", "CornerMatch", "teach_corner", "find_corners", "find_corner",
           "corner_rois", "surface_at", "to_gray", "POLARITIES", "DEFAULT_MIN_SCORE"]
