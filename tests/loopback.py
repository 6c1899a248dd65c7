"""A loopback HTTP site for download tests: files, cut connections, failing, endless and slow
responses, and a record of what was asked for. Binds 127.0.0.1 only; every response loop is
bounded in bytes and time and stops by itself."""

from __future__ import annotations

import http.server
import re
import threading
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

CHUNK = 64 * 1024
ENDLESS_LIMIT_BYTES = 256 * 1024 * 1024  # an "endless" response still ends here
RESPONSE_LIMIT_S = 60.0  # and no response runs longer than this


@dataclass
class Site:
    """What the loopback server serves, and what it was asked for."""

    files: dict[str, tuple[bytes, str]] = field(default_factory=dict)
    # Paths whose every GET from byte 0 is cut off halfway (only a resumed GET completes):
    # yt-dlp's generic extractor reads the head of the url first, so "cut the first GET only"
    # would hit that probe instead of the download.
    cut: set[str] = field(default_factory=set)
    # path -> (n, status): the first n requests of the path answer `status`, then it is served.
    fail_first: dict[str, tuple[int, int]] = field(default_factory=dict)
    # Paths answered 200 video/mp4 without Content-Length, with bytes that never end.
    endless: set[str] = field(default_factory=set)
    # Paths answered 200 without Content-Length, one small chunk every `slow_interval_s`.
    slow: set[str] = field(default_factory=set)
    slow_interval_s: float = 0.2
    requests: Counter = field(default_factory=Counter)
    ranges: list[tuple[str, int]] = field(default_factory=list)  # (path, first byte) resumed
    streamed: Counter = field(default_factory=Counter)  # bytes sent per endless/slow path
    url: str = ""

    def media_gets(self, *paths: str) -> int:
        return sum(n for (method, path), n in self.requests.items()
                   if method == "GET" and (path in paths if paths else path.endswith(".mp4")))

    def gets(self, path: str) -> int:
        return self.requests[("GET", path)]


def _handler(site: Site) -> type[http.server.BaseHTTPRequestHandler]:
    class Handler(http.server.BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, *args: object) -> None:
            pass

        def _stream(self, path: str, interval_s: float, chunk: int) -> None:
            self.send_response(200)
            self.send_header("Content-Type", "video/mp4")
            self.send_header("Connection", "close")
            self.end_headers()
            self.close_connection = True
            if self.command != "GET":
                return
            started = time.monotonic()
            try:
                while (site.streamed[path] < ENDLESS_LIMIT_BYTES
                       and time.monotonic() - started < RESPONSE_LIMIT_S):
                    self.wfile.write(b"\0" * chunk)
                    site.streamed[path] += chunk
                    if interval_s:
                        time.sleep(interval_s)
            except OSError:  # the client gave up: what a cap should do
                return

        def _serve(self, body_too: bool) -> None:
            path = self.path.split("?")[0]
            site.requests[(self.command, path)] += 1
            if path in site.fail_first:
                n, status = site.fail_first[path]
                if site.requests[("GET", path)] + site.requests[("HEAD", path)] <= n:
                    self.send_error(status)
                    return
            if path in site.endless:
                self._stream(path, 0.0, CHUNK)
                return
            if path in site.slow:
                self._stream(path, site.slow_interval_s, 1024)
                return
            if path not in site.files:
                self.send_error(404, "Not Found")
                return
            body, ctype = site.files[path]
            start, status = 0, 200
            match = re.match(r"bytes=(\d+)-", self.headers.get("Range", ""))
            if match:
                start, status = int(match.group(1)), 206
                if start:
                    site.ranges.append((path, start))
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Accept-Ranges", "bytes")
            self.send_header("Content-Length", str(len(body) - start))
            if status == 206:
                self.send_header("Content-Range", f"bytes {start}-{len(body) - 1}/{len(body)}")
            self.end_headers()
            if not body_too:
                return
            if self.command == "GET" and path in site.cut and start == 0:
                self.wfile.write(body[start:start + (len(body) - start) // 2])
                self.wfile.flush()
                self.close_connection = True
                return
            self.wfile.write(body[start:])

        def do_GET(self) -> None:
            self._serve(True)

        def do_HEAD(self) -> None:
            self._serve(False)

    return Handler


class _Server(http.server.ThreadingHTTPServer):
    daemon_threads = True

    def handle_error(self, request: object, client_address: object) -> None:
        """A client that hangs up mid-response (a cap doing its job) is not an error here."""
        import sys

        if not isinstance(sys.exc_info()[1], ConnectionError):
            super().handle_error(request, client_address)


@contextmanager
def serve_site() -> Iterator[Site]:
    """A running loopback site; stopped when the block ends."""
    site = Site()
    server = _Server(("127.0.0.1", 0), _handler(site))
    site.url = f"http://127.0.0.1:{server.server_address[1]}"
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield site
    finally:
        server.shutdown()
        server.server_close()
