"""A run's recording on the view a person asks for: rerun's own viewer, or its web viewer
served to browsers (`tenslab view RUN [--tab NAME] [--web]`).

The recording is made afresh from the run's journal into a temporary folder, with the
dashboard's blueprint (runner/dashboard.py) opening on the tab asked for: the run folder is
never changed, and the viewer has one data source whose default blueprint is the one asked
for (a second blueprint beside the run's own would not reliably win: the viewer prefers the
recording's).

With --web two servers run, both bound to one address (loopback unless asked): rerun's web
viewer page (`rerun --serve-web`, a child process), and a file server of our own for exactly
that one file, which the page downloads (its `url` parameter names it; the page is on
another port, so the file carries a CORS header). The page is not fed through rerun's gRPC
proxy: 0.41's proxy does not pass on a recording loaded from a file.
"""

from __future__ import annotations

import dataclasses
import functools
import http.server
import ipaddress
import socket
import tempfile
import threading
from pathlib import Path
from urllib.parse import quote

from ..errors import InvalidValue, TenslabError
from .dashboard import no_display, rebuild, tabs, viewer_executable
from .session import run_experiment
from .store import RECORDING, REPORT, RunFolder

LOOPBACK = "127.0.0.1"


@dataclasses.dataclass
class View:
    recording: Path  # in `folder`, which lives as long as this View
    folder: tempfile.TemporaryDirectory

    def native_command(self) -> list[str]:
        """rerun's own viewer on the recording, opened on the tab asked for."""
        missing = no_display()
        if missing:
            raise TenslabError(f"cannot open rerun's viewer: {missing}; serve it to a browser with --web")
        return [viewer_executable(), str(self.recording)]


def tab_index(names: list[str], wanted: str | None) -> int:
    """The tab a person named: a number (1 = the first), or a word of its name (any case),
    matching one tab only."""
    if wanted is None:
        return 0
    listing = "; ".join(f"{i + 1} {n!r}" for i, n in enumerate(names))
    if wanted.isdigit():
        if 1 <= int(wanted) <= len(names):
            return int(wanted) - 1
        raise InvalidValue(f"--tab {wanted}: there are {len(names)} tabs: {listing}")
    hits = [i for i, n in enumerate(names) if wanted.lower() in n.lower()]
    if len(hits) == 1:
        return hits[0]
    why = "matches no tab" if not hits else f"matches {len(hits)} tabs"
    raise InvalidValue(f"--tab {wanted!r} {why}; the tabs: {listing}")


def prepare(run: RunFolder, tab: str | None = None) -> View:
    """`run`'s recording, made afresh from its journal, opening on `tab`."""
    exp = run_experiment(run)  # its port only named, never opened
    active = tab_index([t.name for t in tabs(exp.scene, exp.robot, exp.numbering)], tab)
    report = run.path / REPORT
    folder = tempfile.TemporaryDirectory(prefix="tenslab-view-")
    path = Path(folder.name) / RECORDING
    rebuild(run, exp.robot, exp.numbering, exp.scene, report.read_text() if report.exists() else None,
            path=path, active_tab=active)
    return View(path, folder)


class WebView:
    """The web viewer of a View, served on `bind`: `url` is the page to open; `command` the
    rerun process serving the page (start it, and `close()` when done)."""

    def __init__(self, view: View, bind: str = LOOPBACK, web_port: int | None = None, data_port: int | None = None):
        host = bind_address(bind)
        self.files = _file_server(host, data_port or 0, {RECORDING: view.recording})
        threading.Thread(target=self.files.serve_forever, name="tenslab-view-files", daemon=True).start()
        web_port = web_port or free_port(host)
        name = reachable_name(host)
        data = f"http://{name}:{self.files.server_address[1]}/{RECORDING}"
        self.url = f"http://{name}:{web_port}/?url={quote(data, safe='')}"
        self.command = [viewer_executable(), "--serve-web", "--bind", host, "--web-viewer-port", str(web_port), data]

    def close(self) -> None:
        self.files.shutdown()
        self.files.server_close()


def _file_server(host: str, port: int, files: dict[str, Path]) -> http.server.ThreadingHTTPServer:
    server_class = type("Server", (http.server.ThreadingHTTPServer,),
                        {"address_family": socket.AF_INET6 if ":" in host else socket.AF_INET})
    try:
        return server_class((host, port), functools.partial(_Files, files))
    except OSError as exc:
        raise TenslabError(f"cannot serve the recording on {host}:{port}: {exc.strerror}") from None


class _Files(http.server.BaseHTTPRequestHandler):
    """GET of the named files only (no folder listing, nothing else of the disk)."""

    def __init__(self, files: dict[str, Path], *args, **kwargs):
        self.files = files
        super().__init__(*args, **kwargs)

    def do_GET(self):  # noqa: N802 (http.server's naming)
        path = self.files.get(self.path.lstrip("/").split("?")[0])
        if path is None:
            self.send_error(404)
            return
        body = path.read_bytes()
        self.send_response(200)
        self.send_header("Content-Type", "application/octet-stream")
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Access-Control-Allow-Origin", "*")  # the page is served from another port
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):  # a person watching the viewer does not want a line per request
        pass


def free_port(host: str = LOOPBACK) -> int:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def bind_address(bind: str) -> str:
    try:
        return str(ipaddress.ip_address(bind))
    except ValueError:
        raise InvalidValue(f"--bind {bind!r}: not an IP address (127.0.0.1, the default, serves this machine "
                           f"only; 0.0.0.0 every machine that can reach it)") from None


def reachable_name(host: str) -> str:
    """The address another machine types: this machine's name when bound to every interface."""
    return socket.gethostname() if ipaddress.ip_address(host).is_unspecified else host
