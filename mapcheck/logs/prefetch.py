"""Replay in a second process: reading, deserializing and decoding overlap with fusion on another core.

``prefetch_frames(replay, ...)`` forks a child that opens the same log with the same config and runs
``ReplaySource.frames``; each SensorFrame is pickled with out-of-band buffers (protocol 5) into a slot of a shared
memory ring, so the arrays cross with one copy out on the parent's side; camera layers repeated across frames
(the latest layer rides along with every sweep) cross once and are looked up by (name, stamp) after that.
The frames, their order and the run's issues are exactly those of the in-process replay.

Used only where ``fork`` exists and this process may have children; otherwise the replay runs in-process.
"""

from __future__ import annotations

import io
import multiprocessing as mp
import os
import pickle
import signal
from collections.abc import Callable, Iterator
from multiprocessing.shared_memory import SharedMemory
from typing import TYPE_CHECKING, Any

import numpy as np

from mapcheck.errors import LogError, MapcheckError
from mapcheck.logs.types import GroundLayer, SensorFrame

if TYPE_CHECKING:
    from multiprocessing.connection import Connection

    from mapcheck.logs.source import ReplaySource

N_SLOTS = 4
SLOT_BYTES = 12 << 20  # a 128-beam sweep (230k points) with two new camera layers is ~6 MB
_CACHE_MAX = 64  # camera layers known to both sides before both prune to the current frame's


def available() -> bool:
    """True when a child can be forked here (not inside a daemonic worker) and shared memory has room for the ring.

    A full /dev/shm (containers often give it 64 MB) would kill the child with SIGBUS on its first write, so
    the ring must fit twice into what is free.
    """
    if "fork" not in mp.get_all_start_methods() or mp.current_process().daemon:
        return False
    try:
        st = os.statvfs("/dev/shm")
    except OSError:
        return False
    return st.f_bavail * st.f_frsize >= 2 * N_SLOTS * SLOT_BYTES


_ALIGN = 64  # each buffer starts on a cache line: numpy runs unaligned arrays on slow paths (2x for fusion)


