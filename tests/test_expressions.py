"""rig.expressions: the parser, every refusal, drjit results against the NumPy oracle, order."""

from __future__ import annotations

import builtins
import math

import numpy as np
import pytest

from rig.backend import Float
from rig.dof import Dof, DofTable
from rig.errors import RigError
from rig.expressions import (ExpressionError, ExpressionGraph, FUNCTIONS, compile_drjit, evaluate_numpy,
                             parse, parse_statement, resolve, to_text, tokenize)

NAMES = ("a", "b", "c", "d")


def table(n=30, names=None):
    names = names or [f"d{i}" for i in range(n)]
    return DofTable(tuple(Dof(x, minimum=-100, maximum=100, clamp=False) for x in names))


def run_both(text, env_np, tab=None):
    """(drjit result, numpy result) of one expression over env_np (name -> (F,) float32)."""
    tab = tab or table(names=list(env_np))
    tree = resolve(parse(text), tab, text, "out")
    shape = next(iter(env_np.values())).shape
    got = np.array(compile_drjit(tree)({k: Float(v) for k, v in env_np.items()}), np.float64)
    got = np.broadcast_to(got, shape)  # a constant expression is one value for every frame
    want = np.broadcast_to(evaluate_numpy(tree, {k: v.astype(np.float64) for k, v in env_np.items()}), shape)
    return got, want


def close(got, want, rtol=2e-5, atol=2e-6):
    np.testing.assert_allclose(got, want, rtol=rtol, atol=atol, equal_nan=True)


# ----------------------------------------------------------------------------- parser

@pytest.mark.parametrize("text, canonical", [
    ("1 + 2 * 3", "(1.0 + (2.0 * 3.0))"),
    ("(1 + 2) * 3", "((1.0 + 2.0) * 3.0)"),
    ("a - b - c", "((a - b) - c)"),
    ("a / b / c", "((a / b) / c)"),
    ("-2^2", "(-(2.0 ^ 2.0))"),           # power binds tighter than unary minus
    ("2^3^2", "(2.0 ^ (3.0 ^ 2.0))"),     # and is right-associative
    ("2^-1", "(2.0 ^ (-1.0))"),
    ("a < b + 1 ? -a : b", "((a < (b + 1.0)) ? (-a) : b)"),
    ("a ? b : c ? d : a", "(a ? b : (c ? d : a))"),
    ("max(a, b, c) + pi", f"(max(a, b, c) + {math.pi!r})"),
    ("e", repr(math.e)),
    (".5e1 + 3.", "(5.0 + 3.0)"),
    ("DOF[2] * a", "(DOF[2] * a)"),
])
def test_precedence_and_canonical_text(text, canonical):
    assert to_text(parse(text)) == canonical
    assert to_text(parse(canonical)) == canonical  # the canonical text parses back to itself


def test_statement_forms():
    ref, tree, rhs = parse_statement("DOF[27] = DOF[3] * 6.0 * sin(DOF[2]) + DOF[14]")
    assert ref.index == 27 and ref.name is None and rhs == "DOF[3] * 6.0 * sin(DOF[2]) + DOF[14]"
    assert to_text(tree) == "(((DOF[3] * 6.0) * sin(DOF[2])) + DOF[14])"
    ref, _, rhs = parse_statement("smile = 0.5 * joy")
    assert ref.name == "smile" and rhs == "0.5 * joy"


def test_the_lecture_example_against_numpy():
    tab = table(30)
    g = ExpressionGraph(tab, ["DOF[27] = DOF[3] * 6.0 * sin(DOF[2]) + DOF[14]"])
    assert [e.target for e in g.order] == ["d27"] and g.order[0].inputs == ("d3", "d2", "d14")
    rng = np.random.default_rng(1)
    env = {n: rng.uniform(-3, 3, 240).astype(np.float32) for n in tab.names}
    out = g.run_drjit({k: Float(v) for k, v in env.items()})
    want = env["d3"].astype(np.float64) * 6.0 * np.sin(env["d2"].astype(np.float64)) + env["d14"]
    close(np.array(out["d27"]), want)
    close(g.run_numpy(env)["d27"], want, rtol=1e-12)


# -------------------------------------------------------------- drjit vs NumPy oracle

FIXED = [
    "a + b", "a - b", "a * b", "a / b", "-a", "+a", "a ^ 2", "a ^ 3", "abs(a) ^ b", "a ^ b", "pow(a, 3)",
    "pow(abs(a), b)", "sin(a)", "cos(a)", "tan(0.4 * a)", "asin(a / 3)", "acos(a / 3)", "atan(a)",
    "atan2(a, b)", "exp(a)", "log(abs(a))", "log(a)", "sqrt(abs(b))", "sqrt(b)", "abs(a)", "min(a, b)",
    "max(a, b, c)", "min(a, b, c, d)", "clamp(a, -0.5, 0.5)", "clamp(a, b, c)", "lerp(a, b, c)",
    "smoothstep(-1, 1, a)", "smoothstep(b, c, a)", "a < b", "a <= b", "a > b", "a >= b", "a == a",
    "a != b", "a > 0 ? b : c", "a ? b : c", "pi * a + e", "DOF[0] * DOF[3]",
    "a * 6.0 * sin(b) + c", "-2^2 + a", "2^-a", "0 ^ 0 + 0 ^ a",
]


