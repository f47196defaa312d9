"""Hostile expressions: the length and nesting limits, characters outside the grammar, huge
literals, the recursion headroom of the deepest legal expression, and DOFs that go NaN or
inf at some frame (refused by the rig, and by `facerender` with exit status 2)."""

from __future__ import annotations

import inspect
import subprocess
import sys

import numpy as np
import pytest
from pxr import Usd

from rig.backend import Float
from rig.controls import RigSpec, key_dofs, load_rig, write_controls
from rig.dof import Dof, DofTable
from rig.errors import RigError
from rig.expressions import MAX_DEPTH, MAX_LENGTH, ExpressionGraph, to_text
from shot_builders import tiny_shot

TAB = DofTable((Dof("a", minimum=-9, maximum=9, clamp=False), Dof("b", minimum=-9, maximum=9, clamp=False),
                Dof("out", minimum=-1e30, maximum=1e30, clamp=False)))


def graph(text):
    return ExpressionGraph(TAB, {"out": text}, file="face.usda", prim="/Char/Controls")


def refusal(text) -> str:
    with pytest.raises(RigError) as info:
        graph(text)
    msg = str(info.value)
    assert msg.startswith("face.usda: </Char/Controls>: expression for DOF 'out': "), msg
    return msg


def nest(k, wrap, inner="a"):
    for _ in range(k):
        inner = wrap(inner)
    return inner


# Each opens one level per application (see MAX_DEPTH).
NESTINGS = {
    "parentheses": lambda t: f"(a < a + a * {t})",
    "calls": lambda t: f"max(a, a + b * {t})",
    "signs": lambda t: f"-{t}",
    "powers": lambda t: f"b^{t}",
    "conditionals": lambda t: f"a > 0 ? b : {t}",
}


@pytest.mark.parametrize("kind", NESTINGS)
def test_nesting_up_to_the_limit_evaluates_and_one_more_is_refused(kind):
    wrap = NESTINGS[kind]
    deepest = nest(MAX_DEPTH, wrap)
    g = graph(deepest)
    env = {"a": np.array([0.5, -0.25, 0.75]), "b": np.array([0.9, 0.5, -0.3])}
    got = np.array(g.run_drjit({k: Float(v) for k, v in env.items()})["out"], np.float64)
    want = g.run_numpy(env)["out"]
    np.testing.assert_allclose(got, np.broadcast_to(want, got.shape), rtol=1e-4, atol=1e-5, equal_nan=True)
    msg = refusal(nest(MAX_DEPTH + 1, wrap))
    assert f"more than {MAX_DEPTH} levels deep" in msg and "MAX_DEPTH" in msg and "at column" in msg


@pytest.mark.parametrize("text", ["(" * 150 + "a" + ")" * 150, "-" * 9999 + "a", "sin(" * 500 + "a" + ")" * 500,
                                  "a^" * 2000 + "a", "a > 0 ? b : " * 300 + "a", "(" * 5000])
def test_the_audit_cases_are_refused_not_a_recursion_error(text):
    assert f"more than {MAX_DEPTH} levels deep" in refusal(text)


