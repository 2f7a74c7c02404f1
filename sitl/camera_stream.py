"""The SITL camera's frames over a local TCP stream, for real-time SITL (the companion reads them
with ``companion.vision.sources.SitlStreamSource``).

Each frame: a 24-byte header ``<4sIdHHI`` (magic b"DKCF", seq, capture time on the simulated clock in
s, width, height, payload size) followed by the raw 8-bit gray pixels, row by row. A slow reader
never blocks the simulation: a frame that cannot be sent whole right away is dropped for that client
(counted in ``dropped``), and a client whose socket fails is disconnected.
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
                n = conn.send(data)
                if n < len(data):
                    # a partial frame would desynchronise the stream: finish it blocking, briefly
                    conn.settimeout(0.05)
                    conn.sendall(data[n:])
                    conn.setblocking(False)
                self.sent += 1
            except BlockingIOError:
                self.dropped += 1
            except OSError:
                self._clients.remove(conn)
                conn.close()

    @property
    def clients(self) -> int:
        return len(self._clients)

    def close(self) -> None:
        for conn in self._clients:
            conn.close()
        self._clients.clear()
        self._listener.close()
