"""CPU threads of a training run: the trainer's torch threads, chosen by measurement, and the
loader workers' threads, bounded to one each.

On a small or shared machine the fastest thread count is not the number of cores: when another
process, or the loader worker, holds a core, every parallel region of a step waits at its barrier
for the thread that has no core (a few milliseconds each, thousands of regions per step), and a
step that takes 0.7 s on two idle cores can take 10-25 s. Neither count is right everywhere, so
``schedule.threads: null`` measures:

- :class:`ThreadChooser` times the first steps alternately with all threads and with one (blocks
  of :data:`TRIAL_BLOCK` steps, :data:`TRIAL_ROUNDS` rounds, after :data:`TRIAL_SKIP` warm-up
  steps; the trial ends as soon as one count is :data:`ABORT` times slower than another) and
  keeps the count with the lower median step time; it times again when the step time drifts
  from the chosen count's by :data:`DRIFT` (the machine became busier or quieter) and every
  :data:`RECHECK_S` seconds (a quieter machine hardly changes the time of one thread); a trial
  that keeps the count makes the next one wait twice as long.
- :func:`passive_openmp`: the trainer process's OpenMP threads sleep rather than spin while they
  wait (``OMP_WAIT_POLICY=PASSIVE``, read when torch loads: ``sempose train`` and ``sempose demo``
  set it before importing torch, unless it is set). A spinning thread holds a core the loader
  worker or the other threads of the step need: on a busy 2-core machine two spinning threads made
  a demo step 12.8 s, two passive ones 6.1 s (one thread: 1.45 s).
- :func:`worker_env` is the environment the spawned loader workers start with: one thread for
  OpenMP/MKL/OpenBLAS (torch), OpenCV and rayon (the Rust core, whose global pool is sized when
  ``sempose._geom`` first runs in the worker, so it must be in the environment before the worker
  imports anything), and passive OpenMP waiting. A worker then uses one core at most, and the
  trainer's threads plus the workers stay within the cores.

The counts a run used are in its ``metrics.jsonl``: a ``{"kind": "threads", ...}`` record per
decision and ``threads`` in every training record.
"""

from __future__ import annotations

import contextlib
import os
import statistics
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

#: Warm-up steps before the first trial (allocator, caches, the loader's first batches).
TRIAL_SKIP = 2
#: Steps per block of one thread count, and rounds of (all threads, one thread) blocks.
TRIAL_BLOCK = 2
TRIAL_ROUNDS = 2
#: A new trial when the median of the last :data:`DRIFT_WINDOW` steps differs from the chosen
#: count's trial median by this factor (either way), or :data:`RECHECK_S` seconds after a decision.
DRIFT = 1.3
DRIFT_WINDOW = 8
RECHECK_S = 180.0
RECHECK_MAX_S = 1800.0
#: A trial ends once one count's median step is this many times another's.
ABORT = 2.0

#: Environment of the spawned loader workers (see the module docstring). ``KMP_BLOCKTIME`` is the
#: Intel OpenMP runtime's spin time, ``OMP_WAIT_POLICY`` the GNU one's (torch wheels for Linux use
#: GNU OpenMP): a worker's idle threads sleep instead of spinning on a core the trainer needs.
WORKER_ENV: dict[str, str] = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "OPENCV_FOR_THREADS_NUM": "1",
    "RAYON_NUM_THREADS": "1",
    "OMP_WAIT_POLICY": "PASSIVE",
    "KMP_BLOCKTIME": "0",
}


#: The trainer process's own OpenMP settings (:func:`passive_openmp`).
PROCESS_ENV: dict[str, str] = {"OMP_WAIT_POLICY": "PASSIVE", "KMP_BLOCKTIME": "0"}


