"""The expression language's reserved names: its functions, constants and the Python words it refuses.

A leaf module (it imports nothing from rig) so that :mod:`rig.expressions`, which parses
with them, and :mod:`rig.dof`, which keeps DOFs from being named like them, both import
it at the top.
"""

from __future__ import annotations

import math

#: name -> (min args, max args or None for variadic)
FUNCTIONS: dict[str, tuple[int, int | None]] = {
    "sin": (1, 1), "cos": (1, 1), "tan": (1, 1), "asin": (1, 1), "acos": (1, 1), "atan": (1, 1),
    "atan2": (2, 2), "exp": (1, 1), "log": (1, 1), "sqrt": (1, 1), "abs": (1, 1),
    "min": (2, None), "max": (2, None), "clamp": (3, 3), "lerp": (3, 3), "smoothstep": (3, 3),
    "pow": (2, 2),
}
CONSTANTS: dict[str, float] = {"pi": math.pi, "e": math.e}
#: Python words that have no place in an expression; named in the error.
KEYWORDS = frozenset({
    "import", "from", "lambda", "def", "class", "exec", "eval", "compile", "open", "globals",
    "locals", "getattr", "setattr", "delattr", "for", "while", "if", "else", "and", "or", "not",
    "in", "is", "return", "yield", "with", "as", "del", "global", "nonlocal", "assert", "raise",
    "try", "except", "finally", "pass", "break", "continue", "None", "True", "False",
})
