"""The farm path on real Dask LocalClusters (2 worker processes on this
machine): the same pictures as an in-process render, retries, a worker killed
mid-frame, resume after an interrupted job, the manifest.

Faults are injected with the documented FACERENDER_FAULT hook
(pipeline/render/jobs.py), which the worker processes inherit from this process's
environment when the LocalCluster starts them; nothing of Dask or Mitsuba is
mocked. Frames are tiny (32×24, 4 spp) so that cluster start-up dominates.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.output import image_io
from pipeline.farm.cluster import FarmOptions, run_farm
from pipeline.render.jobs import FAULT_ENV, FAULT_STATE_ENV
from pipeline.farm.plan import ShotJob
from pipeline.output.manifest import MANIFEST_NAME, summarise
from pipeline.render.frame_loop import FramesFailed, RenderOptions, frame_path, log_path, render_shot
from shot_builders import tiny_shot

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SHOT = REPO / "scenes" / "default.usda"
QUIET = dict(progress=False)


def _pixels(path: Path) -> np.ndarray:
    return image_io.read_exr_layers(path)[0]


def _manifest(out: Path) -> dict:
    return json.loads((out / MANIFEST_NAME).read_text())


def _hidden(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir() if p.name.startswith("."))


@pytest.fixture
def faults(monkeypatch, tmp_path):
    """Set FACERENDER_FAULT for the worker processes the next LocalCluster starts."""
    state = tmp_path / "fault-state"
    state.mkdir()

    def set_faults(spec: str) -> None:
        monkeypatch.setenv(FAULT_ENV, spec)
        monkeypatch.setenv(FAULT_STATE_ENV, str(state))

    return set_faults


@pytest.mark.skipif(not DEFAULT_SHOT.is_file(), reason="scenes/default.usda not authored yet")
def test_farm_frames_equal_in_process_frames(tmp_path):
    """Frames of the real default shot split over 2 workers (1 render thread
    each, chunks of 1) are bit-identical to this process's render (all cores)."""
    # 256² skin maps: final's own 4096² would cost each of the three processes minutes and ~5 GB.
    opts = RenderOptions(frames="1,16,30", width=40, height=40, spp=4, preview=False, texture_resolution=256,
                         **QUIET)
    local = render_shot(DEFAULT_SHOT, tmp_path / "local", opts)
    farm = run_farm([ShotJob(DEFAULT_SHOT, tmp_path / "farm", opts)], FarmOptions(workers=2, chunk=1),
                    progress=False)
    assert [r.frame for r in farm] == [1, 16, 30] and all(r.ok and not r.skipped for r in farm)
    for a, b in zip(local, farm):
        np.testing.assert_array_equal(_pixels(a.path), _pixels(b.path))
    frames = _manifest(tmp_path / "farm")["shots"]["default"]["frames"]
    workers = {rec["worker"] for rec in frames.values()}
    assert len(workers) == 2, workers  # the job really was split
    assert all(rec["status"] == "done" and rec["attempts"] == 1 and rec["checksum"].startswith("sha256:")
               for rec in frames.values())


def test_retries_then_success_and_a_frame_that_always_fails(tmp_path, faults):
    """Frame 2 raises on its first two attempts and then renders; frame 4
    raises every time: it is marked failed with its log, the rest are done."""
    faults("raise:2:2,raise:4:99")
    shot = tiny_shot(tmp_path / "tiny.usda", frames=(1, 5))
    out = tmp_path / "out"
    with pytest.raises(FramesFailed) as info:
        run_farm([ShotJob(shot, out, RenderOptions(retries=2, **QUIET))], FarmOptions(workers=2, chunk=2),
                 progress=False)
    assert [r.frame for r in info.value.failed] == [4]
    assert "tiny: frames 4)" in str(info.value)
    frames = _manifest(out)["shots"]["tiny"]["frames"]
    assert frames["2"]["status"] == "done" and frames["2"]["attempts"] == 3
    assert frames["4"]["status"] == "failed" and frames["4"]["attempts"] == 3
    assert "injected failure of tiny frame 4" in frames["4"]["error"]
    assert all(frames[str(f)]["status"] == "done" and frames[str(f)]["attempts"] == 1 for f in (1, 3, 5))
    for f in (1, 2, 3, 5):
        assert image_io.image_is_complete(frame_path(out, "tiny", f))
    assert not frame_path(out, "tiny", 4).exists()
    log2 = log_path(out, "tiny", 2).read_text()
    assert log2.count(": failed (") == 2 and log2.count(": done (") == 1 and "RuntimeError" in log2
    assert log_path(out, "tiny", 4).read_text().count("Traceback") == 3
    (s,) = summarise(out)
    assert s.counts == {"done": 4, "failed": 1, "pending": 0} and s.failed == (4,)


