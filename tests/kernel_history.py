"""Which kernels a render builds: the check behind "no kernel is compiled after frame 1"."""

from __future__ import annotations

from rig.backend import dr


def render_recording_kernels(renderer, frames: list, out) -> tuple[list, list, list]:
    """``renderer.render(frames, out)`` with Dr.Jit's kernel history on: (the results, every
    JIT kernel launched, those that were compiled or loaded from the disk cache rather than
    found in memory). The history flag is put back as it was."""
    was = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history_clear()
    try:
        results = renderer.render(frames, out)
        history = dr.kernel_history([dr.KernelType.JIT])
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, was)
    new = [e for e in history if not e.get("cache_hit", True) or e.get("cache_disk", False)]
    return results, history, new
