"""Drip-chamber vision core (seed 000): template teach, locate, layer judge.

Pure numpy/OpenCV, no I/O.  Public API::

    model = teach_drip(image_bgr, grasp_xy, angle_deg, roi=None, **params)
    result = judge_drip(model, image_bgr, judge="intersection" | "paper")
    for part in pick_order(result): ...

Model files: ``model.to_arrays()`` / ``DripModel.from_arrays(arrays, meta)`` for
:mod:`vision.model_io` (kind ``"drip"``).
"""

from vision.drip.api import DEFAULT_JUDGE, DripPart, DripResult, judge_drip, pick_order
from vision.drip.model import DEFAULT_PARAMS, MODEL_KIND, PARAM_RANGES, DripModel
from vision.drip.preprocess import BACKLIGHT_WEIGHTS_RGB, PAPER_WEIGHTS_RGB, max_matches, to_gray
from vision.drip.teach import teach_drip

__all__ = ["BACKLIGHT_WEIGHTS_RGB", "DEFAULT_JUDGE", "DEFAULT_PARAMS", "MODEL_KIND", "PAPER_WEIGHTS_RGB",
           "PARAM_RANGES", "DripModel",
           "DripPart", "DripResult", "judge_drip", "max_matches", "pick_order", "teach_drip",
           "to_gray"]