@pytest.mark.parametrize("text", FIXED)
def test_every_operator_and_function_matches_numpy(text):
    rng = np.random.default_rng(abs(hash(text)) % 2**32)
    F = 257
    env = {n: rng.uniform(-3, 3, F).astype(np.float32) for n in NAMES}
    env["b"][:5] = [0.0, -2.0, 2.0, 3.0, 0.5]  # integral exponents, zero, halves
    env["a"][:5] = [0.0, -1.5, -2.0, 0.0, -0.0]
    env["a"][5] = env["b"][5]  # an exact tie for the comparisons
    got, want = run_both(text, env)
    close(got, want)


def test_every_function_is_covered():
    used = {name for text in FIXED for name in FUNCTIONS if f"{name}(" in text}
    assert used == set(FUNCTIONS)


def _random_expression(rng, depth):
    if depth == 0 or rng.random() < 0.25:
        return str(rng.choice(list(NAMES))) if rng.random() < 0.7 else f"{rng.uniform(-2, 2):.3f}"
    kind = rng.integers(0, 6)
    sub = lambda: _random_expression(rng, depth - 1)  # noqa: E731
    if kind == 0:
        return f"({sub()} {rng.choice(['+', '-', '*'])} {sub()})"
    if kind == 1:
        return f"{rng.choice(['sin', 'cos', 'atan', 'abs'])}({sub()})"
    if kind == 2:
        return f"{rng.choice(['min', 'max'])}({sub()}, {sub()})"
    if kind == 3:
        return f"{rng.choice(['clamp', 'lerp', 'smoothstep'])}({sub()}, {sub()}, {sub()})"
    if kind == 4:
        return f"({sub()} > {sub()} ? {sub()} : {sub()})"
    return f"-{sub()}"


def test_random_expressions_match_numpy():
    """200 random trees over random inputs (fixed seed: deterministic)."""
    rng = np.random.default_rng(12)
    env = {n: rng.uniform(-2, 2, 64).astype(np.float32) for n in NAMES}
    for _ in range(200):
        text = _random_expression(rng, 4)
        got, want = run_both(text, env)
        scale = max(1.0, float(np.nanmax(np.abs(want))))
        close(got, want, rtol=1e-4, atol=1e-5 * scale)


def test_no_python_evaluation(monkeypatch):
    """Parsing, compiling and running never reach eval / exec / compile."""
    def refuse(*args, **kwargs):
        raise AssertionError("Python evaluation was used")

    for name in ("eval", "exec", "compile"):
        monkeypatch.setattr(builtins, name, refuse)
    g = ExpressionGraph(table(names=list(NAMES)), {"a": "b > 0 ? sin(b) ^ 2 : clamp(c, 0, 1)"})
    out = g.run_drjit({"b": Float([1.0, -1.0]), "c": Float([2.0, 0.5])})
    close(np.array(out["a"]), [math.sin(1.0) ** 2, 0.5])


# ------------------------------------------------------------------------------ order

def test_evaluation_order_follows_dependencies_and_is_stable():
    tab = table(names=["out", "mid", "x", "y", "z", "low"])
    g = ExpressionGraph(tab, {"out": "mid * 2", "mid": "low + x", "low": "x - 1", "z": "x", "y": "x"})
    assert [e.target for e in g.order] == ["y", "z", "low", "mid", "out"]  # ties in DOF order
    out = g.run_drjit({"x": Float([1.0, 2.0, 3.0])})
    close(np.array(out["out"]), [2.0, 6.0, 10.0])
    assert g.drives("x") == ("y", "z", "low", "mid", "out") and g.drives("low") == ("mid", "out")
    # the same set given in another order sorts the same
    g2 = ExpressionGraph(tab, dict(reversed(list({"out": "mid * 2", "mid": "low + x", "low": "x - 1",
                                                   "z": "x", "y": "x"}.items()))))
    assert [e.target for e in g2.order] == [e.target for e in g.order]


def test_clamp_applies_after_each_expression():
    tab = table(names=["a", "b", "c"])
    g = ExpressionGraph(tab, {"b": "a * 10", "c": "b + 1"})
    out = g.run_drjit({"a": Float([-1.0, 0.05, 1.0])}, clamp={"b": (0.0, 1.0)})
    close(np.array(out["b"]), [0.0, 0.5, 1.0])
    close(np.array(out["c"]), [1.0, 1.5, 2.0])  # c sees the clamped b
    close(g.run_numpy({"a": np.array([-1.0, 0.05, 1.0])}, clamp={"b": (0.0, 1.0)})["c"], [1.0, 1.5, 2.0])


