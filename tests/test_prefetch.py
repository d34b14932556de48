"""The read-ahead of streamed fits (:func:`invlight.io.prefetched`, ``ImageStream(prefetch=)``):
the same items in the same order as a plain loop, errors raised in place, the reading thread
stopped when the caller stops. numpy and OpenEXR only: no JAX compilation."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from invlight.errors import InvlightError
from invlight.io import ImageStream, prefetched, write_exr


def prefetch_threads():
    return [thread for thread in threading.enumerate() if thread.name == "invlight-prefetch" and thread.is_alive()]


def wait_for_no_prefetch_thread(seconds=5.0):
    end = time.monotonic() + seconds
    while prefetch_threads() and time.monotonic() < end:
        time.sleep(0.01)
    return not prefetch_threads()


@pytest.mark.parametrize("depth", [1, 3])
def test_prefetched_yields_the_items_in_order(depth):
    items = [np.full(4, i) for i in range(20)]
    out = list(prefetched(iter(items), depth=depth))
    assert len(out) == 20 and all(a is b for a, b in zip(out, items))
    assert wait_for_no_prefetch_thread()


def test_prefetched_reads_ahead_by_depth_only():
    produced = []

    def source():
        for i in range(100):
            produced.append(i)
            yield i

    stream = prefetched(source(), depth=2)
    assert next(stream) == 0
    time.sleep(0.2)  # the producer fills the queue (2 waiting) and blocks on the next one
    assert len(produced) <= 1 + 2 + 1
    stream.close()
    assert wait_for_no_prefetch_thread()
    assert len(produced) <= 1 + 2 + 2


def test_prefetched_raises_a_producers_error_in_place_and_closes_the_source():
    closed = []

    def source():
        try:
            yield "a"
            yield "b"
            raise InvlightError("view_2.exr: corrupt")
        finally:
            closed.append(True)

    seen = []
    with pytest.raises(InvlightError, match="view_2.exr: corrupt"):
        for item in prefetched(source(), depth=4):
            seen.append(item)
    assert seen == ["a", "b"] and closed == [True]
    assert wait_for_no_prefetch_thread()


def test_prefetched_stops_when_the_caller_fails():
    closed = []

    def source():
        try:
            for i in range(10**6):
                yield i
        finally:
            closed.append(True)

    def caller():
        for item in prefetched(source(), depth=2):
            if item == 3:
                raise ValueError("the fit failed")

    with pytest.raises(ValueError, match="the fit failed"):
        caller()
    assert wait_for_no_prefetch_thread() and closed == [True]


def test_prefetched_refuses_a_bad_depth():
    with pytest.raises(InvlightError, match="depth must be a positive integer; got 0"):
        prefetched([], depth=0)


@pytest.fixture
def views(tmp_path):
    rng = np.random.default_rng(0)
    normals = rng.normal(size=(5, 8, 8, 3)).astype(np.float32)
    (tmp_path / "images").mkdir()
    for index in range(5):
        write_exr(tmp_path / "images" / f"view_{index}.exr", rng.random((8, 8, 3)).astype(np.float32))
    np.save(tmp_path / "normals.npy", normals)
    return tmp_path


def test_image_stream_with_read_ahead_yields_the_chunks_of_a_plain_read(views):
    plain = ImageStream([views / "images"], views / "normals.npy", prefetch=0)
    ahead = ImageStream([views / "images"], views / "normals.npy")
    assert ahead.prefetch == 8  # 8 × 8 images: the byte budget allows more than the cap
    done = []
    ahead.progress = lambda count, total, path: done.append((count, total, path.name, threading.current_thread()))
    pairs = list(zip(plain, ahead, strict=True))
    assert len(pairs) == 5
    for a, b in pairs:
        for x, y in zip(a[:3], b[:3]):
            np.testing.assert_array_equal(x, y)
    assert [d[:3] for d in done] == [(i + 1, 5, f"view_{i}.exr") for i in range(5)]
    assert all(d[3] is threading.main_thread() for d in done)  # progress in the caller's thread
    assert ahead.encodings == plain.encodings == ["linear"] * 5
    assert wait_for_no_prefetch_thread()


def test_image_stream_read_ahead_names_a_bad_file_and_stops(views):
    (views / "images" / "view_2.exr").write_bytes(b"not an exr file at all")
    stream = ImageStream([views / "images"], views / "normals.npy", prefetch=2)
    seen = []
    with pytest.raises(InvlightError, match="view_2.exr"):
        for chunk in stream:
            seen.append(chunk)
    assert len(seen) == 2
    assert wait_for_no_prefetch_thread()
    with pytest.raises(InvlightError, match="prefetch must be a non-negative integer"):
        ImageStream([views / "images"], views / "normals.npy", prefetch=-1)
