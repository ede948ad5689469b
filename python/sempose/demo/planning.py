"""Planning the demo's training from a wall-clock budget: a short timing run
(:func:`probe_timing`), the steps that fit (:func:`plan_steps`), the re-planning as the run
goes (:class:`Pacer`: when to validate and when to stop, from the speed measured at every step)
and the learning rate as a function of the run's progress (:func:`wall_clock_scheduler`).
:func:`step_counts` gives the planned and made steps of a run folder, for the report and for
``sempose info`` alike."""

from __future__ import annotations

import copy
import json
import math
import shutil
import statistics
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from sempose.errors import ConfigError


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    if not path.is_file():
        return out
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


#: Share of the training budget the planned steps fill (the rest absorbs timing noise; the
#: trainer's time limit is the whole budget).
PLAN_FILL = 0.97


def probe_timing(base: Mapping[str, Any], out_dir: Path, steps: int, progress: bool) -> dict[str, Any]:
    """Runs ``steps`` training steps (logged every step) and one validation in ``out_dir``;
    returns ``{"step_s": median seconds per step after the first two (at the thread count the
    run chose, where it chose one), "val_s": seconds of one validation, "wall_s": the whole
    probe, "threads": the chosen torch thread count or None, "thread_trial": {count: median
    seconds} or None}``."""
    from sempose.train.config import config_from_dict
    from sempose.train.run import build_trainer

    d = copy.deepcopy(dict(base))
    d["schedule"].update(iterations=steps, log_every=1, val_every=0, ckpt_every=0, time_limit_min=None)
    t0 = time.time()
    shutil.rmtree(out_dir, ignore_errors=True)
    trainer = build_trainer(config_from_dict(d), out_dir, progress=progress)
    trainer.fit()
    wall = time.time() - t0
    recs = read_jsonl(out_dir / "metrics.jsonl")
    bs = int(d["schedule"]["batch_size"])
    trials = [r for r in recs if r.get("kind") == "threads"]
    chosen = int(trials[-1]["threads"]) if trials else None
    train = [r for r in recs if r.get("kind") == "train" and r.get("step", 0) > 2]
    per_step = [bs / r["images_per_s"] for r in train if chosen is None or r.get("threads") == chosen]
    if not per_step:
        per_step = [bs / r["images_per_s"] for r in train]
    if not per_step:
        raise ConfigError(f"timing run in {out_dir} logged no training steps")
    vals = [float(r["val_time_s"]) for r in recs if r.get("kind") == "val" and "val_time_s" in r]
    return {
        "step_s": float(statistics.median(per_step)),
        "val_s": vals[-1] if vals else 0.0,
        "wall_s": wall,
        "threads": chosen,
        "thread_trial": dict(trials[-1]["median_s"]) if trials else None,
    }


def plan_steps(
    budget_s: float, step_s: float, val_s: float, val_points: int, ckpt_every: int
) -> dict[str, int]:
    """Steps that fit in ``budget_s`` with ``val_points`` validations of ``val_s`` each (and a
    checkpoint every ``ckpt_every`` steps, ~0.2 s each): ``{"iterations", "val_every"}``."""
    usable = PLAN_FILL * budget_s - val_points * val_s
    per_step = step_s + (0.2 / ckpt_every if ckpt_every > 0 else 0.0)
    iters = max(val_points, int(usable / per_step))
    return {"iterations": iters, "val_every": max(1, math.ceil(iters / val_points))}


#: Upper bound of the steps of a wall-clock scheduled run, as a multiple of the planned steps.
WALL_CLOCK_SLACK = 3.0


def wall_clock_scheduler(
    optimizer: Any,
    optim: Mapping[str, Any],
    budget_s: float,
    t0: float,
    progress: Callable[[], float] | None = None,
) -> Any:
    """The trainer's OneCycle shape (linear warm-up over ``warmup_frac``, then linear decay to
    ``lr / div_factor / final_div_factor``) as a function of the **wall time** since ``t0``
    instead of the step count, reaching its end at ``budget_s``: a busier or quieter machine
    changes the number of steps, not the schedule. ``progress``: the fraction of the run done
    (0..1) instead of the elapsed share of ``budget_s`` (:meth:`Pacer.progress`, whose end moves
    with the load). A :class:`torch.optim.lr_scheduler.LambdaLR` with a plain function (its state
    dict stores no callable, so checkpoints stay ``weights_only``-loadable); resuming continues
    from ``t0``."""
    import torch

    peak = float(optim["lr"])
    lo = 1.0 / float(optim.get("div_factor", 25.0))
    end = lo / float(optim.get("final_div_factor", 1.0e4))
    warm = float(optim.get("warmup_frac", 0.0))
    for group in optimizer.param_groups:
        group["initial_lr"] = peak
        group["lr"] = peak

    def factor(_step: int) -> float:
        done = progress() if progress is not None else (time.time() - t0) / max(budget_s, 1e-9)
        f = min(1.0, max(0.0, done))
        if f < warm:
            return lo + (1.0 - lo) * f / warm
        return 1.0 - (1.0 - end) * (f - warm) / max(1.0 - warm, 1e-9)

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


