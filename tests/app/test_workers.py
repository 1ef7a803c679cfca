"""app/workers.py: maps in worker processes give what a map in this process gives, and a pool that
cannot do the work hands it back rather than losing it."""
from __future__ import annotations

import os

import pytest

from app.workers import Workers, default_workers


def _square_and_pid(x):
    return x * x, os.getpid()


def _fails(x):
    raise KeyError(f"no {x}")


def test_until_the_workers_have_started_maps_run_here():
    with Workers(2) as w:
        w.start()
        if not w.ready:  # they are still importing
            assert {pid for _, pid in w.map(_square_and_pid, [1, 2])} == {os.getpid()}
        assert w.wait() and w.ready


def test_one_worker_maps_here():
    with Workers(1) as w:
        out = w.map(_square_and_pid, [1, 2, 3])
        assert not w.parallel
    assert [v for v, _ in out] == [1, 4, 9] and {pid for _, pid in out} == {os.getpid()}


def test_two_workers_map_in_other_processes_in_order():
    with Workers(2) as w:
        assert w.wait()
        out = w.map(_square_and_pid, range(8))
        assert w.parallel and w.broken is None
    assert [v for v, _ in out] == [x * x for x in range(8)]
    assert os.getpid() not in {pid for _, pid in out}


def test_what_cannot_travel_to_a_worker_is_done_here_and_the_pool_given_up():
    with Workers(2) as w:
        assert w.wait()
        out = w.map(lambda x: (x + 1, os.getpid()), [1, 2])  # a lambda does not pickle
        assert [v for v, _ in out] == [2, 3] and {pid for _, pid in out} == {os.getpid()}
        assert not w.parallel and "cannot go to a worker" in w.broken
        assert [v for v, _ in w.map(_square_and_pid, [3, 4])] == [9, 16]  # the rest of the run: here


def _dies_in_a_worker(item):
    main, x = item
    if os.getpid() != main:
        os._exit(3)  # a worker killed (out of memory, a crash in a C extension)
    return x + 1


def test_a_worker_that_dies_leaves_the_work_done_here():
    with Workers(2) as w:
        assert w.wait()
        assert w.map(_dies_in_a_worker, [(os.getpid(), 1), (os.getpid(), 2)]) == [2, 3]
        assert not w.parallel and "BrokenProcessPool" in w.broken


def test_an_error_of_the_work_itself_is_raised_as_here():
    with Workers(2) as w:
        assert w.wait()
        with pytest.raises(KeyError, match="no 2"):
            w.map(_fails, [2, 3])
        assert w.parallel  # the pool is fine


def test_the_default_is_one_per_core_at_most_four():
    assert 1 <= default_workers() <= 4
    assert Workers(0).n == default_workers()
    with pytest.raises(ValueError, match="workers"):
        Workers(-1)
