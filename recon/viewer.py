"""Static HTML viewer of an evaluation: one row per sample, one cell per method.

Moving the mouse over a cell switches the image by the pointer's horizontal position: left third =
capture, middle third = that method's reconstruction, right third = ground truth; leaving the cell
shows the reconstruction again. A caption names what is shown. The page is self-contained (inline
CSS/JS, relative image paths, no fetch), so it works from ``file://``. Every file name is
URL-quoted in attributes and every text is HTML-escaped.
"""

from __future__ import annotations

import html
from pathlib import Path
from urllib.parse import quote

__all__ = ["write_viewer"]

_JS = """
(function () {
  var names = {capture: 'capture', recon: 'reconstruction', gt: 'ground truth'};
  function show(cell, which) {
    var img = cell.querySelector('img');
    var src = cell.getAttribute('data-' + which);
    if (img.getAttribute('src') !== src) { img.setAttribute('src', src); }
    cell.setAttribute('data-showing', which);
    cell.querySelector('.which').textContent = names[which];
  }
  document.querySelectorAll('figure.cell').forEach(function (cell) {
    cell.addEventListener('mousemove', function (ev) {
      var r = cell.querySelector('img').getBoundingClientRect();
      var f = (ev.clientX - r.left) / Math.max(r.width, 1);
      show(cell, f < 1 / 3 ? 'capture' : (f < 2 / 3 ? 'recon' : 'gt'));
    });
    cell.addEventListener('mouseleave', function () { show(cell, 'recon'); });
  });
})();
"""

_CSS = """
body { font-family: sans-serif; margin: 1em; background: #fafafa; }
table { border-collapse: collapse; }
td, th { padding: 4px; vertical-align: top; font-size: 12px; }
figure.cell { margin: 0; cursor: crosshair; }
figure.cell img { image-rendering: pixelated; display: block; width: var(--w); }
figcaption { text-align: center; }
.summary td, .summary th { border: 1px solid #ccc; padding: 2px 6px; }
"""


def _src(path: str) -> str:
    """A relative file path as an attribute-safe URL (quoted per segment, then HTML-escaped)."""
    return html.escape("/".join(quote(seg, safe="") for seg in Path(path).parts), quote=True)


def write_viewer(path: str | Path, rows: list[dict], methods: list[str], summary_md: str = "",
                 display_px: int = 256, title: str = "recon evaluation") -> Path:
    """Write the viewer page.

    ``rows``: one dict per sample: ``{"sample_id", "capture": relpath, "gt": relpath,
    "recon": {method: relpath}, "metrics": {method: {"psnr_linear": .., ...}}}``; paths relative to
    the page's folder.
    """
    from simcapture.io import atomic_path

    e = html.escape
    out = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{e(title)}</title>",
           f"<style>{_CSS}</style></head><body style='--w:{int(display_px)}px'>", f"<h1>{e(title)}</h1>",
           "<p>Move the mouse over an image: left third = capture, middle = reconstruction, "
           "right third = ground truth.</p>"]
    if summary_md:
        out.append(f"<pre class='summary-md'>{e(summary_md)}</pre>")
    out.append("<table><tr><th>sample</th>" + "".join(f"<th>{e(m)}</th>" for m in methods) + "</tr>")
    for i, row in enumerate(rows):
        out.append(f"<tr><td>{e(str(row['sample_id']))}</td>")
        for j, m in enumerate(methods):
            rec = row["recon"][m]
            met = row.get("metrics", {}).get(m, {})
            label = " ".join(f"{k.split('_')[0].upper()} {v:.2f}" for k, v in met.items() if k in ("psnr_linear", "ssim_linear"))
            out.append(
                f"<td><figure class='cell' id='cell-{i}-{j}' data-method='{e(m, quote=True)}' "
                f"data-capture='{_src(row['capture'])}' data-recon='{_src(rec)}' data-gt='{_src(row['gt'])}' "
                f"data-showing='recon'><img src='{_src(rec)}' alt='{e(m, quote=True)} {e(str(row['sample_id']), quote=True)}'>"
                f"<figcaption><span class='which'>reconstruction</span> &middot; {e(label)}</figcaption></figure></td>")
        out.append("</tr>")
    out.append(f"</table><script>{_JS}</script></body></html>")
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(out), encoding="utf-8")
    return path
