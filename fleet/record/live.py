"""The live view: ``foxglove-sdk``'s WebSocket server with a record's Foxglove channels
(:mod:`fleet.record.foxglove`), paced to the wall clock. A :class:`LiveServer` is the record's
tap (:class:`fleet.record.writer.Tap`): the recorder hands it every Foxglove message it writes,
and the sim time of every step it writes, which :meth:`LiveServer.at` paces."""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from typing import Any

from fleet.core.errors import BadInputError
from fleet.record.foxglove import ChannelSpec


class LiveServer:
    """``foxglove-sdk``'s WebSocket server with the record's Foxglove channels.

    ``speed`` paces :meth:`at` to ``speed`` times real time (None: no pacing). A bad host or a
    port already in use is bad input naming ``--live``/``--live-host``."""

    def __init__(
        self,
        channels: Sequence[ChannelSpec],
        host: str,
        port: int,
        *,
        name: str = "fleet",
        speed: float | None = None,
    ) -> None:
        import foxglove
        from foxglove.websocket import ServerListener

        self.host = host
        self._ctx = foxglove.Context()
        self._channels = {
            c.topic: foxglove.Channel(
                c.topic,
                schema=foxglove.Schema(
                    name=c.schema_name, encoding=c.schema_encoding, data=c.schema
                ),
                message_encoding=c.message_encoding,
                context=self._ctx,
            )
            for c in channels
        }
        self.subscribed = threading.Event()
        subscribed = self.subscribed

        class _Listener(ServerListener):
            def on_subscribe(self, client: Any, channel: Any) -> None:
                subscribed.set()

        try:
            self._server = foxglove.start_server(
                name=name,
                host=host,
                port=port,
                context=self._ctx,
                server_listener=_Listener(),
            )
        except RuntimeError as err:
            why = str(err).removeprefix("FoxgloveError: ")
            raise BadInputError(
                f"--live {port} --live-host {host}: cannot serve on {host}:{port}: {why}"
            ) from None
        self.port = self._server.port
        self._speed = speed
        self._t0: float | None = None

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def publish(self, topic: str, t_ns: int, data: bytes) -> None:
        ch = self._channels.get(topic)
        if ch is not None:
            ch.log(data, log_time=t_ns)

    def at(self, t: float) -> None:
        """Wait until sim time ``t`` is due on the wall clock (pacing; no-op without speed)."""
        speed = self._speed
        if speed is None:
            return
        now = time.monotonic()
        if self._t0 is None:
            self._t0 = now - t / speed
            return
        wait = self._t0 + t / speed - now
        if wait > 0:
            time.sleep(wait)  # pacing to the wall clock, not waiting for readiness

    def wait_for_viewer(self, poll: float = 0.2) -> None:
        """Block until a client subscribes to a channel (Ctrl-C still works)."""
        while not self.subscribed.wait(poll):
            pass

    def close(self) -> None:
        self._server.stop()

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
