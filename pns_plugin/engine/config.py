"""``TrainConfig``: the optimisation settings of a run, validated, with the backbones' published presets."""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from pns_plugin.core.errors import ConfigError, InputTypeError
from pns_plugin.core.flags import flag

__all__ = ["TrainConfig", "SCHEDULERS", "SCHEDULE_UNITS", "LAFORMER_MILESTONES_FRAC", "RESUME_FREE_FIELDS",
           "resume_differences"]

#: ``TrainConfig.scheduler`` values.
SCHEDULERS = ("cosine", "multistep", "none")
#: ``TrainConfig.schedule_unit`` values: the schedule advances once per epoch or once per optimiser step.
SCHEDULE_UNITS = ("epoch", "step")
#: LAformer's published milestones (epochs 16, 32, 48 of 50) as fractions of the run.
LAFORMER_MILESTONES_FRAC = (0.32, 0.64, 0.96)
#: The ``TrainConfig`` fields a resumed run may change: they change no number the run computes (progress
#: bars, how often a mid-epoch checkpoint is written, how often the test split is scored on the side).
#: Every other field (the schedule, its length, the optimiser, clipping, batch and step counts, the
#: validation and selection rule, the seed, the device, the thread count and compilation, which change
#: float rounding) must equal the checkpoint's: see :func:`resume_differences`.
RESUME_FREE_FIELDS = ("progress", "checkpoint_every_steps", "eval_every")


