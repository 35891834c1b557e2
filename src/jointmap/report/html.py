"""HTML building blocks of the self-contained site report.

Everything here returns strings of HTML; every piece of text that comes from data goes
through :func:`esc`. No function refers to anything outside the page: CSS and JavaScript are
inline, SVG figures are inlined (ids prefixed so that two figures never clash), raster images
and binary arrays are embedded as base64.

The 3D view is a small orbit viewer written for this report: a ``<canvas>`` onto which the
points are splatted (2 x 2 pixels, z-buffered) from a base64 ``Float32Array`` of local
coordinates (x = East, y = North, z = Up, metres, shifted to a local origin) and a base64
``Uint8Array`` of RGB colours. Drag rotates, the wheel zooms, shift-drag pans, a double
click resets.
"""

from __future__ import annotations

import base64
import html
import math
import re
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

__all__ = [
    "esc",
    "fmt_value",
    "table_html",
    "kv_table",
    "section",
    "missing",
    "inline_svg",
    "png_img",
    "viewer_html",
    "page",
]

#: Longest string shown in a table cell before it is cut (the full text goes in a tooltip).
MAX_CELL_CHARS = 160


def esc(value) -> str:
    """HTML-escape ``str(value)`` (quotes included)."""
    return html.escape(str(value), quote=True)


def fmt_value(value) -> str:
    """Human-readable text of a table value (not yet escaped).

    Floats get 4 significant digits (6 for magnitudes >= 1e4, e.g. UTM coordinates, so that
    centimetres stay visible), NaN/None give an empty string, booleans "yes"/"no".
    """
    if value is None:
        return ""
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        v = float(value)
        if math.isnan(v):
            return ""
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if v != 0 and abs(v) >= 1e4:
            return f"{v:.2f}" if abs(v) < 1e9 else f"{v:.6g}"
        return f"{v:.4g}"
    if isinstance(value, list | tuple):
        return ", ".join(fmt_value(v) for v in value)
    try:
        if pd.isna(value):
            return ""
    except (TypeError, ValueError):
        pass
    return str(value)


def _cell(value, tag: str = "td") -> str:
    text = fmt_value(value)
    attrs = ""
    if isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool | np.bool_
    ):
        v = float(value)
        if math.isfinite(v):
            attrs = f' data-v="{v!r}"'
    if len(text) > MAX_CELL_CHARS:
        attrs += f' title="{esc(text)}"'
        text = text[: MAX_CELL_CHARS - 1] + "\u2026"
    return f"<{tag}{attrs}>{esc(text)}</{tag}>"


def table_html(
    df: pd.DataFrame,
    *,
    columns: Sequence[str] | None = None,
    sortable: bool = False,
    max_rows: int | None = None,
    table_id: str | None = None,
    row_classes: Sequence[str] | None = None,
) -> str:
    """An HTML table of a DataFrame (header from the column names).

    Parameters
    ----------
    df : DataFrame
        Rows to show.
    columns : sequence of str, optional
        Columns to show, in order (those absent from `df` are skipped); default all.
    sortable : bool
        Mark the table ``sortable`` (a click on a header sorts by that column; the inline
        script of :func:`page`).
    max_rows : int, optional
        Show at most this many rows, with a note giving the total.
    table_id : str, optional
        ``id`` attribute.
    row_classes : sequence of str, optional
        A CSS class per row (e.g. ``"stale"``).
    """
    cols = [c for c in (columns or list(df.columns)) if c in df.columns]
    n = len(df)
    shown = df if max_rows is None or n <= max_rows else df.iloc[:max_rows]
    cls = ' class="sortable"' if sortable else ""
    tid = f' id="{esc(table_id)}"' if table_id else ""
    out = [f"<table{tid}{cls}><thead><tr>"]
    out += [f"<th>{esc(c)}</th>" for c in cols]
    out.append("</tr></thead><tbody>")
    values = shown[cols].to_numpy(dtype=object) if cols else np.zeros((len(shown), 0))
    for i, row in enumerate(values):
        rc = ""
        if row_classes is not None and row_classes[i]:
            rc = f' class="{esc(row_classes[i])}"'
        out.append(f"<tr{rc}>" + "".join(_cell(v) for v in row) + "</tr>")
    out.append("</tbody></table>")
    if len(shown) < n:
        out.append(f'<p class="note">First {len(shown)} of {n} rows shown.</p>')
    if n == 0:
        out.append('<p class="note">No rows.</p>')
    return "".join(out)


