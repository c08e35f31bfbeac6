"""Instance segmentation from depth edges (seed 000, Algorithms 1 and 2).

Algorithm 1 takes the organized point map (the vertex map V), computes a normal map N (Eq. 1),
an edge map E from how well each normal agrees with its neighbours (Eq. 2), thresholds it
(Eq. 3), and grows surface patches between the edges. Algorithm 2 keeps the patches lying at
least 90 % inside a detection's box; their union is the object's mask and point cloud.

Choices the paper leaves open, and why. Numbers: mean (worst) mask IoU of 24 objects, a box
and a cylinder on a table in 12 random views (0.6-1.1 m, 35-75 degrees above the table),
against the object's pixels with depth, under the simulator's Kinect-class depth noise
(``sim.noise``: 1.9 mm at 1 m, disparity steps, lateral jitter, dropouts and flying pixels
at edges; "sim") and under its axial part alone ("axial"). The defaults score 0.93 (0.71)
sim, 0.98 (0.92) axial; :meth:`DepthEdgeConfig.paper` 0.01 (0.00) and 0.11 (0.04).

- Normals (Eq. 1) are the cross product of two tangents. ``"central"`` spans them between the
  neighbours ``normal_offset_px`` left/right and above/below, so the normal is centered on its
  pixel and, for the same offset, the tangents are twice as long as with KinectFusion's
  one-sided stencil (center, right, below: ``"forward"``, Eq. 1 read literally). The offset is
  2 px, not 1: at 1 m neighbouring points are 1.9 mm apart (f = 525 px), no farther than the
  noise, so one-pixel tangents tilt by ~30 degrees from noise alone and Eq. 3 shreds every
  surface (sim 0.09 at 1 px, 0.93 at 2 px, 0.91 (0.44) at 3 px, where folds blur).
- Eq. 2 compares each normal with those 1, 2, 3 steps away in N, E, S, W; a step is
  ``edge_step_px`` = 2 px (1 in the paper). Normals spanning 2 px blend the two faces of a
  fold over ~4 px, and neighbours only 1-3 px away never differ by the 60 degrees Eq. 3 needs:
  the folds vanish (axial 0.49 (0.00) at 1 px steps). A neighbour without a normal (no depth,
  outside the image) adds 0 to its direction's sum: "no evidence of the same surface".
- Depth term (the variant, ``depth_jump``): a normal-only edge map cannot see a step between
  parallel surfaces seen obliquely. Where a box's top face hides the table behind it, the
  tangent across the jump swings toward the viewing ray, and the normal computed from it turns
  by at most 90 degrees minus the angle of incidence (45 degrees when the table is seen at 45:
  dot 0.71, a surface by Eq. 3), so top face and table merge. A pixel is also an edge where a
  4-neighbour's depth differs by more than ``depth_jump_rel`` of the nearer depth. Relative,
  because noise and the step a continuous surface makes between pixels both grow with depth;
  2 % is PCL's organized-edge default: a plane is cut only beyond ~85 degrees of incidence
  (tan = 0.02 f at f = 525), and the 2.7 mm noise of a depth difference at 1 m is 7 sigma
  below the 20 mm it takes (1 %: sim 0.89). Axial 0.35 without it, 0.98 with it; sim 0.93
  either way, because the simulated sensor drops most pixels at a step, which cuts as well.
- Patches are 4-connected (an 8-connected diagonal edge line holds only 4-connected regions
  apart), after a 3x3-cross opening of the surface map (``surface_open_px``) that cuts the
  1-2 px bridges noise leaves in edge bands: one bridge merges a face with the table, and
  Algorithm 2 then rejects both (sim worst object 0.44 without it, 0.71 with it).
- Algorithm 2's box "expanded by 20 %" grows its width and height by 20 % in total, 10 % on
  each side (a ring of 44 % of the box's area): the box's size grows by 20 %.
- The mask is the kept patches inside the expanded box, where they were counted; the up to
  10 % of a kept face beyond a tight box is still the object.
- Edge pixels are in no patch, and edge bands are several pixels wide on both sides of every
  fold and silhouette: a mask of the patches alone holds half of the object (sim recall 0.48
  with the other defaults), and a box fitted to it shrinks by a band on every side. After
  Algorithm 2, pixels with depth up to ``reclaim_edge_px`` steps from a patch go to the
  nearest patch, kept or not, so a band between object and table splits down its middle (a
  pixel off at a contact fold); a pixel at a depth jump takes a side but passes nothing on,
  so no side crosses a step. Eq. 2 marks up to normal offset + 3 edge steps = 8 px on a side
  of a fold; 10 px leaves room for the opening and noise (sim 0.83 at 6 px, 0.93 at 10):
  recall 0.93, precision 0.995 (0.999 without).
- Each detection is worked on its expanded box alone: neighbours outside it are read, so
  normals and edges equal the whole image's, but patches are connected inside the window, so
  a result depends on its own box only. Five boxes covering 1/4 of a 640x480 frame take 3 ms
  (median, one core of a shared machine; 3.0-4.7 ms over runs); one crop around all boxes is
  faster when they cluster (2.4 vs 3.0 ms) and slower when they spread (3.9 vs 3.1 ms).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import cv2
import numba
import numpy as np

from manipercept.core.config import PIXEL_COUNT, Range
from manipercept.core.records import Detection
from manipercept.segment.detection_points import SkipReason, box_pixels

EDGE_REACH_PX = 3  # Eq. 2 compares each normal with the 3 nearest in each direction
EDGE_LABEL = -1  # the paper's label of edge pixels in the patch map
CROSS_3X3 = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


@dataclass(frozen=True)
class DepthEdgeConfig:
    """Depth-edge segmentation (seed 000); the defaults are the best measured setting,
    :meth:`paper` is the paper's.

    Attributes:
        normal_offset_px: pixels between the center and the points spanning its tangents (Eq. 1).
        normal_stencil: "central" (tangents between opposite neighbours, centered on the pixel)
            or "forward" (center, right and lower neighbours, KinectFusion's Eq. 1).
        edge_step_px: pixels between the 3 neighbours compared in each direction (Eq. 2).
        min_normal_dot: Eq. 3's threshold: a pixel is a surface where its edge value e > this.
        depth_jump: also mark depth discontinuities as edges (the variant; off in the paper).
        depth_jump_rel: a 4-neighbour's depth differing by more than this fraction of the
            nearer depth is a discontinuity.
        surface_open_px: iterations of a 3x3-cross opening of the surface map before region
            growing (0 = none).
        min_patch_pixels: surface patches smaller than this are dropped (noise fragments).
        expand_ratio: Algorithm 2's expansion: the box's width and height grow by this
            fraction, half on each side.
        min_inside_fraction: a patch is the object's where its pixels inside the box are at
            least this fraction of those inside the expanded box.
        reclaim_edge_px: pixels with depth in no patch, up to this many 4-connected steps from
            one, join the nearest patch after Algorithm 2 (never across a depth jump); 0 = the
            paper, edges are in no mask.
        min_points: fewer object points than this and the detection is skipped.
    """

    normal_offset_px: Annotated[int, Range(1, 50)] = 2
    normal_stencil: Literal["central", "forward"] = "central"
    edge_step_px: Annotated[int, Range(1, 50)] = 2
    min_normal_dot: Annotated[float, Range(-1.0, 1.0)] = 0.5
    depth_jump: bool = True
    depth_jump_rel: Annotated[float, Range(0.0, 10.0)] = 0.02
    surface_open_px: Annotated[int, Range(0, 50)] = 1
    min_patch_pixels: Annotated[int, PIXEL_COUNT] = 10
    expand_ratio: Annotated[float, Range(0.0, 10.0)] = 0.2
    min_inside_fraction: Annotated[float, Range(0.0, 1.0)] = 0.9
    reclaim_edge_px: Annotated[int, Range(0, 1000)] = 10
    min_points: Annotated[int, Range(4, PIXEL_COUNT.maximum)] = 20

    @classmethod
    def paper(cls) -> DepthEdgeConfig:
        """The paper's setting: KinectFusion normals from adjacent pixels, normal edges only."""
        return cls(normal_offset_px=1, normal_stencil="forward", edge_step_px=1, depth_jump=False,
                   surface_open_px=0, min_patch_pixels=1, reclaim_edge_px=0)


@dataclass(frozen=True)
class SurfaceMaps:
    """Algorithm 1's intermediate maps over a window of the image.

    Attributes:
        window: (x0, y0, x1, y1) pixels of the image the maps cover (x1, y1 exclusive).
        normals: (h, w, 3) float32 unit normals toward the camera (N, Eq. 1); NaN where the
            pixel or a point of its stencil has no depth.
        edge_values: (h, w) float32 e of Eq. 2 (1 = flat, lower = sharper); NaN without a normal.
        depth_jump: (h, w) bool, a depth discontinuity at the pixel (all False when the
            depth term is off).
        surface: (h, w) bool thresholded map T (Eq. 3, and no depth jump), before the opening.
        patch_labels: (h, w) int32 surface patches S: 1, 2, ... per patch, -1 on edges and on
            dropped small patches.
    """

    window: tuple[int, int, int, int]
    normals: np.ndarray
    edge_values: np.ndarray
    depth_jump: np.ndarray
    surface: np.ndarray
    patch_labels: np.ndarray


@dataclass(frozen=True)
class SegmentResult:
    """One detection's object, or the reason it has none.

    Attributes:
        detection_index: index of the detection in the list segmented.
        points: (N, 3) float32 camera-frame points of the object (empty when skipped).
        mask: (h, w) bool object pixels inside ``window`` ((0, 0) when skipped before
            segmenting: bad box, no depth).
        window: (x0, y0, x1, y1) pixels of the expanded box that ``mask`` covers.
        num_patches: surface patches kept by Algorithm 2.
        skip: why there are no points, None when there are.
    """

    detection_index: int
    points: np.ndarray
    mask: np.ndarray
    window: tuple[int, int, int, int]
    num_patches: int
    skip: SkipReason | None = None

    def full_mask(self, height: int, width: int) -> np.ndarray:
        """(height, width) bool mask of the object in the whole image."""
        full = np.zeros((height, width), dtype=bool)
        x0, y0, x1, y1 = self.window
        if self.mask.size:
            full[y0:y1, x0:x1] = self.mask
        return full


# The kernels work on whole rows: every array in an inner loop is a row slice indexed by the
# loop variable alone, which LLVM vectorises (3-4x faster than indexing neighbours directly).


@numba.njit(cache=True)
def _planar_window(points, r0, r1, c0, c1, margin):
    """(3, h + 2 margin, w + 2 margin) x, y, z planes of the window and a margin, NaN outside the image."""
    height, width = points.shape[0], points.shape[1]
    planar = np.full((3, r1 - r0 + 2 * margin, c1 - c0 + 2 * margin), np.nan, dtype=np.float32)
    for r in range(max(r0 - margin, 0), min(r1 + margin, height)):
        for c in range(max(c0 - margin, 0), min(c1 + margin, width)):
            for k in range(3):
                planar[k, r - r0 + margin, c - c0 + margin] = points[r, c, k]
    return planar


@numba.njit(cache=True, error_model="numpy")  # 1 / 0 gives inf, not an exception
def _normal_planes(planar, offset, central):
    """Unit normals toward the camera (Eq. 1) of ``planar`` less ``offset`` on every side, as 3 planes.

    Zero where there is no normal (no depth at the pixel or its stencil, outside the image):
    a zero normal adds 0 to every dot product of Eq. 2, which is what "no evidence of the
    same surface" should add, and the edge loop then needs no bounds or NaN tests.
    """
    h, w = planar.shape[1] - 2 * offset, planar.shape[2] - 2 * offset
    normals = np.empty((3, h, w), dtype=np.float32)
    o, o2 = offset, 2 * offset
    zero = np.float32(0.0)
    px, py, pz = planar[0], planar[1], planar[2]
    for i in range(h):
        cx, cy, cz = px[i + o, o:o + w], py[i + o, o:o + w], pz[i + o, o:o + w]
        # tangents u (along the row) and v (down the column) span from a to b and from d to e
        bx, by, bz = px[i + o, o2:o2 + w], py[i + o, o2:o2 + w], pz[i + o, o2:o2 + w]
        ex, ey, ez = px[i + o2, o:o + w], py[i + o2, o:o + w], pz[i + o2, o:o + w]
        if central:
            ax, ay, az = px[i + o, 0:w], py[i + o, 0:w], pz[i + o, 0:w]
            dx, dy, dz = px[i, o:o + w], py[i, o:o + w], pz[i, o:o + w]
        else:
            ax, ay, az = cx, cy, cz
            dx, dy, dz = cx, cy, cz
        out_x, out_y, out_z = normals[0, i], normals[1, i], normals[2, i]
        for j in range(w):
            ux, uy, uz = bx[j] - ax[j], by[j] - ay[j], bz[j] - az[j]
            vx, vy, vz = ex[j] - dx[j], ey[j] - dy[j], ez[j] - dz[j]
            nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
            norm = np.sqrt(nx * nx + ny * ny + nz * nz)
            # toward the camera at the origin; no normal where the center or a stencil point has
            # no depth (NaN fails every comparison)
            scale = np.float32(1.0) / norm
            scale = -scale if nx * cx[j] + ny * cy[j] + nz * cz[j] > zero else scale
            valid = (cz[j] > zero) & (norm > zero)
            out_x[j] = nx * scale if valid else zero
            out_y[j] = ny * scale if valid else zero
            out_z[j] = nz * scale if valid else zero
    return normals


@numba.njit(cache=True)
def _edge_maps(planar, margin, normals, step, min_dot, jump_rel):
    """Edge values (Eq. 2), depth jumps and the surface map T (Eq. 3, no jump) of a window.

    Args:
        planar: (3, h + 2 margin, w + 2 margin) x, y, z planes around the window, NaN without depth.
        margin: rows and columns of ``planar`` on each side of the window (>= 1).
        normals: (3, h + 6 step, w + 6 step) normal planes of the window and a 3-step ring.
        step: pixels between the neighbours compared.
        min_dot: Eq. 3's threshold.
        jump_rel: the depth term's relative threshold; <= 0 switches it off.
    """
    h, w = planar.shape[1] - 2 * margin, planar.shape[2] - 2 * margin
    z_planar = planar[2]  # rows of a C-contiguous array: unit stride, which the vectoriser needs
    p = 3 * step
    s1, s2, s3 = step, 2 * step, 3 * step
    if not jump_rel > 0.0:
        jump_rel = np.float32(np.inf)
    edge_values = np.empty((h, w), dtype=np.float32)
    depth_jump = np.empty((h, w), dtype=np.bool_)
    surface = np.empty((h, w), dtype=np.uint8)
    sums = np.empty((4, w), dtype=np.float32)  # N, S, W, E dot products of one row
    third = np.float32(1.0 / 3.0)
    nan = np.float32(np.nan)
    zero = np.float32(0.0)
    for y in range(h):
        r = y + p
        sums[:] = zero
        north, south, west, east = sums[0], sums[1], sums[2], sums[3]
        for k in range(3):
            plane = normals[k]
            m = plane[r, p:p + w]
            n1, n2, n3 = plane[r - s1, p:p + w], plane[r - s2, p:p + w], plane[r - s3, p:p + w]
            d1, d2, d3 = plane[r + s1, p:p + w], plane[r + s2, p:p + w], plane[r + s3, p:p + w]
            w1, w2, w3 = plane[r, p - s1:p - s1 + w], plane[r, p - s2:p - s2 + w], plane[r, 0:w]
            e1, e2, e3 = plane[r, p + s1:p + s1 + w], plane[r, p + s2:p + s2 + w], plane[r, p + s3:p + s3 + w]
            for x in range(w):
                # the dot with the sum of 3 normals is the sum of the 3 dots
                north[x] += m[x] * (n1[x] + n2[x] + n3[x])
                south[x] += m[x] * (d1[x] + d2[x] + d3[x])
                west[x] += m[x] * (w1[x] + w2[x] + w3[x])
                east[x] += m[x] * (e1[x] + e2[x] + e3[x])
        mx, my, mz = normals[0, r, p:p + w], normals[1, r, p:p + w], normals[2, r, p:p + w]
        q, g = y + margin, margin
        z, up, down = z_planar[q, g:g + w], z_planar[q - 1, g:g + w], z_planar[q + 1, g:g + w]
        left, right = z_planar[q, g - 1:g - 1 + w], z_planar[q, g + 1:g + 1 + w]
        row_e, row_jump, row_surface = edge_values[y], depth_jump[y], surface[y]
        for x in range(w):
            ns = north[x] if north[x] < south[x] else south[x]
            we = west[x] if west[x] < east[x] else east[x]
            e = (ns if ns < we else we) * third
            zc, zu, zd, zl, zr = z[x], up[x], down[x], left[x], right[x]
            # relative to the nearer depth, so both sides of a step are marked alike; a NaN
            # neighbour fails the comparison (selects, not min(), which would not vectorise)
            jump = ((abs(zu - zc) > jump_rel * (zc if zc < zu else zu))
                    | (abs(zd - zc) > jump_rel * (zc if zc < zd else zd))
                    | (abs(zl - zc) > jump_rel * (zc if zc < zl else zl))
                    | (abs(zr - zc) > jump_rel * (zc if zc < zr else zr)))
            has_normal = (mx[x] != zero) | (my[x] != zero) | (mz[x] != zero)
            row_e[x] = e if has_normal else nan
            row_jump[x] = jump
            row_surface[x] = has_normal & (e > min_dot) & ~jump
    return edge_values, depth_jump, surface


def _maps(point_map: np.ndarray, rows: tuple[int, int], cols: tuple[int, int], config: DepthEdgeConfig):
    """Normals of the window and a 3-step ring (3 planes), the ring's width, and the window's
    depth, edge values, depth jumps and surface map."""
    reach = EDGE_REACH_PX * config.edge_step_px
    margin = reach + config.normal_offset_px
    planar = _planar_window(point_map, rows[0], rows[1], cols[0], cols[1], margin)
    normals = _normal_planes(planar, config.normal_offset_px, config.normal_stencil == "central")
    jump_rel = config.depth_jump_rel if config.depth_jump else 0.0
    edge_values, depth_jump, surface = _edge_maps(planar, margin, normals, config.edge_step_px,
                                                  np.float32(config.min_normal_dot), np.float32(jump_rel))
    return normals, reach, planar[2, margin:-margin, margin:-margin], edge_values, depth_jump, surface


@numba.njit(cache=True)
def _count_patches(labels, count, x0, y0, x1, y1):
    """Pixels of each label inside the box (SumOriginal) and in the whole window (SumExpanded)."""
    sum_original = np.zeros(count, dtype=np.int64)
    sum_expanded = np.zeros(count, dtype=np.int64)
    for r in range(labels.shape[0]):
        inside_rows = y0 <= r < y1
        for c in range(labels.shape[1]):
            label = labels[r, c]
            sum_expanded[label] += 1
            if inside_rows and x0 <= c < x1:
                sum_original[label] += 1
    return sum_original, sum_expanded


@numba.njit(cache=True)
def _grow_object_mask(labels, role, z, depth_jump, points, r0, c0, max_steps):
    """Object mask and points of a window: kept patches plus the unclaimed pixels nearest to them.

    Args:
        labels: (h, w) int32 patches of the window.
        role: per label, 1 = the object's patch, 0 = another patch, -1 = no patch (edge, small).
        z: (h, w) depth of the window, NaN without depth.
        depth_jump: (h, w) bool depth discontinuities.
        points: (H, W, 3) point map; the window starts at row ``r0``, column ``c0``.
        max_steps: how far pixels with depth in no patch are claimed, in 4-connected steps.

    Unclaimed pixels with depth go to the nearest patch, kept or not (breadth first). A pixel at
    a depth jump is claimed but passes nothing on: the two sides of a step each take their own
    pixel and never cross.

    Returns:
        (h, w) bool mask and (N, 3) float32 points of the object, in raster order.
    """
    height, width = labels.shape
    owner = np.empty((height, width), dtype=np.int8)  # 1 object, 0 other patch, -1 unclaimed
    for r in range(height):
        row_labels, row_owner = labels[r], owner[r]
        for c in range(width):
            row_owner[c] = role[row_labels[c]]
    queue = np.empty((height * width, 3), dtype=np.int32)  # row, column, steps taken
    tail = 0
    if max_steps > 0:
        # first ring: unclaimed pixels next to a patch (N, E, S, W decides ties)
        for r in range(height):
            for c in range(width):
                if owner[r, c] >= 0 or not z[r, c] > 0.0:
                    continue
                taker = -1  # patch pixels are never at a depth jump: they all pass their owner on
                if r > 0 and owner[r - 1, c] >= 0:
                    taker = owner[r - 1, c]
                elif c + 1 < width and owner[r, c + 1] >= 0:
                    taker = owner[r, c + 1]
                elif r + 1 < height and owner[r + 1, c] >= 0:
                    taker = owner[r + 1, c]
                elif c > 0 and owner[r, c - 1] >= 0:
                    taker = owner[r, c - 1]
                if taker >= 0:
                    queue[tail, 0], queue[tail, 1], queue[tail, 2] = r, c, taker
                    tail += 1
        # claimed only now, so that a pixel of the ring does not pass its owner on in this pass
        for i in range(tail):
            owner[queue[i, 0], queue[i, 1]] = queue[i, 2]
            queue[i, 2] = 1
    head = 0
    while head < tail:
        r, c, d = queue[head, 0], queue[head, 1], queue[head, 2]
        head += 1
        if d >= max_steps or depth_jump[r, c]:
            continue
        for dr, dc in ((-1, 0), (0, 1), (1, 0), (0, -1)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < height and 0 <= cc < width and owner[rr, cc] < 0 and z[rr, cc] > 0.0:
                owner[rr, cc] = owner[r, c]
                queue[tail, 0], queue[tail, 1], queue[tail, 2] = rr, cc, d + 1
                tail += 1
    mask = np.empty((height, width), dtype=np.bool_)
    count = 0
    for r in range(height):
        row_owner, row_mask = owner[r], mask[r]
        for c in range(width):
            row_mask[c] = row_owner[c] == 1
            count += row_mask[c]
    object_points = np.empty((count, 3), dtype=np.float32)
    i = 0
    for r in range(height):
        for c in range(width):
            if mask[r, c]:
                object_points[i, 0] = points[r0 + r, c0 + c, 0]
                object_points[i, 1] = points[r0 + r, c0 + c, 1]
                object_points[i, 2] = points[r0 + r, c0 + c, 2]
                i += 1
    return mask, object_points


def _patches(surface: np.ndarray, open_px: int = 0) -> tuple[int, np.ndarray]:
    """Region growing on T: the number of labels and (h, w) int32 4-connected patches, 0 = edge.

    4-connectivity, because an edge line one pixel wide that runs diagonally is only
    8-connected, and would let 8-connected surfaces leak through it.
    """
    if open_px > 0:
        surface = cv2.morphologyEx(surface, cv2.MORPH_OPEN, CROSS_3X3, iterations=open_px)
    # without stats: twice as fast, and Algorithm 2 counts the pixels anyway
    return cv2.connectedComponents(surface, connectivity=4, ltype=cv2.CV_32S)


def surface_patches(point_map: np.ndarray, window: tuple[int, int, int, int] | None = None,
                    config: DepthEdgeConfig = DepthEdgeConfig()) -> SurfaceMaps:
    """Algorithm 1, steps 1-5: normal, edge, thresholded and surface patch maps of a window.

    Args:
        point_map: (H, W, 3) float32 camera-frame points (the vertex map), NaN without depth.
        window: (x0, y0, x1, y1) integer pixels (x1, y1 exclusive), clipped to the image;
            None = the whole image. Neighbours outside it are read, so the normal and edge
            maps equal the whole image's; patches are connected inside the window.
        config: thresholds and stencil.

    Returns:
        The maps of the window; patch labels 1..n, -1 on edges and on dropped small patches.
    """
    height, width = point_map.shape[:2]
    if point_map.dtype != np.float32 or not point_map.flags.c_contiguous:
        point_map = np.ascontiguousarray(point_map, dtype=np.float32)  # the kernels' one signature
    x0, y0, x1, y1 = (0, 0, width, height) if window is None else window
    x0, x1 = min(max(int(x0), 0), width), min(max(int(x1), 0), width)
    y0, y1 = min(max(int(y0), 0), height), min(max(int(y1), 0), height)
    x1, y1 = max(x1, x0), max(y1, y0)
    if x1 == x0 or y1 == y0:
        h, w = y1 - y0, x1 - x0
        return SurfaceMaps((x0, y0, x1, y1), np.full((h, w, 3), np.nan, np.float32),
                           np.full((h, w), np.nan, np.float32), np.zeros((h, w), bool), np.zeros((h, w), bool),
                           np.full((h, w), EDGE_LABEL, np.int32))
    planes, pad, _, edge_values, depth_jump, surface = _maps(point_map, (y0, y1), (x0, x1), config)
    normals = np.moveaxis(planes[:, pad:pad + y1 - y0, pad:pad + x1 - x0], 0, -1).copy()
    normals[~normals.any(axis=-1)] = np.nan
    count, labels = _patches(surface, config.surface_open_px)
    areas = np.bincount(labels.ravel(), minlength=count)
    kept = areas >= config.min_patch_pixels
    kept[0] = False
    relabel = np.full(len(areas), EDGE_LABEL, dtype=np.int32)
    relabel[kept] = np.arange(1, int(kept.sum()) + 1, dtype=np.int32)
    return SurfaceMaps((x0, y0, x1, y1), normals, edge_values, depth_jump, surface.astype(bool), relabel[labels])


def _skipped(index: int, reason: SkipReason, window=(0, 0, 0, 0)) -> SegmentResult:
    return SegmentResult(index, np.empty((0, 3), np.float32), np.zeros((0, 0), bool), window, 0, reason)


def group_surfaces_by_box(labels: np.ndarray, box_in_window: tuple[int, int, int, int],
                          config: DepthEdgeConfig = DepthEdgeConfig(),
                          count: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Algorithm 2: which patches lie at least ``min_inside_fraction`` inside the box.

    Args:
        labels: (h, w) int32 patches of the expanded box's window (0 = edge, 1.. = patch).
        box_in_window: (x0, y0, x1, y1) pixels of the original box inside the window.
        config: the inside fraction and the smallest patch (smaller ones are never kept).
        count: number of labels (max + 1), when known.

    Returns:
        (n,) bool, True for the labels of the object's patches (never for 0), and (n,) int64
        pixels of each label in the window (SumExpanded).
    """
    x0, y0, x1, y1 = box_in_window
    count = int(labels.max()) + 1 if count is None else count
    sum_original, sum_expanded = _count_patches(labels, count, x0, y0, x1, y1)
    kept = (sum_original > 0) & (sum_original >= config.min_inside_fraction * sum_expanded)
    kept &= sum_expanded >= config.min_patch_pixels
    kept[0] = False
    return kept, sum_expanded


def segment_by_depth_edges(point_map: np.ndarray, detections: list[Detection],
                           config: DepthEdgeConfig = DepthEdgeConfig()) -> list[SegmentResult]:
    """Algorithm 1: each detection's object points from the depth edges around its box.

    Each detection is worked on its expanded box alone (see the module notes); a bad box gives
    a skip reason, never an exception.

    Args:
        point_map: (H, W, 3) float32 camera-frame points, NaN without depth.
        detections: boxes in pixels (masks, if any, are not used).
        config: segmentation settings.

    Returns:
        One result per detection, in order.
    """
    height, width = point_map.shape[:2]
    if point_map.dtype != np.float32 or not point_map.flags.c_contiguous:
        point_map = np.ascontiguousarray(point_map, dtype=np.float32)  # the kernels' one signature
    results = []
    for index, detection in enumerate(detections):
        box = box_pixels(detection.box, height, width)
        if isinstance(box, SkipReason):
            results.append(_skipped(index, box))
            continue
        c0, r0, c1, r1 = box
        if not np.isfinite(point_map[r0:r1, c0:c1, 2]).any():
            results.append(_skipped(index, SkipReason.NO_DEPTH, box))
            continue
        # B' from the box's own extent, not its clipped pixels, so a box cut by the image
        # border still gets its ring on the sides inside the image.
        x0, y0, x1, y1 = detection.box
        grow_x, grow_y = 0.5 * config.expand_ratio * (x1 - x0), 0.5 * config.expand_ratio * (y1 - y0)
        e0, f0 = max(int(np.floor(x0 - grow_x)), 0), max(int(np.floor(y0 - grow_y)), 0)
        e1, f1 = min(int(np.ceil(x1 + grow_x)), width), min(int(np.ceil(y1 + grow_y)), height)
        _, _, z, _, depth_jump, surface = _maps(point_map, (f0, f1), (e0, e1), config)
        count, labels = _patches(surface, config.surface_open_px)
        kept, areas = group_surfaces_by_box(labels, (c0 - e0, r0 - f0, c1 - e0, r1 - f0), config, count)
        # Small patches are noise inside some surface: they are reclaimed like edges.
        role = np.where(kept, 1, np.where(areas >= config.min_patch_pixels, 0, -1)).astype(np.int8)
        role[0] = -1
        mask, points = _grow_object_mask(labels, role, z, depth_jump, point_map, f0, e0, config.reclaim_edge_px)
        window = (e0, f0, e1, f1)
        num_kept = int(kept.sum())
        if len(points) < config.min_points:
            results.append(SegmentResult(index, np.empty((0, 3), np.float32), mask, window, num_kept,
                                         SkipReason.TOO_FEW_POINTS))
            continue
        results.append(SegmentResult(index, points, mask, window, num_kept))
    return results