def _finite(value: Any) -> bool:
    """A real number (not a bool), neither NaN nor infinite."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def resume_differences(stored: dict[str, Any], current: TrainConfig) -> list[str]:
    """``"field: <checkpoint> (checkpoint) vs <this run> (this run)"`` for every field outside
    :data:`RESUME_FREE_FIELDS` on which the checkpoint's stored ``train_config`` (a dict; a field it lacks
    has its default) and ``current`` differ."""
    defaults = TrainConfig().to_dict()
    ours = current.to_dict()
    out = []
    for name in ours:
        if name in RESUME_FREE_FIELDS:
            continue
        theirs = stored.get(name, defaults[name])
        mine = ours[name]
        if isinstance(theirs, (list, tuple)) and isinstance(mine, (list, tuple)):
            same = list(theirs) == list(mine)
        else:
            same = theirs == mine and type(theirs) is type(mine) or (
                _finite(theirs) and _finite(mine) and float(theirs) == float(mine))
        if not same:
            out.append(f"{name}: {theirs!r} (checkpoint) vs {mine!r} (this run)")
    return out


@dataclass
class TrainConfig:
    """Optimisation settings (defaults: GATraj's published run; :meth:`laformer` gives LAformer's).

    Validated on construction (a bad value is a ``ValueError`` naming the field). The published
    presets are :meth:`gatraj` and :meth:`laformer` (:meth:`preset` by backbone name); each takes
    keyword overrides.

    Args:
        epochs: number of epochs.
        lr: initial learning rate (Adam).
        eta_min: final learning rate of the cosine schedule.
        scheduler: ``"cosine"`` (T_max = the run's length), ``"multistep"`` or ``"none"``
            (:mod:`pns_plugin.engine.schedules` gives the formulas).
        milestones: epochs at which ``multistep`` multiplies the rate by ``gamma``.
        milestones_frac: the same as fractions of the run, in (0, 1), increasing (``round(f · N)``
            of the run's ``N`` epochs or steps; exclusive with ``milestones``). LAformer's published
            16/32/48 of 50 epochs are :data:`LAFORMER_MILESTONES_FRAC`.
        gamma: multistep factor.
        warmup_frac: linear warm-up over this fraction of the run, in [0, 1) (0 = none).
        schedule_unit: ``"epoch"`` (the schedule advances after each epoch; the published presets)
            or ``"step"`` (after each optimiser step, so a 1-3-epoch run decays smoothly too).
        weight_decay: Adam weight decay (L2 added to the gradient, torch's ``Adam``).
        clip: gradient-norm clip (``None`` = off).
        seed: seed of everything.
        device: ``"auto"`` (CUDA when present), ``"cpu"``, ``"cuda"``, ``"cuda:1"``...
        max_steps_per_epoch: cap on batches per epoch (short CPU budgets).
        eval_every: evaluate (the evaluation split, by default test) every this many epochs (0 = only
            after the last epoch). Not with ``val_every``: a validated run reads its test split once.
        val_every: evaluate the *validation* split every this many epochs and after the last one (0 =
            no validation); the best epoch on ``select_metric`` is saved as ``best.pt`` and it is the
            model the test split is evaluated with at the end.
        select_metric: the validation metric to minimise (``None``: ``minADE_<largest K>``).
        patience: stop when ``select_metric`` has not improved by a relative ``min_delta`` for this
            many validations in a row (0 = never stop early).
        min_delta: relative improvement that counts for ``patience`` (0.01 = 1 %).
        checkpoint_every_steps: also checkpoint every this many steps inside an epoch (0 = off).
        progress: tqdm progress bars.
        threads: torch intra-op threads (``None`` keeps torch's default). On a shared or
            oversubscribed CPU, 1 thread per process is often many times faster.
        batch_size: the preset's batch size (scenes or samples); the loader's batch size is
            ``DataSpec.batch_size``; this field is what the CLI puts there when none is given.
        compile: run the training step's forward and loss through ``torch.compile``.
    """

    # Field order is the order ``pns train`` commands are written in (pns_plugin.apps.train_flags).
    epochs: int = field(default=1000, metadata=flag("--epochs", "epochs (default: the preset's)", write="always",
                                                    preset=True))
    lr: float = field(default=5e-4, metadata=flag("--lr", "initial learning rate, Adam", write="always", preset=True))
    eta_min: float = field(default=1e-5, metadata=flag("--eta-min", "final learning rate of the cosine schedule",
                                                       write="always", preset=True))
    scheduler: str = field(default="cosine", metadata=flag(
        "--scheduler", "cosine (to --eta-min over the run), multistep (times --gamma at each milestone) or none",
        choices=SCHEDULERS, write="always", preset=True))
    weight_decay: float = field(default=0.0, metadata=flag("--weight-decay", "Adam weight decay (L2)",
                                                           write="always"))
    seed: int = field(default=0, metadata=flag("--seed", "seed of everything", write="always"))
    device: str = field(default="auto", metadata=flag("--device", "auto (CUDA when present), cpu, cuda, cuda:1 ...",
                                                      write="always"))
    clip: float | None = field(default=1.0, metadata=flag(
        "--clip", "gradient-norm clip (0: off; default: the preset's)", write="always", preset=True, off=0))
    milestones: tuple[int, ...] = field(default=(), metadata=flag(
        "--milestones", "multistep milestones in epochs (LAformer preset: 16 32 48)", write="preset", preset=True,
        nargs="+", metavar="EPOCH"))
    milestones_frac: tuple[float, ...] = field(default=(), metadata=flag(
        "--milestones-frac", "multistep milestones as fractions of the run, e.g. 0.32 0.64 0.96 (LAformer's 16/32/48 "
        "of 50 epochs, scaled to any length); replaces the preset's epoch milestones", nargs="+",
        metavar="FRACTION"))
    gamma: float = field(default=0.3, metadata=flag("--gamma", "multistep factor (LAformer preset 0.3)",
                                                    write="preset", preset=True))
    warmup_frac: float = field(default=0.0, metadata=flag("--warmup-frac",
                                                          "linear warm-up over this fraction of the run"))
    schedule_unit: str = field(default="epoch", metadata=flag(
        "--schedule-unit", "advance the schedule after each epoch (the published presets) or each optimiser step",
        choices=SCHEDULE_UNITS))
    val_every: int = field(default=0, metadata=flag(
        "--val-every", "evaluate the val split every N epochs and after the last, keep best.pt (lowest "
        "--select-metric) and evaluate the test split with it at the end (0: no validation)"))
    select_metric: str | None = field(default=None, metadata=flag(
        "--select-metric", "validation metric to minimise (default minADE_<largest K>)", preset=True))
    patience: int = field(default=0, metadata=flag(
        "--patience", "stop after N validations without a relative improvement of --min-delta (0: never)"))
    min_delta: float = field(default=0.0, metadata=flag("--min-delta",
                                                        "relative improvement that resets --patience"))
    max_steps_per_epoch: int | None = field(default=None, metadata=flag("--max-steps-per-epoch",
                                                                        "cap on batches per epoch"))
    eval_every: int = field(default=0, metadata=flag(
        "--eval-every", "evaluate the test split every N epochs (0: at the end); not with --val-every"))
    checkpoint_every_steps: int = field(default=0, metadata=flag("--checkpoint-every-steps",
                                                                 "also checkpoint every N steps inside an epoch"))
    threads: int | None = field(default=None, metadata=flag("--threads",
                                                            "torch intra-op threads (default: torch's choice)"))
    compile: bool = field(default=False, metadata=flag("--compile",
                                                       "torch.compile the training step's forward and loss"))
    progress: bool = field(default=True, metadata=flag("--no-progress", "no tqdm progress bars", negate=True))
    batch_size: int = 32  # the preset's; the loader's is DataSpec.batch_size, which --batch-size sets (and this)

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> ConfigError:
            return ConfigError(f"TrainConfig.{name} must be {expected}, got {getattr(self, name)!r}")

        if int(self.epochs) < 1:
            raise bad("epochs", "an integer >= 1")
        if not _finite(self.lr) or not self.lr > 0:
            raise bad("lr", "a finite number > 0")
        if not _finite(self.eta_min) or self.eta_min < 0:
            raise bad("eta_min", "a finite number >= 0")
        if self.scheduler not in SCHEDULERS:
            raise bad("scheduler", f"one of {SCHEDULERS}")
        self.milestones = tuple(int(m) for m in self.milestones)
        if any(m < 1 for m in self.milestones) or list(self.milestones) != sorted(self.milestones):
            raise bad("milestones", "increasing epochs >= 1")
        self.milestones_frac = tuple(float(f) for f in self.milestones_frac)
        fracs = self.milestones_frac
        if any(not 0 < f < 1 for f in fracs) or any(a >= b for a, b in zip(fracs, fracs[1:])):
            raise bad("milestones_frac", "increasing fractions of the run in (0, 1)")
        if fracs and self.milestones:
            raise ConfigError(f"TrainConfig: give milestones (epochs) or milestones_frac (fractions of the run), "
                              f"not both; got {self.milestones} and {fracs}")
        if fracs and self.scheduler != "multistep":
            raise ConfigError(f"TrainConfig.milestones_frac applies to scheduler='multistep', got {self.scheduler!r}")
        if not 0 < self.gamma <= 1:
            raise bad("gamma", "in (0, 1]")
        if not 0 <= self.warmup_frac < 1:
            raise bad("warmup_frac", "in [0, 1)")
        if self.schedule_unit not in SCHEDULE_UNITS:
            raise bad("schedule_unit", f"one of {SCHEDULE_UNITS}")
        if not _finite(self.weight_decay) or self.weight_decay < 0:
            raise bad("weight_decay", "a finite number >= 0")
        if self.clip is not None and not (_finite(self.clip) and self.clip > 0):
            raise bad("clip", "a finite number > 0 or None")
        if isinstance(self.seed, bool) or not isinstance(self.seed, numbers.Integral) or self.seed < 0:
            raise bad("seed", "an integer >= 0")
        if self.max_steps_per_epoch is not None and int(self.max_steps_per_epoch) < 1:
            raise bad("max_steps_per_epoch", "an integer >= 1 or None")
        if int(self.eval_every) < 0:
            raise bad("eval_every", ">= 0")
        if int(self.val_every) < 0:
            raise bad("val_every", ">= 0")
        if self.val_every and self.eval_every:
            raise ConfigError("TrainConfig: eval_every (test-split curve) and val_every (validation) exclude each "
                              "other: a validated run reads its test split once, at the end, with the selected model")
        if self.select_metric is not None and not (isinstance(self.select_metric, str) and self.select_metric):
            raise bad("select_metric", "a metric name such as 'minADE_10', or None")
        if int(self.patience) < 0:
            raise bad("patience", ">= 0")
        if self.patience and not self.val_every:
            raise ConfigError("TrainConfig.patience needs val_every > 0 (the plateau rule reads the validation curve)")
        if not 0 <= self.min_delta < 1:
            raise bad("min_delta", "a relative improvement in [0, 1)")
        if int(self.checkpoint_every_steps) < 0:
            raise bad("checkpoint_every_steps", ">= 0")
        if self.threads is not None and int(self.threads) < 1:
            raise bad("threads", "an integer >= 1 or None")
        if int(self.batch_size) < 1:
            raise bad("batch_size", "an integer >= 1")

    @classmethod
    def gatraj(cls, **overrides: Any) -> TrainConfig:
        """GATraj's published run: Adam 5e-4, cosine to 1e-5 over 1,000 epochs, clip 1, 32 scenes."""
        return cls(**{"lr": 5e-4, "eta_min": 1e-5, "clip": 1.0, "epochs": 1000, "batch_size": 32,
                      "scheduler": "cosine", **overrides})

    @classmethod
    def laformer(cls, **overrides: Any) -> TrainConfig:
        """LAformer's published run: Adam 1e-3, ×0.3 at epochs 16/32/48 of 50, no clip, batch 32."""
        return cls(**{"lr": 1e-3, "eta_min": 0.0, "clip": None, "epochs": 50, "batch_size": 32,
                      "scheduler": "multistep", "milestones": (16, 32, 48), "gamma": 0.3, **overrides})

    @classmethod
    def laformer_scaled(cls, **overrides: Any) -> TrainConfig:
        """LAformer's run with its milestones as fractions of the run (:data:`LAFORMER_MILESTONES_FRAC`):
        at the published 50 epochs the rate is the published one at every epoch; shorter runs decay
        at the same fractions (``pns train --milestones-frac 0.32 0.64 0.96``)."""
        return cls.laformer(**{"milestones": (), "milestones_frac": LAFORMER_MILESTONES_FRAC, **overrides})

    @classmethod
    def preset(cls, backbone: str, **overrides: Any) -> TrainConfig:
        """The published preset of ``backbone`` (``"gatraj"`` or ``"laformer"``) with ``overrides``."""
        presets = {"gatraj": cls.gatraj, "laformer": cls.laformer}
        if backbone not in presets:
            raise ConfigError(f"no TrainConfig preset for backbone {backbone!r}; presets: {sorted(presets)}")
        return presets[backbone](**overrides)

    def to_dict(self) -> dict[str, Any]:
        values = asdict(self)
        values["milestones"] = list(self.milestones)
        values["milestones_frac"] = list(self.milestones_frac)
        return values

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise InputTypeError(f"unknown TrainConfig field(s) {unknown}; valid fields: {sorted(known)}")
        values = dict(values)
        values["milestones"] = tuple(values.get("milestones", ()))
        values["milestones_frac"] = tuple(values.get("milestones_frac", ()))
        return cls(**values)