def kv_table(items: Mapping | Iterable[tuple[str, object]]) -> str:
    """A two-column (key, value) table."""
    pairs = items.items() if isinstance(items, Mapping) else items
    rows = "".join(f"<tr><th>{esc(k)}</th>{_cell(v)}</tr>" for k, v in pairs)
    return f'<table class="kv"><tbody>{rows}</tbody></table>'


def section(anchor: str, title: str, body: str) -> str:
    """A ``<section>`` with an ``<h2>`` heading; `body` is HTML (already escaped)."""
    return f'<section id="{esc(anchor)}"><h2>{esc(title)}</h2>{body}</section>'


def missing(what: str, reason: str = "not run") -> str:
    """A note that a stage's output is absent, e.g. ``not run: no detect/detections.parquet``."""
    return f'<p class="missing"><strong>{esc(reason)}</strong>: {esc(what)}</p>'


_XML_DECL = re.compile(r"<\?xml[^>]*\?>\s*", re.S)
_DOCTYPE = re.compile(r"<!DOCTYPE[^>]*>\s*", re.S | re.I)
_METADATA = re.compile(r"<metadata>.*?</metadata>\s*", re.S)
_COMMENT = re.compile(r"<!--.*?-->\s*", re.S)
_SCRIPT = re.compile(r"<script.*?</script>", re.S | re.I)
_IDS = re.compile(r'\bid="([^"]+)"')
_EXTERNAL_REF = re.compile(r'\b(?:xlink:)?href="(?!#|data:)[^"]*"')


def inline_svg(svg_text: str, *, prefix: str) -> str:
    """An SVG document made safe to inline in HTML.

    The XML declaration, DOCTYPE, comments, ``<metadata>`` and any ``<script>`` are removed;
    every ``id`` (and each ``#id`` / ``url(#id)`` reference to it) is prefixed with
    ``prefix + "-"`` so that several figures on one page do not clash, and repeated ids
    (matplotlib gids shared by several artists) get a ``-2``, ``-3``... suffix; ``href``s
    that are neither ``#id`` nor ``data:`` URIs are dropped, so the page never loads
    anything.
    """
    s = _XML_DECL.sub("", svg_text)
    s = _DOCTYPE.sub("", s)
    s = _COMMENT.sub("", s)
    s = _METADATA.sub("", s)
    s = _SCRIPT.sub("", s)
    s = _EXTERNAL_REF.sub("", s)
    ids = set(_IDS.findall(s))
    if ids:
        pattern = re.compile(
            r'(\bid="|#)('
            + "|".join(re.escape(i) for i in sorted(ids, key=len, reverse=True))
            + r')(?=["\)])'
        )
        s = pattern.sub(lambda m: f"{m.group(1)}{prefix}-{m.group(2)}", s)
    # matplotlib gids may repeat (one per artist); ids must be unique on the page.
    seen: dict[str, int] = {}

    def unique(m: re.Match) -> str:
        k = seen.get(m.group(1), 0)
        seen[m.group(1)] = k + 1
        return m.group(0) if k == 0 else f'id="{m.group(1)}-{k + 1}"'

    s = _IDS.sub(unique, s)
    return f'<div class="fig">{s.strip()}</div>'


def png_img(data: bytes, *, alt: str) -> str:
    """An ``<img>`` with the PNG bytes as a base64 data URI."""
    b64 = base64.b64encode(data).decode("ascii")
    return f'<img class="png" alt="{esc(alt)}" src="data:image/png;base64,{b64}">'


def viewer_html(
    xyz_local: np.ndarray,
    rgb: np.ndarray,
    *,
    caption: str,
    legend: Sequence[tuple[str, tuple[int, int, int]]] = (),
) -> str:
    """The canvas + data of the inline 3D orbit viewer.

    Parameters
    ----------
    xyz_local : (N, 3) float array
        Point coordinates relative to a local origin, metres (x = E, y = N, z = Up); stored
        as little-endian float32 (fine at local magnitudes).
    rgb : (N, 3) uint8 array
        Colour per point.
    caption : str
        Text under the canvas (escaped here).
    legend : sequence of (label, (r, g, b))
        Colour key.
    """
    xyz = np.ascontiguousarray(np.asarray(xyz_local, dtype="<f4").reshape(-1, 3))
    col = np.ascontiguousarray(np.asarray(rgb, dtype=np.uint8).reshape(-1, 3))
    if len(xyz) != len(col):
        raise ValueError(f"rgb must have {len(xyz)} rows, got {len(col)}")
    b_xyz = base64.b64encode(xyz.tobytes()).decode("ascii")
    b_rgb = base64.b64encode(col.tobytes()).decode("ascii")
    keys = "".join(
        f'<span class="key"><span class="swatch" style="background:rgb({int(r)},{int(g)},'
        f'{int(b)})"></span>{esc(label)}</span>'
        for label, (r, g, b) in legend
    )
    return (
        '<div class="viewer">'
        f'<canvas id="view3d" width="900" height="600" data-n="{len(xyz)}"></canvas>'
        f'<script type="application/octet-stream" id="view3d-xyz">{b_xyz}</script>'
        f'<script type="application/octet-stream" id="view3d-rgb">{b_rgb}</script>'
        f'<div class="legend">{keys}</div>'
        f'<p class="note">{esc(caption)} Drag to rotate, wheel to zoom, shift-drag to pan, '
        "double-click to reset.</p></div>"
    )


