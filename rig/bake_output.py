"""Where ``facerender bake`` writes: the output layer, and how its samples reach the file.

:func:`open_output` gives a :class:`BakeOutput`: the layer :mod:`rig.bake` sets its time
samples in (``attr_spec`` makes the specs), saved after each chunk, then completed and
written. Two ways:

* **streamed** (a crate file: ``.usdc``, and ``.usd`` where USD writes it as crate): crate
  saves a layer to the file it was read from in place, appending the values set since the
  last save and letting go of them, so one chunk of samples is in memory at a time. But
  every save also rewrites the layer's whole structure (tokens, paths, specs, fields), and
  the flattened ICT head is 2,378 specs and 8,913 fields (the Controls prim's DOFs alone
  1,593): ~16 ms of CPU a save, 15 saves a 240-frame bake, against ~11 ms for the chunk's
  10 MB of samples. So while the chunks stream, the output holds only the flattened
  layer's prim hierarchy (an ``over`` per prim, in its order: it fixes the children's
  order) and the sampled attributes; the flattened layer waits in memory (~6 MB: its
  arrays are the input crate's, mapped, not copied), and :meth:`BakeOutput.complete`
  copies everything else in before the last save: every prim that holds no sampled mesh
  whole (``Sdf.CopySpec``, into its placeholder), and on a sampled mesh and its ancestors
  their fields and the other properties, the sampled attributes' fields except their time
  samples. The result has the same specs, fields and values as writing the flattened
  layer first (``tests/test_bake.py`` compares the two spec by spec). Whole-process bakes
  of the ICT head, fresh processes alternating, 8 rounds at load ~5 (``bench bake``'s
  shot): 3.69 s (every save rewriting the structure, the flattened layer exported to the
  output first) → 2.91 s, CPU 3.36 → 2.55 s, peak RSS 287 → 288 MB (pxr 3.52 s, 288 MB);
  parking the flattened layer in a second temporary crate file instead of memory: 3.10 s
  (its export and a second write of the asset's arrays), the same peak.
* **in memory** (``.usda``, or ``.usd`` written as text): the flattened layer itself,
  exported whole by :meth:`BakeOutput.write`.
"""

from __future__ import annotations

import os
from pathlib import Path

from rig.errors import RigError

__all__ = ["BakeOutput", "open_output", "attr_spec"]


def attr_spec(layer, prim_path: str, name: str, type_name, where):
    """The layer's attribute spec for <prim_path>.name, created if missing, samples cleared;
    one of another type is a RigError (``where``: the file and prim to name)."""
    from pxr import Sdf

    prim_spec = layer.GetPrimAtPath(prim_path)
    if prim_spec is None:
        prim_spec = Sdf.CreatePrimInLayer(layer, prim_path)
    spec = prim_spec.attributes.get(name)
    if spec is None:
        spec = Sdf.AttributeSpec(prim_spec, name, type_name, Sdf.VariabilityVarying)
    elif spec.typeName != type_name:
        raise RigError(f"attribute {name!r} has type {spec.typeName}, expected {type_name}",
                       **where)
    spec.ClearInfo("timeSamples")
    return spec


class BakeOutput:
    """The in-memory output: ``layer`` is the flattened layer; :meth:`write` exports it."""

    def __init__(self, layer, tmp: Path):
        self.layer = layer
        self.tmp = tmp

    def attr_spec(self, prim_path: str, name: str, type_name, where):
        """The spec of <prim_path>.name to set samples in (:func:`attr_spec`)."""
        return attr_spec(self.layer, prim_path, name, type_name, where)

    def save_chunk(self) -> None:
        """After a chunk's samples are set: nothing to do in memory."""

    def complete(self):
        """The whole output layer, for the edits made after the samples; returns it."""
        return self.layer

    def write(self) -> None:
        """Write the output to ``tmp``, with a normal file's mode (mkstemp makes it 0600)."""
        if not self.layer.Export(str(self.tmp)):
            raise RigError("USD could not write the baked layer", file=self.tmp)
        _normal_mode(self.tmp)

    def discard(self) -> None:
        """Remove what this output wrote besides ``tmp`` (the caller removes that)."""