def _offsets(sizes: list[int]) -> tuple[list[int], int]:
    """Aligned start of each buffer within a slot, and the bytes they span."""
    offs, pos = [], 0
    for n in sizes:
        offs.append(pos)
        pos = -(-(pos + n) // _ALIGN) * _ALIGN
    return offs, pos


def _key(layer: GroundLayer) -> tuple[str, int]:
    """How both sides name a camera layer in their caches."""
    return layer.name, layer.stamp_ns


class _Pickler(pickle.Pickler):
    """Sends each camera layer once; later frames refer to it by (name, stamp)."""

    def __init__(self, file: io.BytesIO, sent: set[tuple[str, int]], buffers: list[pickle.PickleBuffer]) -> None:
        super().__init__(file, protocol=5, buffer_callback=buffers.append)
        self.sent = sent
        self.new: list[tuple[str, int]] = []

    def persistent_id(self, obj: Any) -> Any:  # noqa: ANN401 - pickle's protocol
        if isinstance(obj, GroundLayer):
            key = _key(obj)
            if key in self.sent:
                return key
            self.new.append(key)
        return None


class _Unpickler(pickle.Unpickler):
    def __init__(self, file: io.BytesIO, cache: dict[tuple[str, int], GroundLayer], buffers: list[Any]) -> None:
        super().__init__(file, buffers=buffers)
        self.cache = cache

    def persistent_load(self, pid: Any) -> Any:  # noqa: ANN401 - pickle's protocol
        return self.cache[tuple(pid)]

    def find_class(self, module: str, name: str) -> Any:  # noqa: ANN401 - pickle's protocol
        found = super().find_class(module, name)
        if name == "_frombuffer" and module.startswith("numpy"):  # how numpy rebuilds an out-of-band array
            return _native_frombuffer(found)
        return found


def _canonical(dtype: np.dtype[Any]) -> np.dtype[Any]:
    """The numpy-owned instance of an unpickled plain native dtype.

    ``ufunc.at`` and other fast paths test the dtype's identity: fusion ran 2.2-2.4x slower on arrays rebuilt
    with an unpickled float32 (``benchmarks/bench_prefetch_frames.py --raw-dtypes``).
    """
    if dtype.isbuiltin == 0 and dtype.fields is None and dtype.subdtype is None and dtype.isnative:
        return np.dtype(dtype.str)
    return dtype


def _native_frombuffer(rebuild: Any) -> Any:  # noqa: ANN401 - numpy's private rebuild function
    def frombuffer(buf: Any, dtype: np.dtype[Any], shape: Any, order: str) -> Any:  # noqa: ANN401
        return rebuild(buf, _canonical(dtype), shape, order)

    return frombuffer


def _buf(shm: SharedMemory) -> memoryview:
    buf = shm.buf
    assert buf is not None
    return buf


def _send(conn: Connection, msg: tuple[Any, ...]) -> None:
    try:
        conn.send(msg)
    except OSError:  # the parent stopped listening (closed the iterator, or ended)
        pass


Prepare = Callable[[SensorFrame], SensorFrame]


def _child(parent: ReplaySource, start_ns: int | None, end_ns: int | None, conn: Connection, shm_name: str,
           free: Any, prepare: Prepare | None) -> None:
    """Child process: replay each frame into the next free slot, then send the run's issues.

    A frame is ``prepare``d here when the parent was behind at the previous slot (at most one slot was free): the
    work goes to whichever process has time, and the rest arrive unprepared for the consumer to do it.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops this process itself
    parent_pid = os.getppid()
    shm = SharedMemory(name=shm_name)
    ring = _buf(shm)
    replay: ReplaySource | None = None
    try:
        # Its own files: descriptors (and SQLite connections) inherited through fork must not be shared.
        replay = parent.reopen()
        sent: set[tuple[str, int]] = set()
        slot = 0
        behind = True
        for frame in replay.frames(start_ns, end_ns, prefetch=False):
            if prepare is not None and behind:
                frame = prepare(frame)
            buffers: list[pickle.PickleBuffer] = []
            head = io.BytesIO()
            p = _Pickler(head, sent, buffers)
            p.dump(frame)
            sent.update(p.new)
            if len(sent) > _CACHE_MAX:  # the parent prunes its cache at the same frame, to the same keys
                sent = {_key(g) for g in frame.ground.values()}
            raws = [b.raw() for b in buffers]
            sizes = [r.nbytes for r in raws]
            offs, span = _offsets(sizes)
            if span <= SLOT_BYTES:
                if free.acquire(block=False):
                    behind = not free.acquire(block=False)  # behind: that was the ring's last free slot
                    if not behind:
                        free.release()
                else:
                    behind = True
                    while not free.acquire(timeout=1.0):
                        if os.getppid() != parent_pid:  # the parent is gone: nobody will free a slot
                            return
                base = slot * SLOT_BYTES
                for r, o in zip(raws, offs, strict=True):
                    ring[base + o:base + o + r.nbytes] = r
                conn.send(("frame", head.getvalue(), slot, sizes))
                slot = (slot + 1) % N_SLOTS
            else:  # an oversized frame goes through the pipe
                conn.send(("inline", head.getvalue(), [bytes(r) for r in raws]))
        conn.send(("end", pickle.dumps((replay.run_issues, replay.stats, replay.map_frame))))
    except MapcheckError as exc:
        _send(conn, ("error", type(exc).__name__, exc.what, exc.where, exc.hint))
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which raises it
        _send(conn, ("error", "RunError", f"replay failed: {type(exc).__name__}: {exc}", parent.where, None))
    finally:
        if replay is not None:
            replay.close()
        ring.release()
        shm.close()
        conn.close()


def prefetch_frames(replay: ReplaySource, start_ns: int | None = None, end_ns: int | None = None,
                    prepare: Prepare | None = None) -> Iterator[SensorFrame]:
    """``replay.frames(start_ns, end_ns)`` with the replay in a forked child; the run's issues land in ``replay``.

    ``prepare`` (inherited by the fork, never pickled) is the consumer's per-frame work that needs nothing but
    the frame. The child runs it on the frames it sends while the parent is behind (load balancing between the
    two cores) and leaves it to the consumer on the others, as the in-process replay does on all; it must
    therefore be deterministic and stateless.
    """
    import mapcheck.errors as errors

    ctx = mp.get_context("fork")
    try:
        shm = SharedMemory(create=True, size=N_SLOTS * SLOT_BYTES)
    except OSError:  # no shared memory to be had: replay in-process
        yield from replay.frames(start_ns, end_ns, prefetch=False)
        return
    recv, send = ctx.Pipe(duplex=False)
    free = ctx.Semaphore(N_SLOTS)
    proc = ctx.Process(target=_child, args=(replay, start_ns, end_ns, send, shm.name, free, prepare),
                       daemon=True)
    proc.start()
    send.close()
    cache: dict[tuple[str, int], GroundLayer] = {}
    ring = _buf(shm)
    try:
        while True:
            try:
                msg = recv.recv()
            except EOFError:
                raise LogError("the replay process ended without a result", where=replay.where,
                               hint="rerun with [logs] prefetch = false to replay in-process") from None
            kind = msg[0]
            if kind == "end":  # the state a run leaves on the replay: issues, buffer peaks, a GNSS map frame
                replay.run_issues, replay.stats, replay.map_frame = pickle.loads(msg[1])
                return
            if kind == "error":
                cls = getattr(errors, msg[1], errors.RunError)
                raise cls(msg[2], where=msg[3], hint=msg[4])
            if kind == "frame":
                _, head, slot, sizes = msg
                offs, span = _offsets(sizes)
                off = slot * SLOT_BYTES
                blob = np.empty(span + _ALIGN, np.uint8)  # numpy aligns to 16; the slice below to _ALIGN
                start = (-blob.ctypes.data) % _ALIGN
                blob = blob[start:start + span]
                blob[:] = np.frombuffer(ring, np.uint8, span, off)
                free.release()
                view = blob.data
                buffers: list[Any] = [view[o:o + n] for o, n in zip(offs, sizes, strict=True)]
            else:
                _, head, buffers = msg
            frame = _Unpickler(io.BytesIO(head), cache, buffers).load()
            for g in frame.ground.values():
                cache[_key(g)] = g
            if len(cache) > _CACHE_MAX:
                cache = {_key(g): g for g in frame.ground.values()}
            yield frame
    finally:
        if proc.is_alive():
            proc.terminate()
        proc.join()
        recv.close()
        ring.release()
        shm.close()
        shm.unlink()
