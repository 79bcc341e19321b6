"""A headless Chromium page load over the DevTools protocol on a pipe (--remote-debugging-pipe:
the browser reads commands on fd 3 and writes replies and events on fd 4, each a JSON message
ended by a NUL byte), with no dependency beyond the standard library.

``Page`` is one tab: ``navigate(url)``, ``evaluate(js)`` (a form sent: ``loads=True`` waits
for the page it loads), ``screenshot()``, ``errors()``. ``load_page(path)`` opens a local HTML file, waits for its load event and returns what a test
needs to judge the page: every <img> (alt, complete, naturalWidth), every <li> outside a list,
the console errors, uncaught exceptions and browser log errors (failed loads, CSP) and a
screenshot of the whole page (PNG bytes).

    python tests/browser.py REPORT.html SHOT.png      # the same, to look at a report
"""

import base64
import fcntl
import json
import os
import select
import shutil
import subprocess
import sys
import tempfile
import time

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")
PAGE_CHECKS = """JSON.stringify({
  images: Array.from(document.images).map(i => ({alt: i.alt, complete: i.complete, width: i.naturalWidth})),
  orphan_li: Array.from(document.querySelectorAll('li'))
    .filter(l => !['UL', 'OL'].includes(l.parentElement.tagName)).length,
  title: document.title})"""


def chromium():
    """The Chromium executable, or None when none is installed."""
    return next((p for p in map(shutil.which, CHROMIUM_NAMES) if p), None)


