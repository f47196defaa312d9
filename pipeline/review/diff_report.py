"""The static HTML report of a comparison (``facerender diff … --html DIR``).

``DIR/index.html`` plus, per compared frame, PNGs under ``DIR/frames/``:

- ``<frame>_a.png``, ``<frame>_b.png`` — reference and test, linear working
  space → display through ``view`` (:func:`shading.colour.linear_to_display`: the
  sRGB transfer function by colour-science, or an OpenColorIO view; ``exposure`` in stops);
- ``<frame>_diff.png`` — the largest channel difference per pixel, false colour
  (OIIO ``color_map`` "inferno"), black = 0, white = the frame's largest difference;
- ``<frame>_gate.png`` — what the gate saw: the ``pool`` × ``pool`` cell
  differences relative to ``fail`` ("turbo": blue = 0, red = at or over ``fail``);
- ``<frame>_flip.png`` — the FLIP error map ("magma", 0…1), where FLIP was computed.

Frames are listed worst first, as in the terminal table. The page is one file
with no external resources; hovering over the A/B image shows B, clicking pins
the swap. Every file is written atomically.
"""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from pipeline.output.atomic import write_text
from pipeline.output import image_io
from pipeline.review.diff import (BEAUTY, EXIT_CODES, DiffResult, FrameResult, _fmt, _pooled, _subset,
                                  channel_sets, nonfinite_text, read_image, to_json)
from pipeline.review.errors import UnreadableImage
from shading.colour import DEFAULT_VIEW, OCIO_CONFIG, OCIO_DISPLAY, check_view, linear_to_display

IBA = oiio.ImageBufAlgo
DISPLAY_MIN = 256  # tiny test renders are shown enlarged (pixelated) to at least this width


def _rgb_set(buf: oiio.ImageBuf) -> list | None:
    """Channel names to display: the beauty set's first three channels, else
    the first set with three or more channels."""
    sets = channel_sets(buf.spec().channelnames)
    ordered = ([sets[BEAUTY]] if BEAUTY in sets else []) + [v for k, v in sets.items() if k != BEAUTY]
    for names in ordered:
        if len(names) >= 3:
            return names[:3]
    return None


def _pixels(buf: oiio.ImageBuf) -> np.ndarray:
    return np.asarray(buf.get_pixels(oiio.FLOAT), dtype=np.float32).reshape(
        buf.spec().height, buf.spec().width, buf.spec().nchannels)


def _colour_map(values: np.ndarray, name: str) -> np.ndarray:
    """(H, W) values in [0, 1] → (H, W, 3) uint8 through an OIIO colour map."""
    src = oiio.ImageBuf(np.ascontiguousarray(np.clip(values, 0.0, 1.0)[..., None], dtype=np.float32))
    mapped = IBA.color_map(src, 0, name)
    return np.round(_pixels(mapped)[..., :3] * 255.0).astype(np.uint8)


def _frame_images(fr: FrameResult, out: Path, exposure: float, view: str) -> dict:
    a = read_image(fr.a)
    b = read_image(fr.b)
    names = _rgb_set(a)
    if names is None:
        return {}
    sa, sb = _subset(a, names), _subset(b, names)
    # NaN/inf show black in A and B (linear_to_display cannot encode them) and at the
    # peak in the difference, so the broken pixels stand out; the set is FAIL anyway.
    pa, pb = (np.nan_to_num(_pixels(s), nan=0.0, posinf=0.0, neginf=0.0) for s in (sa, sb))
    stem = fr.label()
    files = {}
    files["a"] = image_io.write_png(out / f"{stem}_a.png", linear_to_display(pa, exposure, view))
    files["b"] = image_io.write_png(out / f"{stem}_b.png", linear_to_display(pb, exposure, view))

    # Difference over every channel of the beauty-like set (alpha included).
    set_names = next(v for v in channel_sets(a.spec().channelnames).values() if names[0] in v)
    da, db = _pixels(_subset(a, set_names)), _pixels(_subset(b, set_names))
    diff = np.abs(da - db).max(axis=-1)
    finite = np.isfinite(diff)
    peak = float(diff[finite].max()) if finite.any() else 0.0
    diff = np.where(finite, diff, peak if peak > 0 else 1.0)
    files["diff"] = image_io.write_png(out / f"{stem}_diff.png",
                                       _colour_map(diff / peak if peak > 0 else diff, "inferno"))
    files["diff_peak"] = peak

    s = next((s for s in fr.sets if names[0] in s.channels), None)
    if s is not None:
        t = s.thresholds
        ga = _pixels(_pooled(_subset(a, set_names), t.pool)) if t.pool > 1 else da
        gb = _pixels(_pooled(_subset(b, set_names), t.pool)) if t.pool > 1 else db
        cells = np.abs(ga - gb).max(axis=-1) / (t.fail if t.fail > 0 else 1.0)
        cells = np.where(np.isfinite(cells), cells, 1.0)  # a non-finite cell fails
        # Back to image size: each cell a flat block, so the gate's grid shows.
        big = np.repeat(np.repeat(cells, t.pool, axis=0), t.pool, axis=1)[:diff.shape[0], :diff.shape[1]]
        files["gate"] = image_io.write_png(out / f"{stem}_gate.png", _colour_map(big, "turbo"))
        if s.flip_mean is not None:
            fmap = IBA.FLIP_diff(sa, sb)
            files["flip"] = image_io.write_png(out / f"{stem}_flip.png",
                                               _colour_map(_pixels(fmap)[..., 0], "magma"))
    return files


