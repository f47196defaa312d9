"""DOF expressions: a small language, parsed once, evaluated as vectorised drjit ops over frames.

An expression computes one DOF from others, e.g. the lecture's
``DOF[27] = DOF[3] * 6.0 * sin(DOF[2]) + DOF[14]``. Expressions are data:
the text is tokenised and parsed here by a hand-written recursive-descent
parser into a small tree; nothing is ever handed to Python's ``eval``,
``exec`` or ``ast``. The tree is compiled once into a chain of closures over
drjit operations, so one call evaluates all F frames (each DOF a ``Float`` of
width F); :func:`evaluate_numpy` walks the same tree with NumPy (float64) as
the test oracle.

Grammar (lowest precedence first; ``^`` is right-associative and binds
tighter than unary minus, so ``-2^2 == -4`` and ``2^-1 == 0.5``)::

    statement := target '=' expr              target := NAME | 'DOF' '[' INT ']'
    expr      := compare ( '?' expr ':' expr )?          conditional
    compare   := sum ( ('<'|'<='|'>'|'>='|'=='|'!=') sum )?   1.0 or 0.0; no chains
    sum       := product ( ('+'|'-') product )*
    product   := unary ( ('*'|'/') unary )*
    unary     := ('-'|'+') unary | power
    power     := atom ( '^' unary )?
    atom      := NUMBER | NAME | 'DOF' '[' INT ']' | FUNC '(' expr (',' expr)* ')' | '(' expr ')'

Numbers: ``1``, ``2.5``, ``.5``, ``1e-3``. Constants: ``pi``, ``e``.
Functions (:data:`FUNCTIONS`): sin cos tan asin acos atan atan2(y, x) exp log
sqrt abs min max (two or more arguments) clamp(x, lo, hi) lerp(a, b, t) =
a + (b − a)·t, smoothstep(e0, e1, x) (GLSL: t = clamp((x − e0)/(e1 − e0), 0, 1),
t²(3 − 2t)), pow(x, y) (= x ^ y). The conditional ``c ? a : b`` takes ``a``
where ``c != 0``. IEEE semantics throughout (``log(0) = -inf``,
``sqrt(-1) = nan``; ``pow`` follows C: negative bases need integral
exponents, ``0 ^ 0 = 1``).

Limits (hostile or generated input, never reached by hand-written rigs): a text
of at most :data:`MAX_LENGTH` = 10,000 characters, nesting at most
:data:`MAX_DEPTH` = 64 levels deep (each parenthesised group, function call,
sign, ``^`` exponent and ``?:`` branch opens a level), number literals within
float32 (:data:`MAX_LITERAL`, so ``1e999`` is refused). Sums and products of
any length are one flat :class:`Chain` node, so the tree is at most a few times
``MAX_DEPTH`` deep: parsing and every walk over the tree (resolving, compiling,
evaluating) stay far below Python's recursion limit. Only ASCII: any other
character (``π``, a full-width ``ａ``, an Arabic-Indic ``٣``, a no-break space)
is refused, named by repr, code point and column.

Refused with a :class:`ExpressionError` (a :class:`rig.errors.RigError`) that
shows the text with a caret under the problem: syntax errors, attribute
access (``a.b``), strings, Python keywords and imports, dunder names, calls
of anything not in :data:`FUNCTIONS`, wrong argument counts, indexing other
than ``DOF[<integer literal>]``, ``**`` and ``;``. Names are resolved against
the rig's DOF table when a graph is built: an unknown name suggests the
nearest (difflib); ``DOF[n]`` out of range says the range. The graph sorts
expressions into dependency order (stable: ties in DOF order) and names the
members of any cycle. A value that is NaN or ±inf at some frame is legal
here (IEEE semantics, the oracle agrees); the rig refuses it when it pushes
DOFs (``run_drjit(..., check=True)``, :mod:`rig.controls`).
"""

from __future__ import annotations

import math
import operator
import re
from dataclasses import dataclass

import numpy as np

from .dof import DofTable, suggest
from .errors import RigError
from .reserved_names import CONSTANTS, FUNCTIONS, KEYWORDS


class ExpressionError(RigError):
    """A bad expression: ``problem``, the ``text`` and the 0-based ``position`` of the caret."""

    def __init__(self, problem: str, text: str, position: int | None = None, *, target: str | None = None,
                 file=None, prim=None):
        self.text = text
        self.position = position
        self.target = target
        head = f"expression for DOF {target!r}: " if target else "expression: "
        shown, caret = _excerpt(text, position)
        body = f"{head}{problem}\n    {shown}"
        if caret is not None:
            body += "\n    " + " " * caret + "^"
        super().__init__(body, file=file, prim=prim)
        self.problem_only = problem


#: Characters of an expression shown in a message; a longer text is cut around the caret.
_SHOWN = 120


