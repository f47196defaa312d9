"""Which code made a file: the git commit of the checkout facerender runs from.

Recorded once per job in each frame's EXR header (``facerender:gitCommit``),
so a frame can be traced to the exact source that rendered it. Resolve it once
per process, not per frame: it runs ``git``.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

# The repository root when facerender runs from a checkout (pipeline/output/../..).
REPO_ROOT = Path(__file__).resolve().parents[2]

# git answers in milliseconds; a hung network filesystem must not hang a render.
GIT_TIMEOUT_S = 5.0


def git_commit(root: str | Path = REPO_ROOT) -> str | None:
    """HEAD's full commit hash of the git checkout whose top folder is ``root``,
    with ``+dirty`` appended when tracked files differ from HEAD or files
    that .gitignore does not exclude are untracked (either way the commit
    alone does not reproduce the tree).

    None when git is not installed, ``root`` is not the top of a checkout
    (e.g. facerender installed from a wheel into some other repository's
    virtualenv), the repository has no commit yet, or git does not answer in
    ``GIT_TIMEOUT_S`` seconds.
    """
    root = Path(root).resolve()
    # Ask about root and nothing else (an inherited GIT_DIR would redirect
    # git), and never take the index lock: other processes may be using git.
    env = {k: v for k, v in os.environ.items() if k not in ("GIT_DIR", "GIT_WORK_TREE", "GIT_INDEX_FILE")}
    env["GIT_OPTIONAL_LOCKS"] = "0"

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, check=True,
                              timeout=GIT_TIMEOUT_S, env=env, stdin=subprocess.DEVNULL).stdout.strip()

    try:
        if Path(git("rev-parse", "--show-toplevel")).resolve() != root:
            return None
        head = git("rev-parse", "--verify", "HEAD")
        changes = git("status", "--porcelain")
    except (OSError, subprocess.SubprocessError):  # no git, not a checkout, no commit, timeout
        return None
    return head + ("+dirty" if changes else "")
