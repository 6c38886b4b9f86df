"""Physical sanity of predicted chains: boxes that interpenetrate at a predicted state.

The success classifiers were trained on states the simulator produced, where two boxes never
overlap, so they say nothing useful about a predicted state in which a placed box sits inside
another one. Candidate ranking therefore puts such chains last. Footprints are the boxes' oriented
rectangles (separating-axis test), and two boxes count only when their vertical extents overlap
too (a box on the rack top does not collide with one on the table beneath it).
"""

from __future__ import annotations

import numpy as np

from gsc.world import encoding as E

_BOX = E.KIND_FEATURE["box"]


def box_penetration(states: np.ndarray) -> np.ndarray:
    """Deepest footprint overlap between two boxes at any node (m; negative: the smallest clearance
    along a separating axis, -inf when no two boxes share a level): (N, nodes, rows, F) -> (N,)."""
    x = E.denormalize(np.asarray(states, dtype=float))
    boxes = np.flatnonzero(states[0, 0, :, _BOX] > 0.0)  # the rows are the same objects in every candidate
    if len(boxes) < 2:
        return np.full(states.shape[0], -np.inf)
    b = x[:, :, boxes]  # (N, nodes, B, F)
    center, z = b[..., 0:2], b[..., 2]
    yaw = 0.5 * np.arctan2(b[..., 4], b[..., 3])  # boxes are encoded with their two-fold symmetry
    half, height = 0.5 * b[..., 7:9], 0.5 * b[..., 9]
    axes = np.stack([np.stack([np.cos(yaw), np.sin(yaw)], -1), np.stack([-np.sin(yaw), np.cos(yaw)], -1)], -2)  # (..., 2, 2)
    i, j = np.triu_indices(len(boxes), k=1)
    candidates = np.concatenate([axes[..., i, :, :], axes[..., j, :, :]], axis=-2)  # the four axes of each pair
    d = center[..., j, :] - center[..., i, :]
    reach_i = (np.abs(np.einsum("...ak,...bk->...ab", candidates, axes[..., i, :, :])) * half[..., i, None, :]).sum(-1)
    reach_j = (np.abs(np.einsum("...ak,...bk->...ab", candidates, axes[..., j, :, :])) * half[..., j, None, :]).sum(-1)
    gap = np.abs(np.einsum("...ak,...k->...a", candidates, d)) - reach_i - reach_j  # > 0 along a separating axis
    footprint = -gap.max(-1)  # (N, nodes, pairs)
    stacked = np.abs(z[..., i] - z[..., j]) >= height[..., i] + height[..., j]
    depth = np.where(stacked, -np.inf, footprint)
    return depth.reshape(depth.shape[0], -1).max(-1)


def physically_possible(states: np.ndarray, clearance: float = 0.0) -> np.ndarray:
    """(N,) True where every two boxes at one level stay `clearance` apart at every predicted state."""
    return box_penetration(states) <= -clearance
