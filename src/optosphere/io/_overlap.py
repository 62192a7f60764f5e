"""Reading, computing and writing in pieces at the same time: one piece ahead, one behind.

A log read in pieces spends its time in three places that can run at once on a machine
with more than one core: parsing the next piece (the C parser, or pyarrow), estimating this
one (the C core) and formatting and writing the one before (the C formatter, the file).
All three release the GIL in their C parts, so two helper threads are enough: one reads a
piece ahead (:func:`read_ahead`), one writes behind (:class:`WriteBehind`).  Order is kept,
errors reach the caller where they would have been raised without the threads, and memory
stays bounded (at most one piece waiting in each queue).
"""

from __future__ import annotations

import queue
import threading
from typing import Callable, Iterable, Iterator, TypeVar

__all__ = ["read_ahead", "WriteBehind"]

T = TypeVar("T")

_END = object()


class _Failed:
    def __init__(self, exc: BaseException):
        self.exc = exc


def read_ahead(items: Iterable[T], depth: int = 1) -> Iterator[T]:
    """``items`` in order, the next ``depth`` of them produced in a thread while the caller
    works on the current one.

    The producer starts on an item only when fewer than ``depth`` are waiting for the caller
    (not when the queue has room: then one more would be held, finished, while it waits to
    be queued; a piece of a log is ~34 MB the reader cannot fill again while it is held).
    An exception of the producer is raised in the caller when it asks for that item (after
    the items before it).  When the caller stops early (an error, ``close()``), the producer
    is told to stop and its iterator is closed in its own thread (files it opened are closed).
    """
    q: queue.Queue = queue.Queue()  # (at most depth items and the end: bounded by the permits)
    permits = threading.Semaphore(max(1, depth))
    stop = threading.Event()

    def permitted() -> bool:
        while not stop.is_set():
            if permits.acquire(timeout=0.1):
                return True
        return False

    def produce():
        it = iter(items)
        try:
            while permitted():
                try:
                    x = next(it)
                except StopIteration:
                    q.put(_END)
                    break
                q.put(x)
                del x  # (this frame holds no item the caller is done with)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            q.put(_Failed(exc))
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                try:
                    close()
                except Exception:  # noqa: BLE001 - the caller's error matters more
                    pass

    th = threading.Thread(target=produce, name="optosphere-read-ahead", daemon=True)
    th.start()
    try:
        while True:
            x = q.get()
            if x is _END:
                return
            if isinstance(x, _Failed):
                raise x.exc
            permits.release()  # the next item may be produced while the caller has this one
            yield x
            del x
    finally:
        stop.set()
        th.join()


class WriteBehind:
    """Call ``write(item)`` for each item :meth:`put` here, in order, in a thread.

    :meth:`put` returns once the writer has taken all but ``depth - 1`` of the items put (with
    the default 1: this one), so the caller holds at most ``depth`` items besides the one
    being written (bounded memory: each is a piece's track, ~57 MB for 262 144 rows, whose
    arrays the caller can use again only once it is written).  It raises the writer's error,
    if it had one, at the next :meth:`put` or at :meth:`finish`, which waits for every item
    to be written.  :meth:`cancel` drops what is queued and waits for the thread to end
    (after an error of the caller's); neither opens, closes nor removes any file: that stays
    with the caller (the atomic writers' publish or discard).
    """

    def __init__(self, write: Callable[[T], None], depth: int = 1):
        self._write = write
        self._depth = max(1, depth)
        self._q: queue.Queue = queue.Queue()  # (bounded by put: at most depth items wait)
        self._taken = threading.Condition()
        self._n_put = self._n_taken = 0
        self._error: BaseException | None = None
        self._cancel = threading.Event()
        self._th = threading.Thread(target=self._run, name="optosphere-write-behind", daemon=True)
        self._th.start()

    def _run(self) -> None:
        while True:
            x = self._q.get()
            with self._taken:
                self._n_taken += 1
                self._taken.notify_all()
            if x is _END:
                return
            if self._error is None and not self._cancel.is_set():
                try:
                    self._write(x)
                except BaseException as exc:  # noqa: BLE001 - raised in the caller
                    self._error = exc
            del x  # (nothing of the item is held while the next is waited for)

    def _raise(self) -> None:
        if self._error is not None:
            exc, self._error = self._error, None
            raise exc

    def put(self, item: T) -> None:
        self._raise()
        self._q.put(item)
        self._n_put += 1
        with self._taken:
            while self._n_put - self._n_taken >= self._depth:
                if not self._taken.wait(timeout=0.1) and not self._th.is_alive():  # pragma: no cover
                    raise RuntimeError("the writer thread ended")
        self._raise()

    def finish(self) -> None:
        """Wait until everything put is written; raise the writer's error if it had one."""
        self._q.put(_END)
        self._th.join()
        self._raise()

    def cancel(self) -> None:
        """Stop writing (drop what is queued) and wait for the thread."""
        self._cancel.set()
        while True:
            try:
                self._q.get_nowait()
            except queue.Empty:
                break
        self._q.put(_END)
        self._th.join()
