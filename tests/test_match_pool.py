"""Corner matches in worker processes (controller.cell.match_pool): same answers as in the
cell process, and a dead or hung worker is a clear VisionError the next call recovers from."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from controller.cell.match_pool import MatchPool
from cellctl.errors import ImageError, VisionError
from mocks.dp_scene import CornerPose, DpScene, FilmLayer, render_dp_scene
from vision.corner import corner_rois, teach_corner


def _scene(plate, seed):
    return DpScene(blm=CornerPose(300, 240, 0.0),
                   films=[FilmLayer(CornerPose(330, 260, 0.0), "speckle", 150, 24.0, 3.0, 1.0)],
                   plate=plate, plate_gray=172.0, noise_sigma=2.0, width=800, height=600,
                   seed=seed)


@pytest.fixture(scope="module")
def taught():
    sc = _scene(CornerPose(500.3, 380.6, 0.4), 3)
    img = render_dp_scene(sc)
    p = sc.plate
    rois = corner_rois((p.x_px, p.y_px), p.angle_deg, image_shape=img.shape)
    return teach_corner(img, (p.x_px, p.y_px), *rois)


KW = dict(angle_range_deg=(-5.0, 5.0), min_score=0.5, max_matches=2)


def _workers(pool):
    return list(pool._executor()._processes.values())


def test_workers_find_what_the_cell_process_finds(taught):
    img = render_dp_scene(_scene(CornerPose(512.7, 371.2, 1.5), 11))
    here, cpu_here = MatchPool(0).find_corners(taught, img, **KW)
    pool = MatchPool(2)
    try:
        pool.warm_up()
        there, cpu_there = pool.find_corners(taught, img, **KW)
        again, _ = pool.find_corners(taught, img, **KW)     # the worker's cached model
    finally:
        pool.close()
    assert here and here == there == again
    assert abs(here[0].x - 512.7) < 0.3 and abs(here[0].y - 371.2) < 0.3
    assert cpu_here > 0 and cpu_there > 0
    with pytest.raises(ImageError):                          # the matcher's own errors
        MatchPool(0).find_corners(taught, np.zeros((20, 20), np.uint8), **KW)


def test_a_dead_worker_is_a_vision_error_and_the_next_call_starts_afresh(taught):
    img = render_dp_scene(_scene(CornerPose(505.0, 385.0, 0.0), 12))
    pool = MatchPool(1)
    try:
        pool.warm_up()
        os.kill(_workers(pool)[0].pid, signal.SIGKILL)
        with pytest.raises(VisionError, match="died"):
            pool.find_corners(taught, img, **KW)
        ms, _ = pool.find_corners(taught, img, **KW)
        assert ms and abs(ms[0].x - 505.0) < 0.3
    finally:
        pool.close()


def test_a_hung_worker_is_a_vision_error_after_the_job_timeout_and_is_killed(taught):
    img = render_dp_scene(_scene(CornerPose(505.0, 385.0, 0.0), 13))
    pool = MatchPool(1, job_timeout_s=1.0)
    try:
        pool.warm_up()
        hung = _workers(pool)[0]
        os.kill(hung.pid, signal.SIGSTOP)
        with pytest.raises(VisionError, match="no answer"):
            pool.find_corners(taught, img, **KW)
        hung.join(timeout=5.0)
        assert not hung.is_alive()
        pool.job_timeout_s = 60.0       # the fresh worker's first answer, under any load
        ms, _ = pool.find_corners(taught, img, **KW)
        assert ms and abs(ms[0].x - 505.0) < 0.3
    finally:
        pool.close()


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as fh:
            return "\nState:\tZ" not in fh.read()          # a zombie has exited
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc")
def test_workers_leave_when_the_cell_process_is_killed(tmp_path):
    import subprocess
    import sys
    import time
    from pathlib import Path
    code = ("import sys, time\n"
            "from controller.cell.match_pool import MatchPool\n"
            "p = MatchPool(2); p.warm_up()\n"
            "print(*[w.pid for w in p._executor()._processes.values()], flush=True)\n"
            "time.sleep(60)\n")
    root = Path(__file__).resolve().parents[1]
    cell = subprocess.Popen([sys.executable, "-c", code], cwd=root, stdout=subprocess.PIPE,
                            text=True, env=dict(os.environ, PYTHONPATH=str(root)))
    try:
        pids = [int(v) for v in cell.stdout.readline().split()]
        assert len(pids) == 2 and all(_alive(p) for p in pids)
        cell.kill()                                   # no shutdown, no atexit
        cell.wait(timeout=10)
        deadline = time.monotonic() + 10.0
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(p) for p in pids)
    finally:
        cell.kill()
        cell.stdout.close()