#: Steps whose times the pacer's estimate of the next step looks at.
PACE_WINDOW = 10
#: Seconds :meth:`sempose.train.trainer.Trainer.save` takes for ``latest.pt`` (kept after the stop).
SAVE_S = 1.0
#: A new entry of the re-planning log when the expected steps change by this fraction.
REPLAN_CHANGE = 0.1


class Pacer:
    """Re-plans the demo's training after every step (a trainer step hook, see
    :attr:`sempose.train.trainer.Trainer.step_hooks`).

    The training must end, final validation and ``latest.pt`` included, when what is left of the
    chain's ``deadline`` is the time prediction, evaluation and report will take (``tail_s(val_s,
    val_images)``: from the last validation's time, which shows the machine's current speed at the
    same work). After each step the pacer estimates the next step's time (the slowest of the last
    :data:`PACE_WINDOW` steps: on a shared machine single steps stall) and stops the trainer
    (:meth:`~sempose.train.trainer.Trainer.request_stop`) when that step would end past it. The
    run's progress (:meth:`progress`: the larger of the elapsed share of that window and the
    steps made of ``step_bound``) spaces the ``val_points`` validations evenly (the last one is
    the trainer's own at the stop) and drives the learning-rate schedule. :attr:`replans` logs the
    expected steps whenever they change by :data:`REPLAN_CHANGE`.

    ``t_start``: wall time the training window began (earlier by the minutes done before a
    resume). ``step_s`` / ``val_s``: the timing run's estimates until the run measures its own.
    """

    def __init__(
        self,
        deadline: float,
        t_start: float,
        tail_s: Callable[[float, int], float],
        val_points: int,
        step_bound: int,
        step_s: float,
        val_s: float,
        val_images: int,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.deadline, self.t_start, self.tail_s = float(deadline), float(t_start), tail_s
        self.val_points, self.step_bound = max(1, int(val_points)), max(1, int(step_bound))
        self.step_s, self.val_s, self.val_images = float(step_s), float(val_s), max(1, int(val_images))
        self.clock = clock
        self.step = 0
        self.recent: list[float] = []
        self.validations_done = 0
        self.stopped_at: float | None = None
        self.replans: list[dict[str, Any]] = []
        self._expected: int | None = None

    def stop_at(self) -> float:
        """Wall time by which the last step must end (the final validation, the checkpoint and the
        tail still fit before the deadline)."""
        return self.deadline - self.tail_s(self.val_s, self.val_images) - self.val_s - SAVE_S

    def next_step_s(self) -> float:
        return max(self.recent) if self.recent else self.step_s

    def progress(self, now: float | None = None) -> float:
        """Fraction of the run done, 0..1 (see the class docstring)."""
        now = self.clock() if now is None else now
        span = self.stop_at() - self.t_start
        by_time = (now - self.t_start) / span if span > 0 else 1.0
        return min(1.0, max(0.0, by_time, self.step / self.step_bound))

    def validated(self, seconds: float) -> None:
        """The demo's validation wrapper reports each validation's time (the current speed)."""
        self.val_s = float(seconds)

    def expected_steps(self, now: float) -> int:
        """Steps the run is expected to make at the current speed."""
        left_vals = max(0, self.val_points - 1 - self.validations_done)
        per_step = statistics.median(self.recent) if self.recent else self.step_s
        room = self.stop_at() - now - left_vals * self.val_s
        return min(self.step_bound, self.step + max(0, int(room / max(per_step, 1e-9))))

    def __call__(self, trainer: Any, step_s: float) -> None:
        now = self.clock()
        self.step = int(trainer.step)
        self.recent = (self.recent + [float(step_s)])[-PACE_WINDOW:]
        if now + self.next_step_s() > self.stop_at():
            if self.stopped_at is None:
                self.stopped_at = now
            trainer.request_stop()
            return
        # validations 1 .. val_points-1 at even shares of the run; the last is the trainer's, at the stop
        if self.validations_done < self.val_points - 1:
            if self.progress(now) >= (self.validations_done + 1) / self.val_points:
                self.validations_done += 1
                trainer.request_validation()
        expected = self.expected_steps(now)
        if self._expected is None or abs(expected - self._expected) > REPLAN_CHANGE * max(self._expected, 1):
            self._expected = expected
            self.replans.append(
                {
                    "minute": round((now - self.t_start) / 60.0, 2),
                    "step": self.step,
                    "s_per_step": round(statistics.median(self.recent), 3),
                    "expected_steps": expected,
                }
            )


def step_counts(train_dir: str | Path) -> dict[str, Any] | None:
    """Planned and made steps of a demo training folder (its ``plan.json``): ``{"planned": the
    timing run's estimate, "made": steps done, "expected": the last re-planned estimate or None,
    "status"}``, or None where the folder has no plan. The report and ``sempose info`` both
    print these numbers."""
    path = Path(train_dir) / "plan.json"
    if not path.is_file():
        return None
    try:
        plan = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if not isinstance(plan, dict) or "iterations" not in plan:
        return None
    replans = plan.get("replans") or []
    return {
        "planned": int(plan["iterations"]),
        "made": int(plan["step"]) if plan.get("step") is not None else None,
        "expected": int(replans[-1]["expected_steps"]) if replans else None,
        "status": plan.get("status"),
    }