def test_worker_killed_mid_frame(tmp_path, faults):
    """A worker process ends (os._exit) while rendering frame 4, the second of
    its task (3, 4), leaving half a temporary EXR. Dask reschedules the task;
    frame 3, already written, is not rendered again (even under --force);
    the job completes and no partial file is left anywhere."""
    faults("exit:4")
    shot = tiny_shot(tmp_path / "tiny.usda", frames=(1, 6))
    out = tmp_path / "out"
    results = run_farm([ShotJob(shot, out, RenderOptions(force=True, **QUIET))], FarmOptions(workers=2, chunk=2),
                       progress=False)
    assert [r.frame for r in results] == [1, 2, 3, 4, 5, 6] and all(r.ok for r in results)
    for f in range(1, 7):
        assert image_io.image_is_complete(frame_path(out, "tiny", f))
    assert _hidden(out) == [], "temporary files left behind"
    log3, log4 = log_path(out, "tiny", 3).read_text(), log_path(out, "tiny", 4).read_text()
    assert log3.count(": done (") == 1, log3  # only the frame in flight was lost
    assert log4.count("started on") == 2 and log4.count(": done (") == 1, log4
    dead, survivor = [line.split(" started on ")[1] for line in log4.splitlines() if "started on" in line]
    assert dead != survivor
    frames = _manifest(out)["shots"]["tiny"]["frames"]
    assert all(frames[str(f)]["status"] == "done" for f in range(1, 7))


@pytest.mark.parametrize("sig, code, reason", [(signal.SIGINT, 130, "KeyboardInterrupt"),
                                               (signal.SIGTERM, 143, "Terminated")], ids=["ctrl-c", "sigterm"])
def test_resume_after_an_interrupted_job(tmp_path, sig, code, reason):
    """Interrupt a farm job (Ctrl-C, or SIGTERM as a farm scheduler sends it, to the
    facerender process) while frame 4 renders; a rerun renders only the frames that
    are missing or invalid."""
    shot = tiny_shot(tmp_path / "tiny.usda", frames=(1, 6))
    out = tmp_path / "out"
    state = tmp_path / "state"
    state.mkdir()
    # PYTHONFAULTHANDLER: a process that hangs is aborted below and prints where its threads were
    env = dict(os.environ, **{FAULT_ENV: "sleep:4:120", FAULT_STATE_ENV: str(state), "PYTHONFAULTHANDLER": "1"})
    # Ctrl-C's handler is installed explicitly: a process started from a background job of a
    # non-interactive shell inherits SIGINT ignored, and Python then leaves it ignored.
    args = ["-q", "render", str(shot), "-o", str(out), "--workers", "1", "--chunk", "1", "--no-preview"]
    with_ctrl_c = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
                   "sys.argv[0] = 'facerender'; runpy.run_module('pipeline.cli', run_name='__main__')")
    proc = subprocess.Popen([sys.executable, "-c", with_ctrl_c, *args], env=env, cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (state / "tiny.sleep.4.0").exists():  # frame 4 has started sleeping
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "frame 4 never started"
            time.sleep(0.05)
        proc.send_signal(sig)
        try:
            _, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)
            _, err = proc.communicate(timeout=30)
            pytest.fail(f"facerender did not exit within 60 s of {sig.name}; its threads then:\n{err[-6000:]}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == code, err
    done = sorted(f for f in range(1, 7) if image_io.image_is_complete(frame_path(out, "tiny", f)))
    assert done == [1, 2, 3]
    assert _manifest(out)["jobs"][-1]["interrupted"].startswith(reason)
    # An invalid frame counts as missing too.
    exr = frame_path(out, "tiny", 2)
    exr.write_bytes(exr.read_bytes()[:200])

    results = run_farm([ShotJob(shot, out, RenderOptions(preview=False, **QUIET))], FarmOptions(workers=2),
                       progress=False)
    assert sorted(r.frame for r in results if not r.skipped) == [2, 4, 5, 6]
    assert sorted(r.frame for r in results if r.skipped) == [1, 3]
    assert _hidden(out) == []
    (s,) = summarise(out)
    assert s.counts == {"done": 6, "failed": 0, "pending": 0}
