"""The browser viewer: a WebGL2 ES module and self-contained HTML pages.

The JavaScript ships inside the package (``gradmesh/viewer/*.js``):

``gradmesh.js``
    The renderer (:class:`MeshViewer` in JS) and the full-window page
    (``mountPage``: overlay, zoom, pan, wireframe, view in the URL fragment).
``gmz.js``
    Decoders of the ``.gmz`` and JSON mesh formats (all file-layout
    knowledge of the viewer lives here).
``vendor/fzstd.js``
    The zstandard decompressor ``fzstd`` (MIT, ``vendor/fzstd.LICENSE``).

Functions
---------
html_page
    One HTML document holding mesh bytes (base64) and the modules; it makes
    no network request and works opened from disk.
write_html
    :func:`html_page` of a mesh into a file (atomically).
copy_module
    Copy the modules into a directory, for pages that embed the viewer.
displayed
    What a viewer page shows for rendered mesh values (gray to RGB, alpha
    over the checkerboard, 8 bits): the reference for its screenshots.
"""

from __future__ import annotations

import base64
import html
import os
import shutil

from .._atomic import atomic_write

__all__ = ["MODULE_FILES", "module_dir", "module_source", "html_page", "write_html",
           "copy_module", "displayed"]

#: The module files, dependencies first (the order they are loaded in a page).
MODULE_FILES = ("vendor/fzstd.js", "gmz.js", "gradmesh.js")
#: Files copied by :func:`copy_module`: the modules and the vendored licence.
DIST_FILES = MODULE_FILES + ("vendor/fzstd.LICENSE",)



def module_dir() -> str:
    """The directory of the installed JavaScript files."""
    return os.path.dirname(os.path.abspath(__file__))


def module_source(name: str) -> str:
    """The text of one of :data:`DIST_FILES`."""
    with open(os.path.join(module_dir(), name), encoding="utf-8") as f:
        return f.read()


_STYLE = """\
html, body { margin: 0; height: 100%; overflow: hidden; background: #808080; }
canvas { position: fixed; inset: 0; width: 100vw; height: 100vh; display: block; }
.gm-overlay { position: fixed; left: 8px; top: 8px; padding: 4px 8px; border-radius: 4px;
  font: 13px/1.4 system-ui, sans-serif; color: #fff; background: rgba(0, 0, 0, 0.55); }
.gm-overlay button { font: inherit; margin-left: 8px; }
.gm-message { position: fixed; inset: 0; display: flex; align-items: center;
  justify-content: center; padding: 2em; text-align: center;
  font: 16px/1.5 system-ui, sans-serif; color: #fff; background: #333; }
.gm-message[hidden] { display: none; }"""

# Classic script: turn the embedded module texts into blob: URLs (imports
# rewritten to the URLs of modules already made), then start the page.
_LOADER = """\
(function () {
  var urls = {}, message = document.querySelector(".gm-message");
  function fail(text) { message.textContent = text; message.hidden = false; return { error: text }; }
  try {
    document.querySelectorAll("script[data-module]").forEach(function (el) {
      var src = el.textContent.replace(/(\\bfrom\\s+)"\\.\\/([\\w./-]+)"/g, function (m, f, name) {
        return f + JSON.stringify(urls[name]);
      });
      urls[el.dataset.module] = URL.createObjectURL(new Blob([src], { type: "text/javascript" }));
    });
    var mesh = document.getElementById("gm-mesh").textContent.replace(/\\s+/g, "");
    window.gradmeshReady = import(urls["gradmesh.js"]).then(function (m) {
      var bytes;
      try {
        bytes = Uint8Array.from(atob(mesh), function (c) { return c.charCodeAt(0); });
      } catch (e) {
        return fail("Cannot show this mesh: the embedded data is not valid base64");
      }
      return m.mountPage(document.body, bytes).then(function (r) {
        window.gradmeshViewer = r.viewer;
        return { error: r.error || null, firstFrameMs: r.firstFrameMs || null };
      });
    }, function (e) { return fail("Cannot start the viewer: " + e.message); });
  } catch (e) {
    window.gradmeshReady = Promise.resolve(fail("Cannot start the viewer: " + e.message));
  }
})();"""


def _compact(js: str) -> str:
    """Module text without indentation, blank lines and whole-line ``//`` comments
    (a quarter smaller; ES modules and GLSL mean the same without them)."""
    lines = (line.strip() for line in js.splitlines())
    return "\n".join(line for line in lines if line and not line.startswith("//"))


