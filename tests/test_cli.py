"""The command line: thin subcommands that call tested library functions,
and errors that name the file and exit with status 2."""

from __future__ import annotations

import subprocess
import sys

from pipeline.cli import EXIT_BAD_INPUT, main
from shot_builders import tiny_shot


def test_render_subcommand_and_rerun(tmp_path, capsys):
    shot = tiny_shot(tmp_path / "tiny.usda")
    out = tmp_path / "out"
    assert main(["-q", "render", str(shot), "-o", str(out), "--frames", "2-3", "--spp", "2"]) == 0
    assert sorted(p.name for p in out.glob("*.exr")) == ["tiny.0002.exr", "tiny.0003.exr"]
    assert main(["-q", "render", str(shot), "-o", str(out), "--frames", "2-3", "--spp", "2"]) == 0
    assert "0 frame(s) rendered, 2 already complete" in capsys.readouterr().out
    # other settings: the finished frames are not theirs, so they render again
    assert main(["-q", "render", str(shot), "-o", str(out), "--frames", "2-3"]) == 0
    assert "2 frame(s) rendered, 0 already complete" in capsys.readouterr().out


def test_bad_input_exits_2_naming_the_file(tmp_path, capsys):
    shot = tiny_shot(tmp_path / "tiny.usda")
    assert main(["-q", "render", str(shot), "--frames", "5-1"]) == EXIT_BAD_INPUT
    assert "ends before it starts" in capsys.readouterr().err
    bad = tmp_path / "broken.usda"
    bad.write_text("#usda 1.0\ndef Mesh \"M\" (\n")
    assert main(["-q", "info", str(bad)]) == EXIT_BAD_INPUT
    assert "broken.usda" in capsys.readouterr().err


def test_console_script_help_lists_subcommands():
    out = subprocess.run([sys.executable, "-m", "pipeline.cli", "--help"], capture_output=True, text=True,
                         check=True).stdout
    for name in ("render", "status", "bake", "import-ict", "info", "bench"):
        assert name in out


def test_write_failure_leaves_nothing_half_written(tmp_path):
    """A real I/O failure (a file-size limit standing in for a full disk):
    exit status 1, a message, and no EXR or temporary file left behind."""
    import resource
    import signal

    shot = tiny_shot(tmp_path / "tiny.usda")
    out = tmp_path / "out"

    def limit_file_size():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write() then fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (512, 512))

    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "-q", "render", str(shot), "-o", str(out),
                           "--no-preview"], capture_output=True, text=True, preexec_fn=limit_file_size)
    assert proc.returncode == 1, proc.stderr
    assert "finished frames are kept" in proc.stderr
    assert list(out.iterdir()) == []


def test_failed_frames_exit_1_listing_them_and_status(tmp_path, capsys, monkeypatch):
    """In-process path: frame 2 raises every attempt (the FACERENDER_FAULT hook);
    the other frames render, the command exits 1 naming frame 2 and its log,
    and `facerender status` summarises the manifest."""
    from pipeline.render.jobs import FAULT_ENV

    shot = tiny_shot(tmp_path / "tiny.usda")
    out = tmp_path / "out"
    monkeypatch.setenv(FAULT_ENV, "raise:2:99")
    assert main(["-q", "render", str(shot), "-o", str(out), "--retries", "1", "--no-preview"]) == 1
    captured = capsys.readouterr()
    assert "2 frame(s) rendered, 0 already complete, 1 failed" in captured.out
    assert "tiny: frame(s) 2 failed after 2 attempt(s)" in captured.err
    assert "injected failure of tiny frame 2" in captured.err and "tiny.0002.log" in captured.err
    assert sorted(p.name for p in out.glob("*.exr")) == ["tiny.0001.exr", "tiny.0003.exr"]

    assert main(["status", str(out)]) == 1  # a failed frame: non-zero, like the render
    text = capsys.readouterr().out
    assert "tiny" in text and "2 done, 1 failed, 0 pending" in text and "failed: 2" in text

    monkeypatch.delenv(FAULT_ENV)
    assert main(["-q", "render", str(shot), "-o", str(out), "--no-preview"]) == 0
    assert "1 frame(s) rendered, 2 already complete, 0 failed" in capsys.readouterr().out
    assert main(["status", str(out)]) == 0
    assert "3 done, 0 failed, 0 pending" in capsys.readouterr().out


