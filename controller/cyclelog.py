"""The cycle log: every cycle into SQLite (stdlib sqlite3, WAL).

Tables: ``cycles`` (one row per requested cycle: recipe, product, seq,
status, codes, results, timing), ``steps`` (each recipe step with its
timestamps), ``detections`` (per camera: x, y px, angle, score, base mm),
``iterations`` (each alignment iteration with its residual and correction),
``images`` (NG / faulted cycles' frames on disk), ``events`` (what people did:
each action of the operator screen, accepted or refused, and each login, with the
user and the time).

One transaction per record: a cycle row is inserted as ``running`` when the
cycle starts and completed when it ends, so a process killed mid-cycle leaves
that row ``running``; the next :class:`CycleLog` opened on the file marks it
``interrupted`` (:attr:`CycleLog.interrupted_on_open`).  WAL with
``synchronous=NORMAL``: a committed record survives the process being killed
(not necessarily a power cut).  Images of NG and faulted cycles are written as
PNG under ``images/`` by a background thread, under a disk budget (MB): the
oldest images are deleted first.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import queue
import sqlite3
import threading
import time
from pathlib import Path

from cellctl.errors import CellError

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1

_DDL = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT);
CREATE TABLE IF NOT EXISTS cycles (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    cycle_index INTEGER, recipe TEXT, product TEXT, seq INTEGER,
    status TEXT NOT NULL, result_code INTEGER DEFAULT 0, fault_code INTEGER DEFAULT 0,
    message TEXT DEFAULT '', started_at REAL, ended_at REAL, cycle_s REAL,
    iterations INTEGER, residual_mm REAL, residual_deg REAL,
    x_mm REAL, y_mm REAL, theta_deg REAL, parts_found INTEGER, parts_upper INTEGER,
    vision_ms REAL);
CREATE TABLE IF NOT EXISTS steps (
    id INTEGER PRIMARY KEY AUTOINCREMENT, cycle_id INTEGER NOT NULL REFERENCES cycles(id),
    name TEXT, started_at REAL, ended_at REAL, outcome TEXT);
CREATE TABLE IF NOT EXISTS detections (
    id INTEGER PRIMARY KEY AUTOINCREMENT, cycle_id INTEGER NOT NULL REFERENCES cycles(id),
    step TEXT, iteration INTEGER, camera TEXT, x_px REAL, y_px REAL, angle_deg REAL,
    score REAL, x_mm REAL, y_mm REAL, at REAL);
CREATE TABLE IF NOT EXISTS iterations (
    id INTEGER PRIMARY KEY AUTOINCREMENT, cycle_id INTEGER NOT NULL REFERENCES cycles(id),
    n INTEGER, residual_mm REAL, residual_deg REAL, dx_mm REAL, dy_mm REAL,
    dtheta_deg REAL, at REAL);
CREATE TABLE IF NOT EXISTS images (
    id INTEGER PRIMARY KEY AUTOINCREMENT, cycle_id INTEGER NOT NULL REFERENCES cycles(id),
    camera TEXT, path TEXT, bytes INTEGER, at REAL);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT, at REAL, user TEXT, kind TEXT, action TEXT,
    accepted INTEGER, message TEXT, detail TEXT);
CREATE INDEX IF NOT EXISTS steps_cycle ON steps(cycle_id);
CREATE INDEX IF NOT EXISTS det_cycle ON detections(cycle_id);
CREATE INDEX IF NOT EXISTS it_cycle ON iterations(cycle_id);
"""

CYCLE_FIELDS = ("id", "cycle_index", "recipe", "product", "seq", "status", "result_code",
                "fault_code", "message", "started_at", "ended_at", "cycle_s", "iterations",
                "residual_mm", "residual_deg", "x_mm", "y_mm", "theta_deg", "parts_found",
                "parts_upper", "vision_ms")


