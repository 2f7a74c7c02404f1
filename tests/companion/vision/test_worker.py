import asyncio
import threading

import numpy as np

from companion.messages import Frame
from companion.vision.worker import DetectionWorker


def test_full_queue_drops_the_oldest_frame_and_never_blocks():
    gate = threading.Event()
    seen = []

    def slow_detect(image, t_s, seq):
        gate.wait(2.0)
        seen.append(seq)
        return None

    w = DetectionWorker(slow_detect, workers=1, max_pending=1)
    img = np.zeros((4, 4), np.uint8)
    w.submit(Frame(0.0, 0, img))  # taken by the thread, which waits on the gate
    for _ in range(100):
        if not w._pending:
            break
        threading.Event().wait(0.005)
    for seq in (1, 2, 3):
        w.submit(Frame(0.1 * seq, seq, img))
    gate.set()
    for _ in range(200):
        if w.done == 2:
            break
        threading.Event().wait(0.005)
    w.close()
    assert seen == [0, 3] and w.dropped == 2 and w.submitted == 4
    assert [f.seq for f, _ in w.poll()] == [0, 3]


def test_results_awaited_from_asyncio_while_the_loop_runs():
    w = DetectionWorker(lambda image, t_s, seq: None, workers=2, max_pending=4)

    async def run():
        ticks = 0

        async def control():
            nonlocal ticks
            while True:
                ticks += 1
                await asyncio.sleep(0.001)

        task = asyncio.create_task(control())
        w.submit(Frame(1.0, 7, np.zeros((2, 2), np.uint8)))
        frame, det = await asyncio.wait_for(w.next_result(), 2.0)
        task.cancel()
        return frame, det, ticks

    frame, det, ticks = asyncio.run(run())
    w.close()
    assert frame.seq == 7 and det is None and ticks >= 1