def _excerpt(text: str, position: int | None) -> tuple[str, int | None]:
    """(the text as shown under a message, the caret's column in it): the whole text when
    short, else a window of :data:`_SHOWN` characters around ``position`` with '…' at the cuts;
    characters that do not print (line breaks, tabs, control characters) are shown as spaces
    so that the caret stays under its character."""
    caret = None if position is None else max(0, min(position, len(text)))
    start = 0
    if len(text) > _SHOWN:
        start = max(0, min((caret or 0) - _SHOWN // 2, len(text) - _SHOWN))
    end = min(len(text), start + _SHOWN)
    shown = "".join(c if c.isprintable() else " " for c in text[start:end])
    if start > 0:
        shown = "…" + shown
    if end < len(text):
        shown += "…"
    if caret is not None:
        caret = caret - start + (1 if start > 0 else 0)
    return shown, caret


# ----------------------------------------------------------------------------
# tokens
# ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Token:
    kind: str  # "num", "name", "op", "end"
    text: str
    pos: int
    value: float | None = None


#: Longest expression text accepted, in characters. The longest in the ICT rig is under 200.
MAX_LENGTH = 10_000
#: Deepest nesting accepted: each parenthesised group, function call, sign (``-x``),
#: exponent (``^``) and conditional (``?:``) opens one level inside the one it is in. Hand-
#: written rigs stay under 10. Sums and products of any length are flat (one :class:`Chain`),
#: so this limit also bounds the depth of the tree: the parser and every walk over the tree
#: stay far from Python's recursion limit.
MAX_DEPTH = 64
#: Largest magnitude of a number literal: the rig evaluates in float32 (beyond it, ``inf``).
MAX_LITERAL = float(np.finfo(np.float32).max)

_DIGITS = frozenset("0123456789")
_LETTERS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ_")
_SPACE = frozenset(" \t\n\r\f\v")
_NUMBER = re.compile(r"([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?")
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_OPS = ("<=", ">=", "==", "!=", "+", "-", "*", "/", "^", "(", ")", "[", "]", ",", "?", ":", "<", ">", "=")
#: Every character the language has (names, numbers, operators, spaces); '.', quotes and ';'
#: are in it only to be refused with their own message in :func:`tokenize`.
_CHARSET = _DIGITS | _LETTERS | _SPACE | frozenset("".join(_OPS) + ".'\";")


def tokenize(text: str) -> list[Token]:
    """Tokens of ``text``; refuses what is not part of the language (with a caret).

    Refused before anything else: a text longer than :data:`MAX_LENGTH` characters, and any
    character outside the language's ASCII set (non-ASCII letters and digits such as ``π``,
    ``ａ`` or ``٣``, other Unicode spaces, control characters), named by repr, code point and
    column. A number literal beyond ±:data:`MAX_LITERAL` (``1e999``) is refused too.
    """
    if not isinstance(text, str):
        raise ExpressionError(f"expression must be text, got {type(text).__name__}", repr(text)[:_SHOWN])
    n = len(text)
    if n > MAX_LENGTH:
        raise ExpressionError(f"the expression is {n} characters long; the limit is {MAX_LENGTH} "
                              "(MAX_LENGTH): split it over helper control DOFs", text)
    for i, c in enumerate(text):
        if c not in _CHARSET:
            raise ExpressionError(f"unexpected character {c!r} (U+{ord(c):04X}) at column {i + 1}: "
                                  "expressions are ASCII names, numbers, operators and spaces", text, i)
    out: list[Token] = []
    i = 0
    while i < n:
        c = text[i]
        if c in _SPACE:
            i += 1
            continue
        if c in _DIGITS or (c == "." and i + 1 < n and text[i + 1] in _DIGITS):
            m = _NUMBER.match(text, i)
            s = m.group(0)
            end = m.end()
            if end < n and text[end] in _LETTERS:
                raise ExpressionError(f"a number runs into a name ({text[i:end + 1]!r})", text, end)
            value = float(s)
            if not value <= MAX_LITERAL:
                raise ExpressionError(f"the number {s} is too large: the rig computes in float32, whose "
                                      f"largest value is {MAX_LITERAL:.4g}", text, i)
            out.append(Token("num", s, i, value))
            i = end
            continue
        if c in _LETTERS:
            m = _IDENT.match(text, i)
            out.append(Token("name", m.group(0), i))
            i = m.end()
            continue
        if c == ".":
            raise ExpressionError("attribute access ('.') is not part of the expression language; "
                                  "refer to DOFs by name", text, i)
        if c in "'\"":
            raise ExpressionError("strings are not part of the expression language", text, i)
        if text.startswith("**", i):
            raise ExpressionError("'**' is not an operator here; write powers as a ^ b", text, i)
        if c == ";":
            raise ExpressionError("one expression per DOF: ';' is not allowed", text, i)
        op = next((o for o in _OPS if text.startswith(o, i)), None)
        if op is None:
            raise ExpressionError(f"unexpected character {c!r}", text, i)
        out.append(Token("op", op, i))
        i += len(op)
    out.append(Token("end", "", n))
    return out


# ----------------------------------------------------------------------------
# the tree
# ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Num:
    value: float
    pos: int = 0


@dataclass(frozen=True)
class Ref:
    """A DOF by name (``index`` set when it was written ``DOF[n]``)."""
    name: str | None
    pos: int = 0
    index: int | None = None


@dataclass(frozen=True)
class Unary:
    op: str  # "-" or "+"
    operand: object
    pos: int = 0


@dataclass(frozen=True)
class Chain:
    """A left-associative run at one precedence level: ``first op x op y …`` =
    ``((first op x) op y) …``, ops all '+'/'-' or all '*'/'/'. Kept flat rather than
    as nested :class:`Binary` nodes so that a long sum is a shallow tree.

    rest: ((op, operand, pos of op), ...), at least one."""
    first: object
    rest: tuple
    pos: int = 0


@dataclass(frozen=True)
class Binary:
    op: str  # ^ < <= > >= == !=
    left: object
    right: object
    pos: int = 0


@dataclass(frozen=True)
class Cond:
    test: object
    then: object
    other: object
    pos: int = 0


@dataclass(frozen=True)
class Call:
    func: str
    args: tuple
    pos: int = 0


def _node_repr(node) -> str:
    return f"{type(node).__name__}<{to_text(node)}>"


# A node's repr is its canonical text (to_text), not the dataclass repr, which takes
# four Python frames per level of the tree.
for _cls in (Num, Ref, Unary, Chain, Binary, Cond, Call):
    _cls.__repr__ = _node_repr
del _cls

_COMPARE = ("<", "<=", ">", ">=", "==", "!=")


class _Parser:
    def __init__(self, text: str, target: str | None):
        self.text = text
        self.target = target
        self.toks = tokenize(text)
        self.i = 0
        self.depth = 0  # levels open (see MAX_DEPTH)

    def open(self, at: Token, levels: int = 1):
        """Go ``levels`` deeper (the caller goes back with ``self.depth -= levels``), refusing to go
        past :data:`MAX_DEPTH`; ``at`` is the token that opened the level, for the caret."""
        self.depth += levels
        if self.depth > MAX_DEPTH:
            self.error(f"the expression nests more than {MAX_DEPTH} levels deep at column {at.pos + 1} (the "
                       "limit, MAX_DEPTH; each '(', function call, sign, '^' and '?:' opens a level): split "
                       "it over helper control DOFs", at.pos)

    def error(self, problem, pos):
        raise ExpressionError(problem, self.text, pos, target=self.target)

    @property
    def tok(self) -> Token:
        return self.toks[self.i]

    def take(self) -> Token:
        t = self.toks[self.i]
        self.i += 1
        return t

    def at(self, *ops) -> bool:
        return self.tok.kind == "op" and self.tok.text in ops

    def expect(self, op, what):
        if not self.at(op):
            t = self.tok
            found = "the end" if t.kind == "end" else repr(t.text)
            self.error(f"expected {what}, found {found}", t.pos)
        return self.take()

    def finish(self):
        t = self.tok
        if t.kind != "end":
            if t.kind == "op" and t.text == "=":
                self.error("'=' assigns only once, at the start (target = expression); compare with '=='", t.pos)
            if t.kind == "op" and t.text in _COMPARE:
                self.error("comparisons do not chain; use parentheses", t.pos)
            self.error(f"unexpected {t.text!r} after a complete expression", t.pos)

    # The grammar's levels are folded into few methods (compare into expr, product into sum,
    # power and the signs into unary): a nesting level then costs 4 Python frames
    # (atom -> expr -> sum -> unary -> atom), so MAX_DEPTH levels stay far from the recursion limit.

    # expr := compare ('?' expr ':' expr)?      compare := sum (CMP sum)?
    def expr(self):
        test = self.sum()
        if self.at(*_COMPARE):
            op = self.take()
            test = Binary(op.text, test, self.sum(), op.pos)
        if self.at("?"):
            q = self.take()
            self.open(q)
            then = self.expr()
            self.expect(":", "':' of the conditional 'c ? a : b'")
            other = self.expr()
            self.depth -= 1
            return Cond(test, then, other, q.pos)
        return test

    # sum := product (('+'|'-') product)*      product := unary (('*'|'/') unary)*
    def sum(self):
        terms = []  # (op, product, pos); the first op is None
        op = None
        while True:
            first, rest = self.unary(), []
            while self.at("*", "/"):
                t = self.take()
                rest.append((t.text, self.unary(), t.pos))
            product = Chain(first, tuple(rest), rest[0][2]) if rest else first
            terms.append((op and op.text, product, op and op.pos))
            if not self.at("+", "-"):
                break
            op = self.take()
        if len(terms) == 1:
            return terms[0][1]
        return Chain(terms[0][1], tuple(terms[1:]), terms[1][2])

    # unary := ('-'|'+') unary | power          power := atom ('^' unary)?
    def unary(self):
        signs = []
        while self.at("-", "+"):
            signs.append(self.take())
            self.open(signs[-1])
        node = self.atom()
        if self.at("^"):
            op = self.take()
            self.open(op)
            node = Binary("^", node, self.unary(), op.pos)
            self.depth -= 1
        for sign in reversed(signs):
            node = Unary(sign.text, node, sign.pos)
        self.depth -= len(signs)
        return node

    def index_ref(self, name_tok):
        lb = self.expect("[", "'[' after DOF")
        t = self.tok
        neg = self.at("-")
        if t.kind != "num" or "." in t.text or "e" in t.text.lower():
            self.error("DOF[...] takes a non-negative integer literal" + (" (no negative indices)" if neg else ""),
                       t.pos if t.kind != "end" else lb.pos + 1)
        self.take()
        self.expect("]", "']'")
        return Ref(None, name_tok.pos, int(t.text))

    def atom(self):
        t = self.tok
        if t.kind == "num":
            self.take()
            return Num(t.value, t.pos)
        if t.kind == "name":
            self.take()
            name = t.text
            if name in KEYWORDS:
                what = "imports" if name in ("import", "from") else "Python"
                self.error(f"{name!r} is not part of the expression language (no {what}; only arithmetic, "
                           "comparisons, 'c ? a : b' and the functions " + ", ".join(FUNCTIONS) + ")", t.pos)
            if name.startswith("__"):
                self.error(f"{name!r}: dunder names are not part of the expression language", t.pos)
            if name == "DOF":
                return self.index_ref(t)
            if self.at("("):
                if name not in FUNCTIONS:
                    self.error(f"{name!r} is not a function of the expression language{suggest(name, FUNCTIONS)}; "
                               "the functions are " + ", ".join(FUNCTIONS), t.pos)
                opening = self.take()
                self.open(opening)
                args = [self.expr()]
                while self.at(","):
                    self.take()
                    args.append(self.expr())
                self.expect(")", f"')' closing {name}(")
                self.depth -= 1
                lo, hi = FUNCTIONS[name]
                if len(args) < lo or (hi is not None and len(args) > hi):
                    want = f"{lo}" if lo == hi else (f"{lo} or more" if hi is None else f"{lo} to {hi}")
                    self.error(f"{name}() takes {want} argument{'s' if want != '1' else ''}, got {len(args)}",
                               t.pos)
                return Call(name, tuple(args), t.pos)
            if name in FUNCTIONS:
                self.error(f"function {name!r} must be called: {name}(...)", t.pos)
            if self.at("["):
                self.error(f"indexing is only DOF[n]; {name!r} cannot be indexed", self.tok.pos)
            if name in CONSTANTS:
                return Num(CONSTANTS[name], t.pos)
            return Ref(name, t.pos)
        if self.at("("):
            opening = self.take()
            self.open(opening)
            node = self.expr()
            self.expect(")", "')'")
            self.depth -= 1
            return node
        if t.kind == "end":
            self.error("the expression ends too early", t.pos)
        self.error(f"unexpected {t.text!r}", t.pos)


def parse(text: str, target: str | None = None):
    """The tree of one expression (the right-hand side). Raises ExpressionError."""
    p = _Parser(text, target)
    if p.tok.kind == "end":
        p.error("empty expression", 0)
    node = p.expr()
    p.finish()
    return node


def parse_statement(text: str):
    """``"target = expr"`` -> (target Ref, tree, right-hand-side text)."""
    p = _Parser(text, None)
    t = p.tok
    if t.kind != "name":
        p.error("a statement starts with the DOF it sets: name = expression or DOF[n] = expression", t.pos)
    p.take()
    if t.text == "DOF":
        target = p.index_ref(t)
    elif t.text in FUNCTIONS or t.text in CONSTANTS or t.text in KEYWORDS:
        p.error(f"{t.text!r} cannot be assigned to", t.pos)
    else:
        target = Ref(t.text, t.pos)
    eq = p.expect("=", "'=' after the DOF that is set")
    p.target = t.text if target.name else f"DOF[{target.index}]"
    if p.tok.kind == "end":
        p.error("nothing after '='", eq.pos + 1)
    node = p.expr()
    p.finish()
    return target, node, text[eq.pos + 1:].strip()


def references(node) -> list[Ref]:
    """Every Ref in the tree, left to right."""
    out: list[Ref] = []

    def walk(n):
        if isinstance(n, Ref):
            out.append(n)
        elif isinstance(n, Unary):
            walk(n.operand)
        elif isinstance(n, Chain):
            walk(n.first)
            for _, x, _ in n.rest:
                walk(x)
        elif isinstance(n, Binary):
            walk(n.left)
            walk(n.right)
        elif isinstance(n, Cond):
            walk(n.test)
            walk(n.then)
            walk(n.other)
        elif isinstance(n, Call):
            for a in n.args:
                walk(a)

    walk(node)
    return out


def resolve(node, table: DofTable, text: str, target: str):
    """The tree with every ``DOF[n]`` turned into a name and every name checked against ``table``."""
    def fix(n):
        if isinstance(n, Ref):
            if n.name is None:
                if not 0 <= n.index < len(table):
                    raise ExpressionError(f"DOF[{n.index}] is out of range: the rig has {len(table)} DOFs "
                                          f"(DOF[0] … DOF[{len(table) - 1}])", text, n.pos, target=target)
                return Ref(table.names[n.index], n.pos, n.index)
            if n.name not in table:
                raise ExpressionError(f"unknown DOF {n.name!r}{suggest(n.name, table.names)}", text, n.pos,
                                      target=target)
            return n
        if isinstance(n, Unary):
            return Unary(n.op, fix(n.operand), n.pos)
        if isinstance(n, Chain):
            first, rest = fix(n.first), []
            for op, x, pos in n.rest:  # loops and map(), not comprehensions: one frame per level
                rest.append((op, fix(x), pos))
            return Chain(first, tuple(rest), n.pos)
        if isinstance(n, Binary):
            return Binary(n.op, fix(n.left), fix(n.right), n.pos)
        if isinstance(n, Cond):
            return Cond(fix(n.test), fix(n.then), fix(n.other), n.pos)
        if isinstance(n, Call):
            return Call(n.func, tuple(map(fix, n.args)), n.pos)
        return n

    return fix(node)


def to_text(node) -> str:
    """Canonical text of a tree (fully parenthesised where it matters); parses back to the same tree
    (within :data:`MAX_DEPTH`: the parentheses of a long chain each open a level)."""
    if isinstance(node, Num):
        return repr(float(node.value))
    if isinstance(node, Ref):
        return node.name if node.name is not None else f"DOF[{node.index}]"
    if isinstance(node, Unary):
        return f"({node.op}{to_text(node.operand)})"
    if isinstance(node, Chain):
        out = to_text(node.first)
        for op, x, _ in node.rest:
            out = f"({out} {op} {to_text(x)})"
        return out
    if isinstance(node, Binary):
        return f"({to_text(node.left)} {node.op} {to_text(node.right)})"
    if isinstance(node, Cond):
        return f"({to_text(node.test)} ? {to_text(node.then)} : {to_text(node.other)})"
    if isinstance(node, Call):
        return f"{node.func}({', '.join(map(to_text, node.args))})"
    raise TypeError(node)


# ----------------------------------------------------------------------------
# drjit compilation
# ----------------------------------------------------------------------------

#: The operators of a :class:`Chain` (drjit and NumPy arrays alike; '/' is IEEE division in both).
_ARITHMETIC = {"+": operator.add, "-": operator.sub, "*": operator.mul, "/": operator.truediv}


def _dr():
    from .backend import dr, Float

    return dr, Float


def _pow_dr(x, y):
    """C ``pow`` over drjit Floats: negative bases with integral exponents, 0^0 = 1."""
    dr, Float = _dr()
    x = Float(x) if not isinstance(x, Float) else x
    y = Float(y) if not isinstance(y, Float) else y
    p = dr.power(dr.abs(x), y)
    integral = dr.round(y) == y
    odd = integral & (dr.round(y * 0.5) != y * 0.5)
    neg = x < 0
    out = dr.select(neg, dr.select(integral, dr.select(odd, -p, p), dr.nan), p)
    # drjit's power of a NaN base can come out finite (pow(NaN, 0.9995) = 6e-36): C's rules.
    out = dr.select(dr.isnan(x) | dr.isnan(y), dr.nan, out)
    return dr.select((y == 0) | (x == 1), 1.0, out)


def _smoothstep_dr(e0, e1, x):
    dr, _ = _dr()
    t = dr.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _dr_functions():
    dr, Float = _dr()

    def fold(f, args):
        out = args[0]
        for a in args[1:]:
            out = f(out, a)
        return out

    return {
        "sin": dr.sin, "cos": dr.cos, "tan": dr.tan, "asin": dr.asin, "acos": dr.acos, "atan": dr.atan,
        "atan2": dr.atan2, "exp": dr.exp, "log": dr.log, "sqrt": dr.sqrt, "abs": dr.abs,
        "min": lambda *a: fold(dr.minimum, a), "max": lambda *a: fold(dr.maximum, a),
        "clamp": lambda x, lo, hi: dr.minimum(dr.maximum(x, lo), hi),
        "lerp": lambda a, b, t: a + (b - a) * t,
        "smoothstep": _smoothstep_dr, "pow": _pow_dr,
    }


def compile_drjit(node):
    """A function ``f(env) -> Float`` evaluating the (resolved) tree with drjit ops;
    ``env`` maps DOF names to ``Float`` (width F, or 1 for a constant)."""
    dr, Float = _dr()
    funcs = _dr_functions()

    def as_float(v):
        return v if isinstance(v, Float) else Float(v)

    def build(n):
        if isinstance(n, Num):
            v = float(n.value)
            return lambda env: v
        if isinstance(n, Ref):
            name = n.name
            return lambda env: env[name]
        if isinstance(n, Unary):
            f = build(n.operand)
            return (lambda env: -as_float(f(env))) if n.op == "-" else f
        if isinstance(n, Chain):
            first = build(n.first)
            rest = []
            for op, x, _ in n.rest:  # loops and map(), not comprehensions: one frame per level
                rest.append((_ARITHMETIC[op], build(x)))

            def chain(env):  # a loop, not nested calls: a 1000-term sum is one frame deep
                v = as_float(first(env))
                for f, g in rest:
                    v = f(v, g(env))
                return v

            return chain
        if isinstance(n, Binary):
            a, b = build(n.left), build(n.right)
            op = n.op
            if op == "^":
                return lambda env: _pow_dr(a(env), b(env))
            cmp = {"<": lambda x, y: x < y, "<=": lambda x, y: x <= y, ">": lambda x, y: x > y,
                   ">=": lambda x, y: x >= y, "==": lambda x, y: x == y, "!=": lambda x, y: x != y}[op]
            return lambda env: dr.select(cmp(as_float(a(env)), as_float(b(env))), Float(1.0), Float(0.0))
        if isinstance(n, Cond):
            t, x, y = build(n.test), build(n.then), build(n.other)
            return lambda env: dr.select(as_float(t(env)) != 0, as_float(x(env)), as_float(y(env)))
        if isinstance(n, Call):
            f = funcs[n.func]
            args = list(map(build, n.args))

            def call(env):
                values = []
                for g in args:
                    values.append(as_float(g(env)))
                return f(*values)

            return call
        raise TypeError(n)

    body = build(node)
    return lambda env: as_float(body(env))


# ----------------------------------------------------------------------------
# NumPy oracle
# ----------------------------------------------------------------------------

def _pow_np(x, y):
    with np.errstate(all="ignore"):
        return np.power(x, y)


def _smoothstep_np(e0, e1, x):
    with np.errstate(all="ignore"):
        t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


_NP_FUNCS = {
    "sin": np.sin, "cos": np.cos, "tan": np.tan, "asin": np.arcsin, "acos": np.arccos, "atan": np.arctan,
    "atan2": np.arctan2, "exp": np.exp, "log": np.log, "sqrt": np.sqrt, "abs": np.abs,
    "min": lambda *a: np.minimum.reduce(np.broadcast_arrays(*a)),
    "max": lambda *a: np.maximum.reduce(np.broadcast_arrays(*a)),
    "clamp": lambda x, lo, hi: np.minimum(np.maximum(x, lo), hi),
    "lerp": lambda a, b, t: a + (b - a) * t,
    "smoothstep": _smoothstep_np, "pow": _pow_np,
}


def evaluate_numpy(node, env: dict) -> np.ndarray:
    """The (resolved) tree evaluated in float64 NumPy: the slow, obvious reference.
    env: name -> (F,) array or float. Returns (F,) float64 (or a 0-d array)."""
    def ev(n):
        if isinstance(n, Num):
            return np.float64(n.value)
        if isinstance(n, Ref):
            return np.asarray(env[n.name], np.float64)
        if isinstance(n, Unary):
            v = ev(n.operand)
            return -v if n.op == "-" else v
        if isinstance(n, Chain):
            v = ev(n.first)
            with np.errstate(all="ignore"):
                for op, x, _ in n.rest:
                    v = _ARITHMETIC[op](v, ev(x))
            return v
        if isinstance(n, Binary):
            a, b = ev(n.left), ev(n.right)
            with np.errstate(all="ignore"):
                if n.op == "^":
                    return _pow_np(a, b)
                ops = {"<": np.less, "<=": np.less_equal, ">": np.greater, ">=": np.greater_equal,
                       "==": np.equal, "!=": np.not_equal}
                return ops[n.op](a, b).astype(np.float64)
        if isinstance(n, Cond):
            return np.where(ev(n.test) != 0, ev(n.then), ev(n.other))
        if isinstance(n, Call):
            with np.errstate(all="ignore"):
                return np.asarray(_NP_FUNCS[n.func](*map(ev, n.args)), np.float64)
        raise TypeError(n)

    return ev(node)


# ----------------------------------------------------------------------------
# a set of expressions over a DOF table
# ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Expression:
    """One parsed, resolved expression: ``target = text``.

    target: the DOF it sets. text: the right-hand side as written. tree: the
    resolved tree (names only). inputs: the DOF names it reads, in first-use
    order.
    """

    target: str
    text: str
    tree: object
    inputs: tuple[str, ...]

    def __str__(self) -> str:
        return f"{self.target} = {self.text}"


class ExpressionGraph:
    """Expressions over a :class:`DofTable`, in dependency order, compiled once.

    expressions: mapping target name -> right-hand-side text, or an iterable of
    statements ``"target = expr"`` (``DOF[n]`` allowed on either side; n
    indexes ``table``). Raises ExpressionError for bad text, unknown names or
    a cycle; RigError for a target set twice.

    ``order``: the expressions in evaluation order (each after every
    expression that computes one of its inputs; ties keep DOF order).
    ``run_drjit(env)`` / ``run_numpy(env)`` evaluate them all: ``env`` maps
    names to values (drjit ``Float`` of width F, or floats; NumPy arrays for
    the oracle); results are written into a copy of ``env`` in order (each
    passed through ``clamp[target]`` when given) and the copy is returned.
    Both keep IEEE semantics (``0/0`` is NaN); ``run_drjit(..., check=True)``
    instead refuses a computed DOF that is NaN or ±inf (see there): the rig's
    push model (:meth:`rig.controls.ControlledRig.evaluate_dofs`) runs so.
    """

    def __init__(self, table: DofTable, expressions, *, file=None, prim=None):
        self.table = table
        self.file, self.prim = file, prim
        items: list[tuple[str, str, object]] = []
        if isinstance(expressions, dict):
            for target, text in expressions.items():
                if target not in table:
                    raise RigError(f"expression sets unknown DOF {target!r}{suggest(target, table.names)}",
                                   file=file, prim=prim)
                try:
                    tree = parse(text, target)
                except ExpressionError as err:
                    raise ExpressionError(err.problem_only, err.text, err.position, target=target,
                                          file=file, prim=prim) from None
                items.append((target, text.strip(), tree))
        else:
            for stmt in expressions:
                try:
                    ref, tree, rhs = parse_statement(stmt)
                except ExpressionError as err:
                    raise ExpressionError(err.problem_only, err.text, err.position, target=err.target,
                                          file=file, prim=prim) from None
                if ref.name is None:
                    if not 0 <= ref.index < len(table):
                        raise ExpressionError(f"DOF[{ref.index}] is out of range: the rig has {len(table)} DOFs",
                                              stmt, ref.pos, file=file, prim=prim)
                    target = table.names[ref.index]
                else:
                    target = ref.name
                    if target not in table:
                        raise ExpressionError(f"unknown DOF {target!r}{suggest(target, table.names)}", stmt,
                                              ref.pos, file=file, prim=prim)
                items.append((target, rhs, tree))
        by_target: dict[str, Expression] = {}
        for target, text, tree in items:
            if target in by_target:
                raise RigError(f"DOF {target!r} is set by two expressions: {by_target[target].text!r} and "
                               f"{text!r}", file=file, prim=prim)
            try:
                resolved = resolve(tree, table, text, target)
            except ExpressionError as err:
                raise ExpressionError(err.problem_only, err.text, err.position, target=target,
                                      file=file, prim=prim) from None
            inputs = tuple(dict.fromkeys(r.name for r in references(resolved)))
            by_target[target] = Expression(target, text, resolved, inputs)
        self.order: tuple[Expression, ...] = self._sort(by_target, file, prim)
        self.by_target = {e.target: e for e in self.order}
        self._compiled = [(e.target, compile_drjit(e.tree)) for e in self.order]

    def _sort(self, exprs: dict, file, prim) -> tuple[Expression, ...]:
        """Kahn's algorithm, ties in DOF-table order; a cycle names its members."""
        import heapq

        pos = {n: i for i, n in enumerate(self.table.names)}
        deps = {t: {i for i in e.inputs if i in exprs} for t, e in exprs.items()}
        for t, e in exprs.items():
            if t in e.inputs:
                ref = next(r for r in references(e.tree) if r.name == t)
                raise ExpressionError(f"cycle: DOF {t!r} is computed from itself", e.text, ref.pos,
                                      target=t, file=file, prim=prim)
        users: dict[str, list[str]] = {t: [] for t in exprs}
        for t, ds in deps.items():
            for d in ds:
                users[d].append(t)
        waiting = {t: len(ds) for t, ds in deps.items()}
        ready = [(pos[t], t) for t, k in waiting.items() if k == 0]
        heapq.heapify(ready)
        out = []
        while ready:
            _, t = heapq.heappop(ready)
            out.append(exprs[t])
            for u in users[t]:
                waiting[u] -= 1
                if waiting[u] == 0:
                    heapq.heappush(ready, (pos[u], u))
        if len(out) < len(exprs):
            left = {t for t, k in waiting.items() if k > 0}
            # walk inputs inside the remainder until a name repeats: that loop is a cycle
            start = min(left, key=pos.get)
            path, seen = [start], {start: 0}
            while True:
                nxt = min((d for d in deps[path[-1]] if d in left), key=pos.get)
                if nxt in seen:
                    cycle = path[seen[nxt]:] + [nxt]
                    break
                seen[nxt] = len(path)
                path.append(nxt)
            members = sorted(set(cycle), key=pos.get)
            chain = " -> ".join(cycle)
            raise RigError(f"expressions form a cycle among DOFs {', '.join(members)}: {chain} "
                           "(each is computed from the next)", file=file, prim=prim)
        return tuple(out)

    def __len__(self) -> int:
        return len(self.order)

    @property
    def targets(self) -> tuple[str, ...]:
        return tuple(e.target for e in self.order)

    def run_drjit(self, env: dict, clamp: dict | None = None, *, check: bool = False, frames=None) -> dict:
        """The expressions over ``env`` (see the class docstring).

        check: refuse a value that is NaN or ±inf at any frame with a RigError naming the DOF,
        the frame (``frames[i]``, (F,) shot frames, when given; else the lane i) and the
        expression, the first in evaluation order (a NaN spreads to the DOFs computed from it).
        The value is checked before its clamp, which would turn ±inf into a bound. Cost: one
        reduction over the batch for all expressions together; the values stay unevaluated.
        """
        dr = _dr()[0]
        env = dict(env)
        finite, computed = None, []
        for target, fn in self._compiled:
            v = fn(env)
            if check:
                ok = dr.isfinite(v)
                finite = ok if finite is None else finite & ok
                computed.append((target, v))
            if clamp and target in clamp:
                lo, hi = clamp[target]
                v = dr.clip(v, lo, hi)
            env[target] = v
        if finite is not None and not dr.all(finite):
            self._refuse_non_finite(computed, frames)
        return env

    def _refuse_non_finite(self, computed, frames):
        """The RigError (one line) for the first of ``computed`` ((target, Float)) that is not
        finite somewhere. Only runs when the check failed, so it may copy to the host."""
        for target, v in computed:
            values = np.atleast_1d(np.array(v, np.float64))
            bad = np.flatnonzero(~np.isfinite(values))
            if bad.size == 0:
                continue
            i = int(bad[0])
            what = {math.inf: "inf", -math.inf: "-inf"}.get(float(values[i]), "NaN")
            label = "frame" if frames is not None else "row"
            keys = np.atleast_1d(np.asarray(frames, np.float64)) if frames is not None else None
            if values.size == 1 and keys is not None and keys.size > 1:  # a value that is the same every frame
                at = f"every frame ({keys[0]:g} to {keys[-1]:g})"
            elif values.size == 1:
                at = f"{label} {keys[0]:g}" if keys is not None else "every row of the batch"
            else:
                at = f"{label} {keys[i]:g}" if keys is not None else f"row {i} of the batch"
                if bad.size > 1:
                    at += f" ({bad.size} of {values.size} {label}s)"
            text = " ".join(self.by_target[target].text.split())
            if len(text) > _SHOWN:
                text = text[:_SHOWN] + "…"
            raise RigError(f"DOF {target!r} is {what} at {at}: expression {target} = {text} "
                           "(a NaN or inf value would break the geometry)", file=self.file, prim=self.prim)
        # (evaluated alone, every value came out finite: name the candidates rather than none)
        names = ", ".join(repr(t) for t, _ in computed)
        raise RigError(f"an expression is NaN or inf at some frame (DOFs {names})", file=self.file, prim=self.prim)

    def run_numpy(self, env: dict, clamp: dict | None = None) -> dict:
        env = {k: np.asarray(v, np.float64) for k, v in env.items()}
        for e in self.order:
            v = evaluate_numpy(e.tree, env)
            if clamp and e.target in clamp:
                v = np.clip(v, *clamp[e.target])
            env[e.target] = v
        return env

    def drives(self, name: str) -> tuple[str, ...]:
        """Every DOF that ``name`` influences through expressions (transitively), in evaluation order."""
        reached = {name}
        out = []
        for e in self.order:
            if any(i in reached for i in e.inputs):
                reached.add(e.target)
                out.append(e.target)
        return tuple(out)


__all__ = ["ExpressionError", "ExpressionGraph", "Expression", "FUNCTIONS", "CONSTANTS", "KEYWORDS",
           "tokenize", "parse", "parse_statement", "resolve", "references", "compile_drjit",
           "evaluate_numpy", "to_text", "Num", "Ref", "Unary", "Chain", "Binary", "Cond", "Call", "MAX_LENGTH",
           "MAX_DEPTH", "MAX_LITERAL"]
