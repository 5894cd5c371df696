"""Serve a built site (:mod:`.web_site`) over HTTP with the cross-origin isolation headers.

onnxruntime-web runs its WASM build on several threads only in a cross-origin isolated page
(``self.crossOriginIsolated``: SharedArrayBuffer), which needs ``Cross-Origin-Opener-Policy:
same-origin`` and ``Cross-Origin-Embedder-Policy: require-corp`` on the page. :func:`serve` sends them on
every response, with the right types for ``.mjs`` and ``.wasm`` and no caching (a rebuilt site is seen at
once). Served from elsewhere without the headers, the page runs onnxruntime-web on one thread.
"""

from __future__ import annotations

import functools
import os
import threading
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from .errors import InputError

ISOLATION_HEADERS = {"Cross-Origin-Opener-Policy": "same-origin", "Cross-Origin-Embedder-Policy": "require-corp",
                     "Cross-Origin-Resource-Policy": "same-origin"}


class IsolatedHandler(SimpleHTTPRequestHandler):
    """Static files with :data:`ISOLATION_HEADERS`, JavaScript modules and WASM typed, nothing cached."""

    isolated = True
    extensions_map = {**SimpleHTTPRequestHandler.extensions_map, ".mjs": "text/javascript",
                      ".js": "text/javascript", ".wasm": "application/wasm", ".json": "application/json"}

    def end_headers(self) -> None:
        for k, v in ISOLATION_HEADERS.items() if self.isolated else ():
            self.send_header(k, v)
        self.send_header("Cache-Control", "no-store")
        super().end_headers()

    def log_message(self, format, *args) -> None:  # quiet: one line per request would drown the console
        pass


class PlainHandler(IsolatedHandler):
    """The same without the isolation headers (how a plain static host serves the page: one WASM thread)."""

    isolated = False


def make_server(site: str | os.PathLike, host: str = "127.0.0.1", port: int = 8000,
                isolated: bool = True) -> ThreadingHTTPServer:
    """An HTTP server of ``site`` (port 0: a free one, see ``server.server_address``); not started.
    ``isolated=False`` leaves out the isolation headers."""
    root = Path(site)
    if not (root / "index.html").is_file():
        raise InputError(f"{root} has no index.html; build the site first: facemotion web --out {root}")
    handler = functools.partial(IsolatedHandler if isolated else PlainHandler, directory=str(root))
    try:
        return ThreadingHTTPServer((host, port), handler)
    except OSError as exc:
        raise InputError(f"cannot listen on {host}:{port} ({exc.strerror}); pick another --port") from None


def serve_in_thread(site: str | os.PathLike, host: str = "127.0.0.1", port: int = 0,
                    isolated: bool = True) -> ThreadingHTTPServer:
    """:func:`make_server` running in a daemon thread (call ``shutdown()`` to stop it)."""
    server = make_server(site, host, port, isolated)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def serve(site: str | os.PathLike, host: str = "127.0.0.1", port: int = 8000) -> None:
    """Serve ``site`` until interrupted."""
    server = make_server(site, host, port)
    print(f"serving {site} at http://{host}:{server.server_address[1]}/ (Ctrl-C stops)", flush=True)
    with server:
        server.serve_forever()
