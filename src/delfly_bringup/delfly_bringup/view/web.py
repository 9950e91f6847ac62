"""The ground-station page's HTTP server: static files of the built bundle plus config.json.

Plain standard library on its own thread, so the view node never blocks on a browser. The
page is built by tools/setup (tools/web, esbuild) into share/delfly_bringup/web.
"""

from __future__ import annotations

import json
import threading
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

from delfly_bringup.view.access import AccessRules, host_name

MISSING_PAGE = (
    '<!doctype html><title>delfly view</title><h1>The ground-station page is not built</h1>'
    '<p>tools/setup builds it when node and npm are installed (tools/web). The Foxglove '
    'WebSocket server runs anyway: open <code>ws://{host}:{port}</code> in Foxglove.</p>'
)


class _Handler(SimpleHTTPRequestHandler):
    def __init__(
        self,
        *args: Any,
        config: dict[str, Any],
        root: Path | None,
        rules: AccessRules | None,
        **kwargs: Any,
    ) -> None:
        self._config = config
        self._root = root
        self._rules = rules
        super().__init__(*args, directory=str(root) if root else None, **kwargs)

    def _host_refused(self) -> bool:
        """A Host the view is not reached under (a DNS-rebinding page): 403, nothing served."""
        hosts = self.headers.get_all('Host') or []
        if self._rules is None or (
            len(hosts) == 1 and self._rules.host_allowed(host_name(hosts[0]))
        ):
            return False
        self._send(403, b'this Host is not allowed (allowed_hosts)\n', 'text/plain')
        return True

    def _send(self, status: int, body: bytes, content_type: str) -> None:
        self.send_response(status)
        self.send_header('Content-Type', content_type)
        self.send_header('Content-Length', str(len(body)))
        self.send_header('Cache-Control', 'no-store')
        self.end_headers()
        self.wfile.write(body)

    def do_GET(self) -> None:  # noqa: N802 (the http.server name)
        if self._host_refused():
            return
        path = self.path.split('?', 1)[0]
        if path == '/config.json':
            self._send(200, json.dumps(self._config).encode(), 'application/json')
        elif self._root is None:
            page = MISSING_PAGE.format(**self._config)
            self._send(503 if path in ('/', '/index.html') else 404, page.encode(), 'text/html')
        else:
            super().do_GET()

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (the base's name)
        return  # quiet: the view logs what matters


class PageServer:
    """Serves `root` (None: a page saying it is not built) and /config.json on host:port, to
    requests whose Host `rules` allow (docs/trust.md)."""

    def __init__(
        self,
        host: str,
        port: int,
        root: Path | None,
        config: dict[str, Any],
        rules: AccessRules | None = None,
    ) -> None:
        handler = partial(_Handler, config=config, root=root, rules=rules)
        self._server = ThreadingHTTPServer((host, port), handler)
        self._server.daemon_threads = True
        self._thread = threading.Thread(
            target=self._server.serve_forever, name='view-http', daemon=True
        )
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self._server.server_address[1])

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(timeout=5.0)
