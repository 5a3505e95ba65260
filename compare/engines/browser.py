"""Headless Chromium on a loopback HTTP server: where the web engines (three.js, Babylon.js) render.

One :class:`BrowserSession` per process (:func:`session`), started on first use and reused by
every frame (its start-up is paid once, reported as the engines' ``setup_s``):

- an HTTP server (:mod:`http.server` in a thread) on ``127.0.0.1`` serves two roots: ``/web/``, the
  engines' folder (:data:`WEB_DIR`: the pages, and ``node_modules`` with the pinned engines), and
  ``/scenes/``, the folder the scenes are exported into (with each environment's faces as raw
  float32, fetched by the pages). ES modules need an HTTP origin, not ``file://``. It also takes
  each frame's pixels: the page POSTs them to ``/readback/<token>`` (:meth:`BrowserSession.render`).
- Chromium (the system's, found like the report's browser test: :func:`find_chromium`) is driven by
  Playwright for Python with ``executable_path`` (no browser is downloaded), headless, its WebGL2
  through ANGLE on SwiftShader (float colour buffers, ``EXT_color_buffer_float``), in a new empty
  profile, with only loopback network: every host name but ``127.0.0.1`` resolves to nothing
  (``--host-resolver-rules``, :data:`CHROMIUM_FLAGS`), so no request leaves the machine. (No
  Playwright request interception: it would carry every request's body, the pixels, through the
  DevTools protocol as base64.)
- each engine's page (``three.html``, ``babylon.html``) is opened once and kept; a frame is one
  ``page.evaluate`` of the page's ``window.envmapRender(job)``, which POSTs the linear float pixels
  to the server as raw bytes (:func:`decode_pixels`) and returns its own stages' seconds.

:func:`unavailable` says in one line why the engines cannot run here (no Chromium, no Playwright, the
engines not installed: ``npm ci`` in :data:`WEB_DIR`), or None.
"""

from __future__ import annotations

import atexit
import functools
import http.server
import itertools
import json
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from envmap_core.methods import EMULATED_DEVICE

from compare.engines.export import export_root

try:                                        # an optional dependency: the engines say they are unavailable
    from playwright.sync_api import sync_playwright
except ImportError:                         # pragma: no cover - depends on the installation
    sync_playwright = None

__all__ = ["WEB_DIR", "CHROMIUM_FLAGS", "find_chromium", "unavailable", "BrowserSession", "session", "is_started",
           "decode_pixels", "EngineError"]

#: The engines' folder: package.json, package-lock.json, the pages; ``npm ci`` installs node_modules here.
WEB_DIR = Path(__file__).resolve().parent / "web"

#: Headless, no first-run or background traffic, WebGL2 on SwiftShader (ANGLE's Vulkan back end), and no
#: host but 127.0.0.1 (every other name and address, ``localhost`` included, fails to resolve).
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--disable-quic", "--use-angle=swiftshader",
                  "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--disable-gpu-sandbox",
                  "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1")

_PACKAGES = ("three", "babylonjs", "babylonjs-loaders")
_PAGE_TIMEOUT_MS = 600_000


class EngineError(RuntimeError):
    """A web engine failed (its page threw, or the browser could not start); the message is one line."""


