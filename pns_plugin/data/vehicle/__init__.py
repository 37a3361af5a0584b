"""Shared vehicle-sample format for Argoverse 1/2 and nuScenes, and the rules every loader applies.

Pipeline of one sample (every vehicle loader goes through :func:`build_sample`):

1. **Target frame.** ``origin`` = the target's current ("now") global position. The heading is the
   *circular* mean (``atan2(mean sin, mean cos)``) of the target's headings over its valid observed
   steps: the given yaw values (Argoverse 2, nuScenes) or, when there are none (Argoverse 1), the
   directions of the displacements between consecutive valid observations, skipping displacements
   shorter than ``min_displacement`` (0.1 m by default; GPS jitter of a parked car). If every step is
   shorter (a slow creeper) the direction of the net first→last displacement is used when that is at
   least ``min_displacement``; a target that never moves more than that (static) gets
   ``fallback_heading = 0`` rad (the global +x axis), i.e. ``rotation = π/2``.
   LAformer averages yaw arithmetically, which is wrong near ±π (+3.1 and −3.1 average to 0); the
   circular mean gives ±π there.
2. **Rotation** (LAformer convention): the mean heading is turned onto ``+y`` (``+x`` is the
   target's right). ``rotation = π/2 − heading`` wrapped to ``[-π, π)`` and
   ``p_local = R(rotation) @ (p_global − origin)`` with ``R(a) = [[cos a, −sin a], [sin a, cos a]]``;
   the inverse is ``p_global = R(−rotation) @ p_local + origin`` (:func:`from_target_frame`).
3. **Neighbour extent filter** (LAformer's ``discard_poses_outside_extent``): a neighbour is kept if
   *any* of its valid observed points lies in the box ``x ∈ [-50, 50]``, ``y ∈ [-20, 80]`` m of the
   target frame (:class:`Extent`, configurable). The target (row 0) is always kept. The number of
   dropped neighbours is returned. Neighbour order is the loader's input order otherwise.
4. **Lanes** (:func:`lane_segments`): centre lines are transformed to the target frame, resampled
   at ``spacing`` metres (1 m) along their arc length, clipped to the same extent box (a lane that
   leaves and re-enters the box becomes several pieces; pieces with < 2 points are dropped) and cut
   into segments of ``points_per_segment`` points. Consecutive segments of a piece **share their
   end point** (stride ``P − 1``) so no gap is left between them (LAformer cuts non-overlapping
   5-point chunks, which leaves a ~1 m gap); a remainder of ≥ 2 points is its own, padded segment.
   Per-segment attributes (``LANE_ATTRS``), each in ``{-1, 0, +1}``:
   ``is_intersection`` (+1 yes, −1 no, 0 unknown), ``turn`` (−1 left, 0 straight, +1 right, from the
   full lane's geometry, see :func:`lane_turn_direction`), ``has_traffic_control`` (+1/−1, 0 unknown).

All positions that are not valid (missing steps, padding) are set to 0 and masked False.
"""