_CSS = """
body { font: 14px/1.4 system-ui, sans-serif; margin: 1.5em; background: #1d1d1f; color: #ddd; }
h1 { font-size: 1.3em; } code { color: #9cf; }
table.summary { border-collapse: collapse; margin: 1em 0; }
table.summary td, table.summary th { padding: .2em .6em; border-bottom: 1px solid #444; text-align: right; }
table.summary td.l, table.summary th.l { text-align: left; }
.st-0 { color: #7c7; } .st-1 { color: #fc5; } .st-2, .st-3, .st-4 { color: #f66; font-weight: bold; }
section.frame { margin: 1.5em 0; padding-top: .5em; border-top: 2px solid #444; }
.row { display: flex; flex-wrap: wrap; gap: .8em; }
figure { margin: 0; } figcaption { font-size: .85em; color: #aaa; max-width: 20em; }
img { image-rendering: pixelated; display: block; min-width: %(min)dpx; background: #000; }
.ab { position: relative; cursor: pointer; }
.ab img.b { position: absolute; top: 0; left: 0; visibility: hidden; }
.ab:hover img.b, .ab.swap img.b { visibility: visible; }
.ab.swap:hover img.b { visibility: hidden; }
.notes { color: #fc5; }
""" % {"min": DISPLAY_MIN}


def _view_text(view: str) -> str:
    if view == DEFAULT_VIEW:
        return "sRGB transfer function (no tone curve)"
    return f"OpenColorIO view '{view}' ({OCIO_DISPLAY}, {OCIO_CONFIG})"


