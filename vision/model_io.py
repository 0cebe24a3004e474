"""Versioned model files (the one place in vision/ that touches files).

A model file is a ``.npz`` (no pickle: loaded with ``allow_pickle=False``)
holding the model's arrays plus ``__header__``: a UTF-8 JSON document with the
format name, the model ``kind``, the format ``version``, the caller's ``meta``
and a SHA-256 checksum over the arrays and the meta.  Loading a file of another
format, kind or version, or a damaged/truncated one, raises
:class:`~cellctl.errors.ModelError` naming the file.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import zipfile
from pathlib import Path

import numpy as np

from cellctl.errors import ModelError
from cellctl.filekind import describe

log = logging.getLogger(__name__)

FORMAT = "cellctl-model"
VERSION = 1
#: the commands that write each kind of model (named when a file is not one)
TEACH_COMMANDS = {"corner": "`cellctl vision teach-corner` or `cellctl calibrate`",
                  "drip": "`cellctl vision teach-drip` or `cellctl calibrate`"}


def _checksum(arrays: dict, meta: dict) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    h.update(json.dumps(meta, sort_keys=True).encode())
    return h.hexdigest()


def save_model(path, kind: str, arrays: dict, meta: dict) -> None:
    """Write a model file atomically.

    Parameters
    ----------
    path : str or Path
    kind : str
        Model kind, e.g. ``'corner'`` or ``'drip'``; checked on load.
    arrays : dict of str -> ndarray
        Numeric arrays (no object dtype).
    meta : dict
        JSON-serialisable parameters.
    """
    path = Path(path)
    for k, a in arrays.items():
        if k.startswith("__") or np.asarray(a).dtype == object:
            raise ModelError(f"{path}: array {k!r} cannot be stored (reserved name or object dtype)")
    header = {"format": FORMAT, "kind": kind, "version": VERSION, "meta": meta,
              "checksum": _checksum(arrays, meta)}
    buf = io.BytesIO()
    np.savez(buf, __header__=np.frombuffer(json.dumps(header).encode("utf-8"), np.uint8),
             **{k: np.asarray(v) for k, v in arrays.items()})
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(buf.getvalue())
        os.replace(tmp, path)
    except OSError as exc:
        raise ModelError(f"{path}: cannot write the model file: {exc.strerror or exc}") from None


def load_model(path, kind: str) -> tuple[dict, dict]:
    """Read and validate a model file; returns ``(arrays, meta)``.

    Raises
    ------
    ModelError
        Missing, unreadable, damaged or truncated file, another format, kind or version;
        the message says what the file is and which command writes this kind.
    """
    path = Path(path)
    expected = f"a cellctl {kind} model"
    written = f"was it written by {TEACH_COMMANDS.get(kind, 'cellctl')}?"
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ModelError(f"{path}: model file not found") from None
    except OSError as exc:
        raise ModelError(f"{path}: cannot read the model file ({exc.strerror or exc})") from None
    if not data.startswith(b"PK\x03\x04"):        # an .npz is a zip archive
        raise ModelError(f"{path}: not {expected} (it is {describe(data)}); {written}")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            if "__header__" not in z.files:
                raise ModelError(f"{path}: not {expected} (no header); {written}")
            header = json.loads(bytes(z["__header__"]).decode("utf-8"))
            arrays = {k: z[k] for k in z.files if k != "__header__"}
    except ModelError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError, UnicodeDecodeError) as exc:
        # the library's own words (e.g. numpy's allow_pickle hint) are no advice here
        log.debug("%s: %s: %s", path, type(exc).__name__, exc)
        raise ModelError(f"{path}: damaged or truncated {kind} model file (the archive "
                         f"cannot be read completely); teach it again") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise ModelError(f"{path}: not {expected} (the header is not cellctl's); {written}")
    if header.get("version") != VERSION:
        raise ModelError(f"{path}: model format version {header.get('version')!r}, this cellctl reads "
                         f"version {VERSION}; re-teach the model")
    if header.get("kind") != kind:
        raise ModelError(f"{path}: holds a {header.get('kind')!r} model, expected {kind!r}")
    meta = header.get("meta")
    if not isinstance(meta, dict) or header.get("checksum") != _checksum(arrays, meta):
        raise ModelError(f"{path}: checksum mismatch, the model file is damaged")
    return arrays, meta


def save_corner_model(path, model) -> None:
    """Save a :class:`vision.corner.CornerModel` (its fields: ``CornerModel.to_file``)."""
    arrays, meta = model.to_file()
    save_model(path, "corner", arrays, meta)


def load_corner_model(path):
    """Load a :class:`vision.corner.CornerModel` (ModelError when the file is not a valid one)."""
    from vision.corner.model import CornerModel
    arrays, meta = load_model(path, "corner")
    try:
        return CornerModel.from_file(arrays, meta)
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"{path}: corner model is incomplete ({exc})") from None


def save_drip_model(path, model) -> None:
    """Save a :class:`vision.drip.DripModel` (kind ``"drip"``)."""
    from vision.drip.model import MODEL_KIND
    arrays, meta = model.to_arrays()
    save_model(path, MODEL_KIND, arrays, meta)


def load_drip_model(path):
    """Load a :class:`vision.drip.DripModel`; a file of an older drip model version or a
    damaged one is a ModelError naming the file and saying to teach again."""
    from vision.drip.model import MODEL_KIND, DripModel
    arrays, meta = load_model(path, MODEL_KIND)
    try:
        return DripModel.from_arrays(arrays, meta)
    except ModelError as exc:
        raise ModelError(f"{path}: {exc}") from None
