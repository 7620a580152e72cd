"""Headless Chromium for the web viewer's test, driven over the DevTools protocol on a pipe
(`--remote-debugging-pipe`: JSON messages separated by NUL bytes on the child's fds 3 and 4), so that the tests
need no websocket or browser-automation package. Chromium is Debian's `chromium` package: installed here when
missing (as root, with apt-get), as `.ci/run` does."""

from __future__ import annotations

import base64
import json
import os
import shutil
import signal
import subprocess
import threading
import time

NAMES = ("chromium", "chromium-browser", "google-chrome")


def ensure_chromium() -> str | None:
    """The browser's executable, installed from Debian's packages when missing (as root); None if it cannot be had."""
    found = next(filter(None, map(shutil.which, NAMES)), None)
    if found is None and shutil.which("apt-get") is not None and os.geteuid() == 0:
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        subprocess.run(["apt-get", "update", "-q"], capture_output=True, timeout=600, env=env)
        subprocess.run(["apt-get", "install", "-y", "-q", "chromium"], capture_output=True, timeout=900, env=env)
        found = next(filter(None, map(shutil.which, NAMES)), None)
    return found


class Browser:
    """One headless browser with one page; `call` sends a DevTools command and waits for its answer."""

    def __init__(self, exe: str, log_path, width: int = 1600, height: int = 900):
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        # bash, not sh: dash takes one-digit file descriptors only. Software rendering (SwiftShader): no GPU here; the rerun viewer draws with WebGL 2 on it
        cmd = [exe, "--headless", "--no-sandbox", "--remote-debugging-pipe", "--enable-unsafe-swiftshader",
               "--use-angle=swiftshader", f"--window-size={width},{height}", "--no-first-run", "about:blank"]
        self.proc = subprocess.Popen(["bash", "-c", f'exec "$@" 3<&{to_child_r} 4>&{from_child_w}', "bash", *cmd],
                                     pass_fds=(to_child_r, from_child_w), stdout=subprocess.DEVNULL,
                                     stderr=open(log_path, "wb"), start_new_session=True)
        os.close(to_child_r)
        os.close(from_child_w)
        self._w = os.fdopen(to_child_w, "wb", buffering=0)
        self._r = os.fdopen(from_child_r, "rb", buffering=0)
        self._next_id = 0
        self._replies: dict[int, dict] = {}
        self.events: list[dict] = []
        self._cond = threading.Condition()
        self.session: str | None = None
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        buf = b""
        while chunk := self._r.read(1 << 16):
            buf += chunk
            *messages, buf = buf.split(b"\0")
            with self._cond:
                for raw in messages:
                    m = json.loads(raw)
                    if "id" in m:
                        self._replies[m["id"]] = m
                    else:
                        self.events.append(m)
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def call(self, method: str, timeout_s: float = 30.0, **params) -> dict:
        self._next_id += 1
        i = self._next_id
        m = {"id": i, "method": method, "params": params}
        if self.session is not None and not method.startswith(("Target.", "Browser.")):
            m["sessionId"] = self.session
        self._w.write(json.dumps(m).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while i not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    raise RuntimeError(f"chromium: no answer to {method} within {timeout_s:g} s")
                self._cond.wait(left)
            reply = self._replies.pop(i)
        if "error" in reply:
            raise RuntimeError(f"chromium: {method}: {reply['error']}")
        return reply["result"]

    def open(self, url: str) -> None:
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        self.call("Page.enable")
        self.call("Runtime.enable")
        self.call("Page.navigate", url=url)
        self.wait_event("Page.loadEventFired", timeout_s=60)

    def wait_event(self, method: str, timeout_s: float) -> dict:
        """The first event `method` received (waits for it)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                found = next((e for e in self.events if e.get("method") == method), None)
                if found is not None:
                    return found
                left = deadline - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    raise RuntimeError(f"chromium: no {method} within {timeout_s:g} s")
                self._cond.wait(left)

    def screenshot(self) -> bytes:
        """The page as PNG bytes."""
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def console(self) -> list[str]:
        """The page's console messages and uncaught exceptions so far, one line each."""
        with self._cond:
            events = list(self.events)
        lines = []
        for e in events:
            p = e.get("params", {})
            if e.get("method") == "Runtime.consoleAPICalled":
                lines.append(f"{p.get('type')}: " + " ".join(str(a.get("value", "")) for a in p.get("args", [])))
            elif e.get("method") == "Runtime.exceptionThrown":
                lines.append(f"exception: {p.get('exceptionDetails', {}).get('text')}")
        return lines

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout_s=5)
        except RuntimeError:
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
