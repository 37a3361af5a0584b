"""A seeded "predecessor world": ETH/UCY-shaped scenes whose futures are only visible in others' pasts.

Every scene holds 1–3 hidden *corridors*. A corridor is a straight path that, at a random place,
turns by a random continuous angle (a circular fillet of random radius) or forks into two branches
that turn by different angles, and whose walkers change speed after the turn by a per-branch
factor. Pedestrians walk each corridor in a stream; background *distractors* walk straight lines
in random directions. Each corridor has a *key successor*: an agent that, at the end of its
observation, has not reached the turn yet (its 8 observed steps are straight and say nothing about
where, by how much or whether it will turn) but reaches it during its 12 future steps. In most
scenes a *key predecessor* walked the same branch a few seconds earlier and turned inside its own
observed window, so the successor's route is written in that predecessor's observed trace. A
fraction ``no_predecessor_prob`` of scenes has nobody past the turn: there, the future is genuinely
unpredictable.

Ground truth for predecessor tracing is the arc-length bookkeeping of the generator: for agent
``i`` and future step ``k``, ``predecessor_ids[i, k]`` is the agent on the same corridor branch,
ahead of ``i`` at the end of the observation, whose *observed* stretch of the corridor lies closest
(in arc length) to where ``i`` is at step ``k`` (ties: the nearest one ahead); ``-1`` when nobody
is ahead of ``i`` on its branch (distractors, corridor leaders).

The arrays are laid out like :class:`pns_plugin.data.windows.WindowSet` (agents of all scenes
concatenated, ``offsets`` delimit scenes), so a world goes through the same dataset / collate path
as ETH/UCY windows. :func:`constant_velocity`, :func:`follow_predecessors` and
:func:`world_sanity` measure how much the predecessors' traces tell about the future.
"""
