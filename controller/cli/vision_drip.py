"""``cellctl vision teach-drip`` and ``judge-drip`` (the drip-chamber vision core).

Contract (issues 4, 15)::

    cellctl vision teach-drip IMAGE --grasp X,Y --angle DEG [--roi X0,Y0,X1,Y1]
        [--show FILE.png] [--weights R,G,B] [--param NAME=VALUE ...] -o MODEL [--json]
    cellctl vision judge-drip MODEL IMAGE... [--json] [--judge intersection|paper]

``--grasp`` is the centre of the larger chamber; ``--angle`` the axis from the
smaller chamber to the larger one (x right, y down, positive turns +x toward
+y).  ``teach-drip`` prints what it measured (chamber lengths and widths, their
size ratio, the neck, the tubes, the part's area S_unit) and, with ``--show``,
writes a picture of the taught template over the training image.  With
``--json`` judge-drip writes one line per image: ``{"image", "parts": [{"x",
"y", "angle_deg", "layer", "score", "overlap_score", "scrap", "reason"}], "ms",
"cpu_ms"}`` (``reason``: why a part is scrap, "" otherwise; ``ms`` wall time,
``cpu_ms`` the process's CPU time for the image); an unreadable image gives a
line with ``"error"`` and the batch goes on; the exit code is 1 when any image
failed.  Image files are read by :func:`controller.cli.common.read_image` (colour
as BGR); model files go through :mod:`vision.model_io`.
"""

from __future__ import annotations

import sys
import time

import cv2
import numpy as np

from controller.cli.common import floats, print_json, read_image
from cellctl.errors import CellError, ConfigError, ImageError
from vision.model_io import load_drip_model, save_drip_model


def _read(path: str) -> np.ndarray:
    # the messages say what the file is, without its name (the caller prints it once);
    # OpenCV's own messages are kept off the terminal
    img = read_image(path)
    if img.dtype != np.uint8:
        raise ImageError(f"{img.dtype} images are not supported (8-bit expected)")
    if img.ndim == 3 and img.shape[2] == 4:
        img = np.ascontiguousarray(img[:, :, :3])
    return img


def register(sub) -> None:
    t = sub.add_parser("teach-drip", help="teach the drip-chamber template from one part")
    t.add_argument("image", metavar="IMAGE")
    t.add_argument("--grasp", required=True, metavar="X,Y",
                   help="centre of the larger chamber (px)")
    t.add_argument("--angle", required=True, type=float, metavar="DEG",
                   help="axis from the smaller to the larger chamber (x right, y down, "
                        "positive turns +x toward +y)")
    t.add_argument("--roi", default=None, metavar="X0,Y0,X1,Y1")
    t.add_argument("--show", default=None, metavar="FILE.png",
                   help="write the taught template drawn over the training image")
    t.add_argument("--weights", default=None, metavar="R,G,B",
                   help="Eq. 7 grey weights (default 1,-0.5,-0.5: the red backlight minus "
                        "the ambient light; the paper's luma is 0.299,0.587,0.114)")
    t.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a model parameter within its range (docs/DRIP.md), repeatable")
    t.add_argument("-o", "--output", required=True, metavar="MODEL")
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=_teach)
    j = sub.add_parser("judge-drip", help="locate drip chambers and judge which lie on top")
    j.add_argument("model", metavar="MODEL")
    j.add_argument("images", nargs="+", metavar="IMAGE")
    j.add_argument("--judge", choices=("intersection", "paper"), default=None,
                   help="layer judge (default: intersection, chosen by the benchmark)")
    j.add_argument("--json", action="store_true")
    j.set_defaults(func=_judge)


def _params(items) -> dict:
    out = {}
    for item in items:
        name, sep, value = str(item).partition("=")
        if not sep:
            raise ConfigError(f"--param needs NAME=VALUE, got {item!r}")
        out[name.strip()] = floats(value, 1, f"--param {name.strip()}")[0]
    return out


def _teach(args) -> int:
    from vision.drip import BACKLIGHT_WEIGHTS_RGB, teach_drip
    from vision.drip.show import draw_model
    gx, gy = floats(args.grasp, 2, "--grasp")
    roi = floats(args.roi, 4, "--roi") if args.roi else None
    weights = floats(args.weights, 3, "--weights") if args.weights else BACKLIGHT_WEIGHTS_RGB
    image = _read(args.image)
    model = teach_drip(image, (gx, gy), float(args.angle), roi=roi, weights_rgb=weights,
                       **_params(args.param))
    save_drip_model(args.output, model)
    if args.show:
        if not cv2.imwrite(args.show, draw_model(model, image)):
            raise ImageError(f"{args.show}: cannot write the picture (is it a .png path?)")
    m = model.measured
    info = {"model": args.output, "points": int(len(model.levels[0]["pts"])),
            "length_px": model.length_px, "width_px": model.width_px, "measured": m,
            "color": model.color, "show": args.show}
    if args.json:
        print_json(info)
    else:
        tw, tl = m["tube_width_px"], m["tube_length_px"]
        print(f"taught {args.output}: {info['points']} contour points, template "
              f"{model.length_px:.0f} x {model.width_px:.0f} px between the cut lines")
        print(f"  large chamber {m['large_length_px']} x {m['large_width_px']} px, small chamber "
              f"{m['small_length_px']} x {m['small_width_px']} px, size ratio {m['size_ratio']:.2f}")
        print(f"  neck {m['neck_length_px']} px long, {m['neck_width_px']:.0f} px wide; tubes "
              f"(small, large side) {tw[0]:.0f} / {tw[1]:.0f} px wide, {tl[0]:.0f} / {tl[1]:.0f} px "
              f"long; part area S_unit {m['S_unit_px']:.0f} px")
        if args.show:
            print(f"  template drawn in {args.show}")
    return 0


def _judge(args) -> int:
    from vision.drip import DEFAULT_JUDGE, judge_drip, pick_order
    model = load_drip_model(args.model)
    judge = args.judge or DEFAULT_JUDGE
    failed = False
    for path in args.images:
        rec: dict = {"image": path}
        try:
            img = _read(path)
            t0 = time.perf_counter()
            res = judge_drip(model, img, judge=judge)
            ms = (time.perf_counter() - t0) * 1000.0
            rec["parts"] = [p.to_json() for p in res.parts]
            rec["ms"] = round(ms, 2)
            rec["cpu_ms"] = round(res.cpu_ms, 2)
            if res.flags:
                rec["flags"] = res.flags
        except CellError as exc:
            failed = True
            rec["parts"] = []
            rec["error"] = str(exc)
        if args.json:
            print_json(rec)
        elif "error" in rec:
            print(f"{path}: error: {rec['error']}", file=sys.stderr)
        else:
            order = pick_order(res)
            first = order[0] if order else None
            flags = f" [{', '.join(res.flags)}]" if res.flags else ""
            print(f"{path}: {len(res.parts)} part(s), "
                  f"{sum(p.layer == 'upper' for p in res.parts)} upper{flags}, {rec['ms']:.0f} ms"
                  + (f"; pick first ({first.x:.1f}, {first.y:.1f}) {first.angle_deg:.1f} deg"
                     if first else "; nothing to pick"))
            for p in res.parts:
                print(f"  ({p.x:8.1f}, {p.y:8.1f}) {p.angle_deg:7.2f} deg  {p.layer:5s}  "
                      f"score {p.score:.3f}  overlap {p.overlap_score:.2f}"
                      + (f"  SCRAP ({p.reason})" if p.scrap else ""))
    return 1 if failed else 0
