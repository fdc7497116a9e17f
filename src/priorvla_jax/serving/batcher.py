"""One inference thread in front of a `Policy`: requests queue up and run in (micro-)batches.

Each submitted request gets its own future, so replies can never be mixed between clients. With
`max_batch=1` (the default) requests run one at a time in arrival order; with more, the worker takes
whatever is waiting (up to `max_batch`, optionally waiting `batch_timeout_ms` for more) and runs it as one
model call padded to the next compiled batch size.
"""

from __future__ import annotations

import concurrent.futures
import logging
import queue
import threading
import time

from priorvla_jax.serving.policy import Policy, Prepared

logger = logging.getLogger(__name__)

_STOP = object()


class InferenceWorker:
    def __init__(self, policy: Policy, *, max_batch: int = 1, batch_timeout_ms: float = 0.0) -> None:
        if max_batch > policy.batch_sizes[-1]:
            raise ValueError(f"max_batch {max_batch} exceeds the policy's largest compiled batch {policy.batch_sizes[-1]}")
        self.policy = policy
        self.max_batch = max_batch
        self.batch_timeout_s = batch_timeout_ms / 1e3
        self._queue: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="inference", daemon=True)
        self._closed = False
        self._thread.start()

    def submit(self, item: Prepared) -> concurrent.futures.Future:
        """Queues one prepared request; the future resolves to (reply dict, ms spent queued) or raises."""
        future: concurrent.futures.Future = concurrent.futures.Future()
        if self._closed:
            future.set_exception(RuntimeError("the server is shutting down"))
            return future
        self._queue.put((item, future, time.perf_counter()))
        return future

    @property
    def pending(self) -> int:
        return self._queue.qsize()

    def close(self, timeout: float | None = 10.0) -> None:
        """Stops after the requests already queued; waits for the thread."""
        self._closed = True
        self._queue.put(_STOP)
        self._thread.join(timeout)

    def _collect(self, first) -> tuple[list, bool]:
        batch = [first]
        stop = False
        deadline = time.perf_counter() + self.batch_timeout_s
        while len(batch) < self.max_batch:
            try:
                remaining = deadline - time.perf_counter()
                entry = self._queue.get(timeout=remaining) if remaining > 0 else self._queue.get_nowait()
            except queue.Empty:
                break
            if entry is _STOP:
                stop = True
                break
            batch.append(entry)
        return batch, stop

    def _run(self) -> None:
        stop = False
        while not stop:
            first = self._queue.get()
            if first is _STOP:
                break
            batch, stop = self._collect(first)
            # A client that went away cancels nothing here: its future is simply never awaited.
            items = [item for item, _, _ in batch]
            started = time.perf_counter()
            try:
                results = self.policy.run_batch(items)
            except Exception as err:  # noqa: BLE001  (the whole call failed: every request gets the error)
                logger.exception("inference failed for a batch of %d", len(items))
                results = [err] * len(items)
            for (_, future, queued), result in zip(batch, results, strict=True):
                if isinstance(result, Exception):
                    future.set_exception(result)
                else:
                    future.set_result((result, (started - queued) * 1e3))
        # Fail whatever arrived after the stop sentinel.
        while True:
            try:
                entry = self._queue.get_nowait()
            except queue.Empty:
                break
            if entry is not _STOP:
                entry[1].set_exception(RuntimeError("the server is shutting down"))