def find_chromium() -> str | None:
    """The system's Chromium (``$CHROMIUM``, else chromium, chromium-browser, google-chrome on PATH)."""
    named = os.environ.get("CHROMIUM")
    if named:
        return named if Path(named).is_file() else None
    return next((p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None)


def _installed() -> str | None:
    """Why the pinned engines are not installed in :data:`WEB_DIR` (None: they are, as the lock file says)."""
    lock = WEB_DIR / "package-lock.json"
    try:
        pinned = json.loads(lock.read_text())["packages"]
    except (OSError, ValueError, KeyError):
        return f"{lock}: unreadable"
    for name in _PACKAGES:
        manifest = WEB_DIR / "node_modules" / name / "package.json"
        try:
            version = json.loads(manifest.read_text())["version"]
        except (OSError, ValueError, KeyError):
            return f"{name} is not installed (npm ci in {WEB_DIR})"
        if version != pinned.get(f"node_modules/{name}", {}).get("version"):
            return f"{name} {version} is installed, the lock file pins another (npm ci in {WEB_DIR})"
    return None


def unavailable() -> str | None:
    """One line saying why the web engines cannot run on this machine, or None when they can."""
    if sync_playwright is None:
        return "the Python package playwright is not installed"
    if find_chromium() is None:
        return "no Chromium found (chromium, chromium-browser, google-chrome or $CHROMIUM)"
    return _installed()


# ---------------------------------------------------------------------------- the HTTP server

class _Handler(http.server.SimpleHTTPRequestHandler):
    """Serves ``/web/...`` from :data:`WEB_DIR` and ``/scenes/...`` from the session's export folder (never
    cached by the browser: an export may be rewritten in place), and keeps the body of each POST to
    ``/readback/<token>`` in ``readbacks`` (the session takes it from there)."""
    roots: dict[str, Path] = {}
    readbacks: dict[str, bytes] = {}
    extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map, ".js": "text/javascript",
                      ".mjs": "text/javascript", ".gltf": "model/gltf+json", ".bin": "application/octet-stream",
                      ".json": "application/json"}

    def translate_path(self, path: str) -> str:
        path = path.split("?", 1)[0].split("#", 1)[0]
        prefix, _, rest = path.lstrip("/").partition("/")
        root = self.roots.get(prefix)
        if root is None:
            return str(Path(os.devnull))
        target = (root / rest).resolve()
        return str(target) if target.is_relative_to(root) else str(Path(os.devnull))

    def end_headers(self):
        self.send_header("Cache-Control", "no-store")
        super().end_headers()

    def do_POST(self):
        prefix, _, token = self.path.lstrip("/").partition("/")
        length = self.headers.get("Content-Length")
        if prefix != "readback" or not token or length is None:
            self.send_error(404)
            return
        self.readbacks[token] = self.rfile.read(int(length))
        self.send_response(204)
        self.end_headers()

    def log_message(self, format, *args):     # no output on stderr per request
        pass


def _serve(roots: dict[str, Path], readbacks: dict[str, bytes]) -> tuple[http.server.ThreadingHTTPServer, str]:
    handler = type("Handler", (_Handler,), {"roots": {k: v.resolve() for k, v in roots.items()},
                                            "readbacks": readbacks})
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, name="envmap-web-engines", daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}"


# ---------------------------------------------------------------------------- the browser

