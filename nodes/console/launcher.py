"""The console's line to the launcher: the runtime's query client, with no endpoint meaning view-only."""

from __future__ import annotations

from lightstage.nodes.runtime.query import QueryClient, QueryFailed


class LauncherError(RuntimeError):
    """The launcher refused, did not answer, or is not known (``query`` empty)."""


class Launcher:
    def __init__(self, endpoint: str, source: str):
        self._client = QueryClient(endpoint, source) if endpoint else None

    def request(self, op: str, timeout_s: float = 5.0, **args):
        if self._client is None:
            raise LauncherError("no launcher query endpoint (start the console with `lightstage console`)")
        try:
            return self._client.request(op, timeout_s=timeout_s, **args)
        except QueryFailed as exc:
            raise LauncherError(str(exc)) from None

    def command(self, node: str, name: str, args: dict | None = None, timeout_s: float = 10.0):
        if self._client is None:
            raise LauncherError("no launcher query endpoint (start the console with `lightstage console`)")
        try:
            return self._client.command(node, name, args, timeout_s=timeout_s)
        except QueryFailed as exc:
            raise LauncherError(str(exc)) from None
