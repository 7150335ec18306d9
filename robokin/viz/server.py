"""A live meshcat server on 127.0.0.1, run by a thread of this process.

meshcat's own server (``meshcat.servers.zmqserver``) runs as a separate process and listens on
every interface; this one reuses its bridge class but binds the web port on the loopback
address only and lives in a daemon thread, so stopping robokin stops it and no server process
can be left behind.  The viewer talks to it over ZeroMQ on 127.0.0.1, with bounded waits.
"""

from __future__ import annotations

import asyncio
import errno
import queue
import socket
import threading
import webbrowser
from typing import TYPE_CHECKING, Any

from robokin.errors import ViewError
from robokin.model.vocabulary import DEFAULT_PORT

if TYPE_CHECKING:
    from tornado.ioloop import IOLoop

    # what the server thread reports once: its port, ZeroMQ address and loop, or the failure
    _Started = queue.Queue[BaseException | tuple[int, str, IOLoop]]

HOST = "127.0.0.1"


def import_meshcat() -> Any:
    """``import meshcat``, without the DeprecationWarning it triggers in pyzmq."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import meshcat
    return meshcat


class _ZmqWindow:
    """A meshcat "window" that talks to a server over ZeroMQ, with bounded waits."""

    def __init__(self, zmq_url: str, web_url: str, timeout: float) -> None:
        import zmq

        self.zmq_url, self.web_url = zmq_url, web_url
        self._socket: zmq.Socket[bytes] = zmq.Context.instance().socket(zmq.REQ)
        for option, value in ((zmq.LINGER, 0), (zmq.RCVTIMEO, int(timeout * 1000)),
                              (zmq.SNDTIMEO, int(timeout * 1000))):  # fmt: skip
            self._socket.setsockopt(option, value)
        self._socket.connect(zmq_url)

    def send(self, command: Any) -> None:
        import umsgpack
        import zmq

        data = command.lower()
        try:
            self._socket.send_multipart(
                [data["type"].encode(), data.get("path", "").encode(), umsgpack.packb(data)]
            )
            self._socket.recv()
        except zmq.ZMQError as exc:
            raise ViewError(f"the meshcat server does not answer ({exc})") from None

    def open(self) -> None:
        webbrowser.open(self.web_url, new=2)

    def close(self) -> None:
        self._socket.close()


def _bridge_class(sockets: list[socket.socket]) -> type:
    """meshcat's server, listening on the already bound loopback ``sockets`` only (meshcat's
    own listens on every interface) and without printing each browser connection."""
    import tornado.httpserver
    import tornado.web

    import_meshcat()
    from meshcat.servers import zmqserver as zs

    class QuietSocket(zs.WebSocketHandler):
        def open(self) -> None:
            self.bridge.websocket_pool.add(self)
            self.bridge.send_scene(self)

        def on_close(self) -> None:
            self.bridge.websocket_pool.discard(self)

    class LoopbackApp(tornado.web.Application):
        def listen(  # called by the bridge; the sockets are bound already
            self, port: int, address: str | None = None, **kwargs: Any
        ) -> tornado.httpserver.HTTPServer:
            self.http = tornado.httpserver.HTTPServer(self, **kwargs)
            self.http.add_sockets(sockets)
            return self.http

    class Bridge(zs.ZMQWebSocketBridge):
        def make_app(self) -> Any:
            static = {"path": zs.VIEWER_ROOT, "default_filename": zs.VIEWER_HTML}
            return LoopbackApp(
                [(r"/static/(.*)", zs.StaticFileHandlerNoCache, static),
                 (r"/", QuietSocket, {"bridge": self})]
            )  # fmt: skip

    return Bridge


class Server:
    """A live meshcat server on 127.0.0.1, run by a thread of this process (so no server
    process can outlive it); ``port=0`` picks a free port.  Raises :class:`ViewError` when the
    port is taken.  Use as a context manager, or call :meth:`close`."""

    def __init__(self, port: int = DEFAULT_PORT, timeout: float = 10.0) -> None:
        import logging

        logging.getLogger("tornado.access").setLevel(logging.ERROR)  # no line per request
        self.timeout = timeout
        started: _Started = queue.Queue()
        self._thread = threading.Thread(
            target=self._run, args=(port, started), name="robokin-meshcat", daemon=True
        )
        self._thread.start()
        try:
            result = started.get(timeout=timeout)
        except queue.Empty:
            raise ViewError(f"the meshcat server did not start within {timeout:g} s") from None
        if isinstance(result, BaseException):
            self._thread.join(timeout)
            if isinstance(result, OSError):
                reason = (
                    "is in use"
                    if result.errno == errno.EADDRINUSE
                    else f"cannot be used ({result.strerror})"
                )
                raise ViewError(
                    f"port {port} on {HOST} {reason}; pick another with --port (0: any free port)",
                    value=port,
                )
            raise ViewError(f"the meshcat server failed to start: {result}")
        self.port, self.zmq_url, self._loop = result
        self.url = f"http://{HOST}:{self.port}/static/"

    def _run(self, port: int, started: _Started) -> None:
        import tornado.ioloop
        import tornado.netutil
        import zmq

        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        try:
            try:
                sockets = tornado.netutil.bind_sockets(port, address=HOST)
                bridge = _bridge_class(sockets)(zmq_url=f"tcp://{HOST}:*", host=HOST, port=port)
            except Exception as exc:
                started.put(exc)
                return
            real_port = sockets[0].getsockname()[1]
            bridge.web_url = f"http://{HOST}:{real_port}/static/"
            zmq_url = bridge.zmq_socket.getsockopt(zmq.LAST_ENDPOINT).decode()
            ioloop = tornado.ioloop.IOLoop.current()
            started.put((real_port, zmq_url, ioloop))
            ioloop.start()
            bridge.app.http.stop()
            ioloop.close(all_fds=True)  # the browsers' connections and the ZeroMQ socket
        finally:
            loop.close()

    def visualizer(self) -> Any:
        """A ``meshcat.Visualizer`` connected to this server."""
        return import_meshcat().Visualizer(window=_ZmqWindow(self.zmq_url, self.url, self.timeout))

    def close(self) -> None:
        """Stop serving and wait for the server thread (idempotent)."""
        if self._thread.is_alive():
            self._loop.add_callback(self._loop.stop)
            self._thread.join(self.timeout)

    def __enter__(self) -> Server:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
