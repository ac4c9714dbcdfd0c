"""The console's web server (aiohttp, on its own thread): the page, and one WebSocket per page that gets the
newest state ``update_hz`` times a second (never a backlog) and sends the operator's commands."""

from __future__ import annotations

import asyncio
import json
import threading
from pathlib import Path

PAGE = Path(__file__).with_name("page.html")


class WebServer:
    """``snapshot()`` -> the state to show (JSON-ready, called on the server's thread); ``on_command(dict)``
    -> a dict answer (also on the server's thread)."""

    def __init__(self, host: str, port: int, snapshot, on_command, update_hz: float, log):
        self.host, self.port, self.snapshot, self.on_command = host, port, snapshot, on_command
        self.period = 1.0 / update_hz
        self.log = log
        self.clients = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._runner = None

    def start(self, timeout_s: float = 10.0) -> int:
        threading.Thread(target=self._serve, name="console-web", daemon=True).start()
        if not self._ready.wait(timeout_s):
            raise OSError(f"the web server did not start within {timeout_s:.0f} s")
        if self._error is not None:
            raise self._error
        return self.port

    def _serve(self) -> None:
        from aiohttp import web

        async def page(_request):
            return web.Response(text=PAGE.read_text(), content_type="text/html")

        async def socket(request):
            ws = web.WebSocketResponse(heartbeat=20)
            await ws.prepare(request)
            self.clients += 1

            async def push():
                last = None
                while not ws.closed:
                    text = json.dumps(self.snapshot(), allow_nan=False)
                    if text != last:  # only the newest state, and only when it changed
                        await ws.send_str(text)
                        last = text
                    await asyncio.sleep(self.period)

            pusher = asyncio.ensure_future(push())
            try:
                async for msg in ws:
                    if msg.type == web.WSMsgType.TEXT:
                        try:
                            answer = await asyncio.get_running_loop().run_in_executor(
                                None, self.on_command, json.loads(msg.data))
                        except (ValueError, TypeError) as exc:
                            answer = {"ok": False, "error": f"bad command: {exc}"}
                        await ws.send_str(json.dumps({"answer": answer}))
            finally:
                pusher.cancel()
                self.clients -= 1
            return ws

        app = web.Application()
        app.router.add_get("/", page)
        app.router.add_get("/ws", socket)
        loop = self._loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        try:
            self._runner = web.AppRunner(app, access_log=None)
            loop.run_until_complete(self._runner.setup())
            site = web.TCPSite(self._runner, self.host, self.port)
            loop.run_until_complete(site.start())
            self.port = site._server.sockets[0].getsockname()[1]
        except BaseException as exc:  # noqa: BLE001 - handed to start()
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        loop.run_forever()

    def stop(self) -> None:
        if self._loop is not None and self._runner is not None:
            fut = asyncio.run_coroutine_threadsafe(self._runner.cleanup(), self._loop)
            try:
                fut.result(2.0)
            except Exception:  # noqa: BLE001 - stopping anyway
                pass
            self._loop.call_soon_threadsafe(self._loop.stop)
