"""The runtime's helper threads stay off the caller's CPU, and the caller's own mask comes back after a call."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest
from facemotion_runtime import FaceMotion, helper_threads
from facemotion_runtime.helper_threads import HelperPool, allowed_cpus, current_cpu

pytestmark = pytest.mark.skipif(current_cpu() is None or len(allowed_cpus()) < 2,
                                reason="needs sched_getcpu and at least two CPUs in the affinity mask")


def _mask(tid: int = 0) -> frozenset[int]:
    return frozenset(os.sched_getaffinity(tid))


@pytest.fixture
def pool():
    p = HelperPool(1, "test-helper")
    yield p
    p.shutdown()


def test_inside_placed_the_caller_stays_on_its_cpu_and_the_helper_runs_elsewhere(pool):
    before = _mask()
    seen = {}

    def helper() -> None:
        seen["cpu"] = current_cpu()
        seen["mask"] = _mask()

    with pool.placed():
        caller_mask = _mask()
        pool.submit(helper).result()
        caller_cpu = current_cpu()
    assert len(caller_mask) == 1 and caller_cpu in caller_mask
    assert seen["cpu"] not in caller_mask
    assert seen["mask"] == before - caller_mask
    assert _mask() == before  # the caller's mask is given back


def test_a_busy_helper_and_the_caller_run_on_two_cpus_at_once(pool):
    started, cpus = threading.Event(), []

    def spin() -> None:
        started.set()
        x = np.ones(1 << 16)
        for _ in range(200):
            x = np.sqrt(x + 1.0)
        cpus.append(current_cpu())

    with pool.placed():
        f = pool.submit(spin)
        started.wait(5)
        mine = current_cpu()
        f.result()
    assert cpus[0] != mine


def test_nested_blocks_pin_once_and_an_error_still_gives_the_mask_back(pool):
    before = _mask()
    with pytest.raises(RuntimeError, match="inside"):
        with pool.placed():
            pinned = _mask()
            with pool.placed():
                assert _mask() == pinned
            assert _mask() == pinned  # the inner block does not unpin the outer one
            raise RuntimeError("inside")
    assert _mask() == before


def test_a_second_caller_inside_anothers_call_is_left_where_the_os_puts_it(pool):
    before = _mask()
    inside, release, seen = threading.Event(), threading.Event(), {}

    def first() -> None:
        with pool.placed():
            seen["first"] = _mask()
            inside.set()
            release.wait(5)
        seen["first_after"] = _mask()

    t = threading.Thread(target=first)
    t.start()
    inside.wait(5)
    with pool.placed():  # another thread's call holds the placement: this one pins nothing
        seen["second"] = _mask()
    release.set()
    t.join(5)
    assert len(seen["first"]) == 1 and seen["second"] == before
    assert seen["first_after"] == before and _mask() == before
    with pool.placed():  # and once it is over, the next call is placed again
        assert len(_mask()) == 1


def test_placement_off_leaves_every_mask_as_it_was(pool, monkeypatch):
    monkeypatch.setattr(helper_threads, "KEEP_OFF_CALLER", False)
    before = _mask()
    with pool.placed():
        assert _mask() == before
        helper_mask = pool.submit(_mask).result()
    assert helper_mask == before


def test_a_process_on_one_cpu_gets_a_plain_pool():
    before = _mask()
    one = frozenset({min(before)})
    os.sched_setaffinity(0, one)
    try:
        p = HelperPool(1, "one-cpu")
        with p.placed():
            assert _mask() == one
            assert p.submit(_mask).result() == one
        p.shutdown()
    finally:
        os.sched_setaffinity(0, before)


def test_the_runtime_gives_the_callers_mask_back_and_its_output_does_not_depend_on_placement(monkeypatch):
    before = _mask()
    fm = FaceMotion.load(threads=2)
    labels = fm.labels[:3]
    placed = fm.generate(labels, seed=4)
    assert _mask() == before
    monkeypatch.setattr(helper_threads, "KEEP_OFF_CALLER", False)
    free = FaceMotion.load(threads=2).generate(labels, seed=4)
    np.testing.assert_array_equal(placed.vertices, free.vertices)
    np.testing.assert_array_equal(placed.blendshapes, free.blendshapes)
