"""``WorldConfig``: every knob of the predecessor-world generator, validated."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from pns_plugin.core.errors import ConfigError, InputTypeError

__all__ = ["WorldConfig"]


def _pair(value, name: str, low: float | None = None) -> tuple[float, float]:
    try:
        a, b = value
    except (TypeError, ValueError):
        raise ConfigError(f"WorldConfig.{name} must be a (low, high) pair, got {value!r}") from None
    if a > b:
        raise ConfigError(f"WorldConfig.{name} must have low <= high, got {value!r}")
    if low is not None and a < low:
        raise ConfigError(f"WorldConfig.{name} must be >= {low}, got {value!r}")
    return (a, b)


@dataclass(frozen=True)
class WorldConfig:
    """Settings of :func:`generate_world`. Lengths in metres, speeds in m/s, angles in degrees.

    Args:
        num_scenes: number of scenes (observation windows).
        obs_len / pred_len / dt: observed steps, predicted steps and seconds between steps
            (ETH/UCY: 8, 12, 0.4).
        corridors_per_scene: inclusive range of hidden corridors per scene.
        agents_per_corridor: inclusive range of walkers per corridor (key successor and key
            predecessor included).
        bend_angle: range of ``|turn angle|``; the sign is random. A fork's second branch turns by
            any angle in ``[-bend_angle[1], bend_angle[1]]`` (straight on included) at least
            ``fork_min_separation`` away from the first branch.
        turn_radius: range of the radius of the circular fillet of a turn.
        fork_prob: probability that a corridor forks into two branches at its turn.
        fork_min_separation: minimum angle between the two branches of a fork.
        speed_range: range of a corridor's base walking speed before the turn.
        speed_jitter: relative std of each walker's speed around the corridor's base speed.
        branch_speed_factor: range of the factor by which walkers on a branch change speed after
            the turn (applied progressively along the fillet), with ``speed_jitter / 2`` per walker.
        speed_limits: walkers' speeds are clipped to this range.
        lateral_offset_std: range of a scene's std of walkers' lateral offsets from the centre line.
        position_noise: std of the i.i.d. per-step position jitter (annotation noise).
        bend_ahead: range of the arc distance from the key successor's last observed position to the
            start of the turn (inside the reach of its 12 future steps).
        predecessor_start: range of the key predecessor's first observed arc position relative to
            the start of the turn (so it turns during its observed window).
        headway: ``(min_gap, mean_extra_gap)``: gaps between consecutive walkers are
            ``min_gap + Exponential(mean_extra_gap)`` (Poisson-like arrivals).
        stream_mix: probabilities that a further walker of a corridor with a predecessor walks
            behind the key successor, between the key successor and the key predecessor, or ahead of
            the key predecessor. In scenes without predecessors every further walker is behind.
        distractors: inclusive range of straight-walking background agents per scene.
        scene_size: side of the square area (origin at its corner) in which turns and distractors lie.
        heading_range: range of a corridor's heading before its turn (``(-180, 180)``: any direction;
            a narrow range lays the corridors out roughly along ``+x``, which a model learns faster).
        no_predecessor_prob: probability that a scene has nobody past any of its turns.
        seed: seed of the generator; same config → bit-identical arrays.
    """

    num_scenes: int = 1000
    obs_len: int = 8
    pred_len: int = 12
    dt: float = 0.4
    corridors_per_scene: tuple[int, int] = (1, 3)
    agents_per_corridor: tuple[int, int] = (3, 7)
    bend_angle: tuple[float, float] = (30.0, 100.0)
    turn_radius: tuple[float, float] = (0.6, 2.0)
    fork_prob: float = 0.3
    fork_min_separation: float = 45.0
    speed_range: tuple[float, float] = (1.0, 1.6)
    speed_jitter: float = 0.08
    branch_speed_factor: tuple[float, float] = (0.65, 1.35)
    speed_limits: tuple[float, float] = (0.5, 2.2)
    lateral_offset_std: tuple[float, float] = (0.1, 0.3)
    position_noise: float = 0.02
    bend_ahead: tuple[float, float] = (0.3, 5.0)
    predecessor_start: tuple[float, float] = (-1.2, 0.2)
    headway: tuple[float, float] = (0.8, 1.6)
    stream_mix: tuple[float, float, float] = (0.55, 0.15, 0.3)
    distractors: tuple[int, int] = (0, 3)
    scene_size: float = 30.0
    heading_range: tuple[float, float] = (-180.0, 180.0)
    no_predecessor_prob: float = 0.15
    seed: int = 0

    def __post_init__(self) -> None:
        if self.num_scenes < 1:
            raise ConfigError(f"WorldConfig.num_scenes must be >= 1, got {self.num_scenes!r}")
        if self.obs_len < 2 or self.pred_len < 1:
            raise ConfigError(
                f"WorldConfig needs obs_len >= 2 and pred_len >= 1, got {self.obs_len!r}, {self.pred_len!r}"
            )
        if self.dt <= 0:
            raise ConfigError(f"WorldConfig.dt must be > 0, got {self.dt!r}")
        lo, hi = _pair(self.corridors_per_scene, "corridors_per_scene", 1)
        _pair(self.agents_per_corridor, "agents_per_corridor", 1)
        a_lo, a_hi = _pair(self.bend_angle, "bend_angle", 0.0)
        if a_hi > 180:
            raise ConfigError(f"WorldConfig.bend_angle must be <= 180 degrees, got {self.bend_angle!r}")
        _pair(self.turn_radius, "turn_radius", 1e-3)
        _pair(self.speed_range, "speed_range", 1e-3)
        _pair(self.branch_speed_factor, "branch_speed_factor", 1e-3)
        _pair(self.speed_limits, "speed_limits", 1e-3)
        _pair(self.lateral_offset_std, "lateral_offset_std", 0.0)
        _pair(self.bend_ahead, "bend_ahead", 0.0)
        _pair(self.predecessor_start, "predecessor_start")
        _pair(self.headway, "headway", 0.0)
        _pair(self.distractors, "distractors", 0)
        h_lo, h_hi = _pair(self.heading_range, "heading_range")
        if h_lo < -180 or h_hi > 180:
            raise ConfigError(f"WorldConfig.heading_range must lie in [-180, 180] degrees, got {self.heading_range!r}")
        if not 0 <= self.fork_prob <= 1 or not 0 <= self.no_predecessor_prob <= 1:
            raise ConfigError("WorldConfig.fork_prob and no_predecessor_prob must lie in [0, 1]")
        if not 0 <= self.fork_min_separation <= a_hi + a_lo:
            raise ConfigError(
                f"WorldConfig.fork_min_separation must lie in [0, {a_hi + a_lo}] for bend_angle "
                f"{self.bend_angle!r}, got {self.fork_min_separation!r}"
            )
        if len(self.stream_mix) != 3 or min(self.stream_mix) < 0 or sum(self.stream_mix) <= 0:
            raise ConfigError(
                f"WorldConfig.stream_mix must be 3 non-negative weights, got {self.stream_mix!r}"
            )
        if self.scene_size <= 0 or self.position_noise < 0 or self.speed_jitter < 0:
            raise ConfigError("WorldConfig.scene_size must be > 0; position_noise, speed_jitter >= 0")
        del lo, hi

    @property
    def seq_len(self) -> int:
        return self.obs_len + self.pred_len

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> WorldConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise InputTypeError(f"unknown WorldConfig field(s) {unknown}; valid fields: {sorted(known)}")
        tuples = {k: tuple(v) for k, v in values.items() if isinstance(v, list)}
        return cls(**{**values, **tuples})