class _StreamedOutput(BakeOutput):
    """The streamed crate output (module docstring): ``layer`` is the crate at ``tmp``,
    ``source`` the flattened layer (in memory) whose specs it completes with."""

    def __init__(self, flattened, tmp: Path, layer):
        super().__init__(layer, tmp)
        self.source = flattened
        self._sampled: set[str] = set()  # prim paths holding sampled attributes
        _placeholders(self.source.pseudoRoot, layer)

    def attr_spec(self, prim_path: str, name: str, type_name, where):
        """Checked against the flattened layer (:func:`attr_spec`: an attribute of another
        type there is an error); made in the output with the same type and variability."""
        from pxr import Sdf

        known = attr_spec(self.source, prim_path, name, type_name, where)
        prim_spec = self.layer.GetPrimAtPath(prim_path)
        spec = prim_spec.attributes.get(name)
        if spec is None:
            spec = Sdf.AttributeSpec(prim_spec, name, type_name, known.variability)
        self._sampled.add(prim_path)
        return spec

    def save_chunk(self) -> None:
        if not self.layer.Save():
            raise RigError("USD could not write the baked samples", file=self.layer.realPath)

    def complete(self):
        """Copy in everything of the flattened layer but the samples (module docstring)."""
        from pxr import Sdf

        keep = {str(p) for path in self._sampled for p in Sdf.Path(path).GetPrefixes()}
        with Sdf.ChangeBlock():
            _copy_fields(self.source.pseudoRoot, self.layer.pseudoRoot)
            _merge_prim(self.source, self.layer, self.source.pseudoRoot, keep)
        return self.layer

    def write(self) -> None:
        if not self.layer.Save():
            raise RigError("USD could not write the baked layer", file=self.tmp)
        _normal_mode(self.tmp)
        self.discard()

    def discard(self) -> None:
        self.source = None  # (nothing on disk but ``tmp``)


def open_output(flattened, tmp: Path) -> BakeOutput:
    """The output of a bake to ``tmp`` (an empty file mkstemp made, named like the target):
    streamed where USD writes ``tmp`` as crate, else in memory (module docstring)."""
    from pxr import Sdf

    if tmp.suffix.lower() == ".usda":
        return BakeOutput(flattened, tmp)
    layer = Sdf.Layer.CreateNew(str(tmp))
    if layer is None or not layer.Save():
        raise RigError("USD could not write the baked layer", file=tmp)
    with open(tmp, "rb") as f:
        if f.read(8) != b"PXR-USDC":  # (.usd written as text: USD_DEFAULT_FILE_FORMAT=usda)
            return BakeOutput(flattened, tmp)
    if any(_has_variants(spec) for spec in _prim_specs(flattened.pseudoRoot)):
        # (a flattened stage has none; the merge copies no variant sets of a sampled mesh)
        return BakeOutput(flattened, tmp)
    return _StreamedOutput(flattened, tmp, layer)


def _prim_specs(spec):
    """Every prim spec below ``spec``, parents before children, in their order."""
    for child in spec.nameChildren:
        yield child
        yield from _prim_specs(child)


def _has_variants(spec) -> bool:
    return bool(spec.variantSets) or spec.HasInfo("variantSetNames")


def _placeholders(root, layer) -> None:
    """An ``over`` in ``layer`` for every prim spec below ``root``, in the same order."""
    from pxr import Sdf

    with Sdf.ChangeBlock():
        for spec in _prim_specs(root):
            Sdf.CreatePrimInLayer(layer, spec.path)


def _copy_fields(src, dst, skip: tuple[str, ...] = ()) -> None:
    """Every field of spec ``src`` onto spec ``dst`` (children lists aside), but ``skip``."""
    for key in src.ListInfoKeys():
        if key not in skip:
            dst.SetInfo(key, src.GetInfo(key))


def _merge_prim(source, layer, src, keep: set[str]) -> None:
    """Complete ``layer``'s spec of prim ``src`` (one of ``keep``: a sampled mesh or an
    ancestor of one) from ``source``: its fields, its properties (a sampled attribute
    keeps its samples), its children (those not in ``keep`` copied whole)."""
    from pxr import Sdf

    dst = layer.GetObjectAtPath(src.path)
    if src.path != Sdf.Path.absoluteRootPath:
        _copy_fields(src, dst)
    for prop in src.properties:
        mine = dst.properties.get(prop.name)
        if mine is None:
            if not Sdf.CopySpec(source, prop.path, layer, prop.path):
                raise RigError("USD could not copy a property into the baked layer", file=layer.realPath,
                               prim=str(prop.path))
        else:
            _copy_fields(prop, mine, skip=("timeSamples",))
    for child in src.nameChildren:
        if str(child.path) in keep:
            _merge_prim(source, layer, child, keep)
        elif not Sdf.CopySpec(source, child.path, layer, child.path):
            raise RigError("USD could not copy a prim into the baked layer", file=layer.realPath,
                           prim=str(child.path))


def _normal_mode(path: Path) -> None:
    """Give ``path`` a normal file's mode (mkstemp makes it 0600)."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)
