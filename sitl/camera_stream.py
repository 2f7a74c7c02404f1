"""The SITL camera's frames over a local TCP stream, for real-time SITL (the companion reads them
with ``companion.vision.sources.SitlStreamSource``).

Each frame: a 24-byte header ``<4sIdHHI`` (magic b"DKCF", seq, capture time on the simulated clock in
s, width, height, payload size) followed by the raw 8-bit gray pixels, row by row. A slow reader
never blocks the simulation and never loses its place in the stream: what the socket does not take
of a frame is kept for that client and sent first at the next ``publish``; a frame published while
a client still has such a rest is dropped for that client (counted in ``dropped``). A client whose
socket fails is disconnected.
"""

from __future__ import annotations

import socket
import struct

import numpy as np

HEADER = struct.Struct("<4sIdHHI")
MAGIC = b"DKCF"


def encode_frame(seq: int, t_s: float, image: np.ndarray) -> bytes:
    """Header + raw pixels of a (H, W) uint8 image."""
    img = np.ascontiguousarray(image, np.uint8)
    h, w = img.shape
    return HEADER.pack(MAGIC, seq & 0xFFFFFFFF, t_s, w, h, img.nbytes) + img.tobytes()


class CameraStreamServer:
    """Listens on ``host:port`` (port 0: any free port, see ``port``) and sends every published frame
    to every connected client. Synchronous and non-blocking; call ``publish`` from the sim loop."""

    def __init__(self, host: str = "127.0.0.1", port: int = 5600) -> None:
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listener.bind((host, port))
        self._listener.listen(4)
        self._listener.setblocking(False)
        self.port = self._listener.getsockname()[1]
        self._clients: list[socket.socket] = []
        self._pending: dict[socket.socket, memoryview | None] = {}  # what a client has not taken yet
        self.sent = 0
        self.dropped = 0

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 * 1024 * 1024)
            conn.setblocking(False)
            self._clients.append(conn)

    def publish(self, seq: int, t_s: float, image: np.ndarray) -> None:
        self._accept()
        data = encode_frame(seq, t_s, image)
        for conn in list(self._clients):
            try:
                rest = self._pending.get(conn)
                if rest:  # the previous frame first, so the stream stays in frame order
                    rest = rest[conn.send(rest):]
                if rest:
                    self._pending[conn] = rest
                    self.dropped += 1
                    continue
                n = conn.send(data)
                self._pending[conn] = memoryview(data)[n:] if n < len(data) else None
                self.sent += 1
            except (BlockingIOError, InterruptedError):
                self.dropped += 1  # nothing of this frame went out; a rest (if any) is still kept
            except OSError:
                self._clients.remove(conn)
                self._pending.pop(conn, None)
                conn.close()

    @property
    def clients(self) -> int:
        return len(self._clients)

    def close(self) -> None:
        for conn in self._clients:
            conn.close()
        self._clients.clear()
        self._pending.clear()
        self._listener.close()
