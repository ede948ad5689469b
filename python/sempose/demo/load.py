"""How busy the machine was while the demo ran: :class:`LoadMonitor` samples, every few seconds
and per stage, the load average and (on Linux, from ``/proc``) the CPU time of the machine, of
this process with its children (the loader workers, the generator's and preprocessor's pools)
and the hypervisor's steal time, so the report can say what share of the cores the demo had.

``others_cores`` is the machine's busy CPU time less this process tree's, per second of wall
time: 0.0 on an idle machine, 1.0 when another process kept one core busy.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

#: Seconds between samples.
SAMPLE_S = 5.0
#: ``others_cores`` (mean over a stage) from which a stage counts as run on a busy machine.
BUSY_CORES = 0.25


def _ticks() -> float:
    try:
        return float(os.sysconf("SC_CLK_TCK"))
    except (AttributeError, ValueError, OSError):  # pragma: no cover - not POSIX
        return 100.0


def read_machine(proc: Path = Path("/proc")) -> tuple[float, float] | None:
    """``(busy, steal)`` CPU seconds of the whole machine since boot (``/proc/stat``; busy = user,
    nice, system, irq, softirq), or None where there is no ``/proc``."""
    try:
        first = (proc / "stat").read_text().split("\n", 1)[0].split()
    except OSError:
        return None
    if not first or first[0] != "cpu":
        return None
    v = [float(x) for x in first[1:9]] + [0.0] * max(0, 9 - len(first))
    user, nice, system, _idle, _iowait, irq, softirq, steal = v[:8]
    hz = _ticks()
    return (user + nice + system + irq + softirq) / hz, steal / hz


def _stat_fields(text: str) -> list[str]:
    # the command name (field 2) may hold spaces and parentheses: fields start after the last ')'
    return text[text.rfind(")") + 2 :].split()


def read_tree(pid: int | None = None, proc: Path = Path("/proc")) -> float | None:
    """CPU seconds (user + system) of process ``pid`` (default: this one), its waited-for children
    and its live children, from ``/proc``; None where there is none."""
    pid = os.getpid() if pid is None else pid
    hz = _ticks()
    try:
        own = _stat_fields((proc / str(pid) / "stat").read_text())
    except OSError:
        return None
    # fields after the name: state(3) ppid(4) ... utime(14) stime(15) cutime(16) cstime(17)
    total = sum(float(own[i]) for i in (11, 12, 13, 14))
    for entry in proc.iterdir():
        if not entry.name.isdigit() or entry.name == str(pid):
            continue
        try:
            f = _stat_fields((entry / "stat").read_text())
        except OSError:  # it ended meanwhile
            continue
        if len(f) > 12 and f[1] == str(pid):
            total += float(f[11]) + float(f[12])
    return total / hz


def process_started(pid: int | None = None, proc: Path = Path("/proc")) -> float | None:
    """Wall time (``time.time()`` scale) process ``pid`` (default: this one) started, from
    ``/proc``; None where there is none."""
    pid = os.getpid() if pid is None else pid
    try:
        start_ticks = float(_stat_fields((proc / str(pid) / "stat").read_text())[19])  # field 22
        btime = next(
            float(line.split()[1])
            for line in (proc / "stat").read_text().splitlines()
            if line.startswith("btime")
        )
    except (OSError, IndexError, ValueError, StopIteration):
        return None
    return btime + start_ticks / _ticks()


class LoadMonitor:
    """Samples the load in a background thread (see the module docstring).

    ``with LoadMonitor() as mon:`` starts and stops it; :attr:`stage` names the stage the samples
    belong to (set by :func:`sempose.demo.run_demo`); :meth:`summary` gives per stage
    ``{"seconds", "load_mean", "load_max", "others_cores", "steal_cores", "own_cores", "cores",
    "busy"}`` (CPU figures None where ``/proc`` is missing). ``machine``, ``tree``, ``loadavg``
    and ``clock`` are replaceable for tests.
    """

    def __init__(
        self,
        interval_s: float = SAMPLE_S,
        machine: Callable[[], tuple[float, float] | None] = read_machine,
        tree: Callable[[], float | None] = read_tree,
        loadavg: Callable[[], tuple[float, float, float]] = os.getloadavg,
        clock: Callable[[], float] = time.monotonic,
        cores: int | None = None,
    ) -> None:
        self.interval_s = interval_s
        self.machine, self.tree, self.loadavg, self.clock = machine, tree, loadavg, clock
        self.cores = int(cores or os.cpu_count() or 1)
        self.stage = "start"
        self.samples: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def sample(self) -> dict[str, Any]:
        """Takes one sample now (the thread calls this every ``interval_s``)."""
        m = self.machine()
        s = {
            "t": self.clock(),
            "stage": self.stage,
            "load1": float(self.loadavg()[0]),
            "busy": None if m is None else m[0],
            "steal": None if m is None else m[1],
            "own": self.tree(),
        }
        with self._lock:
            self.samples.append(s)
        return s

    def set_stage(self, name: str) -> None:
        """Samples the end of the current stage, then counts what follows as ``name``."""
        self.sample()
        self.stage = name
        self.sample()

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                self.sample()
            except Exception:  # pragma: no cover - a monitor must never end the demo
                continue

    def start(self) -> LoadMonitor:
        self.sample()
        self._thread = threading.Thread(target=self._run, name="sempose-load", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2 * self.interval_s)
        self.sample()

    def __enter__(self) -> LoadMonitor:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    def summary(self) -> dict[str, dict[str, Any]]:
        """Per stage (in order of appearance): wall seconds sampled, load average mean/max and the
        cores used by others, by steal and by the demo (means over the stage)."""
        with self._lock:
            samples = list(self.samples)
        out: dict[str, dict[str, Any]] = {}
        for a, b in zip(samples, samples[1:], strict=False):
            if a["stage"] != b["stage"]:
                continue  # the two samples of a stage change
            st = out.setdefault(
                a["stage"], {"seconds": 0.0, "loads": [], "busy": 0.0, "steal": 0.0, "own": 0.0, "cpu": True}
            )
            dt = b["t"] - a["t"]
            st["seconds"] += dt
            st["loads"].append(b["load1"])
            if None in (a["busy"], b["busy"], a["own"], b["own"]):
                st["cpu"] = False
            else:
                st["busy"] += b["busy"] - a["busy"]
                st["steal"] += b["steal"] - a["steal"]
                # children that ended between the samples take their last CPU time with them
                st["own"] += max(0.0, b["own"] - a["own"])
        result: dict[str, dict[str, Any]] = {}
        for name, st in out.items():
            secs = st["seconds"]
            cpu = st["cpu"] and secs > 0
            others = max(0.0, (st["busy"] - st["own"]) / secs) if cpu else None
            result[name] = {
                "seconds": round(secs, 1),
                "load_mean": round(sum(st["loads"]) / len(st["loads"]), 2) if st["loads"] else None,
                "load_max": round(max(st["loads"]), 2) if st["loads"] else None,
                "others_cores": None if others is None else round(others, 2),
                "steal_cores": round(st["steal"] / secs, 2) if cpu else None,
                "own_cores": round(st["own"] / secs, 2) if cpu else None,
                "cores": self.cores,
                "busy": is_busy({"others_cores": others}),
            }
        return result


def is_busy(stage: Mapping[str, Any]) -> bool | None:
    """Whether a stage of :meth:`LoadMonitor.summary` ran on a busy machine (others used at least
    :data:`BUSY_CORES` cores on average), None where that was not measured."""
    others = stage.get("others_cores")
    return None if others is None else bool(others >= BUSY_CORES)


def describe(stage: Mapping[str, Any] | None) -> str:
    """One line on a stage's load: ``busy: other processes used 0.95 of 2 cores (load average
    2.9, max 3.4)``; "not measured" without samples."""
    if not stage or not stage.get("seconds"):
        return "not measured"
    cores = stage.get("cores")
    load = f"load average {stage.get('load_mean')}, max {stage.get('load_max')}"
    others = stage.get("others_cores")
    if others is None:
        return f"{load} on {cores} cores (CPU shares not measured: no /proc)"
    verdict = "busy" if is_busy(stage) else "idle"
    steal = stage.get("steal_cores") or 0.0
    return (
        f"{verdict}: other processes used {others:.2f} of {cores} cores, the demo "
        f"{stage.get('own_cores', 0.0):.2f}"
        + (f", steal {steal:.2f}" if steal >= 0.01 else "")
        + f" ({load})"
    )


__all__ = ["BUSY_CORES", "LoadMonitor", "describe", "is_busy", "process_started", "read_machine", "read_tree"]
