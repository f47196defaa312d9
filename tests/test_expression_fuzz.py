"""A seeded grammar fuzzer for the DOF expression language (rig.expressions).

Expressions are generated from the grammar (random depth and length, up to the limits and past
them) and mutated (hostile characters inserted, parentheses dropped or doubled, characters
deleted or swapped, the text cut short); a few fixed hostile texts join them. Each one,
evaluated over frames the way the rig pushes DOFs (``run_drjit(check=True)``), must either
give finite values at every frame or raise a RigError that names the file, the prim and the
DOF: never another exception type (a RecursionError, an AttributeError), never a silent NaN.
"""

from __future__ import annotations

import numpy as np
import pytest

from rig.backend import Float
from rig.dof import Dof, DofTable
from rig.errors import RigError
from rig.expressions import FUNCTIONS, MAX_DEPTH, MAX_LENGTH, ExpressionGraph

SEED = 20240611
FRAMES = np.arange(1.0, 9.0)  # time codes of the batch
NAMES = ("a", "b", "c", "DOF[0]", "DOF[1]")
TAB = DofTable((Dof("a", minimum=-3, maximum=3), Dof("b", minimum=-3, maximum=3), Dof("c", minimum=-3, maximum=3),
                Dof("out", minimum=-1e30, maximum=1e30, clamp=False)))
FILE, PRIM = "face.usda", "/Char/Controls"
HOSTILE = ["π", "ａ", "٣", "²", "é", "\u00a0", "\u200b", "\x00", "\n", "\t", "−", "$", "@", "#", "`", "\\", "{", "~",
           "&", "|", "!", ".", ";", "'", '"', "**", "__", "__import__(", "os.system", "lambda", "1e999", "9" * 60,
           "(", ")", ",", "?", ":", "=", "[", "]", "DOF[", "-" * 200, "(" * 80, "e", "E5", "DOF[99]", "sin"]


def number(rng) -> str:
    return str(rng.choice(["0", "1", "2", "0.5", ".25", "3.", "1e-3", "2.5e2", "pi", "e", "1e30", "7"]))


def valid(rng, depth: int) -> str:
    """An expression of the grammar nesting at most ``depth`` levels (see MAX_DEPTH)."""
    roll = rng.random()
    if depth <= 0 or roll < 0.2:
        return str(rng.choice(NAMES)) if rng.random() < 0.7 else number(rng)
    kind = int(rng.integers(0, 8))
    sub = lambda d=depth - 1: valid(rng, d)  # noqa: E731
    if kind == 0:  # a flat chain: opens no level, but its operands are parenthesised atoms
        ops = rng.choice(["+", "-", "*", "/"], size=int(rng.integers(1, 12)))
        return "(" + sub() + "".join(f" {op} {sub(depth - 2)}" for op in ops) + ")"
    if kind == 1:
        name = str(rng.choice(list(FUNCTIONS)))
        lo, hi = FUNCTIONS[name]
        n = int(rng.integers(lo, (hi or lo + 3) + 1))
        return f"{name}({', '.join(sub() for _ in range(n))})"
    if kind == 2:
        return f"-{sub()}" if rng.random() < 0.5 else f"+{sub()}"
    if kind == 3:
        return f"({sub()} ^ {sub(depth - 2)})"
    if kind == 4:
        return f"({sub()} {rng.choice(['<', '<=', '>', '>=', '==', '!='])} {sub()})"
    if kind == 5:
        return f"({sub()} ? {sub(depth - 2)} : {sub(depth - 2)})"
    if kind == 6:
        return f"({sub()})"
    return f"{sub()} {rng.choice(['+', '-', '*', '/'])} {sub()}"


# Wrappers that each open a known number of levels around any expression (and keep
# finite values finite, so that the deepest legal expressions are seen to evaluate).
WRAPPERS = [(lambda x: f"({x})", 1), (lambda x: f"sin({x})", 1), (lambda x: f"max(a, {x})", 1),
            (lambda x: f"clamp({x}, 0, 1)", 1), (lambda x: f"(a > 0 ? {x} : b)", 2), (lambda x: f"-({x})", 2),
            (lambda x: f"abs({x})^0.5", 1), (lambda x: f"0.5 * ({x}) + c", 1)]


def nested_to(rng, levels: int) -> str:
    """An expression nesting exactly ``levels`` levels (a level-free core in wrappers)."""
    text = str(rng.choice(["a", "a + b * 2", "c - b / 4"]))
    left = levels
    while left > 0:
        wrap, cost = WRAPPERS[int(rng.integers(0, len(WRAPPERS)))]
        if cost <= left:
            text, left = wrap(text), left - cost
    return text


def mutate(rng, text: str) -> str:
    kind = int(rng.integers(0, 6))
    i = int(rng.integers(0, len(text) + 1))
    if kind == 0:
        return text[:i] + str(rng.choice(HOSTILE)) + text[i:]
    if kind == 1 and text:
        return text[:min(i, len(text) - 1)] + text[min(i, len(text) - 1) + 1:]
    if kind == 2:
        return text.replace("(", "", 1) if rng.random() < 0.5 else text.replace(")", "))", 1)
    if kind == 3 and len(text) > 1:
        j = int(rng.integers(0, len(text) - 1))
        return text[:j] + text[j + 1] + text[j] + text[j + 2:]
    if kind == 4:
        return text[:i]
    return str(rng.choice(HOSTILE)) + text


