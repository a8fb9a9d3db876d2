"""The view's reused work arrays (issue 26, ``table_plane.SCRATCH``): nothing a view returns
is a work array (a later view leaves it as it was), views built at the same time in several
threads are the views built one after the other, and the pool keeps a bounded number of sets."""

from __future__ import annotations

import threading

import numpy as np

from egagrasp.table_plane import SCRATCH, _Scratch
from egagrasp.topdown import PlaneCache, topdown_view


def _frames(samples):
    from egagrasp.bench.camera import _frames as frames

    return frames(samples)


def _copy(view) -> dict[str, np.ndarray]:
    return {name: np.array(getattr(view, name), copy=True)
            for name in ("height", "ground", "observed", "allowed", "rgb", "origin", "axes")
            if getattr(view, name) is not None}


def test_a_later_view_leaves_an_earlier_view_as_it_was(samples):
    frames = _frames(samples)
    views, copies = [], []
    for _, rgb, depth, k, is_range in frames:
        v = topdown_view(depth, k, rgb, depth_is_range=is_range, ground="local")
        views.append(v)
        copies.append(_copy(v))
    table = PlaneCache()
    for _, rgb, depth, k, is_range in frames[::-1]:  # other sizes, the kept-plane path too
        for _ in range(2):
            topdown_view(depth, k, rgb, depth_is_range=is_range, ground="local", table=table)
    for v, c in zip(views, copies, strict=True):
        for name, a in c.items():
            np.testing.assert_array_equal(getattr(v, name), a, err_msg=name)


def test_views_built_at_once_in_threads_are_the_views_built_in_turn(samples):
    frames = _frames(samples)
    want = [topdown_view(d, k, rgb, depth_is_range=r, ground="local")
            for _, rgb, d, k, r in frames]
    got: dict[int, object] = {}
    start = threading.Barrier(len(frames))

    def build(i: int) -> None:
        _, rgb, d, k, r = frames[i]
        start.wait()
        for _ in range(3):
            got[i] = topdown_view(d, k, rgb, depth_is_range=r, ground="local")

    threads = [threading.Thread(target=build, args=(i,)) for i in range(len(frames))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i, w in enumerate(want):
        np.testing.assert_array_equal(got[i].height, w.height)
        np.testing.assert_array_equal(got[i].observed, w.observed)
        np.testing.assert_array_equal(got[i].rgb, w.rgb)
    assert len(SCRATCH._free) <= _Scratch.KEEP


def test_work_arrays_are_reused_inside_a_loan_and_fresh_outside():
    s = _Scratch()
    a = s.get("x", (10,), np.float64)
    assert s.get("x", (10,), np.float64) is not a and not s._free  # no loan: plain arrays
    with s.lend():
        a = s.get("x", (4, 5), np.float64)
        a[:] = 1.0
        b = s.get("x", (3,), np.float64)  # the same memory, a smaller view of it
        assert np.shares_memory(a, b) and b.shape == (3,)
        c = s.get("x", (50,), np.float64)  # grown: new memory
        assert not np.shares_memory(a, c)
        assert s.get("x", (5,), np.int64).dtype == np.int64  # another dtype: replaced
        with s.lend():  # nested: the same loan
            assert s._local.arrays is not None
        assert s._local.arrays is not None
    assert s._local.arrays is None and len(s._free) == 1
    kept = s._free[0]
    with s.lend():
        assert s._local.arrays is kept and not s._free  # the kept set is lent again
        assert s.get("x", (5,), np.int64) is not None