_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0;color:#222;
background:#fafafa;line-height:1.4}
header{background:#2f3e46;color:#fff;padding:1em 2em}
header h1{margin:0;font-size:1.6em}
header p{margin:.2em 0 0;opacity:.85}
nav{background:#e9ecef;padding:.5em 2em;position:sticky;top:0;z-index:2;font-size:.9em}
nav a{margin-right:1em;color:#2f3e46;text-decoration:none}
main{padding:0 2em 3em;max-width:1400px}
section{margin-top:2em;border-top:1px solid #ddd}
h2{font-size:1.3em;color:#2f3e46}
h3{font-size:1.05em;margin-bottom:.3em}
table{border-collapse:collapse;font-size:.85em;margin:.5em 0;background:#fff}
th,td{border:1px solid #ddd;padding:.2em .5em;text-align:left;vertical-align:top}
thead th{background:#f1f3f5;position:sticky;top:2.2em}
table.sortable thead th{cursor:pointer;user-select:none}
table.sortable thead th.asc::after{content:" \\25B2"}
table.sortable thead th.desc::after{content:" \\25BC"}
td[data-v]{text-align:right;font-variant-numeric:tabular-nums}
table.kv th{background:#f8f9fa;font-weight:600}
tr.stale td{background:#fff3bf}
tr.missing-input td{background:#ffe3e3}
.missing{color:#868e96}
.note{color:#666;font-size:.85em}
.fig svg{max-width:100%;height:auto}
.figs{display:flex;flex-wrap:wrap;gap:2em;align-items:flex-start}
.figs>div{flex:1 1 420px;max-width:700px}
img.png{max-width:100%}
.scroll{max-height:32em;overflow:auto}
.viewer canvas{border:1px solid #ccc;background:#f8f8f8;max-width:100%;cursor:grab;
touch-action:none}
.legend .key{display:inline-block;margin-right:1em;font-size:.85em}
.swatch{display:inline-block;width:.9em;height:.9em;margin-right:.3em;vertical-align:middle;
border:1px solid #555}
.ok{color:#2b8a3e}.bad{color:#c92a2a;font-weight:600}
"""

_SORT_JS = """
(function(){
  function key(td){var v=td.getAttribute('data-v');return v===null?null:parseFloat(v);}
  document.querySelectorAll('table.sortable').forEach(function(t){
    var ths=t.tHead.rows[0].cells;
    Array.prototype.forEach.call(ths,function(th,c){
      th.addEventListener('click',function(){
        var asc=!th.classList.contains('asc');
        Array.prototype.forEach.call(ths,function(h){h.classList.remove('asc','desc');});
        th.classList.add(asc?'asc':'desc');
        var body=t.tBodies[0],rows=Array.prototype.slice.call(body.rows);
        rows.sort(function(a,b){
          var x=a.cells[c],y=b.cells[c],kx=key(x),ky=key(y),r;
          if(kx!==null&&ky!==null){r=kx-ky;}
          else if(kx!==null){r=-1;} else if(ky!==null){r=1;}
          else{r=x.textContent.localeCompare(y.textContent);}
          return asc?r:-r;
        });
        rows.forEach(function(r){body.appendChild(r);});
      });
    });
  });
})();
"""

_VIEWER_JS = """
(function(){
  var cv=document.getElementById('view3d');
  if(!cv){return;}
  function bytes(id){
    var s=document.getElementById(id).textContent.trim(),bin=atob(s),u=new Uint8Array(bin.length);
    for(var i=0;i<bin.length;i++){u[i]=bin.charCodeAt(i);}
    return u;
  }
  var P=new Float32Array(bytes('view3d-xyz').buffer),C=bytes('view3d-rgb'),n=P.length/3;
  if(n===0){return;}
  var lo=[Infinity,Infinity,Infinity],hi=[-Infinity,-Infinity,-Infinity],i,k;
  for(i=0;i<n;i++){for(k=0;k<3;k++){var v=P[3*i+k];if(v<lo[k])lo[k]=v;if(v>hi[k])hi[k]=v;}}
  var c0=[(lo[0]+hi[0])/2,(lo[1]+hi[1])/2,(lo[2]+hi[2])/2];
  var rad=0.5*Math.sqrt(Math.pow(hi[0]-lo[0],2)+Math.pow(hi[1]-lo[1],2)+Math.pow(hi[2]-lo[2],2))||1;
  var col=new Uint32Array(n);
  for(i=0;i<n;i++){col[i]=((255<<24)|(C[3*i+2]<<16)|(C[3*i+1]<<8)|C[3*i])>>>0;}
  var ctx=cv.getContext('2d'),W=cv.width,H=cv.height;
  var img=ctx.createImageData(W,H),buf=new Uint32Array(img.data.buffer),depth=new Float32Array(W*H);
  var st,pending=false;
  function reset(){st={yaw:-0.6,pitch:0.45,zoom:1.0,px:0,py:0};}
  reset();
  function draw(){
    pending=false;
    buf.fill(0xFFF8F8F8);depth.fill(Infinity);
    var cy=Math.cos(st.yaw),sy=Math.sin(st.yaw),cp=Math.cos(st.pitch),sp=Math.sin(st.pitch);
    var s=st.zoom*Math.min(W,H)/(2.1*rad),ox=W/2+st.px,oy=H/2+st.py;
    for(var i=0;i<n;i++){
      var x=P[3*i]-c0[0],y=P[3*i+1]-c0[1],z=P[3*i+2]-c0[2];
      var x1=x*cy-y*sy,y1=x*sy+y*cy;
      var y2=y1*cp-z*sp,z2=y1*sp+z*cp;
      var u=Math.round(ox+x1*s),w=Math.round(oy-z2*s);
      if(u<0||w<0||u>=W-1||w>=H-1){continue;}
      var j=w*W+u,c=col[i];
      if(y2<depth[j]){depth[j]=y2;buf[j]=c;}
      if(y2<depth[j+1]){depth[j+1]=y2;buf[j+1]=c;}
      if(y2<depth[j+W]){depth[j+W]=y2;buf[j+W]=c;}
      if(y2<depth[j+W+1]){depth[j+W+1]=y2;buf[j+W+1]=c;}
    }
    ctx.putImageData(img,0,0);
  }
  function later(){if(!pending){pending=true;requestAnimationFrame(draw);}}
  var drag=null;
  cv.addEventListener('pointerdown',function(e){drag={x:e.clientX,y:e.clientY,pan:e.shiftKey};
    cv.setPointerCapture(e.pointerId);});
  cv.addEventListener('pointermove',function(e){
    if(!drag){return;}
    var dx=e.clientX-drag.x,dy=e.clientY-drag.y;drag.x=e.clientX;drag.y=e.clientY;
    if(drag.pan){st.px+=dx;st.py+=dy;}
    else{st.yaw+=dx*0.01;st.pitch=Math.max(-1.5707,Math.min(1.5707,st.pitch+dy*0.01));}
    later();
  });
  cv.addEventListener('pointerup',function(){drag=null;});
  cv.addEventListener('pointercancel',function(){drag=null;});
  cv.addEventListener('wheel',function(e){e.preventDefault();
    st.zoom=Math.max(0.05,Math.min(200,st.zoom*Math.exp(-e.deltaY*0.0015)));later();},
    {passive:false});
  cv.addEventListener('dblclick',function(){reset();later();});
  draw();
})();
"""


def page(*, title: str, subtitle: str, sections: Sequence[tuple[str, str, str]]) -> str:
    """The whole HTML document.

    Parameters
    ----------
    title, subtitle : str
        Header text (escaped here).
    sections : sequence of (anchor, heading, body_html)
        In order; a navigation bar links to each.
    """
    nav = "".join(f'<a href="#{esc(a)}">{esc(h)}</a>' for a, h, _ in sections)
    body = "".join(section(a, h, b) for a, h, b in sections)
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{esc(title)}</title><style>{_CSS}</style></head><body>"
        f"<header><h1>{esc(title)}</h1><p>{esc(subtitle)}</p></header>"
        f"<nav>{nav}</nav><main>{body}</main>"
        f"<script>{_SORT_JS}</script><script>{_VIEWER_JS}</script>"
        "</body></html>\n"
    )
