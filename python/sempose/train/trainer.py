"""The training loop: AdamW + OneCycle + gradient clipping, AMP, DDP, exact resume.

:class:`Trainer` is model-agnostic: it is given a module, a dataset, a collate function, a
``sampler`` (:class:`sempose.data.dataset.ResumableSampler`: the data order is a function of
``(seed, epoch)`` and can start mid-epoch) and a ``step_fn(model, batch, device) -> dict`` whose
``"loss"`` entry is the scalar to minimise (other entries are logged). :func:`sempose_step` is the
step of the SEMPose network.

- **Schedule**: ``schedule.iterations`` optimizer steps, or ``schedule.epochs`` × batches per
  epoch (``drop_last``). OneCycle with linear warm-up over ``optim.warmup_frac`` of the steps from
  ``lr/div_factor`` to ``lr``, then linear decay to ``lr/div_factor/final_div_factor``; momentum
  is not cycled (AdamW betas stay as configured). Gradients are clipped at L2 norm
  ``optim.clip_grad_norm`` (after unscaling under fp16).
- **Devices**: CUDA (AMP bf16 or fp16 with a GradScaler, channels_last) or CPU (fp32, or bf16
  autocast with ``schedule.amp: bf16`` on CPUs with native bf16: AMX / AVX512-BF16); the device,
  AMP and DDP probes live in :mod:`sempose.device`, the figure in :mod:`sempose.train.plots`.
- **CPU threads**: ``schedule.threads`` fixes torch's thread count; null (one process) measures
  it: the first steps alternate all threads and one, the faster stays, and a drift of the step
  time times them again (:mod:`sempose.train.threads`). Loader workers are spawned with one
  thread each (OpenMP, OpenCV, rayon) and passive OpenMP waiting.
- **Compilation**: ``schedule.compile`` (:func:`resolve_compile`) wraps the training forward in
  ``torch.compile``; validation, checkpoints and export use the eager module.
- **DDP**: when launched by ``torchrun`` (``WORLD_SIZE > 1``) the process group is gloo on CPU,
  NCCL on CUDA; each rank reads its own shard of the sampler; rank 0 logs, validates and writes
  checkpoints.
- **Outputs** in ``out_dir``: ``metrics.jsonl`` (one JSON object per line: ``{"kind": "train" |
  "val" | "threads", "step", "epoch", ...}``), ``loss_curve.png``, ``latest.pt`` and ``best.pt``
  (atomic, ``torch.load(weights_only=True)``-safe; see :mod:`sempose.checkpoint`; ``best.pt``
  only where validation may select the model: not on a test split), ``tb/`` when TensorBoard is
  installed.
- **Exact resume**: checkpoints hold the model, optimizer, scheduler, scaler, python/numpy/torch RNG
  states and the position in the data order; with a fixed seed a resumed run produces the same
  loss sequence as an uninterrupted one (on the same device and thread count: fix
  ``schedule.threads`` for that, a measured count may differ between runs).
- **Ctrl-C** (or SIGTERM): the first signal finishes the current step, writes ``latest.pt`` and
  returns with ``status="interrupted"``; a second Ctrl-C (after 3 s) raises ``KeyboardInterrupt``.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import sys
import time
from collections.abc import Callable, Generator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, Dataset

from sempose import atomic
from sempose import checkpoint as ckpt_io
from sempose.device import (
    convert_sync_batchnorm,
    current_dist,
    device_name,
    resolve_amp,
    resolve_device,
    unwrap,
)
from sempose.errors import ConfigError, DatasetError, InvalidInputError
from sempose.train.batch import PackedBatch, check_targets, pack_batch, to_device
from sempose.train.config import TrainConfig, config_to_dict, is_test_split
from sempose.train.plots import plot_curves
from sempose.train.threads import ThreadChooser, max_threads, worker_env

StepFn = Callable[[nn.Module, Any, torch.device], Mapping[str, torch.Tensor]]
ValidateFn = Callable[[nn.Module, int], Mapping[str, float]]

#: Train-config keys that must match for --resume (they define the optimisation trajectory).
RESUME_KEYS = (
    "optim",
    "schedule.epochs",
    "schedule.iterations",
    "schedule.batch_size",
    "schedule.seed",
    "data.epoch_size",
)


#: The projection of the run's wall time skips this many steps (CUDA/cuDNN warm-up, loader start)
#: and then times this many (data loading, step, logging and checkpoints included).
PROJECTION_SKIP = 5
PROJECTION_STEPS = 20


def project_wall_time(
    s_per_step: float, step: int, total_steps: int, device: torch.device, validation_s: float = 0.0
) -> dict[str, Any]:
    """Projected wall time of a run: ``total_steps`` at ``s_per_step`` (plus ``validation_s``),
    and what remains after ``step``; ``text`` is the line ``sempose train`` prints."""
    total_h = (total_steps * s_per_step + validation_s) / 3600.0
    left_h = (max(total_steps - step, 0) * s_per_step + validation_s) / 3600.0
    text = (
        f"{s_per_step:.3f} s/step measured on {device_name(device)} -> {total_steps} steps take "
        f"about {total_h:.1f} h ({left_h:.1f} h from step {step}; validations not included)"
    )
    return {"s_per_step": s_per_step, "total_h": total_h, "remaining_h": left_h, "text": text}


# ---------------------------------------------------------------------------------------------
# torch.compile


def resolve_compile(setting: bool | str, device: torch.device) -> bool:
    """``schedule.compile``: true / false, or ``auto`` = off. Measured on the demo recipe
    (docs/performance.md, "Where a CPU training step goes"): on the CPU inductor takes over 10
    minutes (2 cores) to compile the forward and backward of ``sempose-r18-cpu``, and the
    compiled step was slower, not faster (its convolutions are oneDNN calls either way), so it
    never pays there; on CUDA it has not been measured, so ``auto`` leaves it off there too."""
    if isinstance(setting, bool):
        return setting
    if setting != "auto":
        raise ConfigError(f"config key 'schedule.compile' must be true, false or auto, got {setting!r}")
    return False


#: torch.compile's backend for the training step (tests swap in "aot_eager": the same graph
#: capture and autograd split without inductor's minutes of C++ compilation)
COMPILE_BACKEND = "inductor"


def compile_for_training(model: nn.Module, backend: str | None = None) -> nn.Module:
    """``torch.compile`` (inductor) of the training module's forward, static shapes (one input
    size throughout); the wrapper shares the parameters, and its state-dict keys (prefixed
    ``_orig_mod.``) are never saved: checkpoints come from the eager module. Under DDP the DDP
    module is compiled (graph breaks at the gradient buckets). The loss stays eager: it reads
    the number of positives on the host."""
    compiled: Any = torch.compile(model, backend=backend or COMPILE_BACKEND, dynamic=False)
    compiled._sempose_channels_last = getattr(model, "_sempose_channels_last", False)
    return compiled


def _inner(model: nn.Module) -> nn.Module:
    """The module inside a ``torch.compile`` wrapper (or ``model``)."""
    return getattr(model, "_orig_mod", model)


# ---------------------------------------------------------------------------------------------
# the SEMPose step


def sempose_step(model: nn.Module, batch: Any, device: torch.device) -> dict[str, torch.Tensor]:
    """Forward + loss of :class:`sempose.model.SEMPoseNet` on a batch: a
    :class:`sempose.train.batch.PackedBatch` (:func:`~sempose.train.batch.collate_packed`, what
    the trainer's loader gives) or a :func:`sempose.data.dataset.collate` dict (``images`` uint8
    ``(B, 3, H, W)``, ``K (B, 3, 3)``, ``targets`` a list of per-image dicts), packed here.

    Host synchronisations: none here but the anchor-point check, once per input shape (the
    loss adds one); the integer targets are range-checked on the host before the copy. Under
    DDP the loss is normalised by the positives averaged over the ranks."""
    inner = _inner(model)  # through torch.compile's wrapper
    net: Any = unwrap(inner)  # the SEMPose network (compute_loss is not nn.Module's)
    packed = batch if isinstance(batch, PackedBatch) else pack_batch(batch, pin=device.type == "cuda")
    num_classes = getattr(getattr(net, "cfg", None), "num_classes", None)
    if num_classes is not None:
        check_targets(packed, int(num_classes))
    images, K, targets, points = to_device(packed, device)
    fmt = torch.channels_last if getattr(model, "_sempose_channels_last", False) else torch.contiguous_format
    images = images.to(dtype=torch.float32).div_(255.0).contiguous(memory_format=fmt)
    shape = (int(images.shape[-2]), int(images.shape[-1]))
    checked: set[tuple[int, int]] = net.__dict__.setdefault("_sempose_points_checked", set())
    if points and shape not in checked and targets:
        targets[0] = {**targets[0], **points}  # equal across the batch (pack_batch checks)
    outputs = model(images)
    with torch.autocast(device_type=device.type, enabled=False):
        outputs = {k: (v.float() if torch.is_floating_point(v) else v) for k, v in outputs.items()}
        # under DDP: the positives averaged over the ranks normalise the loss
        ddp = {"reduce_positives": True} if isinstance(inner, nn.parallel.DistributedDataParallel) else {}
        losses = dict(net.compute_loss(outputs, targets, K, **ddp))
    if points:
        checked.add(shape)
    return losses


# ---------------------------------------------------------------------------------------------


@dataclass
class TrainResult:
    status: str  # finished | interrupted | time_limit
    step: int
    total_steps: int
    losses: list[float] = field(default_factory=list)  # total loss of every step run by this call
    best_metric: float | None = None
    out_dir: Path | None = None


class _Interrupt:
    """SIGINT/SIGTERM → a flag; a second SIGINT more than ``grace_s`` later → KeyboardInterrupt.

    The grace period matters under torchrun: a terminal Ctrl-C reaches the workers directly and
    again through the launcher, and the second copy must not abort the checkpoint. Main thread
    only (elsewhere this is a no-op)."""

    def __init__(self, grace_s: float = 3.0) -> None:
        self.flag = False
        self.grace_s = grace_s
        self._first = 0.0
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _Interrupt:
        import threading

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def _handler(self, signum: int, frame: Any) -> None:
        now = time.monotonic()
        if self.flag:
            if signum == signal.SIGINT and now - self._first > self.grace_s:
                raise KeyboardInterrupt
            return
        self.flag, self._first = True, now
        print(
            f"\nsempose train: {signal.Signals(signum).name} received, finishing the step and writing "
            "latest.pt (Ctrl-C again to abort)",
            file=sys.stderr,
            flush=True,
        )

    def __exit__(self, *exc: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def _worker_message(exc: BaseException) -> str:
    """The original message of an error re-raised by a DataLoader ("Caught X in DataLoader
    worker process N. Original Traceback ... X: message"), or the message itself."""
    msg = str(exc)
    marker = f"{type(exc).__name__}: "
    if "DataLoader worker" not in msg or marker not in msg:
        return msg
    return msg.rsplit(marker, 1)[1].strip()


def _worker_init(_: int) -> None:
    # Workers leave Ctrl-C to the main process (which checkpoints) and use one thread each (their
    # environment, sempose.train.threads.WORKER_ENV, bounds the libraries that read it at load).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:  # pragma: no cover
        pass


class Trainer:
    """Runs the training described by ``cfg`` (see the module docstring).

    Args:
        cfg: the training config (stored in checkpoints).
        model: the network (on CPU; moved to the device here).
        dataset: training dataset; ``sampler`` yields its keys.
        sampler: a :class:`sempose.data.dataset.ResumableSampler` (``set_epoch``, ``set_start``,
            ``num_samples`` per rank).
        collate_fn: batch collation.
        step_fn: see :data:`StepFn`.
        out_dir: output folder.
        model_config: the network's config dict (stored; checked on resume).
        validate_fn: optional ``(model, step) -> metrics``; ``cfg.data.val.metric`` picks the
            value for ``best.pt`` (higher is better).
        extra: extra JSON-serialisable entries stored in checkpoints (e.g. ``obj_ids``).
    """

    def __init__(
        self,
        cfg: TrainConfig,
        model: nn.Module,
        dataset: Dataset,
        sampler: Any,
        collate_fn: Callable[[list[Any]], Any],
        step_fn: StepFn,
        out_dir: str | Path,
        model_config: Mapping[str, Any] | None = None,
        validate_fn: ValidateFn | None = None,
        extra: Mapping[str, Any] | None = None,
        progress: bool = True,
    ) -> None:
        self.cfg = cfg
        self.cfg_dict = config_to_dict(cfg)
        self.model_config = dict(model_config or {})
        self.extra = dict(extra or {})
        self.out_dir = Path(out_dir)
        self._fit_start: float | None = None
        self.dist = current_dist()
        sc = cfg.schedule
        self.device = resolve_device(sc.device, self.dist.local_rank)
        #: ``schedule.threads: null`` on the CPU (one process): the count chosen by measurement
        #: (:mod:`sempose.train.threads`); None where the count is fixed
        self.thread_chooser: ThreadChooser | None = None
        if self.device.type == "cpu":
            if sc.threads:
                torch.set_num_threads(sc.threads)
            elif not self.dist.enabled and max_threads() > 1:
                self.thread_chooser = ThreadChooser((max_threads(), 1), torch.set_num_threads)
        #: called after every optimizer step with ``(trainer, wall seconds of the step)``: data wait,
        #: forward, backward, update and logging, not validation or checkpoints (the demo's pacing)
        self.step_hooks: list[Callable[[Trainer, float], None]] = []
        self._stop_requested = False
        self._validation_requested = False
        self.amp_dtype = resolve_amp(sc.amp, self.device)
        self.channels_last = bool(sc.channels_last and self.device.type == "cuda")
        if self.device.type == "cuda":
            # one input size throughout: cuDNN picks its fastest kernels once, in the first steps
            torch.backends.cudnn.benchmark = True
        model = model.to(self.device)
        if self.channels_last:
            model = model.to(memory_format=torch.channels_last)
        model._sempose_channels_last = self.channels_last  # type: ignore[assignment]
        self.model = model
        self.train_model: nn.Module = model
        if self.dist.enabled:
            model = convert_sync_batchnorm(model, self.device, sc.sync_bn)
            model._sempose_channels_last = self.channels_last  # type: ignore[assignment]
            self.model = model
            self.train_model = nn.parallel.DistributedDataParallel(
                model,
                device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=sc.ddp_find_unused,
            )
            self.train_model._sempose_channels_last = self.channels_last  # type: ignore[assignment]
        #: torch.compile of the training forward (schedule.compile); self.model stays the eager
        #: module, used by validation, checkpoints and export
        self.compiled = resolve_compile(sc.compile, self.device)
        if self.compiled:
            self.train_model = compile_for_training(self.train_model)
        self.dataset = dataset
        self.sampler = sampler
        self.collate_fn = collate_fn
        self.step_fn = step_fn
        self.validate_fn = validate_fn
        self.progress = progress and self.dist.is_main
        # best.pt: never selected on a test split (data.val.select_best, auto = not a test split)
        v = cfg.data.val
        self.select_best = (
            bool(v.select_best) if v.select_best is not None else not (v.split and is_test_split(v.split))
        )

        self.batches_per_epoch = sampler.num_samples // sc.batch_size
        if self.batches_per_epoch <= 0:
            raise ConfigError(
                f"config key 'schedule.batch_size' ({sc.batch_size}) is larger than the samples per "
                f"epoch and process ({sampler.num_samples})"
            )
        self.total_steps = sc.iterations if sc.iterations is not None else sc.epochs * self.batches_per_epoch

        o = cfg.optim
        # frozen parameters (frozen backbone stages) stay out of the optimiser: no weight decay
        # moves them, and AdamW keeps no state for them
        self.optimizer = torch.optim.AdamW(
            [p for p in model.parameters() if p.requires_grad],
            lr=o.lr,
            betas=(o.betas[0], o.betas[1]),
            eps=o.eps,
            weight_decay=o.weight_decay,
            # one fused kernel over all parameters: on 2 CPU cores the per-tensor loop of the default
            # implementation costs ~4x as much (45 vs 11 ms for sempose-r18-cpu)
            fused=self.device.type in ("cpu", "cuda"),
        )
        self.scheduler = torch.optim.lr_scheduler.OneCycleLR(
            self.optimizer,
            max_lr=o.lr,
            total_steps=self.total_steps,
            pct_start=o.warmup_frac,
            anneal_strategy="linear",
            cycle_momentum=False,
            div_factor=o.div_factor,
            final_div_factor=o.final_div_factor,
        )
        # fp16 only (bf16 has fp32's range); on the device's own type so the logic also runs on the CPU
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=self.amp_dtype == torch.float16)
        self.step = 0
        self.epoch = 0
        self.batch_in_epoch = 0
        self.best_metric: float | None = None
        self.last_metrics: dict[str, Any] = {}
        self._history: list[dict[str, Any]] = []
        self._tb: Any = None
        #: after the first PROJECTION_SKIP + PROJECTION_STEPS steps: :func:`project_wall_time`
        self.projection: dict[str, Any] | None = None

    def request_stop(self) -> None:
        """Ends :meth:`fit` before the next step as the time limit does (``status="time_limit"``:
        a last validation, ``latest.pt``); for a step hook that keeps its own clock."""
        self._stop_requested = True

    def request_validation(self) -> None:
        """Validates after the current step (besides ``schedule.val_every``); for a step hook."""
        self._validation_requested = True

    # -- checkpoints --------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        return {
            "format": ckpt_io.FORMAT,
            "version": ckpt_io.VERSION,
            "config": self.cfg_dict,
            "model_config": self.model_config,
            **self.extra,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict() if self.scaler.is_enabled() else None,
            "step": self.step,
            "epoch": self.epoch,
            "batch_in_epoch": self.batch_in_epoch,
            "total_steps": self.total_steps,
            "world_size": self.dist.world_size,
            "rng": ckpt_io.rng_state(),
            "best_metric": self.best_metric,
            "metrics": dict(self.last_metrics),
        }

    def save(self, name: str = "latest.pt") -> Path:
        path = self.out_dir / name
        if self.dist.is_main:
            ckpt_io.save_atomic(self.state_dict(), path)
        return path

    def resume(self, path: str | Path) -> None:
        """Restores everything from a checkpoint written by :meth:`save` (same config required)."""
        ck = ckpt_io.load(path)
        if self.dist.is_main:
            ckpt_io.remove_orphans(Path(path).parent)  # .tmp files of a killed save
        ckpt_io.check_same_config(ck.get("model_config", {}), self.model_config, "model config", path)
        for key in self.extra:
            if ck.get(key) != self.extra[key]:
                raise ConfigError(f"checkpoint {path} was written with another '{key}': {ck.get(key)}")
        saved, cur = ck.get("config", {}), self.cfg_dict
        for dotted in RESUME_KEYS:
            a: Any = saved
            b: Any = cur
            for part in dotted.split("."):
                a = a.get(part) if isinstance(a, dict) else None
                b = b.get(part) if isinstance(b, dict) else None
            ckpt_io.check_same_config({dotted: a}, {dotted: b}, "training config", path)
        # the restored OneCycle schedule and data position are in steps of this run's size: a
        # changed epoch (data.epoch_size, or the counted dataset), batch or process count would
        # silently stretch or cut the schedule and skip or repeat data
        saved_world = int(ck.get("world_size", 1))
        if saved_world != self.dist.world_size:
            raise ConfigError(
                f"checkpoint {path} was written by {saved_world} process(es), this run has "
                f"{self.dist.world_size}: the steps, the learning-rate schedule and the data order would "
                "not continue; resume with the same torchrun --nproc_per_node"
            )
        if "total_steps" in ck and int(ck["total_steps"]) != self.total_steps:
            raise ConfigError(
                f"checkpoint {path} was written for {int(ck['total_steps'])} steps, this run has "
                f"{self.total_steps} ({self.batches_per_epoch} batches per epoch): the training set's "
                "size (data.epoch_size or the dataset) changed; resume with the same data"
            )
        try:
            self.model.load_state_dict(ck["model"])
        except RuntimeError as exc:
            raise ConfigError(f"checkpoint {path} does not fit this model: {exc}") from exc
        self.optimizer.load_state_dict(ck["optimizer"])
        self.scheduler.load_state_dict(ck["scheduler"])
        if ck.get("scaler") is not None and self.scaler.is_enabled():
            self.scaler.load_state_dict(ck["scaler"])
        self.step, self.epoch = int(ck["step"]), int(ck["epoch"])
        self.batch_in_epoch = int(ck["batch_in_epoch"])
        self.best_metric = ck.get("best_metric")
        ckpt_io.set_rng_state(ck["rng"])
        # keep the log consistent with the restored state
        log = self.out_dir / "metrics.jsonl"
        if self.dist.is_main and log.is_file():
            kept = []
            for line in log.read_text().splitlines():
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if int(rec.get("step", 0)) <= self.step:
                    kept.append(line)
                    self._history.append(rec)
            atomic.write_text(log, "".join(k + "\n" for k in kept))

    # -- logging ------------------------------------------------------------------------------

    def _log(self, record: dict[str, Any]) -> None:
        if not self.dist.is_main:
            return
        self._history.append(record)
        with open(self.out_dir / "metrics.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")
        if self._tb is not None:
            for k, v in record.items():
                if isinstance(v, int | float) and k not in ("step", "epoch"):
                    self._tb.add_scalar(f"{record['kind']}/{k}", v, record["step"])

    def _open_tensorboard(self) -> None:
        if not self.dist.is_main:
            return
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # TensorBoard is optional
            return
        self._tb = SummaryWriter(str(self.out_dir / "tb"))

    def plot(self) -> None:
        """Writes ``loss_curve.png`` (train loss, and the validation metric when present)."""
        if self.dist.is_main:
            plot_curves(self._history, self.out_dir / "loss_curve.png", self.cfg.data.val.metric)

    # -- loop ---------------------------------------------------------------------------------

    def _loader(self) -> DataLoader:
        sc = self.cfg.schedule
        nw = max(0, int(self.cfg.data.num_workers))
        return DataLoader(
            self.dataset,
            batch_size=sc.batch_size,
            sampler=self.sampler,
            num_workers=nw,
            collate_fn=self.collate_fn,
            drop_last=True,
            # a worker that dies or hangs ends the run with an error instead of a silent wait
            timeout=float(self.cfg.data.loader_timeout_s) if nw > 0 else 0.0,
            pin_memory=self.device.type == "cuda",
            worker_init_fn=_worker_init if nw > 0 else None,
            # own generator: creating an iterator must not consume the global torch RNG (resume)
            generator=torch.Generator().manual_seed(sc.seed),
            # Workers are spawned once (not forked per epoch): forking after the main process has
            # started Rust (rayon) / OpenMP threads, e.g. for validation, can deadlock the child.
            multiprocessing_context="spawn" if nw > 0 else None,
            persistent_workers=nw > 0,
            prefetch_factor=2 if nw > 0 else None,
        )

    def _batches(self) -> Generator[Any, None, None]:
        """Batches from the current position (epoch, batch_in_epoch) on, forever."""
        loader = self._loader()
        bs = self.cfg.schedule.batch_size
        while True:
            self.sampler.set_epoch(self.epoch)
            self.sampler.set_start(self.batch_in_epoch * bs)
            try:
                # the (persistent) workers are spawned here, with one thread each
                with worker_env(loader.num_workers > 0):
                    batches = iter(loader)
                yield from batches
            except InvalidInputError as exc:
                # from a worker, torch re-raises the error with its whole traceback as the message:
                # keep the message (which names the file, scene, image and object)
                raise type(exc)(_worker_message(exc)) from None
            except RuntimeError as exc:
                if "timed out" not in str(exc):
                    raise
                raise DatasetError(
                    f"no batch from the data loader workers within data.loader_timeout_s = "
                    f"{self.cfg.data.loader_timeout_s:g} s: a worker hung or died ({exc})"
                ) from None
            self.epoch += 1
            self.batch_in_epoch = 0

    def _any_flags(self, *flags: bool) -> tuple[bool, ...]:
        """Each flag, true where it is true on any rank (one all-reduce under DDP)."""
        if not self.dist.enabled:
            return flags
        t = torch.tensor([1.0 if f else 0.0 for f in flags], device=self.device)
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
        return tuple(v > 0 for v in t.tolist())

    def validate(self) -> dict[str, Any]:
        if self.validate_fn is None:
            return {}
        metrics: dict[str, Any] = {}
        if self.dist.is_main:
            was_training = self.model.training
            self.model.eval()
            with torch.no_grad():  # validation runs in float32 (exact decoding)
                metrics = dict(self.validate_fn(self.model, self.step))
            self.model.train(was_training)
            rec: dict[str, Any] = {"kind": "val", "step": self.step, "epoch": self.epoch}
            if self._fit_start is not None:  # wall minutes since this fit() began (a learning curve in time)
                rec["elapsed_min"] = round((time.time() - self._fit_start) / 60.0, 3)
            self._log({**rec, **metrics})
            key = self.cfg.data.val.metric
            value = metrics.get(key)
            if isinstance(value, int | float) and math.isfinite(value):
                self.last_metrics = metrics
                if self.select_best and (self.best_metric is None or value > self.best_metric):
                    self.best_metric = float(value)
                    self.save("best.pt")
            self.plot()
        if self.dist.enabled:
            dist.barrier()
        return metrics

    def _autocast(self) -> contextlib.AbstractContextManager[Any]:
        if self.amp_dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=self.amp_dtype)

    def fit(self, resume: str | Path | None = None) -> TrainResult:
        """Trains until ``total_steps`` (or Ctrl-C / the time limit); returns a :class:`TrainResult`."""
        if self.dist.is_main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        if resume is not None:
            self.resume(resume)
        elif self.dist.is_main:
            atomic.write_text(self.out_dir / "metrics.jsonl", "")
        if self.dist.is_main:
            atomic.write_text(self.out_dir / "config.json", json.dumps(self.cfg_dict, indent=2) + "\n")
        self._open_tensorboard()
        sc = self.cfg.schedule
        clip = self.cfg.optim.clip_grad_norm
        log_every = max(sc.log_every, 1)
        losses: list[float] = []
        window: dict[str, list[float]] = {}
        # per step, one device tensor [loss, its terms..., grad norm, finite]; read on the host in
        # one transfer at the logging interval (reading them every step would stall the device)
        pending: list[torch.Tensor] = []
        pending_keys: list[str] = []
        last_finite = True
        status = "finished"
        self._stop_requested = self._validation_requested = False
        t_start = time.time()
        self._fit_start = t_start
        t_log = time.time()
        t_proj: float | None = None
        imgs_since_log = 0
        self.model.train()
        params = [p for p in self.model.parameters() if p.requires_grad]
        # the fused AdamW kernel skips its update where found_inf is set: the finiteness of the
        # loss is decided on the device (the GradScaler does the same under fp16)
        skip_on_device = not self.scaler.is_enabled() and bool(self.optimizer.defaults.get("fused"))
        bar = None
        if self.progress:
            from tqdm.auto import tqdm

            bar = tqdm(
                total=self.total_steps, initial=self.step, desc="train", unit="step", dynamic_ncols=True
            )

        def flush() -> None:
            nonlocal last_finite
            if not pending:
                return
            rows = torch.stack(pending).tolist()  # the logging interval's one transfer
            pending.clear()
            for row in rows:
                losses.append(row[0])
                for k, v in zip(pending_keys, row, strict=True):
                    window.setdefault(k, []).append(v)
            last_finite = bool(rows[-1][-1] > 0.5)

        batches = self._batches()
        try:
            with _Interrupt() as interrupt:
                while self.step < self.total_steps:
                    # the stop flags: every step alone; under DDP agreed by all ranks (an
                    # all-reduce read on the host) once per logging interval
                    if not self.dist.enabled or self.step % log_every == 0:
                        over = self._stop_requested or (
                            sc.time_limit_min is not None and time.time() - t_start > 60.0 * sc.time_limit_min
                        )
                        stop_int, stop_time = self._any_flags(interrupt.flag, over)
                        if stop_int:
                            status = "interrupted"
                            break
                        if stop_time:
                            status = "time_limit"
                            break
                    t_step = time.perf_counter()
                    batch = next(batches)
                    self.optimizer.zero_grad(set_to_none=True)
                    with self._autocast():
                        out = self.step_fn(self.train_model, batch, self.device)
                    loss = out["loss"]
                    finite = torch.isfinite(loss.detach())
                    self.scaler.scale(loss).backward()
                    self.scaler.unscale_(self.optimizer)
                    gnorm = (
                        torch.nn.utils.clip_grad_norm_(params, clip)
                        if clip > 0
                        else torch.linalg.vector_norm(
                            torch.stack([p.grad.norm() for p in params if p.grad is not None])
                        )
                    )
                    if skip_on_device:
                        self.optimizer.found_inf = (~finite).to(torch.float32)  # type: ignore[attr-defined]
                    self.scaler.step(self.optimizer)
                    if skip_on_device:
                        del self.optimizer.found_inf  # type: ignore[attr-defined]
                    self.scaler.update()
                    lr = self.optimizer.param_groups[0]["lr"]
                    self.scheduler.step()
                    self.step += 1
                    self.batch_in_epoch += 1
                    scalars = {k: v.detach() for k, v in out.items() if torch.is_tensor(v) and v.numel() == 1}
                    pending_keys = ["loss", *(k for k in scalars if k != "loss"), "grad_norm", "finite"]
                    pending.append(
                        torch.stack(
                            [
                                scalars.get("loss", loss.detach()).reshape(()).float(),
                                *(scalars[k].reshape(()).float() for k in pending_keys[1:-2]),
                                gnorm.detach().reshape(()).float().to(finite.device),
                                finite.reshape(()).float(),
                            ]
                        )
                    )
                    run_steps = len(losses) + len(pending)
                    if run_steps in (PROJECTION_SKIP, PROJECTION_SKIP + PROJECTION_STEPS):
                        if self.device.type == "cuda":  # the queued work is part of the time
                            torch.cuda.synchronize(self.device)
                        if run_steps == PROJECTION_SKIP:
                            t_proj = time.time()
                        elif t_proj is not None:
                            self.projection = project_wall_time(
                                (time.time() - t_proj) / PROJECTION_STEPS,
                                self.step,
                                self.total_steps,
                                self.device,
                            )
                            if self.dist.is_main:
                                print(
                                    f"sempose train: {self.projection['text']}", file=sys.stderr, flush=True
                                )
                    imgs_since_log += sc.batch_size * self.dist.world_size
                    if bar is not None:
                        bar.update(1)
                    if self.step % log_every == 0 or self.step == self.total_steps:
                        flush()
                        now = time.time()
                        rec = {"kind": "train", "step": self.step, "epoch": self.epoch, "lr": lr}
                        rec.update({k: sum(v) / len(v) for k, v in window.items() if v and k != "finite"})
                        rec["images_per_s"] = imgs_since_log / max(now - t_log, 1e-9)
                        if self.projection is not None:
                            rec["projected_total_h"] = self.projection["total_h"]
                        rec["finite"] = last_finite
                        if self.device.type == "cpu":
                            rec["threads"] = torch.get_num_threads()
                        skipped = sum(1 for v in window.get("finite", []) if v < 0.5)
                        if skipped:
                            rec["skipped_steps"] = skipped  # non-finite loss: no update
                        self._log(rec)
                        if bar is not None:
                            bar.set_postfix(loss=f"{losses[-1]:.4f}", lr=f"{lr:.2e}", refresh=False)
                        window.clear()
                        t_log, imgs_since_log = now, 0
                    step_s = time.perf_counter() - t_step
                    if self.thread_chooser is not None:
                        decided = self.thread_chooser.after_step(step_s)
                        if decided is not None:
                            self._log({**decided, "step": self.step, "epoch": self.epoch})
                    for hook in self.step_hooks:
                        hook(self, step_s)
                    last = self.step == self.total_steps
                    due = sc.val_every > 0 and self.step % sc.val_every == 0
                    if due or last or self._validation_requested:
                        self._validation_requested = False
                        self.validate()
                    if (sc.ckpt_every > 0 and self.step % sc.ckpt_every == 0) or last:
                        self.save("latest.pt")
                flush()
                if status == "time_limit":
                    self.validate()  # the curve gets its end point
                if status != "finished":
                    self.save("latest.pt")
        finally:
            flush()
            batches.close()  # shuts the loader workers down
            if bar is not None:
                bar.close()
            if self._tb is not None:
                self._tb.close()
            self.plot()
        return TrainResult(status, self.step, self.total_steps, losses, self.best_metric, self.out_dir)


__all__ = [
    "PROJECTION_SKIP",
    "PROJECTION_STEPS",
    "COMPILE_BACKEND",
    "TrainResult",
    "Trainer",
    "compile_for_training",
    "project_wall_time",
    "resolve_compile",
    "sempose_step",
]
