"""Threads: every call works from a thread of a small stack (musl's default is 128 KiB), and
objects shared between threads either work or raise, never crash."""

import subprocess
import sys
import threading

import numpy as np
import pytest

import pastel
from conftest import MODELS, PAPER

SMALL_STACK = f"""
import threading, numpy as np, pastel
threading.stack_size(128 * 1024)
def run():
    s = pastel.Scenario({str(PAPER)!r})
    phi = pastel.parse("F[0,2] x > 1 & G[0,3] x < 5", ["x"])
    phi.robustness(np.zeros((100, 1)))
    m = pastel.Monitor(phi)
    m.push([1.0]); m.push_many(np.zeros((10, 1))); m.reset()
    pastel.spec_tokens(s.specs["phi1"], scenario=s)
    for mode in ("off", "safety", "guided", "repair"):
        p = pastel.Planner({str(MODELS / "pastel.pstw")!r}, scenario=s, shield=mode)
        p.reset(s.specs["phi1"]); p.executed(p.act([1, 1, 0, 0]))
    pastel.rollout({str(MODELS / "pastel.pstw")!r}, scenario=s, spec=s.specs["phi1"],
                   start=[1, 1, 0, 0], shield="guided")
    print("ok")
t = threading.Thread(target=run)
t.start()
t.join()
"""


def test_every_call_works_from_a_thread_of_128_kib_of_stack():
    # Monitor, Planner, rollout and spec_tokens built the runtime's values on the stack
    # (a monitor is 1.8 MiB) and died of SIGSEGV in such a thread; they now build on a
    # helper thread of their own when the caller's stack is small.
    run = subprocess.run([sys.executable, "-c", SMALL_STACK], capture_output=True, text=True)
    assert run.returncode == 0, (run.returncode, run.stderr[-2000:])
    assert run.stdout.split() == ["ok"]


def test_a_monitor_is_one_stream_and_a_second_caller_is_refused():
    phi = pastel.parse("F[0,5] x > 0", ["x"])
    m = pastel.Monitor(phi)
    errors, started = [], threading.Event()

    def many():
        started.set()
        m.push_many(np.random.default_rng(3).uniform(-1, 1, (2_000_000, 1)))

    def one():
        started.wait()
        for _ in range(200):
            try:
                m.push([0.5])
            except RuntimeError as e:
                errors.append(str(e))

    threads = [threading.Thread(target=many), threading.Thread(target=one)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    # Each push either ran (before or after the batch) or was refused: never both at once.
    assert set(errors) <= {"Already borrowed"}
    assert m.steps == 2_000_000 + 200 - len(errors)


@pytest.mark.parametrize("mode", ["off", "guided"])
def test_a_planner_shared_by_threads_acts_or_refuses(paper, pastel_weights, mode):
    planner = pastel.Planner(pastel_weights, scenario=paper, shield=mode)
    planner.reset(paper.specs["phi1"])
    acted, refused = [], []

    def go():
        for _ in range(15):
            try:
                acted.append(planner.act([1.0, 1.0, 0.0, 0.0]))
            except RuntimeError as e:
                refused.append(str(e))

    threads = [threading.Thread(target=go) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(acted) + len(refused) == 45 and len(acted) <= paper.horizon
    assert all(a.shape == (2,) and np.isfinite(a).all() for a in acted)
    assert {r.split(":")[0] for r in refused} <= {"Already borrowed",
                                                  "the episode's 30 ticks are done"}
    # The ticks refused were not counted: the episode goes on to its last tick, no further.
    while len(acted) < paper.horizon:
        acted.append(planner.act([1.0, 1.0, 0.0, 0.0]))
    with pytest.raises(RuntimeError, match="ticks are done"):
        planner.act([1.0, 1.0, 0.0, 0.0])
