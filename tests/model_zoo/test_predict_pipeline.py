"""``tomd predict``'s pipeline on its own: order, bounded memory, errors and Ctrl-C."""

from __future__ import annotations

import random
import threading
import time
from collections.abc import Iterator

import pytest

from model_zoo._predict_pipeline import DEPTH, run_pipeline, run_sequential

BOUND = 2 * DEPTH + 3


def _jitter(rng: random.Random) -> None:
    time.sleep(rng.random() * 0.002)


def test_items_come_out_in_order_whatever_each_stage_takes() -> None:
    rng = random.Random(0)
    out: list[int] = []

    def items() -> Iterator[int]:
        for i in range(200):
            _jitter(rng)
            yield i

    def model(i: int) -> int:
        _jitter(rng)
        return i * 10

    def write(i: int) -> None:
        _jitter(rng)
        out.append(i)

    stats = run_pipeline(items(), model, write)
    assert out == [i * 10 for i in range(200)]
    assert stats.produced == stats.written == 200


def test_in_flight_items_stay_bounded_however_long_the_run() -> None:
    """A fast producer and a slow writer: the queues hold the rest back."""
    alive = {"now": 0, "peak": 0}
    lock = threading.Lock()

    def items() -> Iterator[int]:
        for i in range(3000):
            with lock:
                alive["now"] += 1
                alive["peak"] = max(alive["peak"], alive["now"])
            yield i

    def write(_i: int) -> None:
        if _i % 100 == 0:
            time.sleep(0.01)
        with lock:
            alive["now"] -= 1

    stats = run_pipeline(items(), lambda i: i, write)
    assert stats.written == 3000
    assert stats.peak_in_flight <= BOUND
    assert alive["peak"] <= BOUND


def test_a_prepare_error_comes_after_the_items_before_it() -> None:
    written: list[int] = []
    closed = threading.Event()

    def items() -> Iterator[int]:
        try:
            yield from range(5)
            raise ValueError("damaged at 5")
        finally:
            closed.set()

    with pytest.raises(ValueError, match="damaged at 5"):
        run_pipeline(items(), lambda i: i, written.append)
    assert written == [0, 1, 2, 3, 4]
    assert closed.is_set()


def test_a_write_error_stops_the_run_and_is_raised() -> None:
    produced = {"n": 0}

    def items() -> Iterator[int]:
        for i in range(10_000):
            produced["n"] += 1
            yield i

    def write(i: int) -> None:
        if i == 3:
            raise OSError("disk full")

    before = threading.active_count()
    with pytest.raises(OSError, match="disk full"):
        run_pipeline(items(), lambda i: i, write)
    assert produced["n"] < 100
    assert threading.active_count() == before


@pytest.mark.parametrize("pipelined", [True, False])
def test_ctrl_c_in_the_model_writes_what_was_modelled_and_joins(pipelined: bool) -> None:
    written: list[int] = []
    closed = threading.Event()

    def items() -> Iterator[int]:
        try:
            yield from range(1000)
        finally:
            closed.set()

    def model(i: int) -> int:
        if i == 3:
            raise KeyboardInterrupt
        return i

    before = threading.active_count()
    run = run_pipeline if pipelined else run_sequential
    with pytest.raises(KeyboardInterrupt):
        run(items(), model, written.append)
    assert written == [0, 1, 2]
    assert threading.active_count() == before
    assert closed.is_set()
