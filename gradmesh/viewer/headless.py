"""Drive headless Chromium over the DevTools protocol, for tests, benchmarks and screenshots.

A tiny client for the Chrome DevTools protocol on ``--remote-debugging-pipe``
(JSON messages ending in a NUL byte on file descriptors 3 and 4), so no
driver binary or Python package is needed besides the browser.  WebGL2 runs
on the CPU through SwiftShader (``--use-angle=swiftshader``), so pages render
the same on any machine without a GPU.

Example
-------
>>> with Browser() as b:                                  # doctest: +SKIP
...     b.open("file:///tmp/view.html", 640, 480)
...     png = b.screenshot()
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import tempfile
import time

__all__ = ["find_browser", "Browser", "BrowserError"]

#: Candidate executables, Debian's headless shell first.
# The DevTools protocol's field naming the attached page a command goes to.
_PAGE_KEY = "sessionId"
CANDIDATES = ("chromium-headless-shell", "chromium", "chromium-browser", "google-chrome")
_FLAGS = ("--headless", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
          "--no-sandbox", "--disable-background-networking", "--disable-component-update",
          "--disable-sync", "--no-first-run", "--no-default-browser-check",
          "--disable-extensions", "--mute-audio", "--hide-scrollbars",
          "--force-color-profile=srgb", "--remote-debugging-pipe")


def _above(fd: int, low: int) -> int:
    """``fd`` moved to a number >= low (the old one closed)."""
    import fcntl

    new = fcntl.fcntl(fd, fcntl.F_DUPFD, low)
    os.close(fd)
    return new


class BrowserError(RuntimeError):
    """The browser failed, timed out, or a page raised an exception."""


def find_browser() -> str | None:
    """Path of a Chromium executable, or None (``GRADMESH_CHROMIUM`` overrides)."""
    env = os.environ.get("GRADMESH_CHROMIUM")
    if env:
        return env if os.path.exists(env) else None
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


class Browser:
    """One headless Chromium with one page, driven over the DevTools pipe.

    Parameters
    ----------
    executable : str, optional
        Default :func:`find_browser`.
    timeout : float, optional
        Seconds to wait for any one reply or page state.
    flags : sequence of str, optional
        More command-line switches (e.g. ``--disable-webgl``).
    """

    def __init__(self, executable: str | None = None, timeout: float = 120.0, flags=()):
        exe = executable or find_browser()
        if exe is None:
            raise BrowserError("no Chromium found (install chromium-headless-shell)")
        self.timeout = timeout
        self.profile = tempfile.mkdtemp(prefix="gradmesh-chromium-")
        # The browser's own log goes to a file (a pipe nobody reads could fill).
        self._log = tempfile.TemporaryFile()
        to_child_r, self._to_child = os.pipe()
        self._from_child, from_child_w = os.pipe()
        # The protocol wants the pipe on fds 3 (commands) and 4 (replies);
        # the shell puts them there, from numbers above 4 so that neither
        # redirection overwrites the other's source.
        to_child_r, from_child_w = (_above(fd, 10) for fd in (to_child_r, from_child_w))
        script = f'exec 3<&{to_child_r} 4>&{from_child_w}; exec "$@"'
        self.proc = subprocess.Popen(
            ["bash", "-c", script, "bash", exe, *_FLAGS, *flags, f"--user-data-dir={self.profile}",
             "about:blank"],
            pass_fds=(to_child_r, from_child_w), stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=self._log)
        os.close(to_child_r)
        os.close(from_child_w)
        self._buf = b""
        self._next_id = 0
        self.events: list[dict] = []
        self.console: list[str] = []
        try:
            target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
            self.page = self.send("Target.attachToTarget",
                                  {"targetId": target, "flatten": True})[_PAGE_KEY]
            for domain in ("Page", "Runtime", "Network"):
                self.call(f"{domain}.enable")
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------
    def _read_message(self, deadline: float) -> dict:
        import select

        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise BrowserError("timed out waiting for the browser")
            ready, _, _ = select.select([self._from_child], [], [], left)
            if ready:
                chunk = os.read(self._from_child, 1 << 20)
                if not chunk:
                    self._log.seek(0)
                    err = self._log.read().decode(errors="replace")[-500:]
                    raise BrowserError(f"the browser closed the pipe: {err}")
                self._buf += chunk
        msg, self._buf = self._buf.split(b"\0", 1)
        return json.loads(msg)

    def send(self, method: str, params: dict | None = None, page: str | None = None) -> dict:
        """Send one command (to the browser, or to the attached ``page``) and return its result."""
        self._next_id += 1
        mid = self._next_id
        msg = {"id": mid, "method": method, "params": params or {}}
        if page:
            msg[_PAGE_KEY] = page
        os.write(self._to_child, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + self.timeout
        while True:
            reply = self._read_message(deadline)
            if reply.get("id") == mid:
                if "error" in reply:
                    raise BrowserError(f"{method}: {reply['error'].get('message')}")
                return reply.get("result", {})
            if "method" in reply:
                self._event(reply)

    def _event(self, ev: dict) -> None:
        self.events.append(ev)
        if ev["method"] == "Runtime.consoleAPICalled":
            self.console.append(" ".join(str(a.get("value", a.get("description", "")))
                                         for a in ev["params"]["args"]))
        elif ev["method"] == "Runtime.exceptionThrown":
            d = ev["params"]["exceptionDetails"]
            self.console.append("exception: " + d.get("exception", {}).get("description",
                                                                           d.get("text", "")))

    def call(self, method: str, params: dict | None = None) -> dict:
        """A command to the page."""
        return self.send(method, params, self.page)

    # ------------------------------------------------------------------
    def open(self, url: str, width: int, height: int, dpr: float = 1.0,
             ready: str | None = "window.gradmeshReady") -> object:
        """Load ``url`` in a ``width x height`` CSS-pixel viewport at ``dpr``.

        If ``ready`` is given, wait for that expression (a promise) to settle
        and return its value.
        """
        self.call("Emulation.setDeviceMetricsOverride",
                  {"width": width, "height": height, "deviceScaleFactor": dpr, "mobile": False})
        self.events.clear()
        self.call("Page.navigate", {"url": url})
        self.wait_event("Page.loadEventFired")
        if ready is None:
            return None
        return self.evaluate(ready)

    def wait_event(self, method: str) -> dict:
        deadline = time.monotonic() + self.timeout
        seen = 0
        while True:
            for ev in self.events[seen:]:
                if ev["method"] == method:
                    return ev
            seen = len(self.events)
            self._event(self._read_message(deadline))

    def evaluate(self, expression: str):
        """The value of a JavaScript expression (promises awaited, result as JSON)."""
        r = self.call("Runtime.evaluate", {"expression": expression, "awaitPromise": True,
                                           "returnByValue": True})
        if "exceptionDetails" in r:
            d = r["exceptionDetails"]
            raise BrowserError("page: " + d.get("exception", {}).get("description",
                                                                     d.get("text", "")))
        return r["result"].get("value")

    def evaluate_bytes(self, expression: str) -> bytes:
        """The bytes of a typed array (or a promise of one) that a JavaScript expression gives."""
        b64 = self.evaluate(
            f"Promise.resolve({expression}).then(a => {{ const u = new Uint8Array(a.buffer, "
            "a.byteOffset, a.byteLength); let s = ''; for (let i = 0; i < u.length; i += 8192) "
            "s += String.fromCharCode.apply(null, u.subarray(i, i + 8192)); return btoa(s); })")
        return base64.b64decode(b64)

    def wait_frame(self, before: int) -> None:
        """Wait until the viewer has drawn more than ``before`` frames."""
        self.evaluate(f"new Promise(r => {{ const f = () => gradmeshViewer.frames > {before} ? r() "
                      ": requestAnimationFrame(f); f(); })")

    def screenshot(self) -> bytes:
        """PNG bytes of the viewport."""
        return base64.b64decode(self.call("Page.captureScreenshot", {"format": "png"})["data"])

    def cpu_seconds(self) -> float:
        """CPU time (user + system) used so far by the browser's processes (Linux /proc).

        On a shared machine this is a steadier measure than wall time.
        """
        tick = os.sysconf("SC_CLK_TCK")
        stats = {}
        for pid in os.listdir("/proc"):
            if pid.isdigit():
                try:
                    with open(f"/proc/{pid}/stat") as f:
                        fields = f.read().rsplit(")", 1)[1].split()
                except OSError:
                    continue
                # After the name: state, ppid, ..., utime (12th), stime (13th).
                stats[int(pid)] = (int(fields[1]), int(fields[11]) + int(fields[12]))
        tree, total = {self.proc.pid}, 0
        for _ in range(4):  # bash -> chromium -> zygote -> renderer / GPU
            tree |= {p for p, (ppid, _) in stats.items() if ppid in tree}
        for p in tree:
            total += stats.get(p, (0, 0))[1]
        return total / tick

    def requests(self) -> list[str]:
        """URLs the page requested since it was opened."""
        return [ev["params"]["request"]["url"] for ev in self.events
                if ev["method"] == "Network.requestWillBeSent"]

    def mouse(self, kind: str, x: float, y: float, **extra) -> None:
        """``Input.dispatchMouseEvent`` (kind: mousePressed, mouseMoved, mouseReleased, mouseWheel)."""
        self.call("Input.dispatchMouseEvent", {"type": kind, "x": x, "y": y, **extra})

    def key(self, key: str) -> None:
        """Press and release one printable key."""
        for kind in ("keyDown", "keyUp"):
            self.call("Input.dispatchKeyEvent", {"type": kind, "key": key,
                                                 **({"text": key} if kind == "keyDown" else {})})

    # ------------------------------------------------------------------
    def close(self) -> None:
        try:
            if self.proc.poll() is None:
                try:
                    self.send("Browser.close")
                except (BrowserError, OSError):
                    pass
                try:
                    self.proc.wait(10)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
        finally:
            for fd in (self._to_child, self._from_child):
                try:
                    os.close(fd)
                except OSError:
                    pass
            self._log.close()
            shutil.rmtree(self.profile, ignore_errors=True)

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