class CycleLog:
    """The SQLite cycle log at ``path``.

    Parameters
    ----------
    path : str or Path - the database file (created with its folder).
    image_dir : folder for NG/fault images (default: ``images`` next to the db).
    image_budget_mb : disk budget of the image folder; oldest deleted first.
    """

    def __init__(self, path, image_dir=None, image_budget_mb: float = 500.0):
        self.path = Path(path)
        self.image_dir = Path(image_dir) if image_dir else self.path.parent / "images"
        self.budget_bytes = int(float(image_budget_mb) * 1024 * 1024)
        self._lock = threading.Lock()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(str(self.path), check_same_thread=False,
                                       isolation_level=None, timeout=5.0)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.executescript(_DDL)
            with self._tx() as db:
                db.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)",
                           (str(SCHEMA_VERSION),))
        except sqlite3.DatabaseError as exc:
            raise CellError(f"cycle log {self.path} cannot be opened ({exc}); move the damaged "
                            "file aside and restart") from None
        with self._tx() as db:
            cur = db.execute("UPDATE cycles SET status='interrupted', ended_at=?, "
                             "message='process ended mid-cycle' WHERE status='running'",
                             (time.time(),))
            self.interrupted_on_open = cur.rowcount
        if self.interrupted_on_open:
            log.warning("cycle log: %d cycle(s) were interrupted by a previous process",
                        self.interrupted_on_open)
        self._q: queue.Queue = queue.Queue()
        self._img_thread: threading.Thread | None = None

    # -- plumbing ------------------------------------------------------------------------
    class _Tx:
        def __init__(self, outer):
            self.o = outer

        def __enter__(self):
            self.o._lock.acquire()
            self.o._db.execute("BEGIN IMMEDIATE")
            return self.o._db

        def __exit__(self, et, ev, tb):
            try:
                self.o._db.execute("COMMIT" if et is None else "ROLLBACK")
            finally:
                self.o._lock.release()
            return False

    def _tx(self):
        return CycleLog._Tx(self)

    def _write(self, sql: str, args: tuple) -> int:
        try:
            with self._tx() as db:
                return db.execute(sql, args).lastrowid
        except sqlite3.DatabaseError as exc:
            raise CellError(f"cycle log {self.path}: write failed ({exc})") from None

    def close(self) -> None:
        if self._img_thread is not None:
            self._q.put(None)
            self._img_thread.join(10.0)
            self._img_thread = None
        with self._lock:
            self._db.close()

    # -- records (one transaction each) ------------------------------------------------------
    def start_cycle(self, *, recipe: str, product: str, seq: int, cycle_index: int = 0,
                    started_at: float | None = None) -> int:
        return self._write("INSERT INTO cycles (cycle_index, recipe, product, seq, status, "
                           "started_at) VALUES (?, ?, ?, ?, 'running', ?)",
                           (cycle_index, recipe, product, seq, started_at or time.time()))

    def finish_cycle(self, cycle_id: int, *, status: str, result_code: int = 0,
                     fault_code: int = 0, message: str = "", cycle_s: float | None = None,
                     **results) -> None:
        cols = ["status=?", "result_code=?", "fault_code=?", "message=?", "ended_at=?",
                "cycle_s=?"]
        args = [status, int(result_code), int(fault_code), message, time.time(), cycle_s]
        for k, v in results.items():
            if k not in CYCLE_FIELDS:
                raise ValueError(f"unknown cycle field {k!r}")
            cols.append(f"{k}=?")
            args.append(v)
        self._write(f"UPDATE cycles SET {', '.join(cols)} WHERE id=?", (*args, cycle_id))

    def add_step(self, cycle_id: int, name: str, started_at: float, ended_at: float,
                 outcome: str = "ok") -> None:
        self._write("INSERT INTO steps (cycle_id, name, started_at, ended_at, outcome) "
                    "VALUES (?, ?, ?, ?, ?)", (cycle_id, name, started_at, ended_at, outcome))

    def add_detection(self, cycle_id: int, step: str, iteration: int, camera: str,
                      x_px: float, y_px: float, angle_deg: float, score: float,
                      x_mm: float | None = None, y_mm: float | None = None) -> None:
        self._write("INSERT INTO detections (cycle_id, step, iteration, camera, x_px, y_px, "
                    "angle_deg, score, x_mm, y_mm, at) VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                    (cycle_id, step, iteration, camera, x_px, y_px, angle_deg, score, x_mm,
                     y_mm, time.time()))

    def add_iteration(self, cycle_id: int, n: int, residual_mm: float, residual_deg: float,
                      dx_mm: float = 0.0, dy_mm: float = 0.0, dtheta_deg: float = 0.0) -> None:
        self._write("INSERT INTO iterations (cycle_id, n, residual_mm, residual_deg, dx_mm, "
                    "dy_mm, dtheta_deg, at) VALUES (?,?,?,?,?,?,?,?)",
                    (cycle_id, n, residual_mm, residual_deg, dx_mm, dy_mm, dtheta_deg,
                     time.time()))

    def add_event(self, *, kind: str, action: str, user: str, accepted: bool,
                  message: str = "", detail: dict | None = None, at: float | None = None) -> int:
        """One thing a person did (``kind``: "action" | "login"), with who and when."""
        return self._write("INSERT INTO events (at, user, kind, action, accepted, message, "
                           "detail) VALUES (?, ?, ?, ?, ?, ?, ?)",
                           (at or time.time(), user, kind, action, int(bool(accepted)),
                            message, json.dumps(detail or {}, separators=(",", ":"),
                                                default=str)))

    def events(self, last: int | None = None) -> list[dict]:
        """The event table, oldest first (the ``last`` N when given)."""
        cols = ("id", "at", "user", "kind", "action", "accepted", "message", "detail")
        with self._lock:
            rows = self._db.execute(f"SELECT {', '.join(cols)} FROM events ORDER BY id DESC "
                                    "LIMIT ?", (int(last) if last else -1,)).fetchall()[::-1]
        out = []
        for r in rows:
            d = dict(zip(cols, r))
            d["accepted"] = bool(d["accepted"])
            d["detail"] = json.loads(d["detail"] or "{}")
            out.append(d)
        return out

    def images_of(self, status=("ng", "fault"), last: int = 60) -> list[dict]:
        """The kept images of the last ``last`` cycles with ``status``, newest first:
        ``{"image_id", "cycle_id", "camera", "path", "at", "status", "result_code",
        "fault_code", "message", "cycle_index", "seq", "recipe"}``."""
        marks = ", ".join("?" for _ in status)
        with self._lock:
            cur = self._db.execute(
                "SELECT i.id, i.cycle_id, i.camera, i.path, i.at, c.status, c.result_code, "
                "c.fault_code, c.message, c.cycle_index, c.seq, c.recipe FROM images i "
                f"JOIN cycles c ON c.id = i.cycle_id WHERE c.status IN ({marks}) "
                "ORDER BY i.id DESC LIMIT ?", (*status, int(last)))
            names = ("image_id", "cycle_id", "camera", "path", "at", "status", "result_code",
                     "fault_code", "message", "cycle_index", "seq", "recipe")
            return [dict(zip(names, r)) for r in cur.fetchall()]

    def image(self, image_id: int) -> dict | None:
        """One kept image's row (``id, cycle_id, camera, path``), or None."""
        with self._lock:
            r = self._db.execute("SELECT id, cycle_id, camera, path FROM images WHERE id=?",
                                 (int(image_id),)).fetchone()
        return None if r is None else dict(zip(("id", "cycle_id", "camera", "path"), r))

    # -- images ------------------------------------------------------------------------------
    def save_images_async(self, cycle_id: int, frames: dict) -> None:
        """Queue ``{camera: Frame or ndarray}`` for writing (PNG) by the image thread."""
        if self.budget_bytes <= 0:
            return
        if self._img_thread is None:
            self._img_thread = threading.Thread(target=self._image_loop, daemon=True,
                                                name="cyclelog-images")
            self._img_thread.start()
        self._q.put((cycle_id, frames))

    def flush_images(self, timeout_s: float = 10.0) -> None:
        """Wait until the queued images are written (tests, shutdown)."""
        deadline = time.monotonic() + timeout_s
        while self._q.unfinished_tasks and time.monotonic() < deadline:
            time.sleep(0.01)

    def _image_loop(self) -> None:
        while True:
            item = self._q.get()
            try:
                if item is None:
                    return
                self.save_images(*item)
            except Exception:  # the image writer must never take the cell down
                log.exception("cycle log: saving images failed")
            finally:
                self._q.task_done()

    def save_images(self, cycle_id: int, frames: dict) -> list[Path]:
        """Write the frames now and enforce the budget; returns the paths written."""
        import cv2
        import numpy as np
        self.image_dir.mkdir(parents=True, exist_ok=True)
        out = []
        for cam, fr in frames.items():
            img = getattr(fr, "image", fr)
            ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
            if not ok:
                continue
            p = self.image_dir / f"cycle{cycle_id:07d}_{cam}.png"
            p.write_bytes(buf.tobytes())
            self._write("INSERT INTO images (cycle_id, camera, path, bytes, at) "
                        "VALUES (?, ?, ?, ?, ?)", (cycle_id, cam, str(p), len(buf), time.time()))
            out.append(p)
        self.enforce_budget()
        return out

    def enforce_budget(self) -> int:
        """Delete the oldest images until the folder is within budget; returns deleted."""
        with self._lock:
            rows = self._db.execute("SELECT id, path, bytes FROM images ORDER BY id").fetchall()
        total = sum(r[2] for r in rows)
        deleted = 0
        for rid, path, nbytes in rows:
            if total <= self.budget_bytes:
                break
            try:
                Path(path).unlink()
            except FileNotFoundError:
                pass
            self._write("DELETE FROM images WHERE id=?", (rid,))
            total -= nbytes
            deleted += 1
        return deleted

    # -- reading -------------------------------------------------------------------------------
    def cycles(self, last: int | None = None) -> list[dict]:
        with self._lock:
            if last:
                rows = self._db.execute(
                    f"SELECT {', '.join(CYCLE_FIELDS)} FROM cycles ORDER BY id DESC LIMIT ?",
                    (int(last),)).fetchall()[::-1]
            else:
                rows = self._db.execute(
                    f"SELECT {', '.join(CYCLE_FIELDS)} FROM cycles ORDER BY id").fetchall()
        return [dict(zip(CYCLE_FIELDS, r)) for r in rows]

    def details(self, cycle_id: int) -> dict:
        """Steps, detections, iterations and images of one cycle."""
        out = {}
        with self._lock:
            for table in ("steps", "detections", "iterations", "images"):
                cur = self._db.execute(f"SELECT * FROM {table} WHERE cycle_id=? ORDER BY id",
                                       (cycle_id,))
                names = [d[0] for d in cur.description]
                out[table] = [dict(zip(names, r)) for r in cur.fetchall()]
        return out

    def export_json(self, fh: io.TextIOBase, with_details: bool = True) -> int:
        n = 0
        for c in self.cycles():
            if with_details:
                c.update(self.details(c["id"]))
            fh.write(json.dumps(c, separators=(",", ":")) + "\n")
            n += 1
        return n

    def export_csv(self, fh: io.TextIOBase) -> int:
        w = csv.writer(fh)
        w.writerow(CYCLE_FIELDS)
        rows = self.cycles()
        for c in rows:
            w.writerow([c[k] for k in CYCLE_FIELDS])
        return len(rows)
