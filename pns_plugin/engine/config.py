"""``TrainConfig``: the optimisation settings of a run, validated, with the backbones' published presets."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from pns_plugin.core.errors import ConfigError, InputTypeError

__all__ = ["TrainConfig", "SCHEDULERS"]

#: ``TrainConfig.scheduler`` values.
SCHEDULERS = ("cosine", "multistep", "none")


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
        scheduler: ``"cosine"`` (stepped per epoch, T_max = epochs), ``"multistep"`` or ``"none"``.
        milestones: epochs at which ``multistep`` multiplies the rate by ``gamma``.
        gamma: multistep factor.
        weight_decay: Adam weight decay.
        clip: gradient-norm clip (``None`` = off).
        seed: seed of everything.
        device: ``"auto"`` (CUDA when present), ``"cpu"``, ``"cuda"``, ``"cuda:1"``...
        max_steps_per_epoch: cap on batches per epoch (short CPU budgets).
        eval_every: evaluate every this many epochs (0 = only after the last epoch).
        checkpoint_every_steps: also checkpoint every this many steps inside an epoch (0 = off).
        progress: tqdm progress bars.
        threads: torch intra-op threads (``None`` keeps torch's default). On a shared or
            oversubscribed CPU, 1 thread per process is often many times faster.
        batch_size: the preset's batch size (scenes or samples); the loader's batch size is
            ``DataSpec.batch_size``; this field is what the CLI puts there when none is given.
        compile: run the training step's forward and loss through ``torch.compile``.
    """

    epochs: int = 1000
    lr: float = 5e-4
    eta_min: float = 1e-5
    scheduler: str = "cosine"
    milestones: tuple[int, ...] = ()
    gamma: float = 0.3
    weight_decay: float = 0.0
    clip: float | None = 1.0
    seed: int = 0
    device: str = "auto"
    max_steps_per_epoch: int | None = None
    eval_every: int = 0
    checkpoint_every_steps: int = 0
    progress: bool = True
    threads: int | None = None
    batch_size: int = 32
    compile: bool = False

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> ConfigError:
            return ConfigError(f"TrainConfig.{name} must be {expected}, got {getattr(self, name)!r}")

        if int(self.epochs) < 1:
            raise bad("epochs", "an integer >= 1")
        if not self.lr > 0:
            raise bad("lr", "> 0")
        if self.eta_min < 0:
            raise bad("eta_min", ">= 0")
        if self.scheduler not in SCHEDULERS:
            raise bad("scheduler", f"one of {SCHEDULERS}")
        self.milestones = tuple(int(m) for m in self.milestones)
        if any(m < 1 for m in self.milestones) or list(self.milestones) != sorted(self.milestones):
            raise bad("milestones", "increasing epochs >= 1")
        if not 0 < self.gamma <= 1:
            raise bad("gamma", "in (0, 1]")
        if self.weight_decay < 0:
            raise bad("weight_decay", ">= 0")
        if self.clip is not None and not self.clip > 0:
            raise bad("clip", "> 0 or None")
        if self.max_steps_per_epoch is not None and int(self.max_steps_per_epoch) < 1:
            raise bad("max_steps_per_epoch", "an integer >= 1 or None")
        if int(self.eval_every) < 0:
            raise bad("eval_every", ">= 0")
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
    def preset(cls, backbone: str, **overrides: Any) -> TrainConfig:
        """The published preset of ``backbone`` (``"gatraj"`` or ``"laformer"``) with ``overrides``."""
        presets = {"gatraj": cls.gatraj, "laformer": cls.laformer}
        if backbone not in presets:
            raise ConfigError(f"no TrainConfig preset for backbone {backbone!r}; presets: {sorted(presets)}")
        return presets[backbone](**overrides)

    def to_dict(self) -> dict[str, Any]:
        values = asdict(self)
        values["milestones"] = list(self.milestones)
        return values

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise InputTypeError(f"unknown TrainConfig field(s) {unknown}; valid fields: {sorted(known)}")
        values = dict(values)
        values["milestones"] = tuple(values.get("milestones", ()))
        return cls(**values)