def _embed(text: str) -> str:
    if "</script" in text.lower() or "<!--" in text:
        raise ValueError("a module's text cannot be embedded in a <script> element")
    return text


def html_page(mesh_bytes: bytes, title: str = "gradient mesh") -> str:
    """A self-contained viewer page for a mesh.

    Parameters
    ----------
    mesh_bytes : bytes
        A ``.gmz`` file (or a JSON mesh file's bytes), embedded as base64.
    title : str, optional
        The page title.

    Returns
    -------
    str
        The HTML text: the mesh, the modules (as blob: URLs at run time, so
        nothing is fetched) and the vendored decoder's licence.
    """
    b64 = base64.b64encode(bytes(mesh_bytes)).decode("ascii")
    lines = [b64[i:i + 120] for i in range(0, len(b64), 120)]
    licence = module_source("vendor/fzstd.LICENSE").strip()
    parts = ["<!doctype html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n",
             "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n",
             f"<title>{html.escape(title)}</title>\n<style>\n{_STYLE}\n</style>\n</head>\n<body>\n",
             "<canvas></canvas>\n",
             "<div class=\"gm-overlay\" hidden><span class=\"gm-info\"></span>"
             "<button class=\"gm-wire\" type=\"button\" title=\"wireframe (w)\">wireframe</button> "
             "<span>drag: pan, wheel: zoom, 0: reset</span></div>\n",
             "<div class=\"gm-message\" hidden></div>\n",
             "<script type=\"application/octet-stream\" id=\"gm-mesh\">\n",
             "\n".join(lines), "\n</script>\n"]
    for name in MODULE_FILES:
        text = module_source(name)
        if name.startswith("vendor/"):
            text = f"/* {name}: fzstd, {_embed(licence)} */\n{text}"
        parts.append(f"<script type=\"text/plain\" data-module=\"{name}\">\n{_embed(_compact(text))}\n"
                     "</script>\n")
    parts.append(f"<script>\n{_LOADER}\n</script>\n</body>\n</html>\n")
    return "".join(parts)


def write_html(mesh_bytes: bytes, path: str | os.PathLike, title: str = "gradient mesh") -> int:
    """Write :func:`html_page` to ``path`` atomically; return its size in bytes."""
    data = html_page(mesh_bytes, title).encode("utf-8")
    with atomic_write(path, "wb") as f:
        f.write(data)
    return len(data)


def copy_module(out_dir: str | os.PathLike) -> list[str]:
    """Copy :data:`DIST_FILES` into ``out_dir`` (created if needed), keeping ``vendor/``.

    Returns the paths written.
    """
    out = []
    for name in DIST_FILES:
        dst = os.path.join(os.fspath(out_dir), name)
        os.makedirs(os.path.dirname(dst), exist_ok=True)
        shutil.copyfile(os.path.join(module_dir(), name), dst)
        out.append(dst)
    return out


#: The checkerboard behind alpha: squares of CHECKER device pixels, gray levels (even, odd).
CHECKER, CHECKER_LEVELS = 8, (0.9, 0.6)


def displayed(values, k: int):
    """The 8-bit RGB a viewer page shows for mesh values, as the shader composes them.

    Parameters
    ----------
    values : (H, W, k) float
        The interpolant at each canvas pixel (e.g. :func:`gradmesh.raster.render`).
    k : int
        Channels: 1 gray, 2 gray + alpha, 3 RGB, 4 RGBA.

    Returns
    -------
    (H, W, 3) float64
        Values clipped to [0, 1]; alpha composited ``a * colour + (1 - a) * background``
        over the checkerboard (squares counted from the canvas's bottom-left corner,
        WebGL's window origin); rounded to multiples of 1/255.
    """
    import numpy as np

    v = np.clip(values, 0, 1)
    rgb = np.repeat(v[..., :1], 3, axis=2) if k <= 2 else v[..., :3]
    if k in (2, 4):
        h, w = v.shape[:2]
        j, i = np.mgrid[0:h, 0:w]
        even = ((i // CHECKER) + ((h - 1 - j) // CHECKER)) % 2 == 0
        bg = np.where(even, *CHECKER_LEVELS)[..., None]
        rgb = v[..., -1:] * rgb + (1 - v[..., -1:]) * bg
    return np.round(rgb * 255) / 255
