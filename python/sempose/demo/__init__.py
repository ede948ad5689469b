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
3. **train** — ``sempose-r18-cpu`` with :data:`TRAIN_CONFIG` (+ ``overrides``). A short
   **timing run** (``<out>/train_probe``: a few steps and one validation; with ``schedule.threads:
   null`` its steps also choose the torch thread count, see :mod:`sempose.train.threads`)
   estimates the steps that fit after stages 1–2 and before the time kept for stages 4–6: the
   **planned** steps (``plan.json``; the trainer's step bound is a multiple of them). The run
   then **re-plans** after every step (:class:`~sempose.demo.planning.Pacer`): from the slowest
   of the last steps and the last validation's time (the machine's current speed at the same
   work as prediction and evaluation) it stops when the rest of the chain would no longer fit
   the budget, spaces the validations evenly over the run and drives the learning rate, which
   follows the trainer's OneCycle shape as a function of the run's progress
   (:func:`wall_clock_scheduler`; the trainer's own OneCycle is replaced). The validations draw
   the learning curve only (a ``minutes`` entry is added to each record) on a **held-out
   training scene**: the last ``train_pbr`` scene, removed from training (scenes of
   :func:`~sempose.demo.config.scene_size` images; a training split of one scene falls back to
   the first test images, and the report says so); the evaluated weights are the final ones
   (``latest.pt``), not a selection. The load of the machine is sampled throughout
   (:mod:`sempose.demo.load`), and the report says when it was busy: steps planned vs made,
   what share of the cores other processes took.
4. **predict** — the final checkpoint on every test image: BOP CSV, JSON, overlays
   (``<out>/predict``).
5. **evaluate** — :class:`sempose.evaluation.Evaluator` on the test split (``<out>/eval``:
   ``metrics.json``, accuracy–threshold curves).
6. **report** — ``<out>/report.md`` and ``<out>/report.html`` (:mod:`sempose.demo.report`).

The code: :mod:`sempose.demo.config` (settings), :mod:`sempose.demo.planning` (timing run, step
plan, re-planning, wall-clock schedule), :mod:`sempose.demo.load` (the machine's load),
:mod:`sempose.demo.stages` (the stages) and :mod:`sempose.demo.run` (:func:`run_demo` and the
report).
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
from sempose.demo.planning import (
    PLAN_FILL,
    WALL_CLOCK_SLACK,
    Pacer,
    plan_steps,
    probe_timing,
    step_counts,
    wall_clock_scheduler,
)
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
    "Pacer",
    "evaluate",
    "make_data",
    "object_ids",
    "plan_steps",
    "predict",
    "probe_timing",
    "run_demo",
    "step_counts",
    "synth_settings",
    "train",
    "train_config_dict",
    "wall_clock_scheduler",
]
