"""A bin scan before segmentation (seed 004): crop to the bin's interior, even the density, drop
outliers.

The crop keeps the points inside the bin's walls less a margin (their inner faces and the
scanner's mixed pixels at the rim go) and above its floor plus a margin (the floor is no
pellet). The conditioning is Open3D's voxel grid and statistical outlier removal.
``scene_warnings`` says when a cloud does not look like a bin seen from above at all.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import open3d as o3d

# A bin scan keeps at least this many points, and this share of the cloud, inside the bin.
MIN_POINTS_IN_BIN = 1000
MIN_SHARE_IN_BIN = 0.1
# A plane holding this share of the bin's points, tilted this far from the world z axis, is
# a scene seen by a camera in its own frame (z forward), not a bin seen from above.
DOMINANT_PLANE_SHARE = 0.5
MAX_FLOOR_TILT_DEG = 30.0
PLANE_DISTANCE = 0.005  # metres: RANSAC inlier distance (sensor noise at 1-2 m)
PLANE_SAMPLE = 20000  # points the plane is fitted to


class BinInterior(Protocol):
    """The bin's inside in the world frame (z up): what the crop needs of a bin description
    (``manipulation.approachability.BinGeometry`` is one)."""

    @property
    def inner_min(self) -> tuple[float, float]:
        """(x, y) metres, the inner rectangle's corner at the smallest x and y."""
        ...

    @property
    def inner_max(self) -> tuple[float, float]:
        """(x, y) metres, the opposite corner."""
        ...

    @property
    def floor_z(self) -> float:
        """Height of the floor, metres."""
        ...


def crop_to_bin(points_world: np.ndarray, bin_interior: BinInterior, wall_margin: float,
                floor_margin: float) -> np.ndarray:
    """(N,) bool: points inside the bin's walls (less a margin), above its floor (plus a margin).

    Args:
        points_world: (N, 3) points, world frame.
        bin_interior: the bin's inner rectangle and floor, world frame.
        wall_margin: metres kept free inside each wall.
        floor_margin: metres above the floor that still count as floor.
    """
    (x0, y0), (x1, y1) = bin_interior.inner_min, bin_interior.inner_max
    x, y, z = points_world[:, 0], points_world[:, 1], points_world[:, 2]
    return ((x > x0 + wall_margin) & (x < x1 - wall_margin) & (y > y0 + wall_margin) & (y < y1 - wall_margin)
            & (z > bin_interior.floor_z + floor_margin))


def condition_cloud(points: np.ndarray, voxel_size: float, outlier_neighbours: int,
                    outlier_std_ratio: float) -> np.ndarray:
    """Voxel grid (even density), then statistical outlier removal, both Open3D's.

    22k points of a 125-pellet scan: the voxel grid 5-7 ms (a numpy grid takes 3 ms: not
    worth its code), the outlier removal 26 ms with its own k-NN search (SciPy's k-NN alone
    takes 50 ms).

    Args:
        points: (N, 3) points, any frame.
        voxel_size: metres, the grid's cell.
        outlier_neighbours: k of the outlier test (with fewer voxels the test is skipped).
        outlier_std_ratio: a point goes when its mean neighbour distance exceeds the mean by
            this many standard deviations.

    Returns:
        (M, 3) voxel centroids that pass the outlier test, the frame of ``points``.
    """
    if len(points) == 0:
        return points
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(voxel_size)
    if len(cloud.points) > outlier_neighbours:
        cloud, _ = cloud.remove_statistical_outlier(outlier_neighbours, outlier_std_ratio)
    return np.asarray(cloud.points)


def scene_warnings(points: np.ndarray, inside: np.ndarray) -> list[str]:
    """Why a cloud does not look like a bin seen from above, in a z-up world frame.

    Args:
        points: (N, 3) finite points, the frame the bin is given in.
        inside: (N,) bool, the points inside the bin (``crop_to_bin``).

    Returns:
        One sentence per finding: too few points inside the bin (fewer than
        ``MIN_POINTS_IN_BIN`` or ``MIN_SHARE_IN_BIN`` of the cloud), or a dominant plane
        (``DOMINANT_PLANE_SHARE`` of the bin's points within ``PLANE_DISTANCE``, Open3D's
        RANSAC on ``PLANE_SAMPLE`` of them, seeded) tilted more than ``MAX_FLOOR_TILT_DEG``
        from z.
    """
    warnings = []
    count = int(inside.sum())
    if count < MIN_POINTS_IN_BIN or count < MIN_SHARE_IN_BIN * len(points):
        warnings.append(f"only {count} of its {len(points)} points ({100 * count / len(points):.1f} %) lie inside "
                        "the bin: no bin found (is the cloud in the bin's world frame, z up?)")
    in_bin = points[inside]
    if len(in_bin) >= 3:
        rng = np.random.default_rng(0)
        sample = in_bin[rng.choice(len(in_bin), PLANE_SAMPLE, replace=False)] if len(in_bin) > PLANE_SAMPLE else in_bin
        o3d.utility.random.seed(0)
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sample.astype(np.float64)))
        plane, inliers = cloud.segment_plane(PLANE_DISTANCE, 3, 500)
        share = len(inliers) / len(sample)
        tilt = float(np.degrees(np.arccos(min(1.0, abs(plane[2]) / np.linalg.norm(plane[:3])))))
        if share >= DOMINANT_PLANE_SHARE and tilt > MAX_FLOOR_TILT_DEG:
            warnings.append(f"its largest plane holds {100 * share:.0f} % of the points in the bin and is tilted "
                            f"{tilt:.0f} deg from z: no bin found (this looks like a scene in a camera's frame, "
                            "not a bin seen from above in a z-up world frame)")
    return warnings