class _Pipe:
    def __init__(self, write_fd, read_fd, deadline):
        self.w, self.r, self.deadline, self.buf, self.n = write_fd, read_fd, deadline, b"", 0
        self.events = []

    def send(self, method, params=None, session=None):
        self.n += 1
        msg = {"id": self.n, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        reply = self.wait(lambda m: m.get("id") == self.n)
        if "error" in reply:
            raise RuntimeError(f"{method}: {reply['error']}")
        return reply.get("result", {})

    def wait(self, match):
        """The first message matching `match`; every event read on the way is kept in `events`."""
        while True:
            while b"\0" in self.buf:
                raw, self.buf = self.buf.split(b"\0", 1)
                m = json.loads(raw)
                if "method" in m:
                    self.events.append(m)
                if match(m):
                    return m
            left = self.deadline - time.monotonic()
            if left <= 0 or not select.select([self.r], [], [], left)[0]:
                raise TimeoutError("Chromium did not answer in time")
            chunk = os.read(self.r, 1 << 20)
            if not chunk:
                raise RuntimeError("Chromium closed the DevTools pipe")
            self.buf += chunk


class Page:
    """One headless Chromium tab (use as a context manager): navigate, evaluate, screenshot."""

    def __init__(self, width=1200, timeout=60.0):
        exe = chromium()
        if exe is None:
            raise FileNotFoundError("no Chromium installed")
        self.width = width
        # the browser's ends on fds >= 10, then moved to 3 and 4 in the child (no fd to clobber)
        to_browser, from_browser = list(os.pipe()), list(os.pipe())
        for pair, end in ((to_browser, 0), (from_browser, 1)):
            high = fcntl.fcntl(pair[end], fcntl.F_DUPFD, 10)
            os.close(pair[end])
            pair[end] = high
        self.profile = tempfile.mkdtemp(prefix="pbcal-chromium-")
        args = ["--headless", "--remote-debugging-pipe", "--disable-gpu", "--no-first-run", "--no-default-browser-check",
                "--disable-extensions", "--disable-background-networking", "--disable-sync",
                f"--user-data-dir={self.profile}", f"--window-size={width},900"] + (
                    ["--no-sandbox"] if os.geteuid() == 0 else [])

        def pipe_fds():
            os.dup2(to_browser[0], 3)
            os.dup2(from_browser[1], 4)
        self.proc = subprocess.Popen([exe, *args, "about:blank"], preexec_fn=pipe_fds, close_fds=False,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(to_browser[0])
        os.close(from_browser[1])
        self.fds = (to_browser[1], from_browser[0])
        self.pipe = _Pipe(to_browser[1], from_browser[0], time.monotonic() + timeout)
        try:
            target = self.pipe.send("Target.createTarget", {"url": "about:blank"})["targetId"]
            self.s = self.pipe.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
            for domain in ("Page", "Runtime", "Log"):
                self.pipe.send(f"{domain}.enable", session=self.s)
        except BaseException:
            self.close()
            raise

    def _loaded(self, n):
        """Wait for the page's load event number `n` (counted from the tab's start)."""
        self.pipe.wait(lambda m: m.get("method") == "Page.loadEventFired" and m.get("sessionId") == self.s
                       and sum(1 for e in self.pipe.events if e.get("method") == "Page.loadEventFired"
                               and e.get("sessionId") == self.s) >= n)

    def _loads(self):
        return sum(1 for e in self.pipe.events if e.get("method") == "Page.loadEventFired" and e.get("sessionId") == self.s)

    def navigate(self, url):
        """Open `url` and wait for its load event."""
        n = self._loads()
        self.pipe.send("Page.navigate", {"url": url}, session=self.s)
        self._loaded(n + 1)

    def evaluate(self, expression, loads=False):
        """The value of a JavaScript expression; `loads`: it loads a new page (a form sent, a
        reload), whose load event is waited for."""
        n = self._loads()
        value = self.pipe.send("Runtime.evaluate", {"expression": expression, "returnByValue": True,
                                                    "awaitPromise": True}, session=self.s)["result"].get("value")
        if loads:
            self._loaded(n + 1)
        return value

    def screenshot(self):
        """The whole page as PNG bytes."""
        size = self.pipe.send("Page.getLayoutMetrics", session=self.s)["cssContentSize"]
        height = int(size["height"]) + 1
        self.pipe.send("Emulation.setDeviceMetricsOverride", {"width": self.width, "height": height,
                                                              "deviceScaleFactor": 1, "mobile": False}, session=self.s)
        shot = self.pipe.send("Page.captureScreenshot", {"format": "png", "captureBeyondViewport": True,
                                                         "clip": {"x": 0, "y": 0, "width": self.width,
                                                                  "height": height, "scale": 1}}, session=self.s)
        return base64.b64decode(shot["data"])

    def errors(self):
        return _errors(self.pipe.events, self.s)

    def close(self):
        try:
            self.pipe.send("Browser.close")
        except (RuntimeError, TimeoutError, OSError):
            pass
        for fd in self.fds if hasattr(self, "fds") else ():
            os.close(fd)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        shutil.rmtree(self.profile, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def load_page(path, width=1200, timeout=60.0):
    """Open `path` in headless Chromium (see module docstring); returns a dict with images,
    orphan_li, title, errors (list of str) and screenshot (PNG bytes)."""
    with Page(width, timeout) as page:
        page.navigate("file://" + os.path.abspath(path))
        checks = json.loads(page.evaluate(PAGE_CHECKS))
        checks["screenshot"] = page.screenshot()
        checks["errors"] = page.errors()
        return checks


def _errors(events, session):
    """Console errors, uncaught exceptions and browser log errors of the page's session."""
    out = []
    for e in events:
        if e.get("sessionId") != session:
            continue
        p = e.get("params", {})
        if e["method"] == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            out.append("console: " + " ".join(str(a.get("value", a.get("description", ""))) for a in p["args"]))
        elif e["method"] == "Runtime.exceptionThrown":
            out.append("exception: " + p["exceptionDetails"].get("text", ""))
        elif e["method"] == "Log.entryAdded" and p["entry"].get("level") == "error":
            out.append(f"log ({p['entry'].get('source')}): {p['entry'].get('text')} {p['entry'].get('url', '')}")
    return out


if __name__ == "__main__":
    page = load_page(sys.argv[1])
    with open(sys.argv[2], "wb") as f:
        f.write(page.pop("screenshot"))
    print(json.dumps(page, indent=1))
