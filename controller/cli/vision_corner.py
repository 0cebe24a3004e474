"""``cellctl vision teach-corner`` and ``cellctl vision find-corner``.

Image files are read here (cv2.imread, colour kept as BGR and converted by
the matcher's documented rule); vision/ itself does no file I/O.
"""

from __future__ import annotations

import logging
import sys
import time

import cv2
import numpy as np

from controller.cli.common import floats, print_json, read_image
from cellctl.errors import CellError, ImageError

log = logging.getLogger(__name__)


def _read(path: str) -> np.ndarray:
    # the message says what the file is, without its name (the caller prints it once);
    # OpenCV's own messages are kept off the terminal
    return read_image(path)


def register(sub) -> None:
    from vision.corner import DEFAULT_MIN_SCORE, POLARITIES
    p = sub.add_parser("teach-corner", help="teach a DP corner model from one training image")
    p.add_argument("image", metavar="IMAGE",
                   help="the training image (PNG, TIFF, JPEG...; gray or colour, 8 or 16 bit)")
    p.add_argument("--corner", required=True, metavar="X,Y",
                   help="the corner (reference point), pixels, x right, y down")
    p.add_argument("--shape-roi", required=True, metavar="X0,Y0,X1,Y1",
                   help="region of the corner's edges (x1, y1 exclusive)")
    p.add_argument("--surface-roi", metavar="X0,Y0,X1,Y1",
                   help="the plate's texture-less interior near the corner (default: derived)")
    p.add_argument("--polarity", choices=POLARITIES, default="ignore_local_polarity",
                   help="default ignore_local_polarity: the plate may be brighter than one film and "
                        "darker than another along its edges")
    p.add_argument("--lambda", dest="lambda_", type=float, default=None,
                   help="shape weight: U = F * S at 0.5 (default), F alone at 1 "
                        "(see docs/CORNER_MATCHER.md)")
    p.add_argument("--mask", metavar="IMAGE",
                   help="image of the training image's size: edges are taken only where it is nonzero")
    p.add_argument("--exclude", action="append", default=[], metavar="X0,Y0,X1,Y1",
                   help="ignore the edges in this rectangle (repeatable)")
    p.add_argument("--show", metavar="FILE.png",
                   help="write the training image with the model's points and surface region drawn")
    p.add_argument("--every-edge", action="store_true",
                   help="keep every edge of the shape ROI as the template (the first release's model) "
                        "instead of the corner's two arms; without it a corner whose two arms are not "
                        "found is refused")
    p.add_argument("-o", "--output", required=True, metavar="MODEL")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_teach)

    p = sub.add_parser("find-corner", help="find a taught corner in images")
    p.add_argument("model", metavar="MODEL",
                   help="the corner model (.npz) written by teach-corner or cellctl calibrate")
    p.add_argument("images", metavar="IMAGE", nargs="+",
                   help="one or more images to search; one result line each (an unreadable "
                        "image is an error line and the batch goes on, exit 1)")
    p.add_argument("--angle-range", default="-10,10", metavar="A0,A1",
                   help="degrees, x right, y down, positive turns +x toward +y (default -10,10; "
                        "-180,180 = full circle)")
    p.add_argument("--min-score", type=float, default=None,
                   help=f"hybrid score threshold in [0, 1] (default {DEFAULT_MIN_SCORE}, the documented "
                        "operating point; 0 always reports the best candidate)")
    p.add_argument("--max-matches", type=int, default=1)
    p.add_argument("--json", action="store_true", help="one JSON object per image per line")
    p.set_defaults(func=_find)


