"""Centroid tracking of labelled parts (seed 000, Sec. III-C): gating, association, filtering.

Per frame: reject estimates whose oriented box has a side over 300 mm, associate the rest
by label to the nearest track within that label's distance threshold (else start a track),
then update each track's 10-frame moving average (Eq. 4) and its constant-velocity Kalman
filter over [x y z vx vy vz] with P0 = 1000 I6 (Eq. 5), R = 0.25^2 I3 (Eq. 6) and the
discrete constant white noise Q (Eq. 7). Tracks not observed in a frame are predicted only,
so a part stays known while occluded.

What the paper reports as the "filtered" centroid (Table III, computed at a constant rate)
is the Kalman filter's output; Eq. 4's 10-frame mean is the "steady" instantaneous centroid.
``TrackerConfig.output`` picks which of the two a track's ``centroid`` is.

Estimates must be in one fixed frame (robot base / world): a camera-frame centroid moves
whenever the camera does, and neither the gates nor the filter model that.

Notes on the paper's settings, measured in tests/test_track.py:

- R = 0.25^2 is far above real centroid noise (millimetres), so the filter smooths: at
  10 Hz its steady-state position error is 0.44 sigma of the measurement noise, while the
  10-frame mean reaches 1/sqrt(10) = 0.32 sigma on a part at rest; the filter follows
  constant-velocity motion without the mean's 0.45 s lag. With P0 = 1000 the second
  observation sets the velocity to the first difference, so a young track's prediction is
  noisy.
- The paper's greedy association with its 0.3 m bearing gate merges two bearings 0.1 m
  apart seen in one frame into one track (the second estimate joins the track the first
  just started); the default one-to-one assignment keeps them apart.
- Paper-exact: ``association="greedy"``, ``process_noise="fixed"``, ``kalman_measurement=
  "instantaneous"``, ``coast_velocity_half_life=inf`` (the paper says nothing of coasting).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Annotated, Literal

import numpy as np
from scipy.optimize import linear_sum_assignment

from manipercept.core.config import ConfigRule, Range
from manipercept.core.records import ObjectEstimate

# Cost given to gated-out pairs: far above any real distance sum, so the assignment first
# maximises the number of pairs inside the gates, then minimises their total distance.
_GATED_COST = 1.0e6


def q_discrete_white_noise(dt: float, variance: float = 1.0) -> np.ndarray:
    """Process noise of a constant-velocity model driven by piecewise-constant white acceleration.

    Per axis this is filterpy's ``Q_discrete_white_noise(dim=2, dt, var)``,
    ``var * [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]``; for dt = 0.1 and var = 1 it is
    1e-4 * [[0.25, 5], [5, 100]], the paper's Eq. 7.

    Returns:
        (6, 6) covariance for the state [x y z vx vy vz].
    """
    Q = np.zeros((6, 6))
    axis = np.arange(3)
    Q[axis, axis] = variance * dt**4 / 4.0
    Q[axis, axis + 3] = Q[axis + 3, axis] = variance * dt**3 / 2.0
    Q[axis + 3, axis + 3] = variance * dt**2
    return Q


def constant_velocity_transition(dt: float) -> np.ndarray:
    """(6, 6) state transition for [x y z vx vy vz] over dt seconds."""
    F = np.eye(6)
    F[:3, 3:] = dt * np.eye(3)
    return F


@dataclass(frozen=True)
class TrackerConfig:
    """Centroid tracker settings; the defaults are the paper's where it gives a value.

    Attributes:
        max_box_side: metres; an estimate whose OBB has any side longer is rejected (paper:
            0.3). Estimates without an OBB pass.
        box_check_exempt_labels: labels never rejected by box size (e.g. "rod" when the rods
            are longer than ``max_box_side`` and seen whole). Paper: none.
        gate_block, gate_bearing, gate_rod: association thresholds in metres for the labels
            "block", "bearing", "rod" (paper: 5, 0.3, 0.5).
        gate_default: threshold for any other label.
        label_gates: extra "label:metres" pairs, e.g. ("cylinder:0.1",); they override the
            fields above.
        association: "assignment" (one-to-one within a frame: scipy's linear_sum_assignment
            on distances, gated by the thresholds) or "greedy" (the paper: each estimate in
            turn updates its nearest track, so two estimates may update one track).
        window: frames in the moving average of the instantaneous centroids (Eq. 4: 10).
        initial_covariance: P0 = value * I6 (Eq. 5: 1000).
        measurement_sigma: metres; R = sigma^2 I3 (Eq. 6: 0.25).
        process_variance: white-acceleration variance of Q (Eq. 7: 1).
        process_noise: "scaled" builds Q for the real time between frames; "fixed" always uses
            ``process_noise_dt`` (the paper's Q of Eq. 7). The transition uses the real time
            step in both; at the paper's 10 Hz the two agree.
        process_noise_dt: seconds; the time step of the fixed Q (paper: 0.1).
        kalman_measurement: what the filter measures: "instantaneous" (this frame's centroid,
            the paper's order: threshold, then Kalman) or "average" (Eq. 4's mean, a cascade).
            Either way only the position is measured (R is 3 x 3), velocity starts at zero.
        output: which centroid a track reports as ``centroid``: "kalman" (the paper's
            filtered centroid) or "average" (Eq. 4).
        coast_velocity_half_life: seconds; while a track is unobserved its velocity decays
            with this half-life, so a noisy velocity estimate does not carry an occluded,
            usually static part away. ``inf`` coasts at constant velocity.
        max_unseen_time: seconds without an observation after which a track is dropped
            (default: never within an episode).
        axis_gate_rad: once a track has 3 axes, an axis further than this from their mean is
            not added (a false positive or a confused label associated to the track would
            pull a rod's axis) but held: when the held ones outnumber and outweigh the added
            ones, they change places; ``inf`` adds all (the paper has no axes).
        undirected_extras: names of estimate extras that are undirected unit vectors (axes);
            they are averaged with their signs aligned to the track's current value.
        extent_percentile: the tracked extent is this percentile, per sorted side, of the OBB
            extents seen: partial views underestimate a part's size, and a percentile below
            100 ignores the odd oversized box.
        extent_history: most recent OBB extents kept per track for that percentile.
    """

    max_box_side: Annotated[float, Range(0.0, 100.0)] = 0.3
    box_check_exempt_labels: tuple[str, ...] = ()
    gate_block: Annotated[float, Range(0.0, 100.0)] = 5.0
    gate_bearing: Annotated[float, Range(0.0, 100.0)] = 0.3
    gate_rod: Annotated[float, Range(0.0, 100.0)] = 0.5
    gate_default: Annotated[float, Range(0.0, 100.0)] = 0.5
    label_gates: tuple[str, ...] = ()
    association: Literal["assignment", "greedy"] = "assignment"
    window: Annotated[int, Range(1, 10000)] = 10
    initial_covariance: Annotated[float, Range(0.000001, 1e9)] = 1000.0
    measurement_sigma: Annotated[float, Range(0.000001, 100.0)] = 0.25
    process_variance: Annotated[float, Range(0.0, 1e6)] = 1.0
    process_noise: Literal["scaled", "fixed"] = "scaled"
    process_noise_dt: Annotated[float, Range(0.000001, 100.0)] = 0.1
    kalman_measurement: Literal["instantaneous", "average"] = "instantaneous"
    output: Literal["kalman", "average"] = "kalman"
    coast_velocity_half_life: Annotated[float, Range(0.001, math.inf)] = 0.5
    max_unseen_time: Annotated[float, Range(0.0, math.inf)] = math.inf
    undirected_extras: tuple[str, ...] = ("axis",)
    axis_gate_rad: Annotated[float, Range(0.0, math.inf)] = math.inf
    extent_percentile: Annotated[float, Range(0.0, 100.0)] = 90.0
    extent_history: Annotated[int, Range(1, 100000)] = 100

    def __post_init__(self) -> None:
        self.gates()


    def gates(self) -> dict[str, float]:
        """Association threshold per label (metres); labels not named use ``gate_default``."""
        gates = {"block": self.gate_block, "bearing": self.gate_bearing, "rod": self.gate_rod}
        for item in self.label_gates:
            label, _, value = item.rpartition(":")
            try:
                metres = float(value)
            except ValueError:
                label = ""
            if not label or not 0 <= metres < math.inf:
                raise ConfigRule(("label_gates",), f"item {item!r}: expected 'label:metres', metres finite and >= 0")
            gates[label] = metres
        return gates


@dataclass(frozen=True)
class Track:
    """One tracked part at the time of the latest frame, in the estimates' fixed frame.

    Arrays are read-only.

    Attributes:
        track_id: identity, increasing in order of first observation.
        label: class name.
        centroid: (3,) the configured output (``TrackerConfig.output``).
        centroid_filtered: (3,) Kalman filter position (predicted if not seen this frame).
        centroid_average: (3,) mean of the last ``window`` instantaneous centroids (Eq. 4).
        last_centroid: (3,) latest instantaneous centroid.
        velocity: (3,) Kalman filter velocity, metres per second.
        position_covariance: (3, 3) Kalman filter position covariance, m^2.
        num_observations: estimates associated so far.
        num_frames: frames processed since the track began (its own first included).
        first_seen, last_seen: stamps of the first and latest observation, seconds.
        extent: (3,) tracked OBB side lengths, sorted descending ("tracked dimensions"); None
            until an estimate with an OBB arrives.
        extras: running estimates of the estimates' extras: the mean of every value seen;
            undirected ones (``axis``) sign-aligned and unit length.
        frame_id: the fixed frame of all the numbers.
    """

    track_id: int
    label: str
    centroid: np.ndarray
    centroid_filtered: np.ndarray
    centroid_average: np.ndarray
    last_centroid: np.ndarray
    velocity: np.ndarray
    position_covariance: np.ndarray
    num_observations: int
    num_frames: int
    first_seen: float
    last_seen: float
    extent: np.ndarray | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    frame_id: str = "world"

    @property
    def hit_rate(self) -> float:
        """Fraction of the frames since the track began in which it was observed."""
        return self.num_observations / max(self.num_frames, 1)

    @property
    def axis(self) -> np.ndarray | None:
        """(3,) running undirected unit axis (e.g. a rod's), when the estimates carry one."""
        return self.extras.get("axis")


class _RunningExtras:
    """Running means of one track's extras; undirected ones sign-aligned, weighted by their
    length and reported with unit length.

    An axis the gate keeps out is held, not dropped: when the held axes outnumber and outweigh
    (length of their sign-aligned sum) the accepted ones, it was the track's first axes that
    were strays (a rod first seen end-on, a confused label), and the two sets change places.
    Without this, three stray axes at a track's start lock the gate on them for good (seed 0
    of rail-block: a rod track kept a perpendicular axis over 255 observations).
    """

    __slots__ = ("sums", "counts", "means", "held")

    def __init__(self) -> None:
        self.sums: dict[str, np.ndarray] = {}
        self.counts: dict[str, int] = {}
        self.means: dict[str, np.ndarray] = {}
        self.held: dict[str, tuple[np.ndarray, int]] = {}  # per axis: sum and count of the gated ones

    def add(self, extras: dict[str, np.ndarray], undirected: tuple[str, ...], gate_rad: float = math.inf) -> None:
        for name, value in extras.items():
            value = np.array(value, dtype=np.float64)
            is_axis = name in undirected
            if is_axis:
                # An axis's length is its weight (e.g. the information of the fit behind it):
                # the running axis is the weighted mean; unit axes weigh the same.
                norm = math.sqrt(float(np.dot(value.ravel(), value.ravel())))
                if not norm > 0.0:  # zero or NaN: no direction to add
                    continue
                mean = self.means.get(name)
                if (gate_rad < math.pi / 2 and self.counts.get(name, 0) >= 3 and mean is not None
                        and mean.shape == value.shape):
                    if abs(float(np.dot(value.ravel(), mean.ravel()))) / norm < math.cos(gate_rad):
                        self._hold(name, value)
                        continue
            total = self.sums.get(name)
            if total is None or total.shape != value.shape:
                self.sums[name], self.counts[name] = value, 1
                self.held.pop(name, None)
            else:
                total += _aligned(value, total) if is_axis else value
                self.counts[name] += 1
            self._update_mean(name, is_axis)

    def _hold(self, name: str, value: np.ndarray) -> None:
        held, count = self.held.get(name, (None, 0))
        held, count = (value if held is None else held + _aligned(value, held)), count + 1
        total = self.sums[name]
        if count > self.counts[name] and np.linalg.norm(held) > np.linalg.norm(total):
            self.held[name] = (total, self.counts[name])
            self.sums[name], self.counts[name] = held, count
            self._update_mean(name, True)
        else:
            self.held[name] = (held, count)

    def _update_mean(self, name: str, is_axis: bool) -> None:
        mean = self.sums[name] / self.counts[name]
        if is_axis:
            mean /= math.sqrt(float(np.dot(mean.ravel(), mean.ravel()))) or 1.0
        mean.flags.writeable = False
        self.means = {**self.means, name: mean}  # a new dict: earlier records keep theirs


def _aligned(axis: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``axis`` or ``-axis``, whichever points along ``reference`` (v and -v are one axis)."""
    return -axis if np.dot(axis.ravel(), reference.ravel()) < 0.0 else axis


@dataclass
class _TrackTable:
    """Per-track state in columns, one row per live track, first axis = track.

    Rows are added (:meth:`append`) and dropped (:meth:`keep`) in every column at once, so no
    column can fall out of step with the others; the filter steps update columns in place.

    Attributes:
        x: (n, 6) Kalman state [x y z vx vy vz].
        p: (n, 3) Kalman covariance per axis (p_pp, p_pv, p_vv): P0, R and Q are isotropic, so
            the 6 x 6 covariance stays kron(p, I3) for a 2 x 2 p, three identical 1-D filters.
        history: (n, window, 3) ring buffers of instantaneous centroids (Eq. 4).
        num_observations: (n,) estimates associated so far.
        last_centroid: (n, 3) latest instantaneous centroid.
        first_seen, last_seen: (n,) stamps of the first and latest observation.
        num_frames: (n,) frames processed since the track began.
        extent_history: (n, extent_history, 3) recent OBB extents, sides sorted (NaN = empty slot).
        num_extents: (n,) OBB extents seen so far.
        extent: (n, 3) the tracked percentile of ``extent_history``.
        track_id, label, extras: (n,) lists: identity, class, running extras.
    """

    x: np.ndarray
    p: np.ndarray
    history: np.ndarray
    num_observations: np.ndarray
    last_centroid: np.ndarray
    first_seen: np.ndarray
    last_seen: np.ndarray
    num_frames: np.ndarray
    extent_history: np.ndarray
    num_extents: np.ndarray
    extent: np.ndarray
    track_id: list[int]
    label: list[str]
    extras: list[_RunningExtras]

    @classmethod
    def empty(cls, window: int, extent_history: int) -> _TrackTable:
        return cls(x=np.zeros((0, 6)), p=np.zeros((0, 3)), history=np.zeros((0, window, 3)),
                   num_observations=np.zeros(0, dtype=np.int64), last_centroid=np.zeros((0, 3)),
                   first_seen=np.zeros(0), last_seen=np.zeros(0), num_frames=np.zeros(0, dtype=np.int64),
                   extent_history=np.zeros((0, extent_history, 3)), num_extents=np.zeros(0, dtype=np.int64),
                   extent=np.zeros((0, 3)), track_id=[], label=[], extras=[])

    def __len__(self) -> int:
        return len(self.track_id)

    def append(self, track_id: int, label: str, centroid: np.ndarray, stamp: float,
               initial_covariance: float) -> int:
        """Adds a track first seen at ``centroid`` (3,) at ``stamp``, not yet observed; returns its row.

        Its state starts at the centroid with zero velocity and P = P0.
        """
        window, history = self.history.shape[1], self.extent_history.shape[1]
        self._add_row(x=np.concatenate([centroid, np.zeros(3)]), p=[initial_covariance, 0.0, initial_covariance],
                      history=np.zeros((window, 3)), num_observations=0, last_centroid=centroid, first_seen=stamp,
                      last_seen=stamp, num_frames=0, extent_history=np.full((history, 3), np.nan), num_extents=0,
                      extent=np.zeros(3), track_id=track_id, label=label, extras=_RunningExtras())
        return len(self) - 1

    def keep(self, mask: np.ndarray) -> None:
        """Keeps the rows where the (n,) boolean ``mask`` is set, in every column."""
        kept = np.flatnonzero(mask)
        for column in fields(self):
            values = getattr(self, column.name)
            setattr(self, column.name, [values[i] for i in kept] if isinstance(values, list) else values[kept])

    def _add_row(self, **row) -> None:
        names = [column.name for column in fields(self)]
        if row.keys() != set(names):
            raise TypeError(f"a track row needs every column: missing {sorted(set(names) - row.keys())}, "
                            f"unknown {sorted(row.keys() - set(names))}")
        for name in names:
            values = getattr(self, name)
            if isinstance(values, list):
                values.append(row[name])
            else:
                setattr(self, name, np.concatenate([values, np.asarray(row[name], dtype=values.dtype)[None]]))


class CentroidTracker:
    """Tracks labelled centroids over frames; see the module docstring for the steps.

    Filter states of all tracks sit in the columns of one table (:class:`_TrackTable`), so
    prediction and the update of every associated track are a few batched numpy operations
    per frame.

    Attributes:
        last_track_ids: per estimate of the latest ``update``, the track id it went to, or
            None when its box was rejected.
    """

    def __init__(self, config: TrackerConfig = TrackerConfig()) -> None:
        if config.window < 1 or config.extent_history < 1:
            raise ValueError("window and extent_history must be at least 1")
        self.config = config
        self._gates = config.gates()
        self._r = config.measurement_sigma**2
        self._q_fixed = _q_per_axis(config.process_noise_dt, config.process_variance)
        self._model_dt = math.nan
        self.reset()

    def reset(self) -> None:
        """Forgets all tracks (a new episode)."""
        self._tracks = _TrackTable.empty(self.config.window, self.config.extent_history)
        self._next_id = 0
        self._stamp: float | None = None
        self._frame_dt = 0.0
        self._frame_id: str | None = None
        self.last_track_ids: list[int | None] = []

    # -- per frame ---------------------------------------------------------------------------
    def update(self, estimates: list[ObjectEstimate], stamp: float) -> list[Track]:
        """Advances all tracks to ``stamp`` and folds in this frame's estimates.

        Args:
            estimates: this frame's estimates, all in one fixed frame (``frame_id``).
            stamp: time of the frame in seconds, not earlier than the previous one.
        Returns:
            All live tracks, ordered by track id.
        Raises:
            ValueError: for a stamp earlier than the previous frame's, an estimate in the
                "camera" frame, or estimates in a frame other than the one the tracker started
                with.
        """
        self._check_frame(estimates)
        self._predict(stamp)
        accepted = [i for i, e in enumerate(estimates) if self._box_ok(e)]
        track_of: list[int | None] = [None] * len(estimates)
        if self.config.association == "greedy":
            self._associate_greedy(estimates, accepted, track_of, stamp)
        else:
            self._associate_one_to_one(estimates, accepted, track_of, stamp)
        observed = np.zeros(len(self._tracks), dtype=bool)
        observed[[t for t in track_of if t is not None]] = True
        self._damp_unobserved(~observed)
        self._tracks.num_frames += 1
        self.last_track_ids = [None if t is None else self._tracks.track_id[t] for t in track_of]
        self._drop_stale(stamp)
        return self.tracks()

    def tracks(self) -> list[Track]:
        """All live tracks as of the latest frame, ordered by track id."""
        table = self._tracks
        cfg = self.config
        positions = _frozen(table.x[:, :3])
        velocities = _frozen(table.x[:, 3:])
        covariances = _frozen(table.p[:, 0, None, None] * np.eye(3))
        filled = np.minimum(table.num_observations, cfg.window)[:, None]
        averages = _frozen(table.history.sum(axis=1) / np.maximum(filled, 1))
        lasts = _frozen(table.last_centroid)
        extents = _frozen(table.extent)
        outputs = positions if cfg.output == "kalman" else averages
        return [
            Track(
                track_id=table.track_id[i],
                label=table.label[i],
                centroid=outputs[i],
                centroid_filtered=positions[i],
                centroid_average=averages[i],
                last_centroid=lasts[i],
                velocity=velocities[i],
                position_covariance=covariances[i],
                num_observations=int(table.num_observations[i]),
                num_frames=int(table.num_frames[i]),
                first_seen=float(table.first_seen[i]),
                last_seen=float(table.last_seen[i]),
                extent=None if table.num_extents[i] == 0 else extents[i],
                extras=table.extras[i].means,
                frame_id=self._frame_id or "world",
            )
            for i in range(len(table))
        ]

    # -- steps -------------------------------------------------------------------------------
    def _check_frame(self, estimates: list[ObjectEstimate]) -> None:
        for estimate in estimates:
            if estimate.frame_id == "camera":
                raise ValueError("estimate in the camera frame; transform it into the robot base / world frame first "
                                 "(a camera-frame centroid moves whenever the camera does)")
            if self._frame_id is None:
                self._frame_id = estimate.frame_id
            elif estimate.frame_id != self._frame_id:
                raise ValueError(f"estimate in frame {estimate.frame_id!r}; the tracker works in {self._frame_id!r}")

    def _box_ok(self, estimate: ObjectEstimate) -> bool:
        if estimate.obb is None or estimate.label in self.config.box_check_exempt_labels:
            return True
        return bool(estimate.obb.extent.max() <= self.config.max_box_side)

    def _predict(self, stamp: float) -> None:
        stamp = float(stamp)
        previous = self._stamp
        dt = 0.0 if previous is None else stamp - previous
        if dt < 0.0:
            raise ValueError(f"stamp {stamp} is earlier than the previous frame's {previous}")
        self._stamp, self._frame_dt = stamp, dt
        if dt == 0.0 or len(self._tracks) == 0:
            return
        if dt != self._model_dt:  # frames mostly come at one rate: reuse Q
            scaled = self.config.process_noise == "scaled"
            self._q = _q_per_axis(dt, self.config.process_variance) if scaled else self._q_fixed
            self._model_dt = dt
        # x <- F x and P <- F P F^T + Q with F = [[I, dt I], [0, I]], per axis.
        self._tracks.x[:, :3] += dt * self._tracks.x[:, 3:]
        p = self._tracks.p  # in place, in this order: each line reads entries not yet updated
        p[:, 0] += 2.0 * dt * p[:, 1] + dt * dt * p[:, 2]
        p[:, 1] += dt * p[:, 2]
        p += self._q

    def _associate_one_to_one(self, estimates, accepted: list[int], track_of: list, stamp: float) -> None:
        table = self._tracks
        matched: list[tuple[int, int]] = []  # (estimate index, track index)
        if accepted and len(table):
            centroids = np.array([estimates[i].centroid for i in accepted], dtype=np.float64)
            gates = np.array([self._gates.get(estimates[i].label, self.config.gate_default) for i in accepted])
            same_label = np.array([estimates[i].label for i in accepted])[:, None] == np.array(table.label)[None, :]
            distances = np.linalg.norm(centroids[:, None, :] - table.x[None, :, :3], axis=2)
            feasible = same_label & (distances <= gates[:, None])
            if feasible.sum(axis=1).max() <= 1 and feasible.sum(axis=0).max() <= 1:
                rows, cols = np.nonzero(feasible)  # no track or estimate has a rival: nothing to solve
            else:
                # One problem for all labels: pairs across labels or gates cost _GATED_COST,
                # so the solution is the per-label one-to-one assignment with the most pairs.
                rows, cols = linear_sum_assignment(np.where(feasible, distances, _GATED_COST))
                inside = feasible[rows, cols]
                rows, cols = rows[inside], cols[inside]
            matched = [(accepted[r], int(c)) for r, c in zip(rows, cols)]
        if matched:
            self._observe([t for _, t in matched], [estimates[i] for i, _ in matched], stamp)
            for i, t in matched:
                track_of[i] = t
        for i in accepted:
            if track_of[i] is None:
                track_of[i] = self._start_track(estimates[i], stamp)

    def _associate_greedy(self, estimates, accepted: list[int], track_of: list, stamp: float) -> None:
        # The paper's rule, one estimate at a time against all tracks known so far (including
        # those started earlier in this frame); a track may be updated twice in one frame.
        for i in accepted:
            estimate = estimates[i]
            candidates = [t for t, track_label in enumerate(self._tracks.label) if track_label == estimate.label]
            gate = self._gates.get(estimate.label, self.config.gate_default)
            if candidates:
                distances = np.linalg.norm(self._tracks.x[candidates, :3] - np.asarray(estimate.centroid), axis=1)
                nearest = int(np.argmin(distances))
                if distances[nearest] <= gate:
                    self._observe([candidates[nearest]], [estimate], stamp)
                    track_of[i] = candidates[nearest]
                    continue
            track_of[i] = self._start_track(estimate, stamp)

    def _observe(self, tracks: list[int], estimates: list[ObjectEstimate], stamp: float) -> None:
        """Folds one estimate into each of ``tracks`` (distinct indices): average, then Kalman."""
        table = self._tracks
        cfg = self.config
        index = np.asarray(tracks)
        centroids = np.array([e.centroid for e in estimates], dtype=np.float64)
        table.history[index, table.num_observations[index] % cfg.window] = centroids
        table.num_observations[index] += 1
        table.last_centroid[index] = centroids
        table.last_seen[index] = stamp
        if cfg.kalman_measurement == "average":
            filled = np.minimum(table.num_observations[index], cfg.window)[:, None]
            measured = table.history[index].sum(axis=1) / filled
        else:
            measured = centroids
        self._kalman_update(index, measured)
        boxes = {k: e.obb for k, e in enumerate(estimates) if e.obb is not None}
        if boxes:
            self._add_extents(index[list(boxes)], np.array([box.extent for box in boxes.values()], dtype=np.float64))
        for t, estimate in zip(tracks, estimates):
            if estimate.extras:
                table.extras[t].add(estimate.extras, cfg.undirected_extras, cfg.axis_gate_rad)

    def _add_extents(self, index: np.ndarray, extents: np.ndarray) -> None:
        table = self._tracks
        # Sides sorted, because a box's axis order says nothing about the part's.
        history = self.config.extent_history
        table.extent_history[index, table.num_extents[index] % history] = -np.sort(-extents, axis=1)
        table.num_extents[index] += 1
        seen = np.sort(table.extent_history[index], axis=1)  # empty (NaN) slots sort last
        filled = np.minimum(table.num_extents[index], history)
        rank = np.rint(self.config.extent_percentile / 100.0 * (filled - 1)).astype(np.intp)
        table.extent[index] = seen[np.arange(len(index)), rank]

    def _kalman_update(self, index: np.ndarray, measured: np.ndarray) -> None:
        table = self._tracks
        # Position-only measurement (H = [I3 0]): the paper's R is 3 x 3, so its "velocity
        # (assumed zero)" can only be the initial state, not a measurement.
        pp, pv, vv = table.p[index].T
        gain_position, gain_velocity = pp / (pp + self._r), pv / (pp + self._r)  # K = [kp I3; kv I3]
        innovation = measured - table.x[index, :3]
        table.x[index, :3] += gain_position[:, None] * innovation
        table.x[index, 3:] += gain_velocity[:, None] * innovation
        # P <- (I - K H) P
        keep = 1.0 - gain_position
        table.p[index] = np.column_stack([keep * pp, keep * pv, vv - gain_velocity * pv])

    def _start_track(self, estimate: ObjectEstimate, stamp: float) -> int:
        centroid = np.asarray(estimate.centroid, dtype=np.float64).reshape(3)
        index = self._tracks.append(self._next_id, estimate.label, centroid, stamp, self.config.initial_covariance)
        self._next_id += 1
        # State starts at the first centroid with zero velocity; the first update then only
        # shrinks P from P0 (the same as filterpy started at zero, to within R / P0).
        self._observe([index], [estimate], stamp)
        return index

    def _damp_unobserved(self, unobserved: np.ndarray) -> None:
        half_life = self.config.coast_velocity_half_life
        if self._frame_dt == 0.0 or not math.isfinite(half_life) or not np.any(unobserved):
            return
        # Each unobserved frame decays the velocity (and its covariance rows) over its dt.
        decay = 0.5 ** (self._frame_dt / half_life)
        index = np.flatnonzero(unobserved)
        self._tracks.x[index, 3:] *= decay
        self._tracks.p[index, 1] *= decay
        self._tracks.p[index, 2] *= decay * decay

    def _drop_stale(self, stamp: float) -> None:
        keep = (stamp - self._tracks.last_seen) <= self.config.max_unseen_time
        if not np.all(keep):
            self._tracks.keep(keep)


def _q_per_axis(dt: float, variance: float) -> np.ndarray:
    """(3,) the (position, position-velocity, velocity) entries of Q for one axis."""
    return variance * np.array([dt**4 / 4.0, dt**3 / 2.0, dt**2])


def _frozen(array: np.ndarray) -> np.ndarray:
    copy = array.copy()
    copy.flags.writeable = False
    return copy
