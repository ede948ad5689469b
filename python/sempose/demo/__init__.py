"""The whole SEMPose chain on the embedded synthetic default, within a wall-clock budget
(``sempose demo`` / ``make demo``), usable from Python::

    from sempose.demo import DemoConfig, run_demo
    result = run_demo(DemoConfig(out="runs/demo", minutes=15))
    print(result.table); result.metrics["overall"]["add_or_adds_recall_0.1d"]

Stages (each is skipped on a rerun when its outputs are there and were made with the same
settings; ``<out>/demo_state.json`` records what was done and how long it took):

1. **data** — ``sempose synth`` into ``<out>/data`` (or ``data_root``): ``train_pbr`` and a
   held-out ``test`` split (the generator draws the two splits from disjoint random streams of the
   seed, so no test image is a training image). Reused when ``<root>/demo_synth.json`` matches.
2. **visibility cache** — ``sempose preprocess`` of ``train_pbr`` (``visible_mbd`` maps; scenes
   with a valid cache are skipped).
3. **train** — ``sempose-r18-cpu`` with :data:`TRAIN_CONFIG` (+ ``overrides``). The time left
   after stages 1–2, minus a reserve for stages 4–6, is the training budget, and training is
   scheduled by wall clock: the learning rate follows the trainer's OneCycle shape as a function
   of the elapsed time (:func:`wall_clock_scheduler`; the trainer's own OneCycle is replaced), and
   ``schedule.time_limit_min`` stops the run at the budget, when the rate has decayed. A short
   **timing run** (``<out>/train_probe``: a few steps and one validation) estimates the steps
   that fit (the trainer's step bound is a multiple of it) and spaces the validations.
   Validation (every ``planned/val_points`` steps) runs on a fixed
   subset of the test split and only draws the learning curve (a ``minutes`` entry is added to
   each record): the evaluated weights are the final ones (``latest.pt``), not a selection.
4. **predict** — the final checkpoint on every test image: BOP CSV, JSON, overlays
   (``<out>/predict``).
5. **evaluate** — :class:`sempose.evaluation.Evaluator` on the test split (``<out>/eval``:
   ``metrics.json``, accuracy–threshold curves).
6. **report** — ``<out>/report.md`` and ``<out>/report.html`` (:mod:`sempose.demo.report`).

The code: :mod:`sempose.demo.config` (settings), :mod:`sempose.demo.planning` (timing run, step
plan, wall-clock schedule), :mod:`sempose.demo.stages` (the stages) and :mod:`sempose.demo.run`
(:func:`run_demo` and the report).
"""

from sempose.demo.config import (
    DEMO_HEIGHT,
    DEMO_INPUT,
    DEMO_K,
    DEMO_OBJECTS,
    DEMO_WIDTH,
    TRAIN_CONFIG,
    DemoConfig,
    DemoResult,
    object_ids,
    synth_settings,
    train_config_dict,
)
from sempose.demo.planning import PLAN_FILL, WALL_CLOCK_SLACK, plan_steps, probe_timing, wall_clock_scheduler
from sempose.demo.run import run_demo
from sempose.demo.stages import evaluate, make_data, predict, train

__all__ = [
    "DEMO_HEIGHT",
    "DEMO_INPUT",
    "DEMO_K",
    "DEMO_OBJECTS",
    "DEMO_WIDTH",
    "PLAN_FILL",
    "TRAIN_CONFIG",
    "WALL_CLOCK_SLACK",
    "DemoConfig",
    "DemoResult",
    "evaluate",
    "make_data",
    "object_ids",
    "plan_steps",
    "predict",
    "probe_timing",
    "run_demo",
    "synth_settings",
    "train",
    "train_config_dict",
    "wall_clock_scheduler",
]
