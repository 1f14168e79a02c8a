"""The web server of ``cpe view`` (and of ``cpe run --view``): aiohttp on one asyncio loop.

Routes (every asset is served from the package's ``static`` folder; nothing is
fetched from elsewhere):

======================================  ======================================================
``GET /``                               the site page (every alive probe), or, for ``cpe view PROBE``, a redirect to it
``GET /p/<probe>``                      the probe's live view
``GET /ws/site``, ``GET /ws/p/<probe>`` WebSockets: the hub's messages (:mod:`cpe_service.view.hub`)
``GET /api/probes``                     the site page's lines as JSON
``GET /api/p/<probe>/coverage.json``    the daemon's coverage record (fresh from ``state``, else the last received)
``GET /api/p/<probe>/poses.csv``        every pose this view received since it started (the spool)
``POST /api/p/<probe>/control``         ``{"command": ..., args}`` -> the daemon's ``control``, through :meth:`Client.control`
======================================  ======================================================

Controls pass :class:`~cpe_service.view.security.Guard`.  Responses carry a
Content-Security-Policy allowing only this origin (no inline script, no other
host), and may not be framed.

:class:`ViewServer` is the server; :func:`run_view` runs one in the foreground
until SIGINT/SIGTERM, :class:`ViewThread` on a thread with its own loop (inside
the daemon of ``cpe run --view``).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import html
import json
import logging
import re
import signal
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .. import __version__
from ..errors import CPEError, ConfigurationError
from .hub import Hub, dumps
from .security import Guard, parse_listen, url_host
from .spool import PoseSpool
from .words import FLAG_WORDS

_log = logging.getLogger("cpe.view")

STATIC = Path(__file__).resolve().parent / "static"
_PROBE_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")

#: Commands a page may send (the daemon checks their arguments).
PAGE_COMMANDS = ("new_track", "reset_coverage", "still_capture", "set_heading_hint")
CONTROL_TIMEOUT_S = 5.0
MAX_CONTROL_BODY = 4096

_CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
    "connect-src 'self'; font-src 'self'; object-src 'none'; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
)


def _without_shared_memory(config: Any) -> dict[str, Any]:
    """The ``[zenoh]`` section for the view's session, zenoh's shared-memory transport off
    (unless the configuration's ``options`` say otherwise): beside a daemon on the same
    host, zenoh would map its 16 MB pool into the view for every record over 3 kB (a
    long session's coverage record), which the view's 2 Hz records do not need."""
    from ..service.zenoh_config import zenoh_section

    section = zenoh_section(config)
    section["options"] = {"transport/shared_memory/enabled": False, **dict(section.get("options") or {})}
    return section


def _page(name: str) -> str:
    return (STATIC / name).read_text(encoding="utf-8")


class ViewServer:
    """The view: a :class:`cpe_service.client.Client` subscription feeding a :class:`Hub`,
    served over HTTP and WebSocket.

    Args:
        probe: the one probe to show (None: the site page and every probe).
        listen: ``HOST:PORT`` (port 0: any free one).
        token: the controls' token (see :mod:`~cpe_service.view.security`).
        config: a CPE configuration whose ``[zenoh]`` section says where the daemon is.
        connect: zenoh endpoints instead of the configuration's.
        spool_max_mb: disk bound of each probe's pose spool.
        spool_dir: where the spools go (default: /var/tmp, else the system's temporary directory).
    """

    def __init__(
        self,
        probe: str | None = None,
        *,
        listen: str = "127.0.0.1:8080",
        token: str | None = None,
        config: Any = None,
        connect: Sequence[str] | None = None,
        spool_max_mb: float = 1024.0,
        spool_dir: str | None = None,
    ) -> None:
        if probe is not None and not _PROBE_RE.match(probe):
            raise ConfigurationError(f"probe id {probe!r}: letters, digits, '-' and '_' only")
        self.probe = probe
        self.host, self.port = parse_listen(listen)
        self.guard = Guard(self.host, token or None)
        self.config = config
        self.connect = list(connect) if connect else None
        if spool_max_mb < 1:
            raise ConfigurationError(f"the pose spool needs at least 1 MB, got {spool_max_mb:g}")
        self._spool_max = int(spool_max_mb * 2**20)
        self._spool_dir = spool_dir
        self.client: Any = None
        self.hub: Hub | None = None
        # blocking client calls (grid, state, control) run here; not the loop's default
        # executor, so that closing never waits for a query to time out
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None
        self._runner: Any = None
        self._pages = {"site": _page("site.html"), "probe": _page("probe.html")}
        self.started = time.time()

    # ------------------------------------------------------------ lifetime

    @property
    def url(self) -> str:
        return f"http://{url_host(self.host)}:{self.port}/"

    async def start(self) -> str:
        """Open the zenoh client, subscribe, and listen.  Returns the page's address.

        Raises:
            ConfigurationError: zenoh cannot be opened, or the address cannot be listened on."""
        from aiohttp import web

        from ..client import Client

        loop = asyncio.get_running_loop()
        self._pool = concurrent.futures.ThreadPoolExecutor(4, thread_name_prefix="cpe-view-query")
        self.client = Client(_without_shared_memory(self.config), connect=self.connect)
        try:
            seg = min(16 * 2**20, self._spool_max)
            self.hub = Hub(
                loop,
                lambda pid: self.client.grid(pid, timeout=5.0),
                executor=self._pool,
                spool_factory=lambda: PoseSpool(self._spool_max, seg, self._spool_dir),
                probe_filter=self.probe,
            )
            self.hub.start()
            h = self.hub
            self.client.subscribe(
                self.probe or "*",
                on_pose=h.on_pose,
                on_coverage=h.on_coverage,
                on_event=h.on_event,
                on_status=h.on_status,
                on_alive=h.on_alive,
            )
            app = self._app(web)
            self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
            await self._runner.setup()
            site = web.TCPSite(self._runner, self.host, self.port, reuse_address=True)
            try:
                await site.start()
            except OSError as exc:
                hint = " (in use: pick another with --listen HOST:PORT)" if exc.errno in (98, 48) else ""
                raise ConfigurationError(f"cpe view cannot listen on {self.host}:{self.port}{hint}: {exc}") from exc
            sock = site._server.sockets[0] if site._server and site._server.sockets else None  # type: ignore[union-attr]
            if sock is not None:
                self.port = sock.getsockname()[1]
        except BaseException:
            await self.close()
            raise
        _log.info("view listening url=%s probe=%s controls=%s", self.url, self.probe or "*", self.guard.describe())
        return self.url

    async def close(self) -> None:
        """Stop listening, close the pages, the subscription, the session and the spools."""
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.hub is not None:
            self.hub.close()
            self.hub = None
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    # ------------------------------------------------------------ the app

    def _app(self, web: Any) -> Any:
        @web.middleware
        async def headers(request: Any, handler: Any) -> Any:
            resp = await handler(request)
            resp.headers.setdefault("Content-Security-Policy", _CSP)
            resp.headers.setdefault("X-Frame-Options", "DENY")
            resp.headers.setdefault("X-Content-Type-Options", "nosniff")
            resp.headers.setdefault("Referrer-Policy", "no-referrer")
            if request.path.startswith("/static/"):
                resp.headers.setdefault("Cache-Control", "no-cache")
            return resp

        app = web.Application(middlewares=[headers], client_max_size=MAX_CONTROL_BODY)
        app.router.add_get("/", self._index)
        app.router.add_get("/p/{probe}", self._probe_page)
        app.router.add_get("/ws/site", self._ws_site)
        app.router.add_get("/ws/p/{probe}", self._ws_probe)
        app.router.add_get("/api/probes", self._api_probes)
        app.router.add_get("/api/p/{probe}/coverage.json", self._api_coverage)
        app.router.add_get("/api/p/{probe}/poses.csv", self._api_poses)
        app.router.add_post("/api/p/{probe}/control", self._api_control)
        app.router.add_static("/static/", STATIC, show_index=False, follow_symlinks=False)
        return app

    def _probe_id(self, request: Any) -> str:
        from aiohttp import web

        pid = request.match_info["probe"]
        if not _PROBE_RE.match(pid) or (self.probe is not None and pid != self.probe):
            raise web.HTTPNotFound(text=f"no probe {pid!r} in this view")
        return pid

    def _config_json(self, probe: str | None) -> str:
        cfg = {
            "probe": probe,
            "fixed_probe": self.probe,
            "nonce": self.guard.nonce,
            "controls": {
                "enabled": self.guard.controls_enabled,
                "needs_token": self.guard.needs_token,
                "text": self.guard.describe(),
                "commands": list(PAGE_COMMANDS),
            },
            "flag_words": FLAG_WORDS,
            "version": __version__,
        }
        return html.escape(json.dumps(cfg), quote=True)

    def _html(self, which: str, probe: str | None) -> Any:
        from aiohttp import web

        text = self._pages[which].replace("{{CONFIG}}", self._config_json(probe))
        text = text.replace("{{PROBE}}", html.escape(probe or "")).replace("{{VERSION}}", __version__)
        return web.Response(text=text, content_type="text/html", headers={"Cache-Control": "no-store"})

    async def _index(self, request: Any) -> Any:
        from aiohttp import web

        if self.probe is not None:
            raise web.HTTPFound(f"/p/{self.probe}")
        return self._html("site", None)

    async def _probe_page(self, request: Any) -> Any:
        return self._html("probe", self._probe_id(request))

    async def _ws(self, request: Any, probe: str | None) -> Any:
        from aiohttp import WSMsgType, web

        why = self.guard.check_origin(request.headers.get("Origin"), request.scheme, request.host)
        if why:
            raise web.HTTPForbidden(text=why)
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=4096)
        await ws.prepare(request)
        assert self.hub is not None
        page = self.hub.attach(probe)

        async def pump() -> None:
            while True:
                text = await page.queue.get()
                await ws.send_str(text)

        sender = asyncio.ensure_future(pump())
        try:
            async for msg in ws:  # the page sends nothing but pings; closes end the loop
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            sender.cancel()
            self.hub.detach(page)
            await asyncio.gather(sender, return_exceptions=True)
        return ws

    async def _ws_site(self, request: Any) -> Any:
        return await self._ws(request, None)

    async def _ws_probe(self, request: Any) -> Any:
        return await self._ws(request, self._probe_id(request))

    async def _api_probes(self, request: Any) -> Any:
        from aiohttp import web

        assert self.hub is not None
        return web.json_response({"probes": self.hub.site_summaries()}, dumps=dumps)

    def _stamp(self) -> str:
        return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())

    async def _api_coverage(self, request: Any) -> Any:
        from aiohttp import web

        pid = self._probe_id(request)
        assert self.hub is not None
        record, source = None, "daemon"
        try:
            state = await asyncio.get_running_loop().run_in_executor(self._pool, self.client.state, pid, 2.0)
            if state.coverage is not None:
                from .hub import record_dict

                record = record_dict(state.coverage)
        except (TimeoutError, CPEError) as exc:
            _log.info("coverage download from the last record: %s", exc)
        if record is None:
            st = self.hub.state(pid)
            record, source = (st.coverage if st else None), "last received"
        if record is None:
            raise web.HTTPNotFound(text=f"no coverage record from {pid} yet")
        return web.Response(
            text=json.dumps(record, indent=1),
            content_type="application/json",
            headers={
                "Content-Disposition": f'attachment; filename="{pid}-coverage-{self._stamp()}.json"',
                "X-CPE-Source": source,
            },
        )

    async def _api_poses(self, request: Any) -> Any:
        from aiohttp import web

        pid = self._probe_id(request)
        assert self.hub is not None
        st = self.hub.state(pid)
        if st is None:
            raise web.HTTPNotFound(text=f"no pose from {pid} yet")
        resp = web.StreamResponse(
            headers={
                "Content-Type": "text/csv; charset=utf-8",
                "Content-Disposition": f'attachment; filename="{pid}-poses-{self._stamp()}.csv"',
                "X-CPE-Dropped-Lines": str(st.spool.dropped_lines),
            }
        )
        await resp.prepare(request)
        st.spool.flush()  # on the loop, which writes the spool; the CSV is made on a worker thread
        chunks = st.spool.csv_chunks()
        loop = asyncio.get_running_loop()
        while (chunk := await loop.run_in_executor(self._pool, next, chunks, None)) is not None:
            await resp.write(chunk)
        await resp.write_eof()
        return resp

    async def _api_control(self, request: Any) -> Any:
        from aiohttp import web

        pid = self._probe_id(request)
        why = self.guard.check_control(request.headers, request.scheme, request.host)
        if why:
            _log.warning("control refused probe=%s from=%s: %s", pid, request.remote, why)
            return web.json_response({"ok": False, "error": why}, status=403)
        try:
            body = await request.json()
        except (ValueError, UnicodeDecodeError) as exc:
            return web.json_response({"ok": False, "error": f"the request must be a JSON object: {exc}"}, status=400)
        if not isinstance(body, dict) or body.get("command") not in PAGE_COMMANDS:
            return web.json_response(
                {"ok": False, "error": f"command must be one of {', '.join(PAGE_COMMANDS)}"}, status=400
            )
        command = body.pop("command")
        from ..client import ControlError

        def call() -> dict[str, Any]:
            return self.client.control(pid, command, timeout=CONTROL_TIMEOUT_S, **body)

        try:
            result = await asyncio.get_running_loop().run_in_executor(self._pool, call)
        except ControlError as exc:
            return web.json_response({"ok": False, "command": command, "error": str(exc)}, dumps=dumps)
        _log.info("control probe=%s command=%s from=%s", pid, command, request.remote)
        return web.json_response({"ok": True, "command": command, "result": result}, dumps=dumps)


def run_view(server: ViewServer, on_ready: Any = None) -> int:
    """Run ``server`` in the foreground until SIGINT or SIGTERM; ``on_ready(url)`` once listening."""

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        try:
            url = await server.start()
            if on_ready is not None:
                on_ready(url)
            await stop.wait()
        finally:
            await server.close()

    asyncio.run(main())
    return 0


class ViewThread:
    """A :class:`ViewServer` on a thread with its own asyncio loop (``cpe run --view``).

    :meth:`start` returns once it listens (or raises what stopped it); :meth:`stop`
    closes it and joins the thread."""

    def __init__(self, server: ViewServer) -> None:
        self.server = server
        self._thread = threading.Thread(target=self._run, name="cpe-view", daemon=True)
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self.url: str | None = None

    def _run(self) -> None:
        async def main() -> None:
            self._loop = asyncio.get_running_loop()
            self._stop = asyncio.Event()
            try:
                self.url = await self.server.start()
            except BaseException as exc:  # handed to start()'s caller
                self._error = exc
                self._ready.set()
                return
            self._ready.set()
            try:
                await self._stop.wait()
            finally:
                await self.server.close()

        asyncio.run(main())

    def start(self, timeout: float = 10.0) -> str:
        self._thread.start()
        if not self._ready.wait(timeout):
            raise ConfigurationError(f"the view did not start within {timeout:g} s")
        if self._error is not None:
            raise self._error
        assert self.url is not None
        return self.url

    def request_stop(self) -> None:
        """Ask the view to close (returns at once; safe from a signal handler)."""
        if self._loop is not None and self._stop is not None and self._thread.is_alive():
            try:
                self._loop.call_soon_threadsafe(self._stop.set)
            except RuntimeError:  # the loop already closed
                pass

    def stop(self, timeout: float = 5.0) -> None:
        """Close the view and wait for its thread."""
        self.request_stop()
        self._thread.join(timeout)