# ----------------------------------------------------------------------------- errors

def error_of(text, tab=None):
    tab = tab or table(names=["jawOpen", "mouthSmile_L", "AU12", "x"])
    with pytest.raises(RigError) as info:
        ExpressionGraph(tab, {"x": text})
    return str(info.value)


@pytest.mark.parametrize("text, words, caret", [
    ("sin(jawOpen", ["expected ')'", "found the end"], 11),
    ("jawOpen +* 2", ["unexpected '*'"], 9),
    ("", ["empty expression"], 0),
    ("jawOpen 2", ["unexpected '2'"], 8),
    ("(jawOpen", ["expected ')'"], 8),
    ("jawOpen ? 1", ["expected ':'"], 11),
    ("1 < 2 < 3", ["do not chain"], 6),
    ("jawOpen = 1", ["'=' assigns only once"], 8),
    ("jawOpen $ 1", ["unexpected character '$'"], 8),
    ("2jawOpen", ["number runs into a name"], 1),
])
def test_syntax_errors_show_the_expression_and_a_caret(text, words, caret):
    msg = error_of(text)
    assert "expression for DOF 'x'" in msg
    for w in words:
        assert w in msg, msg
    lines = msg.splitlines()
    assert lines[-2] == "    " + text
    assert lines[-1] == "    " + " " * caret + "^"


@pytest.mark.parametrize("text, words", [
    ("jawOpen.real", ["attribute access"]),
    ("x.__class__", ["attribute access"]),
    ("import os", ["'import' is not part of the expression language", "no imports"]),
    ("from os import system", ["'from'", "no imports"]),
    ("__import__(1)", ["dunder"]),
    ("lambda: 1", ["'lambda' is not part"]),
    ("eval(1)", ["'eval' is not part"]),
    ("open(1)", ["'open' is not part"]),
    ("system(1)", ["'system' is not a function", "the functions are sin"]),
    ("sinh(jawOpen)", ["'sinh' is not a function", "did you mean 'sin'"]),
    ("'rm -rf'", ["strings are not part"]),
    ("jawOpen ** 2", ["write powers as a ^ b"]),
    ("jawOpen; 1", ["';' is not allowed"]),
    ("jawOpen[0]", ["indexing is only DOF[n]"]),
    ("DOF[1.5]", ["non-negative integer literal"]),
    ("DOF[-1]", ["no negative indices"]),
    ("DOF[jawOpen]", ["non-negative integer literal"]),
    ("DOF[7]", ["DOF[7] is out of range", "4 DOFs"]),
    ("sin(1, 2)", ["sin() takes 1 argument, got 2"]),
    ("clamp(1, 2)", ["clamp() takes 3 arguments, got 2"]),
    ("max(1)", ["max() takes 2 or more arguments"]),
    ("sqrt", ["must be called"]),
    ("jawOpn * 2", ["unknown DOF 'jawOpn'", "did you mean 'jawOpen'"]),
    ("au12 + 1", ["unknown DOF 'au12'", "did you mean 'AU12'"]),
    ("mouthSmile_Left", ["unknown DOF", "did you mean 'mouthSmile_L'"]),
])
def test_refusals_are_clear_and_never_executed(text, words):
    msg = error_of(text)
    for w in words:
        assert w in msg, msg
    assert "^" in msg.splitlines()[-1]


def test_cycles_name_their_members():
    tab = table(names=["a", "b", "c", "d", "free"])
    with pytest.raises(RigError) as info:
        ExpressionGraph(tab, {"a": "b + free", "b": "c * 2", "c": "a - 1", "d": "free"})
    msg = str(info.value)
    assert "cycle among DOFs a, b, c:" in msg and "a -> b -> c -> a" in msg  # d and free are not in it
    with pytest.raises(ExpressionError, match="computed from itself"):
        ExpressionGraph(tab, {"a": "a + 1"})


def test_target_errors():
    tab = table(names=["a", "b"])
    with pytest.raises(RigError, match="unknown DOF 'aa'.*did you mean 'a'"):
        ExpressionGraph(tab, {"aa": "b"})
    with pytest.raises(RigError, match="set by two expressions"):
        ExpressionGraph(tab, ["a = b", "DOF[0] = 2 * b"])
    with pytest.raises(ExpressionError, match="out of range"):
        ExpressionGraph(tab, ["DOF[5] = b"])
    with pytest.raises(ExpressionError, match="cannot be assigned"):
        ExpressionGraph(tab, ["sin = b"])
    with pytest.raises(ExpressionError, match="'=' after the DOF"):
        ExpressionGraph(tab, ["a + b"])


def test_tokenizer_refuses_non_text():
    with pytest.raises(ExpressionError, match="must be text"):
        tokenize(3)