def test_status_of_a_folder_without_manifest(tmp_path, capsys):
    assert main(["status", str(tmp_path)]) == EXIT_BAD_INPUT
    assert "facerender.manifest.json: no manifest here" in capsys.readouterr().err


def test_render_options_are_checked(tmp_path, capsys):
    shot = tiny_shot(tmp_path / "tiny.usda")
    assert main(["-q", "render", str(shot), "--frames", "1-x"]) == EXIT_BAD_INPUT
    assert "'1-x' is not N, A-B or A-BxSTEP" in capsys.readouterr().err
    assert main(["-q", "render", str(shot), "--workers", "many"]) == EXIT_BAD_INPUT
    assert "--workers 'many'" in capsys.readouterr().err
    assert main(["-q", "render", str(shot), "--frames", "2-9"]) == EXIT_BAD_INPUT
    assert "tiny.usda: frames 4-9 are outside the shot's range 1-3" in capsys.readouterr().err


def test_frames_finished_before_a_crash_are_recorded_as_they_finish(tmp_path):
    """The process dies in frame 3 (FACERENDER_FAULT exit:3): frames 1 and 2
    were recorded in the manifest as they finished, not at the end of the job.
    (Frame 2 stalls 2 s first, past the manifest's 1 s write throttle.)"""
    import json
    import os

    shot = tiny_shot(tmp_path / "tiny.usda")
    out = tmp_path / "out"
    env = dict(os.environ, FACERENDER_FAULT="sleep:2:2,exit:3")
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "-q", "render", str(shot), "-o", str(out),
                           "--no-preview"], capture_output=True, text=True, env=env)
    assert proc.returncode != 0
    frames = json.loads((out / "facerender.manifest.json").read_text())["shots"]["tiny"]["frames"]
    status = {int(k): v["status"] for k, v in frames.items()}
    assert status[1] == "done" and status[2] == "done" and status[3] != "done", status
    # Under final names only the finished frames (the dead frame's temporary file goes at the next job).
    assert sorted(p.name for p in out.glob("tiny.*.exr")) == ["tiny.0001.exr", "tiny.0002.exr"]


def test_a_warning_is_one_line_naming_the_command(tmp_path):
    """Not Python's 'file:line: UserWarning' plus the source line of the warnings.warn call."""
    from pxr import Usd, UsdGeom

    shot = tiny_shot(tmp_path / "tiny.usda")
    stage = Usd.Stage.Open(str(shot))
    UsdGeom.Cube.Define(stage, "/Prop")  # geometry outside a SkelRoot: rendered without, said so
    stage.Save()
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "-q", "render", str(shot), "-o",
                           str(tmp_path / "out"), "--frames", "1", "--spp", "1"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if "Prop" in line]
    assert lines and all(line.startswith("facerender render: warning: ") for line in lines), proc.stderr
    assert "warnings.warn" not in proc.stderr and "UserWarning" not in proc.stderr, proc.stderr


def test_import_ict_refuses_a_negative_identity_count(tmp_path, capsys):
    """``--identities`` counts ICT's identity shapes to write: a negative count is exit 2 naming the
    option, before anything is read or written."""
    out = tmp_path / "ict"
    assert main(["import-ict", str(tmp_path), "-o", str(out), "--identities", "-1"]) == EXIT_BAD_INPUT
    assert "--identities" in capsys.readouterr().err
    assert not out.exists()
