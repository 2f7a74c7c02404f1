"""The SITL camera stream server: a reader that falls behind loses whole frames, never its place."""

from __future__ import annotations

import socket
import time

import numpy as np

from sitl.camera_stream import HEADER, MAGIC, CameraStreamServer


def _read_all(sock: socket.socket, idle_s: float = 0.3) -> bytes:
    sock.settimeout(idle_s)
    buf = bytearray()
    while True:
        try:
            chunk = sock.recv(1 << 20)
        except TimeoutError:
            return bytes(buf)
        if not chunk:
            return bytes(buf)
        buf += chunk


def test_a_reader_that_does_not_read_gets_whole_frames_in_order_and_the_rest_are_counted_dropped() -> None:
    server = CameraStreamServer(port=0)
    client = socket.create_connection(("127.0.0.1", server.port))
    client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 64 * 1024)
    img = np.zeros((480, 752), np.uint8)
    for _ in range(100):  # until the server has accepted the client
        server.publish(0, 0.0, img)
        if server.clients:
            break
        time.sleep(0.01)
    t0 = time.monotonic()
    for seq in range(1, 61):  # 60 frames of 361 kB into a client that reads nothing meanwhile
        img[:] = seq
        server.publish(seq, 0.05 * seq, img)
    publish_s = time.monotonic() - t0
    assert server.dropped > 0  # the socket buffers hold a few frames only
    data = _read_all(client)
    for seq in range(61, 64):  # the kept rest goes out first, then new frames again
        img[:] = seq
        server.publish(seq, 0.05 * seq, img)
        data += _read_all(client, 0.2)
    client.close()
    server.close()
    seqs = []
    off = 0
    while off + HEADER.size <= len(data):
        magic, seq, t_s, w, h, size = HEADER.unpack_from(data, off)
        assert magic == MAGIC and (w, h, size) == (752, 480, 752 * 480), (off, magic)
        pixels = np.frombuffer(data, np.uint8, size, off + HEADER.size)
        if seq:
            assert pixels.min() == pixels.max() == seq and t_s == 0.05 * seq
        seqs.append(seq)
        off += HEADER.size + size
    assert off == len(data)  # nothing torn: every frame whole
    assert seqs == sorted(seqs) and seqs[-1] == 63
    assert len(seqs) + server.dropped == 64
    assert publish_s < 1.0  # publish never waits for the reader
