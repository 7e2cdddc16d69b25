"""Dispatcher.close ends the dispatch task even when a wake-up lands with the cancel."""

import asyncio
import threading
import time

from uavris_api.dispatch import Dispatcher


def test_close_ends_the_task_while_wake_ups_keep_coming():
    """Python 3.11's asyncio.wait_for can swallow a cancellation that arrives as its
    awaitable completes (gh-86296); then the task looped on and the gateway's shutdown
    waited forever (seen as a rare hang of a fleet test). Wake-ups from another thread
    while closing, many times over: every close must end within its time limit."""

    async def one_round():
        d = Dispatcher(None, None, None, interval_s=0.0005, reconcile_every_s=1e9)
        d._pass = lambda: None  # no store or nodes: only the task's own loop
        stop = threading.Event()

        def hammer():
            while not stop.is_set():
                d.wake()
                time.sleep(0.0002)

        t = threading.Thread(target=hammer, daemon=True)
        d.start()
        t.start()
        await asyncio.sleep(0.002)
        try:
            async with asyncio.timeout(10.0):
                await d.close()
        finally:
            stop.set()
            t.join()

    async def main():
        for _ in range(200):
            await one_round()

    asyncio.run(main())