FIXED = ["", " ", "\t\n", "1e999", "-1e999", "9" * 500, "0/0", "sqrt(-1)", "log(0)", "a / 0", "asin(2)",
         "-" * 10000 + "a", "-" * (MAX_DEPTH + 1) + "a", "(" * 150 + "a" + ")" * 150, "+".join(["a"] * 1000),
         "a" + "+" * 50, "(" * 5000, ")" * 5000, "sin(" * 400 + "a" + ")" * 400, "a^" * 500 + "a",
         "π", "ａ", "٣", "x" * (MAX_LENGTH + 1), "a" * MAX_LENGTH, "DOF[" + "9" * 400 + "]", "a ? b", "? :",
         "max(" + ", ".join(["a"] * 3000) + ")", "exp(a * 1e30)", "exp(exp(exp(a)))", "pow(-2, 0.5)"]


def cases():
    rng = np.random.default_rng(SEED)
    out = [("fixed", t) for t in FIXED]
    for _ in range(150):
        out.append(("valid", valid(rng, int(rng.integers(1, 7)))))
    for _ in range(40):
        out.append(("deep", nested_to(rng, int(rng.integers(MAX_DEPTH - 8, MAX_DEPTH + 1)))))
        out.append(("too deep", nested_to(rng, int(rng.integers(MAX_DEPTH + 1, 4 * MAX_DEPTH)))))
    for k in range(10):  # long flat chains either side of the length limit
        size = MAX_LENGTH + (-1 if k % 2 else 1) * int(rng.integers(1, 100))
        terms, length = [], 0
        while True:
            term = valid(rng, 1)
            if length + len(term) + 3 > size and k % 2:
                break
            terms.append(term)
            length += len(term) + 3
            if length > size:
                break
        out.append(("long", " + ".join(terms)))
    for _ in range(200):
        out.append(("mutated", mutate(rng, valid(rng, int(rng.integers(1, 5))))))
    return out


CASES = cases()
INPUTS = np.random.default_rng(SEED + 1).uniform(-3, 3, (3, FRAMES.size)).astype(np.float32)
INPUTS[:, :2] = [[0.0, -1.0], [0.0, 2.0], [1.0, 0.0]]  # zeros, negatives: where NaN and inf come from


def outcome(text: str) -> str:
    """"ok" (finite at every frame), "refused" (when building the graph) or "not finite"
    (when evaluating); asserts the contract on the way."""
    try:
        g = ExpressionGraph(TAB, {"out": text}, file=FILE, prim=PRIM)
    except RigError as err:
        msg = str(err)
        assert msg.startswith(f"{FILE}: <{PRIM}>: expression for DOF 'out': "), msg
        return "refused"
    env = {n: Float(v) for n, v in zip(("a", "b", "c"), INPUTS)}
    try:
        out = g.run_drjit(env, {}, check=True, frames=FRAMES)
    except RigError as err:
        msg = str(err)
        assert msg.startswith(f"{FILE}: <{PRIM}>: DOF 'out' is "), msg
        assert " at frame " in msg or " at every frame " in msg, msg
        assert "expression out = " in msg and "\n" not in msg, msg
        return "not finite"
    values = np.array(out["out"], np.float64)
    assert np.isfinite(values).all(), (text, values)  # the check let nothing through
    return "ok"


def test_fuzzed_expressions_are_finite_or_a_rig_error():
    """Every case is "ok", "refused" or "not finite"; any other exception fails here, with the text."""
    seen: dict[str, dict[str, int]] = {}
    for group, text in CASES:
        try:
            result = outcome(text)
        except AssertionError:
            raise
        except Exception as exc:  # noqa: BLE001: the point of the test
            pytest.fail(f"{type(exc).__name__} for {group} expression {text[:200]!r}: {exc}")
        seen.setdefault(group, {}).setdefault(result, 0)
        seen[group][result] += 1
    # the generator reaches every outcome it is meant to
    assert seen["valid"].get("ok", 0) > 50 and seen["valid"].get("not finite", 0) > 5, seen
    assert seen["deep"] == {"ok": 40}, seen
    assert seen["too deep"] == {"refused": 40}, seen
    assert seen["mutated"].get("refused", 0) > 50 and seen["mutated"].get("ok", 0) > 10, seen
    assert seen["long"].get("refused") == 5 and sum(seen["long"].values()) == 10, seen


def test_deep_cases_really_reach_the_limit():
    """The "deep" generator nests exactly as asked: MAX_DEPTH passes, one more level is refused."""
    rng = np.random.default_rng(SEED + 2)
    for _ in range(10):
        ExpressionGraph(TAB, {"out": nested_to(rng, MAX_DEPTH)})
        with pytest.raises(RigError, match=f"more than {MAX_DEPTH} levels deep"):
            ExpressionGraph(TAB, {"out": nested_to(rng, MAX_DEPTH + 1)})
