"""The DOF groups' share of ``facerender bench rig``: keyed groups against their members keyed directly.

Workload: the bench's ICT stage (:func:`pipeline.bench.bench_rig.build_bench_stage`) with
the ``shapes`` rig active and all five ICT groups (:data:`rig.facs.FACS_GROUPS`: smile,
blink, head turn / nod / tilt — 12 members) keyed on every frame. The peer is the same
stage with those 12 member DOFs keyed directly to the values the groups give, so both
evaluate identical poses (checked: Φ agrees). Reported, best of at least 9 interleaved
runs at F frames: ``ControlledRig.evaluate`` ms per frame for each, their ratio, and the
whole-call cost of sampling Φ (``sample_dofs``) for each — the difference is what the
groups add.
"""

from __future__ import annotations

import time

import numpy as np

GROUP_REPEATS = 9


def use_shapes_rig(stage, controls_prim: str) -> None:
    """Make ``shapes`` the active rig of ``controls_prim`` (the ICT groups' members are free there)."""
    from pxr import Sdf

    stage.OverridePrim(controls_prim).CreateAttribute("facerender:activeRig", Sdf.ValueTypeNames.Token).Set("shapes")


def key_bench_groups(stage, controls_prim: str, num_frames: int) -> None:
    """Select the ``shapes`` rig and key every ICT group on frames 1 … num_frames (sines
    within each group's range)."""
    from rig.controls import key_groups
    from rig.facs import FACS_GROUPS

    use_shapes_rig(stage, controls_prim)
    f = np.arange(1, num_frames + 1, dtype=np.float64)
    s = 2.0 * np.pi * (f - 1) / max(num_frames, 1)
    keys = {}
    for k, (name, ((lo, hi), _, _)) in enumerate(FACS_GROUPS.items()):
        wave = np.sin((k + 1) * s + k)
        keys[name] = list(zip(f, np.where(wave >= 0, hi * wave, -lo * wave)))
    key_groups(stage, controls_prim, keys)


def measure_groups(build_stage, num_frames: int, f_count: int, repeats: int,
                   skel_root: str = "/ICTFace") -> dict:
    """Grouped vs direct at F = ``f_count``; ``build_stage()`` makes a fresh bench stage of
    ``num_frames`` frames (``bench_rig.build_bench_stage``) with the ICT character at
    ``skel_root``. Returns ``{"frames", "groups", "members", "grouped", "direct" (ms per
    frame, best), "ratio" (grouped / direct), "phi_grouped_ms", "phi_direct_ms" (best
    sample_dofs call), "phi_max_diff", "repeats"}``."""
    from rig.backend import dr
    from rig.controls import key_dofs, load_rig

    controls_prim = f"{skel_root}/Controls"
    grouped_stage = build_stage()
    key_bench_groups(grouped_stage, controls_prim, num_frames)
    grouped = load_rig(grouped_stage, skel_root=skel_root)
    times = np.arange(1, num_frames + 1, dtype=np.float64)
    phi_all = grouped.sample_dofs(times)
    members = sorted({m for g in grouped.controls.groups.values() for m in g.members}, key=grouped.dofs.index)
    direct_stage = build_stage()
    use_shapes_rig(direct_stage, controls_prim)
    key_dofs(direct_stage, controls_prim, {m: list(zip(times, phi_all[:, grouped.dofs.index(m)])) for m in members})
    direct = load_rig(direct_stage, skel_root=skel_root)

    def finish(frames):
        dr.eval(*[a for m in frames for a in (m.points, m.normals) if a is not None])
        dr.sync_thread()

    t = times[:f_count]
    diff = float(np.abs(grouped.sample_dofs(t) - direct.sample_dofs(t)).max())
    for r in (grouped, direct):
        finish(r.evaluate(t, attributes=False))  # warm-up: kernels compiled
    runs = {"grouped": [], "direct": [], "phi_grouped_ms": [], "phi_direct_ms": []}
    repeats = max(repeats, GROUP_REPEATS)
    for _ in range(repeats):  # interleaved, so both see the same machine state
        for name, r in (("grouped", grouped), ("direct", direct)):
            time.sleep(0.05)
            t0 = time.perf_counter()
            finish(r.evaluate(t, attributes=False))
            runs[name].append((time.perf_counter() - t0) * 1e3 / f_count)
            t0 = time.perf_counter()
            r.sample_dofs(t)
            runs[f"phi_{name}_ms"].append((time.perf_counter() - t0) * 1e3)
    best = {k: min(v) for k, v in runs.items()}
    return {"frames": f_count, "groups": len(grouped.controls.groups), "members": len(members), **best,
            "ratio": best["grouped"] / best["direct"], "phi_max_diff": diff, "repeats": repeats}


def format_groups(g: dict) -> str:
    """One line of ``facerender bench rig``'s table."""
    added = g["phi_grouped_ms"] - g["phi_direct_ms"]
    return (f"groups (F={g['frames']}, {g['groups']} groups over {g['members']} members keyed every frame, "
            f"'shapes' rig; best of {g['repeats']}): evaluate {g['grouped']:.3f} ms/frame vs members keyed "
            f"directly {g['direct']:.3f} ms/frame: ratio {g['ratio']:.3f}; sampling Φ {g['phi_grouped_ms']:.2f} "
            f"vs {g['phi_direct_ms']:.2f} ms per call (groups add {added:.2f} ms = "
            f"{100 * added / (g['direct'] * g['frames']):.2f} % of the direct call; Φ agrees to {g['phi_max_diff']:.2g})")


__all__ = ["measure_groups", "format_groups", "key_bench_groups", "use_shapes_rig", "GROUP_REPEATS"]