def test_long_sums_and_products_are_flat():
    """A 1000-term sum (and one as long as the length limit allows) is one Chain: it parses,
    compiles and evaluates without recursion, in left-to-right order like nested '+'."""
    for n in (1000, MAX_LENGTH // 2):
        text = "+".join(["a"] * n)
        g = graph(text)
        got = np.array(g.run_drjit({"a": Float([0.5, 1.0])})["out"])
        np.testing.assert_allclose(got, [0.5 * n, 1.0 * n], rtol=1e-5)
    g = graph("a * b / a - b + a - b * 2" + " - a" * 2000)
    env = {"a": np.array([0.5, 2.0]), "b": np.array([1.5, -1.0])}
    np.testing.assert_allclose(np.array(g.run_drjit({k: Float(v) for k, v in env.items()})["out"]),
                               g.run_numpy(env)["out"], rtol=1e-4)
    assert to_text(graph("a - b - a").order[0].tree) == "((a - b) - a)"


def test_length_limit():
    ok = "a" + " " * (MAX_LENGTH - 1)
    graph(ok)
    msg = refusal(ok + " ")
    assert f"{MAX_LENGTH + 1} characters long" in msg and f"limit is {MAX_LENGTH}" in msg
    assert len(msg) < 400  # the text is cut in the message, not printed whole


@pytest.mark.parametrize("text, char, column", [
    ("π * a", "'π' (U+03C0)", 1),
    ("2 * π", "'π' (U+03C0)", 5),
    ("ａ + 1", "'ａ' (U+FF41)", 1),
    ("a + ٣", "'٣' (U+0663)", 5),
    ("a²", "'²' (U+00B2)", 2),
    ("é", "'é' (U+00E9)", 1),
    ("a\u00a0+ b", r"'\xa0' (U+00A0)", 2),
    ("a +\x00b", r"'\x00' (U+0000)", 4),
    ("sin(a)\u200b", r"'\u200b' (U+200B)", 7),
    ("a − b", "'−' (U+2212)", 3),
    ("a @ b", "'@' (U+0040)", 3),
])
def test_characters_outside_the_grammar_are_named(text, char, column):
    msg = refusal(text)
    assert f"unexpected character {char} at column {column}" in msg, msg
    assert msg.splitlines()[-1] == "    " + " " * (column - 1) + "^"


@pytest.mark.parametrize("text", ["1e999", "a * 1e39", "9" * 400, "-1e309", "DOF[0] + 4e38"])
def test_literals_beyond_float32_are_refused(text):
    assert "too large" in refusal(text)


def test_literals_within_float32_are_fine():
    graph("a * 3.4e38 + 1e-50")


def test_statements_name_file_and_prim():
    with pytest.raises(RigError, match=r"face\.usda: </Char/Controls>: .*unexpected character 'π'"):
        ExpressionGraph(TAB, ["out = π"], file="face.usda", prim="/Char/Controls")
    with pytest.raises(RigError, match=r"face\.usda: </Char/Controls>: .*levels deep"):
        ExpressionGraph(TAB, ["DOF[2] = " + "(" * 100 + "a" + ")" * 100], file="face.usda", prim="/Char/Controls")


def test_the_deepest_legal_expression_leaves_the_caller_most_of_the_stack():
    """Parse, resolve, compile, evaluate (drjit and NumPy), to_text and repr of every kind of
    MAX_DEPTH nesting run with only 400 frames of stack left: the rest of the default
    limit of 1000 is for callers (pytest, the render path, a Dask worker)."""
    env = {"a": np.array([0.5, 0.25]), "b": np.array([0.3, 0.6])}
    texts = [nest(MAX_DEPTH, w) for w in NESTINGS.values()]
    texts.append(nest(MAX_DEPTH // 5, lambda t: f"(-b^-(a + {t}))"))  # 5 levels each
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(len(inspect.stack()) + 400)
    try:
        for text in texts:
            g = graph(text)
            g.run_drjit({k: Float(v) for k, v in env.items()}, check=False)
            g.run_numpy(env)
            repr(g.order[0].tree)
            to_text(g.order[0].tree)
    finally:
        sys.setrecursionlimit(limit)


# ------------------------------------------------------------------ NaN and inf per frame

DOFS = DofTable((Dof("t", minimum=0, maximum=10), Dof("lift", "translate", minimum=-10, maximum=10, clamp=False,
                                                      target="j", axis=(0, 1, 0))))


def controls_shot(path, expression, *, frames=(1, 3)):
    """tiny_shot with a Controls prim: a control ``t`` keyed to the frame number and a translate
    DOF ``lift`` of the joint computed by ``expression`` (authored as is, even if invalid)."""
    tiny_shot(path, frames=frames)
    stage = Usd.Stage.Open(str(path))
    prim = write_controls(stage, "/Char", DOFS, [RigSpec("main", DOFS.names, {"lift": "t"})])
    key_dofs(stage, "/Char/Controls", {"t": [(f, f) for f in range(frames[0], frames[1] + 1)]})
    prim.GetAttribute("facerender:rig:main:expr:lift").Set(expression)
    stage.Save()
    return path


@pytest.mark.parametrize("expression, words", [
    ("sqrt(t - 2)", ["DOF 'lift' is NaN at frame 1:", "expression lift = sqrt(t - 2)"]),
    ("0/0", ["DOF 'lift' is NaN at every frame (1 to 3)", "expression lift = 0/0"]),
    ("1 / (t - 3)", ["DOF 'lift' is inf at frame 3:", "lift = 1 / (t - 3)"]),
    ("log(t - 1)", ["DOF 'lift' is -inf at frame 1:"]),
    ("t > 1 ? 0/0 : 1", ["is NaN at frame 2 (2 of 3 frames)"]),
])
def test_a_dof_that_is_not_finite_at_some_frame_is_refused(tmp_path, expression, words):
    shot = controls_shot(tmp_path / "shot.usda", expression)
    rig = load_rig(str(shot))
    with pytest.raises(RigError) as info:
        rig.evaluate(np.array([1.0, 2.0, 3.0]), space="world")
    msg = str(info.value)
    assert msg.startswith(f"{shot}: </Char/Controls>: "), msg
    for w in words:
        assert w in msg, msg
    assert "\n" not in msg  # one line: the render log and the CLI keep the first line
    with pytest.raises(RigError, match="DOF 'lift' is"):
        rig.sample_pose(np.array([1.0, 2.0, 3.0]))


def test_finite_frames_still_render_and_a_clamp_does_not_hide_inf(tmp_path):
    rig = load_rig(str(controls_shot(tmp_path / "shot.usda", "sqrt(t - 2)")))
    pose = rig.sample_pose(np.array([2.0, 3.0])).numpy()
    np.testing.assert_allclose(pose["translations"][:, 0, 1], [2.0 + 0.0, 4.0 + 1.0], atol=1e-6)  # rise + lift
    clamped = DofTable((DOFS[0], Dof("c", minimum=0, maximum=1), DOFS[1]))
    g = ExpressionGraph(clamped, {"c": "log(t - 1)", "lift": "c"}, file="f", prim="/P")
    with pytest.raises(RigError, match="DOF 'c' is -inf at frame 1"):
        g.run_drjit({"t": Float([1.0, 2.0])}, {"c": (0.0, 1.0)}, check=True, frames=[1, 2])
    out = g.run_drjit({"t": Float([1.0, 2.0])}, {"c": (0.0, 1.0)})  # unchecked: IEEE, then clamped
    np.testing.assert_allclose(np.array(out["c"]), [0.0, 0.0])


def test_a_non_finite_value_in_phi_is_refused(tmp_path):
    rig = load_rig(str(controls_shot(tmp_path / "shot.usda", "t * 2")))
    with pytest.raises(RigError, match=r"DOF 't' is nan at row 1 of Φ"):
        rig.pose_from_dofs(np.array([[1.0, 0.0], [np.nan, 0.0]]))


# ------------------------------------------------------------------------ the command line

def facerender(*args):
    return subprocess.run([sys.executable, "-m", "pipeline.cli", "-q", *map(str, args)], capture_output=True,
                          text=True, timeout=300)


def test_render_of_a_dof_that_goes_nan_names_it_and_exits_2(tmp_path):
    shot = controls_shot(tmp_path / "shot.usda", "sqrt(t - 2)")
    proc = facerender("render", shot, "-o", tmp_path / "out", "--no-preview", "--retries", "0")
    err = proc.stderr
    assert "Traceback" not in err, err
    for w in ("DOF 'lift' is NaN at frame 1", "lift = sqrt(t - 2)", "/Char/Controls", "shot.usda"):
        assert w in err, err
    assert proc.returncode == 2 and "failed after" not in err, err


def test_bake_and_info_refuse_hostile_expressions_with_exit_2(tmp_path):
    shot = controls_shot(tmp_path / "shot.usda", "0/0")
    proc = facerender("bake", shot, "-o", tmp_path / "baked.usda")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert "DOF 'lift' is NaN at every frame" in proc.stderr and "lift = 0/0" in proc.stderr
    for text, words in [("2 * π", "unexpected character 'π' (U+03C0) at column 5"),
                        ("(" * 200 + "t" + ")" * 200, f"more than {MAX_DEPTH} levels deep"),
                        ("+".join(["t"] * 6000), f"limit is {MAX_LENGTH}")]:
        shot = controls_shot(tmp_path / "shot.usda", text)
        proc = facerender("info", shot)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        assert words in proc.stderr and "</Char/Controls>" in proc.stderr and "DOF 'lift'" in proc.stderr
