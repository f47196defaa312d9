"""pipeline.bench.bench_bake: the report's shape, and that both bakes agree (no timing claims here)."""

from __future__ import annotations

import json
import sys

from pxr import Usd, UsdSkel

from pipeline.bench import bench_bake


def _asset_shapes(asset) -> int:
    """How many blend shapes the asset's mesh binds."""
    stage = Usd.Stage.Open(str(asset))
    mesh = next(p for p in stage.Traverse() if UsdSkel.BindingAPI(p).GetBlendShapesAttr().HasAuthoredValue())
    return len(UsdSkel.BindingAPI(mesh).GetBlendShapesAttr().Get())


def test_bench_shot_animates_every_joint_and_shape(ict_asset, tmp_path):
    shot = bench_bake.write_bake_shot(tmp_path / "shot.usda", ict_asset, num_frames=3)
    stage = Usd.Stage.Open(str(shot))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1, 3)
    skel = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    anim_path = UsdSkel.BindingAPI(skel).GetAnimationSourceRel().GetTargets()[0]
    anim = UsdSkel.Animation(stage.GetPrimAtPath(anim_path))
    assert list(anim.GetJointsAttr().Get()) == list(skel.GetJointsAttr().Get())
    mesh = next(p for p in stage.Traverse() if UsdSkel.BindingAPI(p).GetBlendShapesAttr().HasAuthoredValue())
    assert list(anim.GetBlendShapesAttr().Get()) == list(UsdSkel.BindingAPI(mesh).GetBlendShapesAttr().Get())
    assert anim.GetBlendShapeWeightsAttr().GetTimeSamples() == [1.0, 2.0, 3.0]


def test_bench_json_shape_and_agreement(ict_asset, capsys):
    result = bench_bake.run(num_frames=3, repeats=1, as_json=True, asset=ict_asset)
    printed = capsys.readouterr().out
    assert json.loads(printed) == json.loads(json.dumps(result)) and printed.count("\n") == 1
    for peer in bench_bake.PEERS:
        assert result["wall_s"][peer] > 0 and result["peak_rss_mb"][peer] > 0
        assert len(result["samples"][peer]) == 1
        wall, mb, cpu = result["samples"][peer][0]
        assert cpu > 0 and result["cpu_s"][peer] == cpu  # the child's own user + system time
    assert result["ratio"]["wall"] == result["wall_s"]["project"] / result["wall_s"]["usdskel"]
    assert result["ratio"]["cpu"] == result["cpu_s"]["project"] / result["cpu_s"]["usdskel"]
    assert result["ratio"]["wall_rounds"] == result["ratio"]["wall"]  # one round: the same ratio
    assert len(result["load"]) == 2
    assert result["shapes"] == _asset_shapes(ict_asset)  # all of them
    a = result["agreement"]
    assert a["meshes"] >= 1 and a["frames"] == 3
    # points: 1e-5 × bbox diagonal (float32); normals compared as unit directions
    assert a["points"] <= 1e-5 * a["bbox_diagonal"], a
    assert a["normals"] <= 1e-5, a


def test_bench_table_and_cli_arguments(ict_asset, capsys):
    assert bench_bake.main(["--frames", "2", "--repeats", "1", "--asset", str(ict_asset)]) == 0
    table = capsys.readouterr().out
    assert "project / usdskel: wall" in table and "peak RSS" in table and "CPU s" in table
    assert f"all joints and {_asset_shapes(ict_asset)} shapes animated" in table.splitlines()[0]
    assert bench_bake.main(["--asset", str(ict_asset.parent / "missing.usdc")]) == 2


def test_a_failing_child_is_reported(tmp_path):
    env = bench_bake._child_env(tmp_path / "pycache")
    try:
        bench_bake.run_child([sys.executable, "-c", "import sys; sys.exit('no such shot')"], env)
    except RuntimeError as err:
        assert "no such shot" in str(err) and "exited with 1" in str(err)
    else:
        raise AssertionError("a failing child passed")