class BrowserSession:
    """The HTTP server, Chromium and the engines' pages of this process (see the module docstring).

    ``setup_s`` is what starting them took; ``scenes_dir`` is the folder served as ``/scenes/``
    (scenes are exported into sub-folders of it; :meth:`scene_url`).
    """

    def __init__(self):
        reason = unavailable()
        if reason is not None:
            raise EngineError(f"web engines unavailable: {reason}")
        start = time.perf_counter()
        self.scenes_dir = export_root()
        self._readbacks: dict[str, bytes] = {}
        self._tokens = itertools.count()
        self._server, self.origin = _serve({"web": WEB_DIR, "scenes": self.scenes_dir}, self._readbacks)
        self._profile = tempfile.mkdtemp(prefix="envmap-chromium-")
        self._playwright = sync_playwright().start()
        self._context = self._playwright.chromium.launch_persistent_context(
            self._profile, executable_path=find_chromium(), headless=True, args=list(CHROMIUM_FLAGS),
            ignore_default_args=["--enable-automation"])
        self._pages: dict[str, Any] = {}
        self._renderers: dict[str, str] = {}
        self.console: list[str] = []
        self.setup_s = time.perf_counter() - start

    def page(self, name: str):
        """The engine page ``web/<name>.html``, opened once (its ``window.envmapReady`` awaited)."""
        if name not in self._pages:
            page = self._context.new_page()
            page.set_default_timeout(_PAGE_TIMEOUT_MS)
            page.on("console", lambda message: self.console.append(f"{name}: {message.text}"))
            page.on("pageerror", lambda error: self.console.append(f"{name}: page error: {error}"))
            page.goto(f"{self.origin}/web/{name}.html")
            try:
                page.wait_for_function("window.envmapReady === true || typeof window.envmapReady === 'string'")
            except Exception as error:
                raise EngineError(f"web/{name}.html did not load: {_one_line(error)}; console: "
                                  f"{' | '.join(self.console[-5:])}") from None
            state = page.evaluate("window.envmapReady")
            if state is not True:
                raise EngineError(f"web/{name}.html: {state}")
            self._pages[name] = page
        return self._pages[name]

    def call(self, name: str, function: str, argument: Any) -> Any:
        """``window[function](argument)`` on page ``name`` (awaited); EngineError naming the page's error."""
        page = self.page(name)
        try:
            return page.evaluate(f"argument => window.{function}(argument)", argument)
        except Exception as error:
            raise EngineError(f"{name}: {function}: {_one_line(error)}") from None

    def render(self, name: str, job: dict, width: int, height: int) -> tuple[np.ndarray, dict]:
        """One frame: ``window.envmapRender(job)`` on page ``name`` with ``job["readback"]`` set to a fresh
        ``/readback/<token>`` URL, where the page POSTs its pixels. Returns the float32 [height, width, 4]
        pixels (:func:`decode_pixels`) and what the page returned (its ``timing``, its image size)."""
        token = f"{name}-{next(self._tokens)}"
        out = self.call(name, "envmapRender", {**job, "readback": f"{self.origin}/readback/{token}"})
        data = self._readbacks.pop(token, None)
        if data is None:
            raise EngineError(f"{name}: envmapRender returned without posting its pixels")
        if (out.get("width"), out.get("height")) != (width, height):
            raise EngineError(f"the page rendered {out.get('width')}x{out.get('height')}, expected {width}x{height}")
        return decode_pixels(data, width, height), out

    def scene_url(self, folder: Path) -> str:
        """The URL of ``folder`` (inside :attr:`scenes_dir`) as the pages fetch it."""
        return f"{self.origin}/scenes/{Path(folder).resolve().relative_to(self.scenes_dir.resolve()).as_posix()}"

    def close(self) -> None:
        """Close the pages, Chromium and the server, and remove the temporary folders."""
        for closing in (self._context.close, self._playwright.stop, self._server.shutdown):
            try:
                closing()
            except Exception:     # closing at exit: the process is going away anyway
                pass
        shutil.rmtree(self._profile, ignore_errors=True)

    def renderer(self, name: str) -> str:
        """The WebGL renderer string of page ``name`` (e.g. ANGLE's SwiftShader Vulkan device), asked once."""
        if name not in self._renderers:
            self._renderers[name] = str(self.call(name, "envmapInfo.renderer.toString", None))
        return self._renderers[name]

    def device(self, name: str) -> str:
        """What runs page ``name``'s frames: :data:`~envmap_core.methods.EMULATED_DEVICE` on SwiftShader,
        else the WebGL renderer string (a GPU)."""
        text = self.renderer(name)
        return EMULATED_DEVICE if "swiftshader" in text.lower() else text


def _one_line(error: Exception) -> str:
    text = str(error).strip().splitlines()
    return text[0] if text else type(error).__name__


def is_started() -> bool:
    """Whether this process's :func:`session` has started (its start-up is then paid)."""
    return session.cache_info().currsize > 0


@functools.lru_cache(maxsize=1)
def session() -> BrowserSession:
    """This process's :class:`BrowserSession`, started on first call (closed at exit).

    Raises
    ------
    EngineError
        When the engines are unavailable (:func:`unavailable`) or Chromium does not start.
    """
    opened = BrowserSession()
    atexit.register(opened.close)
    return opened


def decode_pixels(data: bytes, width: int, height: int) -> np.ndarray:
    """float32 [height, width, 4] of the bytes a page posted (a Float32Array of RGBA rows, bottom-up as
    WebGL reads them), row 0 at the top (the rows are flipped here)."""
    pixels = np.frombuffer(data, dtype=np.float32) if len(data) % 4 == 0 else np.zeros(0, np.float32)
    if pixels.size != width * height * 4:
        raise EngineError(f"the page posted {len(data)} bytes, expected {width * height * 4} float32 values")
    return np.ascontiguousarray(pixels.reshape(height, width, 4)[::-1])
