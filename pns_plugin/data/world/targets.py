"""The predecessor world as target-centric samples, for target-centric predictors (LAformer).

:func:`world_target_samples` turns every agent of every scene of a :class:`~pns_plugin.data.world.World`
into one :class:`~pns_plugin.data.vehicle.VehicleSample`: that agent is the target (row 0), the other
agents of its scene are its neighbours, and everything goes through
:func:`~pns_plugin.data.vehicle.build_sample` like the Argoverse and nuScenes loaders (target frame:
origin at the target's current position, its mean observed heading along ``+y``). No neighbour is
dropped (the scene is the neighbourhood) and all steps are observed, so every world agent is
predicted exactly once, as GATraj predicts it in the scene batches of the same world.
"""

from __future__ import annotations

import numpy as np

from pns_plugin.data.types import AGENT_TYPES
from pns_plugin.data.vehicle.build import build_sample
from pns_plugin.data.vehicle.sample import VehicleSample
from pns_plugin.data.world.scene import World

__all__ = ["world_target_samples"]


def world_target_samples(world: World) -> list[VehicleSample]:
    """One sample per agent of ``world`` (scene order, then agent order inside the scene).

    Args:
        world: a generated world (``positions [N, T_h + T_f, 2]``, ``offsets [W + 1]``).

    Returns:
        ``N`` samples; sample ``k`` has ``agents [A_s, T_h, 2]`` (target first, then the other agents
        of its scene in their order), ``future [T_f, 2]``, ``sample_id "<scene id>/<agent>"`` and
        ``predecessor_rows [T_f]`` (the generator's true predecessor as a row of ``agents``, ``-1``).
    """
    pos = np.asarray(world.positions, dtype=np.float64)
    t_h = world.obs_len
    pedestrian = AGENT_TYPES["pedestrian"]
    samples: list[VehicleSample] = []
    for scene in range(world.num_windows):
        a, b = int(world.offsets[scene]), int(world.offsets[scene + 1])
        agents = pos[a:b]
        n = b - a
        sid = world.scene_id(scene)
        pred = world.predecessor_ids[a:b]  # [n, T_f] global agent index, -1 none
        for i in range(n):
            order = np.concatenate([[i], np.delete(np.arange(n), i)])
            hist = agents[order, :t_h]
            sample, _ = build_sample(
                hist, np.ones(hist.shape[:2], dtype=bool), np.full(n, pedestrian, dtype=np.int64),
                agents[i, t_h:], np.ones(world.pred_len, dtype=bool), extent=None, dt=world.dt,
                sample_id=f"{sid}/{i}",
            )
            row = np.empty(n, dtype=np.int64)
            row[order] = np.arange(n)  # row of each scene agent in this sample
            row[i] = -1  # the target is never its own predecessor; "none" (-1) is looked up here too
            sample.predecessor_rows = row[np.where(pred[i] >= 0, pred[i] - a, i)]
            samples.append(sample)
    return samples
