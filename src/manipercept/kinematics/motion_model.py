"""Permissible motion of a block from its tracked bearings and rods (seed 000, Sec. III-D).

A block riding on rods through bearings can only slide along the rods. The paper takes the
direction from bearing-to-rod-center lines b - r: with several of both it pairs bearings with
rods so that the summed angles between the pairs' lines are least (Eq. 8), averages the
lines (Eq. 9) and writes lambda = diag(1 - |v|, 1, 1, 1) (Eq. 10).

b - r runs along the rail, but its sign says which side of its rod's center the bearing sits
on, and rod centroids seen in part shift along the rod. Four ways to get the direction:

- "paper": Eq. 8 and Eq. 9 with the raw signs; lines of opposite sign cancel in Eq. 9.
- "pairs": Eq. 8 with |cos| (undirected lines), signs aligned before Eq. 9. Undirected, a
  crossed pairing is as good as the right one: with bearings b_i = r_i + p_i u, the crossed
  lines of two rods are (r_1 - r_2) + p_1 u and (r_2 - r_1) + p_2 u, antiparallel exactly
  when p_1 = -p_2, the case undirected lines are meant for, and parallel-ish whenever the
  bearings are near their rods' centers. It then returns a direction across the rail.
- "nearest" (default): the pairing that minimises the summed squared bearing-rod distances
  (each bearing a distinct rod when m >= n), signs aligned before Eq. 9. The bearings of a
  rigid block share one position along the rail, so the along-rail terms of that sum are
  the same for every pairing and only the across-rail offsets decide: the right pairing
  always wins. One bearing uses its nearest rod instead of the first one observed.
- "rod_axis": the rods' own principal axes (the tracks' "axis" extras), which do not depend
  on where the bearings sit.

All vectors are in the frame of the tracks (the robot base frame): Eq. 10 is not rotation
invariant, so lambda is only meaningful in the frame the caller commands motions in.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np

from manipercept.core.config import Range
from manipercept.track.centroid_tracker import Track

DirectionMethod = Literal["nearest", "pairs", "paper", "rod_axis"]

# Lines shorter than this (bearing at its rod's center) have no direction.
_MIN_LENGTH = 1e-9
# The assignment search is exhaustive (as the paper's); spurious tracks could make it
# explode, so it considers at most this many bearings and rods, the first observed.
_MAX_PARTS = 6


@dataclass(frozen=True)
class MotionModelConfig:
    """Motion model settings.

    Attributes:
        method: "nearest" (least squared bearing-rod distances, undirected lines; default),
            "pairs" (Eq. 8-9 with undirected lines), "paper" (Eq. 8-9 with the raw signs of
            b - r) or "rod_axis" (weighted mean of the rods' principal axes; falls back to
            "nearest" when no rod track carries an axis). See the module docstring.
        block_label, bearing_label, rod_label: track labels of the three part kinds.
        max_assignment_distance: metres; with several blocks, a bearing or rod joins the
            nearest block only within this centroid distance. A single block takes all
            bearings and rods (the paper's assumption).
        min_observations: tracks seen fewer times are ignored (1: all, the paper).
        min_hit_rate: tracks observed in a smaller fraction of the frames since they began
            are ignored: a false positive that recurs builds a track with many observations
            but a low hit rate, and as the nearest "block" it would take the real block's
            bearings and rods (0: all, the paper).
        approach_offset: metres between the block's face and the push start.
        travel: metres from push start to goal.
    """

    method: DirectionMethod = "nearest"
    block_label: str = "block"
    bearing_label: str = "bearing"
    rod_label: str = "rod"
    max_assignment_distance: Annotated[float, Range(0.0, 100.0)] = 0.5
    min_observations: Annotated[int, Range(1, 10**6)] = 1
    min_hit_rate: Annotated[float, Range(0.0, 1.0)] = 0.0
    approach_offset: Annotated[float, Range(0.0, 1.0)] = 0.05
    travel: Annotated[float, Range(0.0, 2.0)] = 0.1


@dataclass(frozen=True)
class MotionModel:
    """The permissible motion of one block.

    Attributes:
        block_id: track id of the block.
        direction: (3,) unit direction of permitted translation, in the tracks' frame.
        lambda_diag: (6,) diagonal of Eq. 10's lambda (0 = free, 1 = constrained; x y z
            translation, then rotations).
        method: the method that gave the direction.
        bearing_ids, rod_ids: track ids of the parts used, in track id order.
    """

    block_id: int
    direction: np.ndarray
    lambda_diag: np.ndarray
    method: str
    bearing_ids: tuple[int, ...]
    rod_ids: tuple[int, ...]

    @property
    def lambda_matrix(self) -> np.ndarray:
        """(6, 6) lambda of Eq. 10."""
        return np.diag(self.lambda_diag)


def permissible_direction(
    bearings: np.ndarray,
    rods: np.ndarray,
    method: DirectionMethod = "nearest",
    rod_axes: np.ndarray | None = None,
    rod_weights: np.ndarray | None = None,
) -> np.ndarray | None:
    """Direction of permitted motion from bearing and rod centroids (Eq. 8-9 and edge cases).

    Edge cases as the paper: one bearing and one rod: their line; one bearing and several
    rods: the line to the first rod (row 0; "nearest" takes the nearest rod); several
    bearings and one rod: the mean of the rod-to-bearing lines; several of both: the pairing
    of :func:`pair_bearings_with_rods`, then Eq. 9.

    Args:
        bearings: (n, 3) bearing centroids.
        rods: (m, 3) rod centroids, in order of first observation (lowest track id first).
        method: "nearest", "pairs", "paper" or "rod_axis" (see the module docstring).
        rod_axes: (m, 3) rod axes, needed for "rod_axis" (sign arbitrary).
        rod_weights: (m,) weights of the axes (e.g. observation counts); default equal.
    Returns:
        (3,) unit direction, or None without a bearing and a rod or when the lines vanish
        (every bearing at its rod's center, or "paper" lines that cancel). Undirected methods
        return the sign whose largest-magnitude component is positive; "paper" keeps Eq. 9's.
    """
    bearings = np.asarray(bearings, dtype=np.float64).reshape(-1, 3)
    rods = np.asarray(rods, dtype=np.float64).reshape(-1, 3)
    if method not in ("nearest", "pairs", "paper", "rod_axis"):
        raise ValueError(f"unknown motion direction method {method!r}; choose nearest, pairs, paper or rod_axis")
    if len(bearings) == 0 or len(rods) == 0:
        return None
    if method == "rod_axis":
        if rod_axes is None:
            raise ValueError('method "rod_axis" needs rod_axes')
        return consensus_axis(rod_axes, rod_weights)
    if len(rods) == 1 or (len(bearings) == 1 and method != "nearest"):
        # One rod: the lines to every bearing; one bearing: its line to the first rod observed.
        lines = bearings - rods[0]
    else:
        bearings, rods = bearings[:_MAX_PARTS], rods[:_MAX_PARTS]
        lines = bearings - rods[pair_bearings_with_rods(bearings, rods, method)]
    return _mean_line(lines, undirected=method != "paper")


def pair_bearings_with_rods(bearings: np.ndarray, rods: np.ndarray, method: DirectionMethod = "nearest") -> np.ndarray:
    """The rod of each bearing, by exhaustive search over pairings (as the paper's Eq. 8).

    Pairings tried: distinct rods when m >= n; when there are more bearings than rods, every
    rod gets at least one bearing (the paper does not say; two bearings per rod is the usual
    build).

    Args:
        bearings: (n, 3) centroids.
        rods: (m, 3) centroids.
        method: the cost minimised: "paper" the summed pairwise angles between the pairs'
            lines b_i - r_i (Eq. 8), "pairs" the same with |cos| (angles in [0, pi/2]),
            "nearest" the summed squared lengths |b_i - r_i|^2.
    Returns:
        (n,) int rod index per bearing; ties go to the first pairing in ``itertools`` order.
    """
    n, m = len(bearings), len(rods)
    lines = bearings[:, None, :] - rods[None, :, :]  # (n, m, 3), line of bearing i to rod j
    pairings = _assignments(n, m)  # (K, n)
    pair_index = np.arange(n) * m + pairings  # row of (bearing i, its rod) in (n * m) lists
    if method == "nearest":
        cost = np.sum(np.sum(lines**2, axis=2).reshape(n * m)[pair_index], axis=1)
        return pairings[int(np.argmin(cost))]
    lengths = np.linalg.norm(lines, axis=2, keepdims=True)
    units = np.divide(lines, lengths, out=np.zeros_like(lines), where=lengths > _MIN_LENGTH)
    units = units.reshape(n * m, 3)
    cos = units @ units.T  # a vanished line has cos 0: it counts as perpendicular
    angles = np.arccos(np.clip(np.abs(cos) if method == "pairs" else cos, -1.0, 1.0))
    first, second = np.triu_indices(n, k=1)
    cost = angles[pair_index[:, first], pair_index[:, second]].sum(axis=1)
    return pairings[int(np.argmin(cost))]


ROD_AXIS_OUTLIER_RAD = 0.05  # rods of one rail are parallel; a track this far off is not a rail rod


def consensus_axis(axes: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray | None:
    """:func:`average_axis` of the axes within ``ROD_AXIS_OUTLIER_RAD`` of the weighted mean.

    A spurious rod track (a confused bearing, a false positive that lived a few frames)
    would otherwise pull the mean of the parallel rail rods.
    """
    mean = average_axis(axes, weights)
    if mean is None:
        return None
    axes = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
    weights = np.ones(len(axes)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    lengths = np.maximum(np.linalg.norm(axes, axis=1), 1e-12)
    agree = np.abs(axes @ mean) / lengths > np.cos(ROD_AXIS_OUTLIER_RAD)
    return average_axis(axes[agree], weights[agree]) if agree.any() else mean


def average_axis(axes: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray | None:
    """Weighted mean of undirected axes: the principal eigenvector of sum w a a^T.

    Args:
        axes: (k, 3) directions, any sign and length (zero rows are ignored).
        weights: (k,) non-negative weights; default equal.
    Returns:
        (3,) unit axis with its largest-magnitude component positive, or None for no axis.
    """
    axes = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
    weights = np.ones(len(axes)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    lengths = np.linalg.norm(axes, axis=1)
    valid = (lengths > 0.0) & (weights > 0.0)
    if not np.any(valid):
        return None
    units = axes[valid] / lengths[valid, None]
    _, vectors = np.linalg.eigh((units * weights[valid, None]).T @ units)
    return _canonical_sign(vectors[:, 2])


def lambda_from_direction(direction: np.ndarray) -> np.ndarray:
    """Eq. 10: the diagonal (1 - |v1|, 1 - |v2|, 1 - |v3|, 1, 1, 1) for a direction v.

    Args:
        direction: (3,) direction in the frame motions are commanded in (robot base).
    Returns:
        (6,) diagonal of lambda.
    """
    v = np.asarray(direction, dtype=np.float64).reshape(3)
    v = v / np.linalg.norm(v)
    return np.concatenate([1.0 - np.abs(v), np.ones(3)])


def assign_constraints(
    blocks: Sequence[Track], bearings: Sequence[Track], rods: Sequence[Track], max_distance: float = math.inf
) -> dict[int, tuple[list[Track], list[Track]]]:
    """Gives each bearing and rod to the block nearest its centroid, so each block gets a model.

    Args:
        blocks, bearings, rods: tracks of each kind.
        max_distance: metres; a part farther from every block joins none. Ignored with a
            single block, which takes all parts (the paper's assumption).
    Returns:
        block track id -> (its bearings, its rods), every block present, parts in input order.
    """
    groups: dict[int, tuple[list[Track], list[Track]]] = {b.track_id: ([], []) for b in blocks}
    if len(blocks) == 1:
        groups[blocks[0].track_id] = (list(bearings), list(rods))
        return groups
    if not blocks:
        return groups
    block_centroids = np.array([b.centroid for b in blocks])
    for kind, parts in enumerate((bearings, rods)):
        if not parts:
            continue
        centroids = np.array([p.centroid for p in parts])
        distances = np.linalg.norm(centroids[:, None, :] - block_centroids[None, :, :], axis=2)
        nearest = np.argmin(distances, axis=1)
        for part, block, distance in zip(parts, nearest, distances[np.arange(len(parts)), nearest]):
            if distance <= max_distance:
                groups[blocks[block].track_id][kind].append(part)
    return groups


def estimate_motion_models(
    tracks: Sequence[Track], config: MotionModelConfig = MotionModelConfig()
) -> list[MotionModel]:
    """Motion models of all blocks that have at least one bearing and one rod.

    Args:
        tracks: the tracker's current tracks, in the robot base frame.
        config: labels, method and the block assignment distance.
    Returns:
        One model per block with a computable direction, ordered by block track id.
    """
    kept = sorted((t for t in tracks if t.num_observations >= config.min_observations
                   and t.hit_rate >= config.min_hit_rate), key=lambda t: t.track_id)
    blocks = [t for t in kept if t.label == config.block_label]
    bearings = [t for t in kept if t.label == config.bearing_label]
    rods = [t for t in kept if t.label == config.rod_label]
    models = []
    for block_id, (block_bearings, block_rods) in assign_constraints(
        blocks, bearings, rods, config.max_assignment_distance
    ).items():
        if not block_bearings or not block_rods:
            continue  # the paper's constraint ID needs a bearing and a rod
        method, rod_axes, weights = config.method, None, None
        if method == "rod_axis":
            with_axis = [r for r in block_rods if r.axis is not None]
            if with_axis:
                rod_axes = np.array([r.axis for r in with_axis])
                weights = np.array([r.num_observations for r in with_axis], dtype=np.float64)
            else:
                method = "nearest"
        direction = permissible_direction(
            np.array([b.centroid for b in block_bearings]),
            np.array([r.centroid for r in block_rods]),
            method,
            rod_axes,
            weights,
        )
        if direction is None:
            continue
        direction.flags.writeable = False
        models.append(MotionModel(
            block_id=block_id,
            direction=direction,
            lambda_diag=lambda_from_direction(direction),
            method=method,
            bearing_ids=tuple(b.track_id for b in block_bearings),
            rod_ids=tuple(r.track_id for r in block_rods),
        ))
    return models


def push_plan(
    block_centroid: np.ndarray,
    block_extent: np.ndarray,
    direction: np.ndarray,
    approach_offset: float = 0.05,
    travel: float = 0.1,
    block_R: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Start and goal of a straight push along ``direction``, in the frame of the inputs.

    The start lies on the line through the centroid along the direction, ``approach_offset``
    outside the block's face on the -direction side; the goal is ``travel`` further along
    the direction, so the block itself moves by ``travel - approach_offset``. A rail permits
    both senses: pass ``-direction`` to push the other way.

    Args:
        block_centroid: (3,) block center.
        block_extent: (3,) full side lengths of the block.
        direction: (3,) direction to push (normalised here).
        approach_offset: metres between the face and the start.
        travel: metres from start to goal.
        block_R: (3, 3) box axes (columns) for the extent; None when unknown (e.g. the
            tracker's sorted extent), then the half diagonal is used, which clears the
            block in any orientation.
    Returns:
        (start (3,), goal (3,)).
    """
    centroid = np.asarray(block_centroid, dtype=np.float64).reshape(3)
    extent = np.asarray(block_extent, dtype=np.float64).reshape(3)
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    d = d / np.linalg.norm(d)
    if block_R is None:
        half_depth = 0.5 * float(np.linalg.norm(extent))
    else:
        # Support function of the box: distance from its center to its face plane normal to d.
        half_depth = 0.5 * float(np.sum(extent * np.abs(np.asarray(block_R).T @ d)))
    start = centroid - (half_depth + approach_offset) * d
    return start, start + travel * d


def _assignments(n: int, m: int) -> np.ndarray:
    """(K, n) every rod assignment of n bearings: injective when m >= n, else onto."""
    if m >= n:
        return np.array(list(itertools.permutations(range(m), n)), dtype=np.intp)
    onto = [a for a in itertools.product(range(m), repeat=n) if len(set(a)) == m]
    return np.array(onto, dtype=np.intp)


def _mean_line(lines: np.ndarray, undirected: bool) -> np.ndarray | None:
    """Eq. 9: the mean of the lines, signs aligned first when they are undirected."""
    if undirected:
        # Align to the longest line: the one whose direction the centroid noise bends least.
        reference = lines[int(np.argmax(np.einsum("ij,ij->i", lines, lines)))]
        lines = np.where((lines @ reference < 0.0)[:, None], -lines, lines)
    mean = lines.mean(axis=0)
    norm = float(np.linalg.norm(mean))
    if norm <= _MIN_LENGTH:
        return None
    mean /= norm
    return _canonical_sign(mean) if undirected else mean


def _canonical_sign(v: np.ndarray) -> np.ndarray:
    return -v if v[int(np.argmax(np.abs(v)))] < 0.0 else v