def write_report(result: DiffResult, out_dir: str | Path, exposure: float = 0.0,
                 image_frames: int | None = 100, view: str = DEFAULT_VIEW) -> Path:
    """Write ``out_dir/index.html`` (+ images) for ``result``; returns the index path.
    Images are made for the worst ``image_frames`` frames (None = all); the
    table lists every frame. ``view``: the display view of A and B
    (:func:`shading.colour.display_views`)."""
    check_view(view, "--view")
    out_dir = Path(out_dir)
    frames_dir = out_dir / "frames"
    frames_dir.mkdir(parents=True, exist_ok=True)
    data = to_json(result)
    e = html.escape

    rows, sections = [], []
    for rank, fr in enumerate(result.frames):
        for s in fr.sets or [None]:
            if s is None:
                rows.append(f"<tr><td class=l><a href='#f{fr.label()}'>{fr.label()}</a></td><td class=l>-</td>"
                            f"<td class='l st-{fr.code}'>{fr.status}</td><td class=l colspan=7>{e(fr.message)}</td></tr>")
                continue
            rows.append(
                f"<tr><td class=l><a href='#f{fr.label()}'>{fr.label()}</a></td><td class=l>{e(s.name)}</td>"
                f"<td class='l st-{s.code}'>{EXIT_CODES[s.code]}</td><td>{_fmt(s.mean)}</td><td>{_fmt(s.rms)}</td>"
                f"<td>{_fmt(s.psnr, '.2f')}</td><td>{_fmt(s.max_error)} @ ({s.max_pixel[0]}, {s.max_pixel[1]}, "
                f"{e(s.max_pixel[2])})</td><td>{100 * s.warn_fraction:.1f}%</td><td>{100 * s.fail_fraction:.1f}%</td>"
                f"<td>{_fmt(s.flip_mean, '.4f')}</td></tr>")
            if s.nonfinite:
                rows.append(f"<tr><td></td><td></td><td class='l st-{s.code}'>{EXIT_CODES[s.code]}</td>"
                            f"<td class=l colspan=7>{e(nonfinite_text(s))}</td></tr>")

        body = [f"<section class=frame id='f{fr.label()}'><h2>frame {fr.label()} — "
                f"<span class='st-{fr.code}'>{fr.status}</span></h2>",
                f"<p>A <code>{e(str(fr.a))}</code><br>B <code>{e(str(fr.b))}</code></p>"]
        if fr.message:
            body.append(f"<p class='st-{fr.code}'>{e(fr.message)}</p>")
        if fr.notes:
            body.append("<p class=notes>settings differ: " + "; ".join(e(n) for n in fr.notes) + "</p>")
        files = {}
        if fr.sets and (image_frames is None or rank < image_frames):
            try:
                files = _frame_images(fr, frames_dir, exposure, view)
            except UnreadableImage as exc:
                body.append(f"<p class=st-4>{e(str(exc))}</p>")
        if files:
            rel = {k: f"frames/{Path(v).name}" for k, v in files.items() if isinstance(v, Path)}
            w = max(DISPLAY_MIN, read_image(fr.a).spec().width)
            fig = []
            fig.append(f"<figure><img src='{rel['a']}' width={w}><figcaption>A reference</figcaption></figure>")
            fig.append(f"<figure><img src='{rel['b']}' width={w}><figcaption>B test</figcaption></figure>")
            fig.append(f"<figure><div class=ab onclick=\"this.classList.toggle('swap')\">"
                       f"<img class=a src='{rel['a']}' width={w}><img class=b src='{rel['b']}' width={w}></div>"
                       f"<figcaption>A; hover shows B, click pins the swap</figcaption></figure>")
            fig.append(f"<figure><img src='{rel['diff']}' width={w}><figcaption>|A − B|, largest channel; "
                       f"white = {files['diff_peak']:.4g}</figcaption></figure>")
            if "gate" in rel:
                fig.append(f"<figure><img src='{rel['gate']}' width={w}><figcaption>gate cells: difference "
                           f"/ fail threshold (red ≥ 1)</figcaption></figure>")
            if "flip" in rel:
                fig.append(f"<figure><img src='{rel['flip']}' width={w}><figcaption>FLIP error "
                           f"(0 black … 1 bright)</figcaption></figure>")
            body.append("<div class=row>" + "".join(fig) + "</div>")
        body.append("</section>")
        sections.append("\n".join(body))

    counts = ", ".join(f"{v} {k}" for k, v in data["counts"].items() if v)
    t = result.config.default
    thresholds = ", ".join(f"{k} {('inf' if isinstance(v, float) and math.isinf(v) else v)}"
                           for k, v in vars(t).items())
    page = f"""<!doctype html>
<html lang=en><head><meta charset=utf-8><title>facerender diff — {e(EXIT_CODES[result.code])}</title>
<style>{_CSS}</style></head><body>
<h1>facerender diff: <span class='st-{result.code}'>{e(EXIT_CODES[result.code])}</span> (exit {result.code})</h1>
<p>A (reference) <code>{e(result.a.text)}</code><br>B (test) <code>{e(result.b.text)}</code></p>
<p>{len(result.frames)} frame(s): {e(counts)}. Missing in A: {e(", ".join(map(str, result.missing_in_a)) or "none")};
missing in B: {e(", ".join(map(str, result.missing_in_b)) or "none")}.</p>
<p>Thresholds: {e(thresholds)}{" (from " + e(str(result.config.path)) + ")" if result.config.path else ""}.
Display: {e(_view_text(view))}, exposure {exposure:+g} stops.</p>
<table class=summary><tr><th class=l>frame</th><th class=l>set</th><th class=l>result</th><th>mean</th><th>rms</th>
<th>PSNR</th><th>max error @ (x, y, ch)</th><th>&gt;warn</th><th>&gt;fail</th><th>FLIP</th></tr>
{"".join(rows)}
</table>
{"".join(sections)}
</body></html>
"""
    index = out_dir / "index.html"
    write_text(index, page)
    return index


__all__ = ["write_report"]