def passive_openmp(environ: dict[str, str] | None = None) -> dict[str, str]:
    """Sets :data:`PROCESS_ENV` in ``environ`` (default ``os.environ``) where it is not set, and
    returns what it set. Only effective before torch (its OpenMP runtime) loads."""
    env: Any = os.environ if environ is None else environ
    done = {k: v for k, v in PROCESS_ENV.items() if k not in env}
    env.update(done)
    return done


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask; ``os.cpu_count()`` where there is none)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not Linux
        return max(1, os.cpu_count() or 1)


def max_threads(environ: Mapping[str, str] | None = None) -> int:
    """The most torch threads ``schedule.threads: null`` tries: ``OMP_NUM_THREADS`` when it is set
    to a positive integer (``make`` sets 2, the tests 1), else the usable CPUs."""
    env = os.environ if environ is None else environ
    try:
        n = int(env.get("OMP_NUM_THREADS", ""))
    except ValueError:
        n = 0
    return n if n > 0 else usable_cpus()


@contextlib.contextmanager
def worker_env(enabled: bool = True, env: Mapping[str, str] | None = None) -> Iterator[None]:
    """Sets :data:`WORKER_ENV` (or ``env``) in ``os.environ`` for the block and restores it after:
    processes spawned inside (the DataLoader's workers) start with it, this process keeps its
    own (its libraries read their settings when they load, long before)."""
    if not enabled:
        yield
        return
    values = WORKER_ENV if env is None else env
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class ThreadChooser:
    """Picks the torch thread count of the next step from the measured step times (see the
    module docstring).

    Call :meth:`after_step` with the wall seconds of each step; it sets the count of the next
    step through ``set_threads`` (``torch.set_num_threads``) and returns a record of a finished
    trial (``{"kind": "threads", "threads": chosen, "median_s": {count: seconds}, "why": ...}``),
    or None. ``candidates``: the counts to compare, the default first (e.g. ``(2, 1)``);
    :meth:`adopt` takes a count chosen before (by a timing run) without a trial. ``clock``:
    ``time.monotonic`` (replaceable in tests).

    A trial is cut short where a count is :data:`ABORT` times slower than another (a busy
    machine's all-thread steps can take 10-30 times as long: each costs). A drift check watches
    the way that can change the choice (all threads: slower; one thread: faster). A trial that
    keeps the count doubles the steps to the next drift check (a recheck: the time to the next,
    up to :data:`RECHECK_MAX_S`).
    """

    def __init__(
        self,
        candidates: Sequence[int],
        set_threads: Callable[[int], None],
        skip: int = TRIAL_SKIP,
        block: int = TRIAL_BLOCK,
        rounds: int = TRIAL_ROUNDS,
        drift: float = DRIFT,
        window: int = DRIFT_WINDOW,
        recheck_s: float = RECHECK_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        cands = list(dict.fromkeys(int(c) for c in candidates))
        if not cands or min(cands) < 1:
            raise ValueError(f"candidates: thread counts >= 1 needed, got {list(candidates)}")
        self.candidates = cands
        self.set_threads = set_threads
        self.block, self.rounds = max(1, block), max(1, rounds)
        self.drift, self.window, self.recheck_s = drift, max(1, window), recheck_s
        self.clock = clock
        self.decisions: list[dict[str, Any]] = []
        self._recent: list[float] = []
        self._trial: list[int] = []  # the counts of the trial's remaining steps
        self._times: dict[int, list[float]] = {}
        self._why = "start"
        self._ref: float | None = None  # the chosen count's trial median
        self._since = clock()
        self._gap = recheck_s
        self._patience = 1  # drift checks after this many windows (doubled by trials that keep the count)
        self._skip = max(0, skip)
        self.current = cands[0]
        if len(cands) > 1 and self._skip == 0:
            self._start_trial("start")
        self.set_threads(self.current)

    def adopt(self, threads: int) -> None:
        """Uses ``threads`` from now on without a trial (a count measured before, by a timing run);
        its first :data:`DRIFT_WINDOW` steps become the reference of the drift check."""
        self._skip, self._trial, self._times = 0, [], {}
        self._ref, self._recent, self._since = None, [], self.clock()
        self.current = int(threads)
        self.decisions.append({"kind": "threads", "threads": self.current, "median_s": {}, "why": "adopted"})
        self.set_threads(self.current)

    @property
    def trying(self) -> bool:
        """Whether a trial is running (its steps alternate the counts)."""
        return bool(self._trial)

    def _start_trial(self, why: str) -> None:
        self._why = why
        # a recheck starts with the current count: its reference is fresh when the other one runs
        order = [self.current] + [c for c in self.candidates if c != self.current]
        if why == "start":
            order = list(self.candidates)
        self._times = {c: [] for c in self.candidates}
        self._trial = [c for _ in range(self.rounds) for c in order for _ in range(self.block)]
        self.current = self._trial[0]

    def after_step(self, seconds: float) -> dict[str, Any] | None:
        """Records the step just run (at :attr:`current` threads) and sets the next step's count."""
        record = None
        if self._skip > 0:  # warm-up steps: not timed
            self._skip -= 1
            if self._skip == 0 and len(self.candidates) > 1 and not self.decisions:
                self._start_trial("start")
        elif self._trial:
            self._times[self.current].append(float(seconds))
            self._trial.pop(0)
            self._cut_short()
            if self._trial:
                self.current = self._trial[0]
            else:
                record = self._decide()
        else:
            self._recent = (self._recent + [float(seconds)])[-self.window * self._patience :]
            if len(self.candidates) > 1 and self._due():
                self._start_trial(self._why)
        self.set_threads(self.current)
        return record

    def _cut_short(self) -> None:
        """Ends the trial once a measured count is :data:`ABORT` times slower than another: the
        counts measured so far decide (more steps at the slow count only cost)."""
        med = [statistics.median(ts) for ts in self._times.values() if ts]
        if len(med) > 1 and max(med) > ABORT * min(med):
            self._trial = []

    def _due(self) -> bool:
        if self.clock() - self._since >= self._gap:
            self._why = "recheck"
            return True
        if len(self._recent) < self.window * self._patience:
            return False
        med = statistics.median(self._recent[-self.window :])
        if self._ref is None:  # adopted: its own first steps are the reference
            self._ref = med
            return False
        # only the way that can change the choice: more threads get slower, fewer get faster
        if self.current == max(self.candidates) and med > self.drift * self._ref:
            self._why = "slower"
            return True
        if self.current == min(self.candidates) and med * self.drift < self._ref:
            self._why = "faster"
            return True
        return False

    def _decide(self) -> dict[str, Any]:
        medians = {c: statistics.median(ts) for c, ts in self._times.items() if ts}
        before = self.decisions[-1]["threads"] if self.decisions else None
        self.current = min(medians, key=lambda c: (medians[c], self.candidates.index(c)))
        # a trial that keeps the count: the next one later (each costs steps at the slower count;
        # a load that comes and goes would otherwise keep trying)
        kept = self._why != "start" and self.current == before
        if kept:
            self._patience = min(2 * self._patience, 64)
            if self._why == "recheck":
                self._gap = min(2.0 * self._gap, RECHECK_MAX_S)
        else:
            self._gap, self._patience = self.recheck_s, 1
        self._ref = medians[self.current]
        self._times = {}
        self._recent = []
        self._since = self.clock()
        record = {
            "kind": "threads",
            "threads": self.current,
            "median_s": {str(c): round(m, 4) for c, m in medians.items()},
            "why": self._why,
        }
        self.decisions.append(record)
        return record


__all__ = [
    "ABORT",
    "DRIFT",
    "PROCESS_ENV",
    "RECHECK_S",
    "TRIAL_BLOCK",
    "TRIAL_ROUNDS",
    "TRIAL_SKIP",
    "WORKER_ENV",
    "ThreadChooser",
    "max_threads",
    "passive_openmp",
    "usable_cpus",
    "worker_env",
]
