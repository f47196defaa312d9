"""Frame specs as render farms write them (pipeline/shot/frames.py), the job file,
and the fault-injection hook's own parser. Pure Python: no rendering."""

from __future__ import annotations

import pytest

from pipeline.shot.frames import chunk, format_frames, normalise_frames, parse_frame_range, parse_frames
from pipeline.render.jobs import parse_faults
from pipeline.farm.plan import plan_jobs, read_job_file
from pipeline.render.frame_loop import RenderOptions


@pytest.mark.parametrize("spec,expected", [
    ("7", (7,)),
    ("1-5", (1, 2, 3, 4, 5)),
    ("1-10x3", (1, 4, 7, 10)),
    ("1-10x4", (1, 5, 9)),  # the step stops at or before the end
    ("1,5,10-12", (1, 5, 10, 11, 12)),
    ("-10--7", (-10, -9, -8, -7)),
    ("-2-1", (-2, -1, 0, 1)),
    ("-3", (-3,)),
    ("5-1x-2", (5, 3, 1)),  # backwards needs a negative step
    (" 1 - 3 , 9 ", (1, 2, 3, 9)),
    ("1-5,3,2-4,1", (1, 2, 3, 4, 5)),  # repeats removed, first order kept
    ("10,1-2", (10, 1, 2)),
    ("1-1x5", (1,)),
])
def test_parse_frames(spec, expected):
    assert parse_frames(spec) == expected


@pytest.mark.parametrize("spec,message", [
    ("10-1", r"'10-1' ends before it starts.*10-1x-1"),
    ("1-x", r"'1-x' is not N, A-B or A-BxSTEP"),
    ("", "empty item"),
    ("1,,2", "empty item"),
    ("1-10x0", "step of 0"),
    ("1-10x-1", "steps by -1 away from its end"),
    ("a", "'a' is not"),
    ("1-2-3", "'1-2-3' is not"),
    ("1.5", "'1.5' is not"),
    ("1-3000000", "more than"),
])
def test_parse_frames_rejects_nonsense_naming_the_item(spec, message):
    with pytest.raises(ValueError, match=message):
        parse_frames(spec)


def test_frame_range_and_lists():
    assert parse_frame_range("-3--1") == (-3, -1)
    with pytest.raises(ValueError, match="not 'N' or 'FIRST-LAST'"):
        parse_frame_range("1-9x2")  # bake needs one contiguous range
    assert normalise_frames(None) is None
    assert normalise_frames((3, 1, 3)) == (3, 1)
    assert normalise_frames("2-3") == (2, 3)
    with pytest.raises(ValueError, match="empty"):
        normalise_frames(())
    with pytest.raises(ValueError, match="not a whole number"):
        normalise_frames([1.5])


def test_format_frames_round_trips():
    frames = (-3, -2, -1, 4, 6, 7, 8, 20)
    assert format_frames(frames) == "-3--1,4,6-8,20"
    assert parse_frames(format_frames(frames)) == frames
    assert format_frames([]) == ""


def test_chunk():
    assert chunk((1, 2, 3, 4, 5), 2) == [(1, 2), (3, 4), (5,)]
    assert chunk((1, 2), 10) == [(1, 2)]
    with pytest.raises(ValueError, match="at least 1"):
        chunk((1,), 0)


def test_job_file(tmp_path):
    job = tmp_path / "job.toml"
    job.write_text('output = "out"\nspp = 8\nframes = "1-3"\n'
                   '[[shot]]\npath = "shots/a.usda"\n'
                   '[[shot]]\npath = "b.usda"\nframes = "2"\noutput = "elsewhere"\n')
    a, b = read_job_file(job)
    assert a == {"path": tmp_path / "shots/a.usda", "output": tmp_path / "out" / "a", "spp": 8, "frames": "1-3"}
    assert b["frames"] == "2" and b["output"] == tmp_path / "elsewhere"
    # Options given on the command line win over the job file's.
    ja, jb = plan_jobs([job], None, RenderOptions(spp=2))
    assert ja.options.spp == 2 and ja.options.frames == "1-3" and jb.options.frames == "2"

    job.write_text('[[shot]]\npath = "a.usda"\nsampels = 3\n')
    with pytest.raises(ValueError, match=r"job\.toml: shot 1: unknown key\(s\) sampels"):
        read_job_file(job)
    job.write_text('spp = "many"\n[[shot]]\npath = "a.usda"\n')
    with pytest.raises(ValueError, match=r"job\.toml: shot 1: spp = 'many' is not a whole number"):
        read_job_file(job)
    job.write_text('frames = "1-3"\n')
    with pytest.raises(ValueError, match=r"job\.toml: no \[\[shot\]\] entries"):
        read_job_file(job)


def test_output_folders_for_several_shots(tmp_path):
    (one,) = plan_jobs([tmp_path / "a.usda"], tmp_path / "o", RenderOptions())
    assert one.out_dir == tmp_path / "o"
    a, b = plan_jobs([tmp_path / "a.usda", tmp_path / "b.usda"], tmp_path / "o", RenderOptions())
    assert (a.out_dir, b.out_dir) == (tmp_path / "o" / "a", tmp_path / "o" / "b")
    with pytest.raises(ValueError, match="would both write"):
        plan_jobs([tmp_path / "x" / "a.usda", tmp_path / "y" / "a.usda"], tmp_path / "o", RenderOptions())


def test_fault_spec():
    assert [(f.kind, f.frame, f.times) for f in parse_faults("raise:7:2, exit:3,sleep:1:5")] == [
        ("raise", 7, 2), ("exit", 3, 1), ("sleep", 1, 5)]
    with pytest.raises(ValueError, match="FACERENDER_FAULT='boom:1'"):
        parse_faults("boom:1")


def test_auto_workers_size_the_cluster_to_the_machine():
    from pipeline.farm.cluster import default_workers

    assert [default_workers(c) for c in (1, 2, 7, 8, 16, 64)] == [1, 1, 1, 1, 2, 8]
