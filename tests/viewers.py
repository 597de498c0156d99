"""Render exported files with real viewers: MuPDF, poppler, pdf.js (headless Chromium), Inkscape.

Each function returns the page as ``(H, W, k)`` float64 in [0, 1].  pdf.js comes
from the npm package ``pdfjs-dist`` installed under ``.pdfjs/`` at the project
root (``npm install --prefix .pdfjs pdfjs-dist``); it is served to Chromium from
a local HTTP server on 127.0.0.1, nothing is fetched from the network.
"""

from __future__ import annotations

import base64
import functools
import http.server
import os
import shutil
import subprocess
import tempfile
import threading

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PDFJS = os.path.join(ROOT, ".pdfjs", "node_modules", "pdfjs-dist")
CHROMIUM = shutil.which("chromium-headless-shell") or "/usr/lib/chromium/chromium-headless-shell"
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run",
                  "--disable-gpu"]


def have(viewer: str) -> bool:
    """Whether ``viewer`` ('mupdf', 'poppler', 'pdfjs', 'inkscape') can run here."""
    if viewer == "mupdf":
        return True
    if viewer == "poppler":
        return shutil.which("pdftoppm") is not None
    if viewer == "inkscape":
        return shutil.which("inkscape") is not None
    return os.path.isdir(PDFJS) and os.path.exists(CHROMIUM)


def _png(path: str, k: int) -> np.ndarray:
    import cv2

    img = cv2.imread(path, cv2.IMREAD_COLOR)
    img = img[..., ::-1] if k == 3 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)[..., None]
    return np.ascontiguousarray(img) / 255.0


def mupdf(path, scale: float, k: int = 3) -> np.ndarray:
    import pymupdf

    with pymupdf.open(path) as doc:
        pix = doc[0].get_pixmap(matrix=pymupdf.Matrix(scale, scale), alpha=False,
                                colorspace=pymupdf.csRGB if k == 3 else pymupdf.csGRAY)
        return np.frombuffer(pix.samples, np.uint8).reshape(pix.height, pix.width, k) / 255


def poppler(path, scale: float, k: int = 3) -> np.ndarray:
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "p")
        subprocess.run(["pdftoppm", "-r", f"{72 * scale:g}", "-png", "-singlefile",
                        os.fspath(path), out], check=True, capture_output=True)
        return _png(out + ".png", k)


_PAGE = """<!doctype html><html><body><script type="module">
import * as pdfjs from "./pdfjs/build/pdf.mjs";
pdfjs.GlobalWorkerOptions.workerSrc = "./pdfjs/build/pdf.worker.mjs";
window.rendered = (async () => {
  const doc = await pdfjs.getDocument({url: "./doc.pdf", isEvalSupported: false}).promise;
  const page = await doc.getPage(1);
  const viewport = page.getViewport({scale: SCALE});
  const canvas = document.createElement("canvas");
  canvas.width = Math.round(viewport.width);
  canvas.height = Math.round(viewport.height);
  const ctx = canvas.getContext("2d");
  ctx.fillStyle = "white";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  await page.render({canvasContext: ctx, viewport}).promise;
  return canvas.toDataURL("image/png");
})();
</script></body></html>
"""


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


class _Pipe:
    """Chrome DevTools protocol over ``--remote-debugging-pipe`` (fds 3 and 4)."""

    def __init__(self, args, timeout):
        import json

        self.json = json
        to_chrome_r, self._w = os.pipe()
        self._r, from_chrome_w = os.pipe()
        def child_fds():
            # Via fresh descriptors, so neither end is overwritten by the other.
            a, b = os.dup(to_chrome_r), os.dup(from_chrome_w)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen(args, pass_fds=(3, 4, to_chrome_r, from_chrome_w),
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL, preexec_fn=child_fds)
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self.buf, self.next_id, self.timeout = b"", 0, timeout

    def call(self, method, tab=None, **params):
        import select
        import time

        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params}
        if tab:
            msg["sessionId"] = tab
        os.write(self._w, self.json.dumps(msg).encode() + b"\0")
        end = time.monotonic() + self.timeout
        while True:
            while b"\0" in self.buf:
                raw, self.buf = self.buf.split(b"\0", 1)
                reply = self.json.loads(raw)
                if reply.get("id") == self.next_id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return reply["result"]
            left = end - time.monotonic()
            if left <= 0 or not select.select([self._r], [], [], left)[0]:
                raise TimeoutError(f"Chromium did not answer {method}")
            chunk = os.read(self._r, 1 << 20)
            if not chunk:
                raise RuntimeError("Chromium exited")
            self.buf += chunk

    def close(self):
        try:
            self.call("Browser.close")
            self.proc.wait(timeout=10)
        except (OSError, RuntimeError, TimeoutError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait()
        os.close(self._w)
        os.close(self._r)


def pdfjs(path, scale: float, k: int = 3, timeout: float = 300) -> np.ndarray:
    # Chromium's child processes may still write to the profile as it exits.
    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as tmp:
        shutil.copy(path, os.path.join(tmp, "doc.pdf"))
        os.symlink(PDFJS, os.path.join(tmp, "pdfjs"))
        with open(os.path.join(tmp, "index.html"), "w") as f:
            f.write(_PAGE.replace("SCALE", repr(float(scale))))
        server = http.server.ThreadingHTTPServer(
            ("127.0.0.1", 0), functools.partial(_Quiet, directory=tmp))
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        url = f"http://127.0.0.1:{server.server_address[1]}/index.html"
        chrome = _Pipe([CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={tmp}/profile",
                        "--remote-debugging-pipe", url], timeout)
        try:
            import time

            for _ in range(200):
                pages = [t for t in chrome.call("Target.getTargets")["targetInfos"]
                         if t["type"] == "page"]
                if pages:
                    break
                time.sleep(0.05)
            tab = chrome.call("Target.attachToTarget", targetId=pages[0]["targetId"],
                                  flatten=True)["sessionId"]
            for _ in range(400):
                ready = chrome.call("Runtime.evaluate", tab,
                                    expression="window.rendered !== undefined",
                                    returnByValue=True)["result"].get("value")
                if ready:
                    break
                time.sleep(0.05)
            res = chrome.call("Runtime.evaluate", tab, expression="window.rendered",
                              awaitPromise=True, returnByValue=True)
        finally:
            chrome.close()
            server.shutdown()
            server.server_close()
        if "exceptionDetails" in res:
            raise RuntimeError(f"pdf.js failed: {res['exceptionDetails']}")
        data = res["result"]["value"].split(",", 1)[1]
        png = os.path.join(tmp, "out.png")
        with open(png, "wb") as f:
            f.write(base64.b64decode(data))
        return _png(png, k)


def inkscape(svg, width: int, k: int = 3, timeout: float = 600) -> np.ndarray:
    with tempfile.TemporaryDirectory() as tmp:
        png = os.path.join(tmp, "ink.png")
        subprocess.run(["inkscape", os.fspath(svg), "--export-type=png",
                        f"--export-filename={png}", f"--export-width={width}",
                        "--export-background=white", "--export-background-opacity=1"],
                       check=True, capture_output=True, timeout=timeout)
        return _png(png, k)


VIEWERS = {"mupdf": mupdf, "poppler": poppler, "pdfjs": pdfjs}