def _teach(args) -> int:
    from vision.corner import teach_corner
    from vision.corner.show import draw_model
    from vision.model_io import save_corner_model
    img = _read(args.image)
    corner = floats(args.corner, 2, "--corner")
    shape_roi = floats(args.shape_roi, 4, "--shape-roi")
    surface_roi = floats(args.surface_roi, 4, "--surface-roi") if args.surface_roi else None
    mask = _read(args.mask) if args.mask else None
    exclude = [floats(r, 4, "--exclude") for r in args.exclude]
    model = teach_corner(img, corner, shape_roi, surface_roi, polarity=args.polarity,
                         lambda_=args.lambda_, mask=mask, exclude=exclude, arms=not args.every_edge)
    ti = model.teach_info
    if not args.every_edge and ti.get("kind") == "edges" and ti.get("arms_missing"):
        # every edge of a square ROI centred on a plate corner is mostly background that the
        # next image does not have: such a model finds nothing; say so instead of writing it
        raise ImageError(f"no two straight arms through the corner at {corner[0]:.1f},{corner[1]:.1f}: "
                         "one of the plate's edges is too faint or broken in this image (what lies "
                         "outside it may match the plate's level); teach on another image, say which "
                         "edges belong with --mask IMAGE or --exclude X0,Y0,X1,Y1, or keep every edge "
                         "of the ROI with --every-edge; no model written")
    save_corner_model(args.output, model)
    info = {"model": args.output, "kind": ti.get("kind"), "points": int(len(model.points_xy)),
            "radius_px": round(model.radius_px, 1),
            "edge_points": ti.get("edge_points"), "kept": ti.get("kept"), "dropped": ti.get("dropped"),
            "surface_roi": [round(float(v) + c, 1) for v, c in zip(model.surface_rect, corner * 2)],
            "warnings": ti.get("warnings", [])}
    for k in ("arm_px", "arms_deg", "arm_angle_deg", "arm_ext_px", "corner_offset_px", "edge_sigma_px",
              "interior_px", "noise_sigma", "band_ratios"):
        if k in ti:
            info[k] = ti[k]
    if args.show:
        if not cv2.imwrite(args.show, draw_model(model, img)):
            raise ImageError(f"{args.show}: cannot write the picture (check the folder and the .png name)")
        info["show"] = args.show
    if args.json:
        print_json(info)
        return 0
    if info["kind"] == "arms":
        print(f"taught a corner: arms {ti['arm_px'][0]:.0f} and {ti['arm_px'][1]:.0f} px at "
              f"{ti['arms_deg'][0]:.2f} and {ti['arms_deg'][1]:.2f} deg ({ti['arm_angle_deg']:.2f} deg "
              f"between them), running on {ti['arm_ext_px'][0]:.0f} / {ti['arm_ext_px'][1]:.0f} px "
              f"beyond the ROI")
        print(f"  edge points in the shape ROI: {ti['kept']} on the arms kept, {ti['dropped']} dropped; "
              f"{info['points']} template points")
        print(f"  plate interior from {ti['interior_px'][0]:.1f} to {ti['interior_px'][1]:.0f} px inside the "
              f"arms (edge blur sigma {ti['edge_sigma_px']:.1f} px, sensor noise {ti['noise_sigma']:.2f} gray)")
    else:
        print(f"taught {info['points']} edge points (radius {info['radius_px']} px): not a two-arm corner")
    for w in info["warnings"]:
        print(f"  warning: {w}")
    print(f"  -> {args.output}" + (f", picture {args.show}" if args.show else ""))
    return 0


def _find(args) -> int:
    from vision.corner import DEFAULT_MIN_SCORE, find_corners
    from vision.model_io import load_corner_model
    model = load_corner_model(args.model)
    a0, a1 = floats(args.angle_range, 2, "--angle-range")
    min_score = DEFAULT_MIN_SCORE if args.min_score is None else args.min_score
    failed = 0
    for path in args.images:
        rec = {"image": path, "found": False, "x": None, "y": None, "angle_deg": None,
               "score": None, "ms": None}
        try:
            img = _read(path)
            t0 = time.perf_counter()
            matches = find_corners(model, img, angle_range_deg=(a0, a1), min_score=min_score,
                                   max_matches=max(1, args.max_matches))
            ms = (time.perf_counter() - t0) * 1000.0
            if matches:
                m = matches[0]
                rec.update(found=True, x=round(m.x, 3), y=round(m.y, 3),
                           angle_deg=round(m.angle_deg, 4), score=round(m.score, 4))
                if args.max_matches > 1:
                    rec["matches"] = [{"x": round(q.x, 3), "y": round(q.y, 3),
                                       "angle_deg": round(q.angle_deg, 4), "score": round(q.score, 4)}
                                      for q in matches]
            rec["ms"] = round(ms, 2)
        except CellError as exc:
            failed += 1
            rec["error"] = str(exc)
        if args.json:
            print_json(rec)
        elif "error" in rec:
            print(f"{path}: error: {rec['error']}", file=sys.stderr)
        elif rec["found"]:
            print(f"{path}: x={rec['x']:.2f} y={rec['y']:.2f} angle={rec['angle_deg']:.3f} deg "
                  f"score={rec['score']:.3f} ({rec['ms']:.0f} ms)")
        else:
            print(f"{path}: not found ({rec['ms']:.0f} ms)")
    return 1 if failed else 0
