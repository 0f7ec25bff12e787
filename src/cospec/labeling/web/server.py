"""Running the labelling app: in the foreground (``cospec label serve``) or in a thread."""

from __future__ import annotations

import secrets
import socket
import threading
import time
from pathlib import Path

from cospec.errors import ConfigError
from cospec.labeling.web.app import create_app, is_loopback

__all__ = ["LabelServer", "is_loopback", "DEFAULT_PORT"]

DEFAULT_PORT = 8765


class LabelServer:
    """The labelling page of one run directory, bound to ``host:port``.

    On loopback no token is needed unless one is given; on any other address a token is
    required and generated when not given. ``port=0`` picks a free port.
    """

    def __init__(
        self,
        run_dir: Path,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        token: str | None = None,
        labeller: str = "human",
    ) -> None:
        if not isinstance(port, int) or not 0 <= port <= 65535:
            raise ConfigError(f"port must be an integer in 0..65535, got {port!r}")
        if token is not None and (len(token) < 8 or not token.isprintable() or " " in token):
            raise ConfigError("token must be at least 8 printable characters without spaces")
        self.run_dir = Path(run_dir)
        self.host = host
        self.loopback = is_loopback(host)
        if not self.loopback and token is None:
            token = secrets.token_urlsafe(18)
        self.token = token
        self.app = create_app(
            self.run_dir, token=token, check_host=self.loopback, labeller=labeller
        )
        self._sock = self._bind(host, port)
        self.port = self._sock.getsockname()[1]
        self._server = None
        self._thread: threading.Thread | None = None

    @staticmethod
    def _bind(host: str, port: int) -> socket.socket:
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        except socket.gaierror as exc:
            raise ConfigError(f"host {host!r} cannot be resolved: {exc}") from None
        family, _, _, _, addr = infos[0]
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        # accepted connections inherit this; without it small responses wait ~40 ms for a
        # delayed ACK (Nagle) when uvicorn is handed a socket instead of binding its own
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        try:
            sock.bind(addr)
        except OSError as exc:
            sock.close()
            raise ConfigError(
                f"cannot listen on {host}:{port} ({exc.strerror}); pick another --port"
            ) from None
        sock.listen(64)
        sock.set_inheritable(True)
        return sock

    @property
    def url(self) -> str:
        """The address to open, with the token when one is needed."""
        shown = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        if ":" in shown:
            shown = f"[{shown}]"
        base = f"http://{shown}:{self.port}/"
        return f"{base}?token={self.token}" if self.token else base

    def _make_server(self):
        import uvicorn

        config = uvicorn.Config(
            self.app, log_level="warning", access_log=False, lifespan="off", timeout_keep_alive=5
        )
        return uvicorn.Server(config)

    def serve_forever(self) -> None:
        """Serve in this thread until interrupted (Ctrl-C)."""
        self._server = self._make_server()
        try:
            self._server.run(sockets=[self._sock])
        finally:
            self._sock.close()

    def start(self) -> LabelServer:
        """Serve in a background thread; returns once the server accepts connections."""
        if self._thread is not None:
            return self
        self._server = self._make_server()
        self._server.install_signal_handlers = lambda: None  # older uvicorn versions
        self._thread = threading.Thread(
            target=self._server.run,
            kwargs={"sockets": [self._sock]},
            name="cospec-label-server",
            daemon=True,
        )
        self._thread.start()
        deadline = time.monotonic() + 10
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the labelling server did not start")
            time.sleep(0.02)
        return self

    def stop(self) -> None:
        """Stop a server started with :meth:`start` and release the port."""
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=10)
            self._thread = None
        self._sock.close()

    def __enter__(self) -> LabelServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
