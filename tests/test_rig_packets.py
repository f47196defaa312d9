"""The rig's fast paths against its slow ones, bit for bit: packet gathers (16-float
skinning records, a lane's weights adjacent, 4-float offset records) against one
gather per float, and ``Rig.evaluate`` (numpy pose, no Pose tensors) against
``evaluate_pose(sample_pose(...))``; on the synthetic rig and the ICT head."""

from __future__ import annotations

import numpy as np
import pytest

import rig.rig as rig_mod
from rig import morph, skeleton, skinning, transforms
from rig.backend import Float, UInt32, dr, jit
from rig.character import BlendShape
from rig.rig import Rig

RNG = np.random.default_rng(19)


def _unit_quats(shape):
    q = RNG.normal(size=shape + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_packed_rows_hold_the_rows():
    """skinning_rows_packed_np holds skinning_rows_np's 12 entries per (joint, frame)
    in a 16-float record (last 4 zero)."""
    F, J = 5, 4
    parents = np.array([-1, 0, 1, 1])
    t, q, s = RNG.normal(size=(F, J, 3)), _unit_quats((F, J)), RNG.uniform(0.5, 2, (F, J, 3))
    bind = skeleton.bind_table(transforms.compose_trs(RNG.normal(size=(J, 3)), _unit_quats((J,)), np.ones((J, 3))),
                               np.eye(4))
    rows = skeleton.skinning_rows_np(t, q, s, parents, bind)            # (12, J·F)
    packed = skeleton.skinning_rows_packed_np(t, q, s, parents, bind).reshape(J * F, 16)
    np.testing.assert_array_equal(packed[:, :12], rows.T)
    assert not packed[:, 12:].any()


def test_lbs_from_packed_rows_bit_for_bit():
    """LBS of points and normals (with the zero-weight influence loop) reads the
    same numbers from the packed records as from the 12 row arrays."""
    N, E, J, F = 37, 3, 5, 4
    idx = RNG.integers(0, J, (N, E))
    w = RNG.uniform(size=(N, E)).astype(np.float32)
    w[RNG.uniform(size=(N, E)) < 0.4] = 0.0
    ridx, rw, count = skinning.nonzero_first_np(idx, w)
    t, q, s = RNG.normal(size=(F, J, 3)), _unit_quats((F, J)), RNG.uniform(0.5, 2, (F, J, 3))
    args = (t, q, s, np.array([-1, 0, 0, 2, 3]), np.repeat(np.eye(4)[None], J, axis=0))
    rows = [Float(r) for r in skeleton.skinning_rows_np(*args)]
    packed = Float(skeleton.skinning_rows_packed_np(*args))
    lane = dr.arange(UInt32, N * F)
    point, frame = lane // F, lane % F
    p = dr.gather(jit.Array3f, Float(RNG.normal(size=N * 3).astype(np.float32)), point)
    n = dr.gather(jit.Array3f, Float(RNG.normal(size=N * 3).astype(np.float32)), point)
    out = []
    for table in (rows, packed):
        out.append(skinning.lbs(point, frame, F, E, UInt32(ridx.reshape(-1)), Float(rw.reshape(-1)), table, p, n,
                                count=dr.gather(UInt32, UInt32(count), point)))
    for a, b in zip(*out):
        np.testing.assert_array_equal(np.array(a), np.array(b))
    assert np.abs(np.array(out[0][0])).max() > 0


@pytest.mark.parametrize("normals", [True, False], ids=["normal-offsets", "points-only"])
def test_interleaved_morph_bit_for_bit(normals):
    """accumulate_blocked with the interleaved weights and packed offset records
    (every B a lane can carry: 1, 2, 4, 8, 16) sums the same terms as the
    frame-blocked, one-gather-per-float walk."""
    N, K, F = 29, 4, 37
    shapes = tuple(BlendShape(f"/s{k}", f"s{k}", np.sort(RNG.choice(N, 6 + 4 * k, replace=False)).astype(np.int32),
                              RNG.normal(size=(6 + 4 * k, 3)).astype(np.float32),
                              RNG.normal(size=(6 + 4 * k, 3)).astype(np.float32) if normals else None)
                   for k in range(K))
    lay = morph.build_layout(shapes, N)
    table = morph.JaggedLayout.build(lay, normals, sort=False)
    assert (table.dnrm is not None) == normals
    dev = table.to_device()
    tables = morph.SubShapeTables.build(lay, np.arange(K))
    rest = Float(RNG.normal(size=N * 3).astype(np.float32))
    for frames in (1, 2, 5, 9, F):
        B, Fb = morph.frame_blocking(frames)
        W = RNG.uniform(-1, 2, (frames, K)).astype(np.float32)
        w = morph.sub_shape_weights_blocked_np(W, tables, B, Fb)
        lane = dr.arange(UInt32, N * Fb)
        pos, fb = lane // Fb, lane % Fb
        p0 = dr.gather(jit.Array3f, rest, pos)
        slow = morph.accumulate_blocked(pos, fb, Fb, B, dev, Float(w), [p0] * B, [p0] * B)
        fast = morph.accumulate_blocked(pos, fb, Fb, B, dev, Float(morph.interleave_frames_np(w, K, B, Fb)),
                                        [p0] * B, [p0] * B, interleaved=True)
        for a, b in zip(slow[0] + slow[1], fast[0] + fast[1]):
            np.testing.assert_array_equal(np.array(b), np.array(a))


def _evaluate_each_way(rig, times, switch: str):
    """rig.evaluate(times) as numpy with rig.rig's fast-path ``switch`` on, then off."""
    saved = getattr(rig_mod, switch)
    out = []
    try:
        for flag in (True, False):
            setattr(rig_mod, switch, flag)
            out.append([m.numpy() for m in rig.evaluate(times)])
    finally:
        setattr(rig_mod, switch, saved)
    return out


def _evaluate_both(rig, times):
    """(packet gathers, one gather per float) results of rig.evaluate(times), numpy."""
    return _evaluate_each_way(rig, times, "PACKET_GATHERS")


def _assert_same(a, b):
    for (ap, an), (bp, bn) in zip(a, b):
        np.testing.assert_array_equal(ap, bp)
        assert (an is None) == (bn is None)
        if an is not None:
            np.testing.assert_array_equal(an, bn)


def test_packet_gathers_bit_for_bit_on_the_synthetic_rig(full_rig):
    """Every frame blocking (B = 1, 2, 4, 16 and padded ones), in-betweens, DQS and
    LBS meshes, animated or not: the packet gathers change no bit."""
    for times in ([1.0], [0.0, 2.5], [0.0, 4.0, 10.5, 11.0, 3.0], list(np.linspace(0.0, 11.0, 21))):
        fast, slow = _evaluate_both(full_rig, times)
        _assert_same(fast, slow)


def test_packet_gathers_bit_for_bit_on_the_ict_head(ict_asset):
    from test_rig_vs_usdskel import with_random_animation

    stage = with_random_animation(ict_asset, times=(0.0, 1.0), seed=5)
    rig = Rig.from_usd(stage)
    for times in ([0.3], list(np.linspace(0.0, 1.0, 20))):
        fast, slow = _evaluate_both(rig, times)
        _assert_same(fast, slow)
    assert np.abs(fast[0][0][-1] - fast[0][0][0]).max() > 1e-4  # the head did move


def test_evaluate_equals_evaluate_pose_of_sample_pose(full_rig):
    """Rig.evaluate samples the pose in numpy and skips the Pose tensors: the same
    geometry as evaluating the Pose sample_pose gives, bit for bit."""
    for times in ([2.5], [0.0, 4.0, 10.5, 11.0], list(np.linspace(0.0, 11.0, 17))):
        direct = [m.numpy() for m in full_rig.evaluate(times)]
        posed = [m.numpy() for m in full_rig.evaluate_pose(full_rig.sample_pose(times), times=times)]
        _assert_same(direct, posed)
        for key, value in full_rig._sample_pose_np(times).items():
            np.testing.assert_array_equal(value, full_rig.sample_pose(times).numpy()[key])


def _evaluate_blocks(rig, times, sizes=(16384, 128)):
    """rig.evaluate(times) (numpy) launched in blocks of each of ``sizes`` lanes."""
    from rig.backend import _BLOCK_SIZE

    saved = rig_mod.BLOCK_SIZE
    before = None if _BLOCK_SIZE is None else _BLOCK_SIZE[0]()
    out = []
    try:
        for size in sizes:
            rig_mod.BLOCK_SIZE = size
            out.append([m.numpy() for m in rig.evaluate(times)])
            if _BLOCK_SIZE is not None:  # the launch's size is put back after it
                assert _BLOCK_SIZE[0]() == before
    finally:
        rig_mod.BLOCK_SIZE = saved
    return out


def test_block_size_changes_no_bit(full_rig, ict_asset):
    """The deformation kernel launched in drjit's default blocks of 16,384 lanes and in
    blocks of 128 (many, the last one ragged): the same bits, on the synthetic rig (B = 1 and 16) and
    the ICT head; the process's block size is restored after each call."""
    from rig.backend import USE_CUDA, _BLOCK_SIZE, llvm_block_size
    from test_rig_vs_usdskel import with_random_animation

    if not USE_CUDA:
        assert _BLOCK_SIZE is not None, "drjit-core's block size calls were not found"
    with pytest.raises(ValueError, match="power of two"):
        llvm_block_size(96)  # (drjit-core would abort the process)
    for times in ([2.5], list(np.linspace(0.0, 11.0, 21))):
        _assert_same(*_evaluate_blocks(full_rig, times))
    stage = with_random_animation(ict_asset, times=(0.0, 1.0), seed=7)
    head = Rig.from_usd(stage)
    for times in ([0.4], list(np.linspace(0.0, 1.0, 17))):
        _assert_same(*_evaluate_blocks(head, times))


def test_host_layout_reads_the_device_records(full_rig):
    """A plan's host blend-shape layout (kept for the restricted tables) holds the
    offsets build_layout gives, bit for bit, in the memory of the records the device
    table maps (one copy, not two)."""
    for plan in full_rig._plans:
        if not plan.K:
            continue
        fresh = morph.build_layout(plan.mesh.blend_shapes, plan.N)
        np.testing.assert_array_equal(plan.layout.dpos, fresh.dpos)
        np.testing.assert_array_equal(plan.layout.sub_index(), fresh.sub)
        assert plan.layout.sub is None  # (read from the records: not a second copy)
        np.testing.assert_array_equal(plan.layout.row_ptr, fresh.row_ptr)
        assert (plan.layout.dnrm is None) == (fresh.dnrm is None)
        if fresh.dnrm is not None:
            np.testing.assert_array_equal(plan.layout.dnrm, fresh.dnrm)
        records = np.asarray(plan.csr["entries"])
        assert np.shares_memory(plan.layout.dpos, records)
        assert set(plan.csr) == {"order", "length", "col_ptr", "csr", "entries", "with_normals"}


def test_scatter_vec3_paired_writes_what_three_scalar_stores_write():
    """_scatter_vec3's pair + scalar stores put every item's x, y, z where three scalar
    stores put them, for items at odd and even floats, masked lanes left untouched."""
    n = 41  # items; the flat output (3·42 floats, one spare item) has an even size
    items = UInt32(RNG.permutation(n).astype(np.uint32))
    v = jit.Array3f(*[Float(RNG.normal(size=n).astype(np.float32)) for _ in range(3)])
    active = jit.Bool(RNG.uniform(size=n) < 0.8)
    out = []
    for paired in (False, True):
        target = Float(np.full(3 * (n + 1), -7.0, np.float32))
        rig_mod._scatter_vec3(target, v, items, active, paired)
        out.append(np.array(target))
    np.testing.assert_array_equal(out[1], out[0])
    assert (out[0] != -7.0).sum() == 3 * int(np.count_nonzero(np.array(active)))


def _evaluate_stores(rig, times):
    """(paired, scalar) output stores: rig.evaluate(times) as numpy, each way."""
    return _evaluate_each_way(rig, times, "PAIRED_STORES")


def test_paired_stores_bit_for_bit(full_rig, ict_asset):
    """The deformation kernel's paired output stores give the bits of three scalar stores
    per point: on the synthetic rig (odd and even point counts, faceVarying normals, one, two
    and 16 frames a lane; an odd F·N keeps the scalar stores) and the ICT head (26,719 points,
    18 frames)."""
    from test_rig_vs_usdskel import with_random_animation

    for times in ([2.5], [0.0, 2.5], list(np.linspace(0.0, 11.0, 21))):  # B = 1, 2, 16
        _assert_same(*_evaluate_stores(full_rig, times))
    stage = with_random_animation(ict_asset, times=(0.0, 1.0), seed=11)
    head = Rig.from_usd(stage)
    paired, scalar = _evaluate_stores(head, list(np.linspace(0.0, 1.0, 18)))
    _assert_same(paired, scalar)
    assert np.abs(paired[0][0][-1] - paired[0][0][0]).max() > 1e-4  # the head did move


def test_ict_blend_shape_layout_holds_each_offset_once(ict_asset):
    """The ICT head's blend-shape table (all 67 shapes, dense identity shapes included):
    build_layout writes the entries straight into the packed records (its traced
    high-water stays under 1.5x their bytes; concatenating and sorting the shapes' pieces
    took 3.6x), and the plan's host layout and device table hold one copy of them."""
    import tracemalloc

    from rig.usd_import import load_character, open_stage

    stage, _ = open_stage(ict_asset)
    mesh = next(m for m in load_character(stage).meshes if m.blend_shapes)
    assert not any(b.inbetweens for b in mesh.blend_shapes)
    stored = sum(int(np.any(np.hstack([b.offsets, b.normal_offsets]) != 0, axis=1).sum())
                 for b in mesh.blend_shapes)  # non-zero rows: the entries a table stores
    tracemalloc.start()
    try:
        layout = morph.build_layout(mesh.blend_shapes, mesh.topology.num_points)
        _kept, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert any(len(b.offsets) == mesh.topology.num_points for b in mesh.blend_shapes)  # dense ones too
    assert layout.nnz == stored
    assert layout.records.nbytes == 8 * 4 * stored
    assert peak < 1.5 * layout.records.nbytes, f"build_layout peaked at {peak / layout.records.nbytes:.2f}x"
    for a in (layout.dpos, layout.dnrm):
        assert np.shares_memory(a, layout.records)

    plan = Rig(load_character(stage))._plans[0]
    assert plan.K == len(mesh.blend_shapes) and plan.layout.sub is None
    entries = np.asarray(plan.csr["entries"])
    assert entries.nbytes == layout.records.nbytes
    assert np.shares_memory(plan.layout.dpos, entries) and np.shares_memory(plan.layout.dnrm, entries)
