"""The planned track, sampled: position, direction and curvature against arc length s.

Made by `autopilot.guidance.planner.plan_track`; used by the track guidance, the Euler
prediction against the track, and the scoring in `hil.track_metrics`. The track is stored as
nodes every `ds_m` of arc length (chord error below 2 cm at the least turning radius);
between nodes position is the chord, direction and curvature are interpolated, so
cross-track error and direction are continuous along and across the track.

Signs as in autopilot.guidance.path: the cross-track error is positive when the ship is to
the right (starboard side) of the track's direction theta; curvature is positive for a
starboard turn (theta growing).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from autopilot.guidance.frozen import fast_init
from autopilot.units import wrap_pi


# rows of PlannedTrack.nodes (the compiled kernels' view of the track)
N_S, N_NORTH, N_EAST, N_THETA, N_KAPPA, N_DKAPPA = 0, 1, 2, 3, 4, 5
N_DN, N_DE, N_DTH, N_DKA, N_DS, N_DDK = 6, 7, 8, 9, 10, 11


@fast_init
@dataclass(frozen=True)
class TrackPoint:
    """The nearest point of the track to a position."""

    s_m: float                  # arc length of the nearest point
    cross_m: float              # signed distance, positive right of the track
    theta_rad: float            # track direction there, clockwise from north, in [-pi, pi)
    kappa_per_m: float          # curvature there, positive to starboard
    dkappa_per_m2: float        # d kappa / d s


@dataclass(frozen=True)
class TurnInfo:
    """One planned turn (or an initial join) for diagnostics, scoring and warnings."""

    index: int                  # waypoint index of the turn (0: the join from the start pose)
    turn_rad: float             # signed course change of the polyline there
    radius_m: float             # arc radius used
    start_s_m: float            # where the curvature starts
    end_s_m: float              # where the track is straight again
    fitted: bool                # False: could not fit its legs; overshoots and rejoins


@dataclass(frozen=True)
class TrackWarning:
    """A turn that does not fit its legs at the least radius (said at upload)."""

    index: int                  # waypoint index in the planned polyline
    needed_radius_m: float | None   # radius that would fit, None when none does
    least_radius_m: float

    def text(self, label: str | None = None) -> str:
        """A STATUSTEXT (<= 50 characters), e.g. 'WP3 turn needs R<=210m (least 573m)'."""
        name = label or f"WP{self.index}"
        if self.needed_radius_m is None:
            msg = f"{name} turn cannot fit its legs: overshoots"
        else:
            msg = (f"{name} turn needs R<={self.needed_radius_m:.0f}m "
                   f"(least {self.least_radius_m:.0f}m)")
        return msg[:50]


class PlannedTrack:
    """A sampled planned track with nearest-point queries.

    Args:
        s, north, east, theta, kappa, dkappa: node arrays (theta unwrapped, continuous).
        waypoint_s: arc length at which each waypoint of the polyline counts as passed
            (index 0, the start, is 0); the last is the final waypoint.
        turns: the planned turns. warnings: turns that did not fit.
    """

    def __init__(self, s: np.ndarray, north: np.ndarray, east: np.ndarray, theta: np.ndarray,
                 kappa: np.ndarray, dkappa: np.ndarray, waypoint_s: tuple[float, ...],
                 turns: tuple[TurnInfo, ...], warnings: tuple[TrackWarning, ...],
                 waypoints: tuple[tuple[float, float], ...]) -> None:
        self.s = s
        self.north = north
        self.east = east
        self.theta = theta
        self.kappa = kappa
        self.dkappa = dkappa
        self.waypoint_s = waypoint_s
        self.turns = turns
        self.warnings = warnings
        self.waypoints = waypoints
        self.ds_m = float(s[1] - s[0]) if len(s) > 1 else 1.0
        self._dn = np.diff(north)
        self._de = np.diff(east)
        self._len2 = np.maximum(self._dn ** 2 + self._de ** 2, 1e-12)
        self._len = np.sqrt(self._len2)
        self._ds = np.maximum(np.diff(s), 1e-12)
        self._dth = np.diff(theta)
        self._dka = np.diff(kappa)
        # the same per segment as Python lists (scalar reads in locate without numpy scalars)
        self._l_north, self._l_east = north.tolist(), east.tolist()
        self._l_theta, self._l_kappa, self._l_dkappa = theta.tolist(), kappa.tolist(), dkappa.tolist()
        self._l_dn, self._l_de, self._l_len = self._dn.tolist(), self._de.tolist(), self._len.tolist()
        self._s_list = s.tolist()           # scalar access without numpy scalars (hot path)
        self._last_seg = len(s) - 2         # _index's upper bound
        self._length_m = float(s[-1])       # (read by every prediction: once, not per step)
        self.inv_ds = 1.0 / self.ds_m
        # one C-contiguous array of the node and segment values for the compiled kernels
        # (rows N_*: segment rows hold the difference to the next node, 0 at the last node)
        seg = lambda a: np.append(a, 0.0)  # noqa: E731
        self.nodes = np.ascontiguousarray(np.stack([
            s, north, east, theta, kappa, dkappa, seg(self._dn), seg(self._de), seg(self._dth),
            seg(self._dka), seg(self._ds), seg(np.diff(dkappa))]).astype(float))
        self._find_straights()

    def _find_straights(self) -> None:
        """The straight runs of the track: consecutive segments of one line.

        A segment is straight when curvature and its rate are 0 at both nodes and theta is
        the same; a run of them (with every node on the run's line within 1 um) is a line,
        where the nearest point of a position is the foot of its perpendicular: `locate` and
        the prediction then use that closed form (equal to the general search up to float
        round-off) instead of searching the nodes.
        """
        th, kap, dk = self.theta, self.kappa, self.dkappa
        nseg = len(self.s) - 1
        straight = ((kap[:-1] == 0.0) & (kap[1:] == 0.0) & (dk[:-1] == 0.0) & (dk[1:] == 0.0)
                    & (th[:-1] == th[1:]))
        self._seg_run = [-1] * max(nseg, 0)
        # (first segment, last segment, s at its start, s at its end, lowest and highest s
        #  that stay on it (-inf / inf at the track's ends, where s is clamped), anchor north,
        #  east, cos theta, sin theta, theta wrapped)
        self._runs: list[tuple[int, int, float, float, float, float, float, float, float, float,
                               float]] = []
        flags = straight.tolist()
        k = 0
        while k < nseg:
            if not flags[k]:
                k += 1
                continue
            first = k
            while k + 1 < nseg and flags[k + 1] and th[k + 1] == th[first]:
                k += 1
            last = k
            k += 1
            na, ea, t0 = float(self.north[first]), float(self.east[first]), float(th[first])
            c, sn = math.cos(t0), math.sin(t0)
            dn = self.north[first:last + 2] - na
            de = self.east[first:last + 2] - ea
            along = self.s[first:last + 2] - self.s[first]
            if (np.abs(de * c - dn * sn).max() > 1e-6
                    or np.abs(dn * c + de * sn - along).max() > 1e-6):
                continue                    # not one line after all: the general search
            s_lo, s_hi = float(self.s[first]), float(self.s[last + 1])
            run = (first, last, s_lo, s_hi, -math.inf if first == 0 else s_lo,
                   math.inf if last == nseg - 1 else s_hi, na, ea, c, sn, wrap_pi(t0))
            for j in range(first, last + 1):
                self._seg_run[j] = len(self._runs)
            self._runs.append(run)

    @property
    def length_m(self) -> float:
        return self._length_m

    @property
    def end_s_m(self) -> float:
        """Arc length of the final waypoint (the run-out beyond it follows the last leg)."""
        return self.waypoint_s[-1]

    def _index(self, s_m: float) -> int:
        # int(min(max(s_m / ds, 0.0), len(s) - 2)) without the builtins' call costs (NaN
        # still reaches int() and raises); it runs several times per control step
        x = s_m / self.ds_m
        if x < 0.0:
            x = 0.0
        last = self._last_seg
        return int(last if x > last else x)

    def at(self, s_m: float) -> tuple[float, float, float, float, float]:
        """(north, east, theta, kappa, dkappa) at arc length s_m (clamped to the track)."""
        s_m = min(max(s_m, 0.0), self.length_m)
        k = self._index(s_m)
        t = min(max((s_m - self.s[k]) / max(self.s[k + 1] - self.s[k], 1e-12), 0.0), 1.0)
        lerp = lambda arr: float(arr[k] + t * (arr[k + 1] - arr[k]))  # noqa: E731
        return (lerp(self.north), lerp(self.east), wrap_pi(lerp(self.theta)), lerp(self.kappa),
                lerp(self.dkappa))

    def locate(self, north_m: float, east_m: float, s_hint_m: float, back_m: float = 150.0,
               ahead_m: float = 400.0) -> TrackPoint:
        """Nearest point of the track within [s_hint - back, s_hint + ahead].

        When the nearest point is at the window's edge the window moves (up to 20 times),
        so a large jump is followed, but the search stays local: a track that comes back
        near itself (a loop) is not confused with its other branch.
        """
        lo = s_hint_m - back_m
        hi = s_hint_m + ahead_m
        if self._runs:
            # the whole window on one line: the nearest point is the foot of the perpendicular
            # when it lies inside the window (the argmin of the search below, up to round-off)
            i0 = self._index(lo)
            i1 = min(self._index(hi) + 1, len(self._seg_run))
            run = self._seg_run[i0]
            if run >= 0 and self._runs[run][1] >= i1 - 1:
                _, _, s_a, _, _, _, na, ea, c, sn, th = self._runs[run]
                dn, de = north_m - na, east_m - ea
                s_foot = s_a + (dn * c + de * sn)
                if self._s_list[i0] + 1e-6 < s_foot < self._s_list[i1] - 1e-6:
                    return TrackPoint(s_foot, de * c - dn * sn, th, 0.0, 0.0)
        for _ in range(20):
            i0 = self._index(lo)
            i1 = min(self._index(hi) + 1, len(self._dn))
            k, t, d2 = self._nearest_in(north_m, east_m, i0, i1)
            if k == i0 and t <= 0.0 and i0 > 0:
                lo, hi = lo - (ahead_m + back_m) * 0.5, lo + back_m
                continue
            if k == i1 - 1 and t >= 1.0 and i1 < len(self._dn):
                lo, hi = hi - back_m, hi + (ahead_m + back_m) * 0.5
                continue
            break
        return self._point(north_m, east_m, k, t, d2)

    def _nearest_in(self, n: float, e: float, i0: int, i1: int) -> tuple[int, float, float]:
        return _nearest_segment(self.nodes, n, e, i0, i1)

    def _point(self, n: float, e: float, k: int, t: float, d2: float) -> TrackPoint:
        cross = (-(n - self._l_north[k]) * self._l_de[k] + (e - self._l_east[k]) * self._l_dn[k]) \
            / self._l_len[k]
        dist = math.sqrt(d2)
        # (dist is NaN for a NaN position: NaN out, not 0)
        signed = math.copysign(dist, cross) if dist > 0.0 else (0.0 if dist == 0.0 else math.nan)
        th, kap, dk = self._l_theta, self._l_kappa, self._l_dkappa
        return TrackPoint(self._s_list[k] + t * self._l_len[k], signed,
                          wrap_pi(th[k] + t * (th[k + 1] - th[k])),
                          kap[k] + t * (kap[k + 1] - kap[k]), dk[k] + t * (dk[k + 1] - dk[k]))

    def locate_many(self, north_m: np.ndarray, east_m: np.ndarray, s_hint_m: np.ndarray,
                    half_window_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest points of many positions, each searched within +-half_window of its hint.

        Vectorised in two passes (nodes every 4 ds, then the segments around the best one).

        Returns:
            (s [m], signed cross-track error [m], theta [rad, unwrapped]) per position.
        """
        north_m = np.asarray(north_m, dtype=float)
        east_m = np.asarray(east_m, dtype=float)
        stride = 4
        last = len(self.s) - 1
        w = max(int(half_window_m / (self.ds_m * stride)), 1)
        base = np.clip(np.round(np.asarray(s_hint_m) / self.ds_m).astype(int), 0, last)
        idx = np.clip(base[:, None] + stride * np.arange(-w, w + 1)[None, :], 0, last)
        d2 = (self.north[idx] - north_m[:, None]) ** 2 + (self.east[idx] - east_m[:, None]) ** 2
        best = idx[np.arange(len(base)), np.argmin(d2, axis=1)]
        seg = np.clip(best[:, None] + np.arange(-stride, stride)[None, :], 0, last - 1)
        an, ae = self.north[seg], self.east[seg]
        dn, de = self._dn[seg], self._de[seg]
        pn, pe = north_m[:, None] - an, east_m[:, None] - ae
        t = np.clip((pn * dn + pe * de) / self._len2[seg], 0.0, 1.0)
        rn, re = pn - t * dn, pe - t * de
        dd = rn * rn + re * re
        j = np.argmin(dd, axis=1)
        rows = np.arange(len(base))
        k, tj = seg[rows, j], t[rows, j]
        cross = (-pn[rows, j] * de[rows, j] + pe[rows, j] * dn[rows, j]) / self._len[k]
        dist = np.sqrt(dd[rows, j])
        signed = np.where(cross < 0.0, -dist, dist)
        theta = self.theta[k] + tj * (self.theta[k + 1] - self.theta[k])
        return self.s[k] + tj * self._len[k], signed, theta

    def project_many(self, north_m: np.ndarray, east_m: np.ndarray, s_hint_m: np.ndarray,
                     iterations: int = 2) -> np.ndarray:
        """Signed cross-track errors of many positions by Newton steps along the track.

        From each hint, s moves by the along-track offset of the point in the track's local
        frame, divided by (1 - kappa y) (the local scale of a curved track), at most 400 m
        a step; after `iterations` steps the error is measured at the final s. Fast
        (compiled, `project_point`) and exact on straights; on curves it converges for
        points closer to the track than its radius, as the predicted points are.

        Returns:
            Signed cross-track errors [m], positive right of the track.
        """
        # the kernel's array type: float64, C order, writable (a copy only where not so)
        north_m = np.require(north_m, float, ("C", "W"))
        east_m = np.require(east_m, float, ("C", "W"))
        hints = np.require(np.broadcast_to(np.asarray(s_hint_m, dtype=float), north_m.shape),
                           float, ("C", "W"))
        return _project_all(self.nodes, self.inv_ds, self._last_seg, self.length_m,
                            north_m, east_m, hints, iterations)

    def turn_at(self, s_m: float) -> TurnInfo | None:
        """The turn whose curved part contains s_m, if any."""
        for tr in self.turns:
            if tr.start_s_m <= s_m <= tr.end_s_m:
                return tr
        return None


# The kernels are compiled when this module is imported (explicit signatures, from numba's
# cache after the first time: docs/architecture.md, "Compiled kernels"), never in a control step.
_NODES = "float64[:, ::1]"


@njit(f"float64({_NODES}, float64, int64, float64, float64, float64, float64, int64)", cache=True)
def project_point(nodes: np.ndarray, inv_ds: float, last: int, length: float, north: float,
                  east: float, s: float, iterations: int) -> float:
    """Signed cross-track error of one position by Newton steps from the hint s (compiled).

    The rule of `PlannedTrack.project_many`: s moves by the point's along-track offset in
    the track's local frame over (1 - kappa y), clamped to [0.3, 3], at most 400 m a step;
    the error is measured at the final s.
    """
    s = min(max(s, 0.0), length)
    cross = 0.0
    for it in range(iterations + 1):
        if s != s:          # NaN (from the position or the hint): no node index from it
            return math.nan
        k = min(int(s * inv_ds), last)
        t = (s - nodes[N_S, k]) / nodes[N_DS, k]
        dn = north - (nodes[N_NORTH, k] + t * nodes[N_DN, k])
        de = east - (nodes[N_EAST, k] + t * nodes[N_DE, k])
        th = nodes[N_THETA, k] + t * nodes[N_DTH, k]
        c, sn = math.cos(th), math.sin(th)
        cross = de * c - dn * sn
        if it == iterations:
            break
        kap = nodes[N_KAPPA, k] + t * nodes[N_DKA, k]
        scale = min(max(1.0 - kap * cross, 0.3), 3.0)
        step = min(max((dn * c + de * sn) / scale, -400.0), 400.0)
        s = min(max(s + step, 0.0), length)
    return cross


@njit(f"float64[::1]({_NODES}, float64, int64, float64, float64[::1], float64[::1], float64[::1],"
      " int64)", cache=True)
def _project_all(nodes: np.ndarray, inv_ds: float, last: int, length: float, north: np.ndarray,
                 east: np.ndarray, hints: np.ndarray, iterations: int) -> np.ndarray:
    out = np.empty(north.shape[0])
    for i in range(north.shape[0]):
        out[i] = project_point(nodes, inv_ds, last, length, north[i], east[i], hints[i], iterations)
    return out


@njit(f"Tuple((int64, float64, float64))({_NODES}, float64, float64, int64, int64)", cache=True)
def _nearest_segment(nodes: np.ndarray, north: float, east: float, i0: int,
                     i1: int) -> tuple[int, float, float]:
    """(k, t, squared distance) of the segment k in [i0, i1) nearest to the position, t in
    [0, 1] its foot's fraction along it (the first of equal distances), compiled."""
    best_k, best_t, best_d2 = i0, 0.0, math.inf
    for k in range(i0, i1):
        dn, de = nodes[N_DN, k], nodes[N_DE, k]
        pn, pe = north - nodes[N_NORTH, k], east - nodes[N_EAST, k]
        t = min(max((pn * dn + pe * de) / max(dn * dn + de * de, 1e-12), 0.0), 1.0)
        rn, re = pn - t * dn, pe - t * de
        d2 = rn * rn + re * re
        if d2 < best_d2:
            best_k, best_t, best_d2 = k, t, d2
    if best_d2 == math.inf:                 # a NaN position: NaN out, as numpy's argmin gives
        return i0, math.nan, math.nan
    return best_k, best_t, best_d2
