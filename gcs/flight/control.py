"""Sliding-mode path tracking with an adaptive wind estimate (paper eq. 5-6), sans I/O.

Frame and signs
---------------
Horizontal only, local NED: every ``Vec2`` is ``(north, east)`` in metres or m/s, the frame of
MAVLink ``LOCAL_POSITION_NED`` and ``SET_POSITION_TARGET_LOCAL_NED``, so a command ``(0, +v)``
flies east (docs/reliability.md item 13). Wind is the velocity of the air over ground: a wind
*towards* the north-east is ``(+, +)`` (``sitl_harness.physics.WindSettings`` uses the same
convention). A flight plan's way-points come in this order (`gcs.planfile.read.FlyPlan` gives
`gcs.core.frames.NorthEast` points); ``Vec2`` is a plain pair, as it holds velocities and wind
too, and the law's arithmetic builds many.

The law is written per axis of the current leg: ``along`` (unit tangent ``t``, towards the next
way-point) and ``cross`` (``n = t`` turned 90 deg clockwise, i.e. positive to the *right* of the
direction of travel). With scalar gains this equals the NED form; per-axis gains are per leg axis.

Law (paper eq. 5, boundary layer in place of Sgn)::

    X = p - p_d                                              position error
    v = -[K1 X + K2 sat(X / phi) + W0hat - pd_dot]            commanded velocity over the air
    W0hat_dot = Proj(A s(X)),  s(X) = c sat(X / c)            adaptation, |W0hat| <= w_max

The paper's derivation (docs/equations.md), checked: the vehicle obeys ``p_dot = v + w0 + dw``
(paper eq. 2), so ``X_dot = -K1 X - K2 sat(X/phi) - (W0hat - w0) + dw``. With ``W~ = W0hat - w0``
and ``V = 1/2 (X'X + W~'W~ / A)`` (scalar A), ``V_dot = -X'K1X - X'K2 sat(X/phi) + X'dw - X'W~ +
W~'W0hat_dot / A``; ``W0hat_dot = +A X`` cancels the cross term, leaving ``V_dot <= -X'K1X -
sum_i (K2_i - |dw_i|) |X_i| < 0`` outside the boundary layer when ``|dw_i| < K2_i``. The sign is
right: a wind towards +north pushes the vehicle ahead of p_d to the north, ``X_n > 0``, so
``W0hat_n`` grows positive and converges to ``+w0`` (the true wind, not its negative), and the
command subtracts it. Convergence of the estimate itself needs no persistent excitation: on the
invariant set ``X = 0`` the error dynamics give ``W~ = dw``, i.e. ``W0hat -> w0`` when gusts are
zero (LaSalle). Inside the boundary layer (|X_i| < phi) the law is linear with slope
``K1 + K2/phi``, so gusts leave an ultimate error of about ``|dw| / (K1 + K2/phi) < phi``.

One change to the paper's adaptation: it is driven by ``s(X) = c sat(X/c)`` (c =
``adapt_error_cap_m``), i.e. ``A X`` for small errors and at most ``A c`` per axis. With
``V = sum_i int_0^{X_i} s + W~'W~ / (2A)`` (positive definite, radially unbounded, as ``s`` is odd
and increasing) the same algebra gives ``V_dot = -sum_i |s(X_i)| (K1_i |X_i| + K2_i |sat(X_i /
phi)| - |dw_i|) <= 0`` outside the layer, so the argument survives; what it buys is that a
displacement (the paper's 15 m drift) is not integrated as if it were 7 m/s^2 worth of wind,
which otherwise makes the vehicle overshoot the line by several metres on its way back.

Projection: after each Euler step the estimate is projected back onto the ball ``|W| <= w_max``
(the Euclidean projection onto a convex set that contains the true wind never increases
``|W~|``, so V_dot <= 0 survives). Scalar A keeps that projection exact in the Lyapunov metric.

Feasibility: the feedback speed per axis is also capped at the speed from which the vehicle can
brake to a stop on the line, ``sqrt(2 a |X_i|)``; ``SmcGains`` checks that the cap is never below
K2 outside the layer, so the sliding condition is untouched.

Saturation priority: the command is the sum of the wind compensation ``-W0hat``, the cross-track
correction and the along-track motion (along feedback plus ``pd_dot``), taken in that order, each
shrunk only as far as needed to keep ``|v| <= v_max``. So the cross-track correction and the
wind compensation are honoured and the along-track speed gives way; only a cross-track demand
that alone exceeds what is left after the wind is clipped. Into a headwind this is what keeps the
line: the vehicle slows down along the line instead of sliding off it, which is how an
autopilot's uniform speed clip loses the line.

Reference: ``p_d`` moves along the way-point polyline at up to cruise speed, with the
acceleration ``accel_m_s2``, stopping at every main way-point (the corners of a BFP); its pace is
limited so the air speed needed to follow it, ``|pd_dot - W0hat|``, leaves ``v_reserve_m_s`` below
``v_max`` (into wind it slows instead of running away); it slows to a creep when the vehicle is
far from it (a gust blew it off: the paper's Fig. 7-8) and holds at each way-point until the
vehicle comes within the acceptance radius, or it has held ``hold_timeout_s`` without the
vehicle coming ``hold_progress_m`` closer, which marks it missed. Way-points are
resolved strictly in order, so none is skipped silently.

Time is passed in (the vehicle's own timestamps); the integration step is clamped to
``max_dt_s`` so a stalled loop does not resume with a jump of the estimate or the reference.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from gcs.core.errors import InputError

__all__ = [
    "POSITION_GAINS",
    "VARIANTS",
    "ControlState",
    "PathController",
    "ReferencePath",
    "ReferenceSettings",
    "SmcGains",
    "StepDiagnostics",
    "Variant",
    "WaypointEvent",
    "feedback_law",
    "project_to_ball",
    "reference_speed_limit",
    "saturate_priority",
]

Vec2 = tuple[float, float]  # (north, east): a position, m, or a velocity, m/s (module doc)
Variant = Literal["smc", "smc-fixed", "p"]
VARIANTS: tuple[Variant, ...] = ("smc", "smc-fixed", "p")


def _finite_positive(owner: str, name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise InputError(f"{owner}: {name}={value!r} must be a finite number > 0")


def _pair(owner: str, name: str, value: tuple[float, float]) -> None:
    if not (isinstance(value, tuple) and len(value) == 2):
        raise InputError(f"{owner}: {name}={value!r} must be a pair (along, cross)")
    for v in value:
        _finite_positive(owner, name, v)


# --- gains --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SmcGains:
    """Gains and limits of the law; pairs are (along-track, cross-track).

    Defaults from the vehicle (``sitl_harness.physics.VehicleLimits``: first-order velocity
    response tau = 0.3 s, 5 m/s^2, 12 m/s) and the issue's case (8 m/s wind, gusts bounded by
    2 m/s, cruise 5 m/s, 10 m swath). The small-signal slope of the law is ``K1 + K2/phi`` =
    2.5 1/s: with the lag the error loop is ``tau s^2 + s + K = 0``, damping
    ``1 / (2 sqrt(K tau))`` = 0.58 and K tau = 0.75, i.e. K well below 1/tau = 3.3 1/s.
    """

    # Outside the layer the restoring speed grows with K1 |X| on top of K2: 1 1/s recovers a
    # 15 m drift at v_max while keeping K1 tau = 0.3 (a third of the lag's stability limit).
    k1_per_s: tuple[float, float] = (1.0, 1.0)
    # Sliding gain: must exceed the gust bound (2 m/s in the issue) for the sliding condition;
    # 1.5x that leaves 1 m/s for estimate error and lag.
    k2_m_s: tuple[float, float] = (3.0, 3.0)
    # Boundary layer: K2/phi = 1.5 1/s brings the small-signal slope to 2.5 1/s (see above);
    # 2 m is well inside the corridor of half a lane (5 m at a 10 m swath, docs/reliability.md
    # item 12).
    phi_m: float = 2.0
    # Adaptation A: Routh for tau s^3 + s^2 + K s + A needs A < K / tau = 8.3 1/s^2; 0.5 puts
    # the integral pole near A/K = 0.2 rad/s (5 s): settled well within 30 s, and slow enough
    # that it estimates the mean wind while the sliding term rejects gusts faster than ~30 s.
    adapt_per_s2: float = 0.5
    # The adaptation is driven by the error saturated at this level, so it learns at most
    # A * cap = 0.5 m/s^2: an 8 m/s wind in ~20 s, while a 15 m displacement (which is not
    # wind) shifts the estimate by ~1.5 m/s during a 3 s recovery instead of ~7 m/s.
    adapt_error_cap_m: float = 1.0
    # Projection bound: the vehicle's own airspeed; a stronger wind cannot be flown anyway,
    # and the paper's 10 m/s case fits.
    w_max_m_s: float = 12.0
    # Output clip: below the vehicle's 12 m/s so its own uniform speed clip (which does not
    # keep cross-track priority) never engages.
    v_max_m_s: float = 11.0
    # Braking cap on the feedback speed towards the path (per leg axis): the largest v with
    # v lag + v^2 / (2 a) <= |X_i|, so a vehicle returning at v_max can stop on the line
    # instead of overshooting it. 4 m/s^2 is 80 % of the vehicle's 5 m/s^2. Validated so the
    # cap at |X| = phi still reaches K2 (the sliding condition needs the full K2 outside the
    # layer). brake_lag_s = 0.3 (the vehicle's tau, with brake 4.5) cuts the overshoot after a
    # 15 m drift (<= 3.2 m against <= 5.2 m in the tests) but also caps the feedback inside the
    # layer from ~1 m, which costs gust rejection (RMS cross-track up to 0.51 m against 0.46 m
    # in the tests' gusts); 0 keeps the law linear inside the layer.
    brake_m_s2: float = 4.0
    brake_lag_s: float = 0.0
    # Air speed the reference pace leaves free for feedback: the gust bound.
    v_reserve_m_s: float = 2.0
    # Longest step integrated at once (5 periods at 20 Hz); longer gaps are a stalled loop.
    max_dt_s: float = 0.25

    def __post_init__(self) -> None:
        owner = "SmcGains"
        _pair(owner, "k1_per_s", self.k1_per_s)
        _pair(owner, "k2_m_s", self.k2_m_s)
        for name in (
            "phi_m",
            "adapt_per_s2",
            "adapt_error_cap_m",
            "w_max_m_s",
            "v_max_m_s",
            "brake_m_s2",
            "max_dt_s",
        ):
            _finite_positive(owner, name, getattr(self, name))
        if not (math.isfinite(self.v_reserve_m_s) and 0 <= self.v_reserve_m_s < self.v_max_m_s):
            raise InputError(
                f"{owner}: v_reserve_m_s={self.v_reserve_m_s} must be in [0, v_max_m_s="
                f"{self.v_max_m_s})"
            )
        if not (math.isfinite(self.brake_lag_s) and self.brake_lag_s >= 0):
            raise InputError(f"{owner}: brake_lag_s={self.brake_lag_s} must be >= 0")
        # The braking speed at |X| = phi must reach K2: K2 lag + K2^2 / (2 a) <= phi.
        k2 = max(self.k2_m_s)
        reach_m = k2 * self.brake_lag_s + k2 * k2 / (2.0 * self.brake_m_s2)
        if reach_m > self.phi_m:
            raise InputError(
                f"{owner}: braking from K2={k2} m/s needs {reach_m:.3g} m > phi_m={self.phi_m}, "
                "so braking would undercut the sliding gain; raise brake_m_s2 or phi_m, or "
                "lower k2_m_s or brake_lag_s"
            )
        if max(self.k2_m_s) >= self.v_max_m_s:
            raise InputError(f"{owner}: k2_m_s={self.k2_m_s} must be < v_max_m_s={self.v_max_m_s}")


#: The law's gains on an autopilot that tracks a position target with velocity feed-forward
#: (``haucs fly --setpoints position``: ArduCopter GUIDED). Its own loop already closes the
#: position error at 400 Hz and rejects the wind (docs/plant.md), so the law adds a little on
#: top: small-signal slope K1 + K2/phi = 0.5 1/s next to the autopilot's own, and an adaptation
#: that learns only what the autopilot leaves (0.05 1/s^2). docs/tracking.md has the stability
#: argument on the identified plant and the margin.
POSITION_GAINS = SmcGains(
    k1_per_s=(0.2, 0.2),
    k2_m_s=(0.3, 0.3),
    phi_m=1.0,
    adapt_per_s2=0.05,
)


@dataclass(frozen=True, slots=True)
class ReferenceSettings:
    """How the reference point moves along the way-points."""

    cruise_m_s: float = 5.0  # the cruise speed
    # 1 m/s^2: 5 s to cruise; through the 0.3 s lag it costs ~tau a / K = 0.1 m of along error.
    accel_m_s2: float = 1.0
    # Within 2 m a way-point counts as reached (PX4's NAV_ACC_RAD default), well above the
    # tracking error and well below half the 10 m swath, so a neighbouring line never counts.
    acceptance_m: float = 2.0
    # The reference slows linearly from full pace at slow_error_m to creep at stop_error_m.
    slow_error_m: float = 3.0
    stop_error_m: float = 8.0
    # Never a full stop mid-leg: a controller with a standing error (no wind estimate) would
    # wait forever; 10 % of the pace still gives a blown-off vehicle time to come back.
    creep_fraction: float = 0.1
    # Longest hold at a way-point the vehicle does not reach, nor come hold_progress_m closer
    # to, before it is marked missed (a gust that blows it back for a while is waited out).
    hold_timeout_s: float = 15.0
    hold_progress_m: float = 0.5

    def __post_init__(self) -> None:
        owner = "ReferenceSettings"
        for name in (
            "cruise_m_s",
            "accel_m_s2",
            "acceptance_m",
            "slow_error_m",
            "stop_error_m",
            "hold_timeout_s",
            "hold_progress_m",
        ):
            _finite_positive(owner, name, getattr(self, name))
        if self.stop_error_m <= self.slow_error_m:
            raise InputError(
                f"{owner}: stop_error_m={self.stop_error_m} must be > slow_error_m="
                f"{self.slow_error_m}"
            )
        if not (math.isfinite(self.creep_fraction) and 0 < self.creep_fraction <= 1):
            raise InputError(f"{owner}: creep_fraction={self.creep_fraction} must be in (0, 1]")


# --- path ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ReferencePath:
    """A polyline of way-points (NED metres) with their kinds and precomputed arc lengths.

    Build it with :meth:`build`. ``kinds[i]`` is ``"main"`` or ``"observation"``; main
    way-points are where the reference stops (the corners of the pattern).
    """

    points_n_e_m: tuple[Vec2, ...]
    kinds: tuple[str, ...]
    arc_m: tuple[float, ...]  # arc length from the first way-point to each way-point
    tangents: tuple[Vec2, ...]  # unit direction of leg i (from point i to i + 1)
    stop_arcs_m: tuple[float, ...]  # arc of each main way-point, ascending

    @classmethod
    def build(
        cls, points_n_e_m: Sequence[Vec2], kinds: Sequence[str] | None = None
    ) -> ReferencePath:
        pts = tuple((float(p[0]), float(p[1])) for p in points_n_e_m)
        kk = tuple(kinds) if kinds is not None else ("main",) * len(pts)
        if len(pts) < 2:
            raise InputError(f"path: {len(pts)} way-points given; at least 2 are needed")
        if len(kk) != len(pts):
            raise InputError(f"path: {len(kk)} kinds for {len(pts)} way-points; give one each")
        arcs = [0.0]
        tangents: list[Vec2] = []
        for i, (p, k) in enumerate(zip(pts, kk, strict=True)):
            if not (math.isfinite(p[0]) and math.isfinite(p[1])):
                raise InputError(f"path: way-point {i} = {p} must be finite")
            if k not in ("main", "observation"):
                raise InputError(f"path: way-point {i} kind={k!r} must be 'main' or 'observation'")
            if i == 0:
                continue
            q = pts[i - 1]
            length = math.hypot(p[0] - q[0], p[1] - q[1])
            if length < 1e-3:
                raise InputError(
                    f"path: way-points {i - 1} and {i} are {length:.2g} m apart; remove duplicates"
                )
            arcs.append(arcs[-1] + length)
            tangents.append(((p[0] - q[0]) / length, (p[1] - q[1]) / length))
        # The last way-point always stops the reference, whatever its kind.
        stops = [a for a, k in zip(arcs, kk, strict=True) if k == "main"]
        if not stops or stops[-1] != arcs[-1]:
            stops.append(arcs[-1])
        return cls(pts, kk, tuple(arcs), tuple(tangents), tuple(stops))

    def __post_init__(self) -> None:
        n = len(self.points_n_e_m)
        if not (len(self.kinds) == len(self.arc_m) == n and len(self.tangents) == n - 1 >= 1):
            raise InputError("ReferencePath: inconsistent fields; use ReferencePath.build")

    @property
    def length_m(self) -> float:
        return self.arc_m[-1]

    def point_at(self, arc_m: float) -> tuple[Vec2, int]:
        """Position at arc length ``arc_m`` (clamped to the path) and the index of its leg."""
        s = min(max(arc_m, 0.0), self.arc_m[-1])
        leg = min(bisect.bisect_right(self.arc_m, s) - 1, len(self.tangents) - 1)
        a = self.points_n_e_m[leg]
        t = self.tangents[leg]
        d = s - self.arc_m[leg]
        return (a[0] + d * t[0], a[1] + d * t[1]), leg

    def closest_arc_m(self, position_n_e_m: Vec2) -> float:
        """Arc length of the point of the path nearest to ``position_n_e_m`` (first on ties)."""
        best_d2, best_s = math.inf, 0.0
        pn, pe = position_n_e_m
        for i, t in enumerate(self.tangents):
            a = self.points_n_e_m[i]
            length = self.arc_m[i + 1] - self.arc_m[i]
            u = min(max((pn - a[0]) * t[0] + (pe - a[1]) * t[1], 0.0), length)
            d2 = (a[0] + u * t[0] - pn) ** 2 + (a[1] + u * t[1] - pe) ** 2
            if d2 < best_d2 - 1e-12:
                best_d2, best_s = d2, self.arc_m[i] + u
        return best_s

    def distance_m(self, position_n_e_m: Vec2) -> float:
        """Distance from ``position_n_e_m`` to the nearest point of the path."""
        p, _ = self.point_at(self.closest_arc_m(position_n_e_m))
        return math.hypot(position_n_e_m[0] - p[0], position_n_e_m[1] - p[1])


# --- the pure law -------------------------------------------------------------------------------


def _sat(x: float) -> float:
    return -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)


def _brake_speed(distance_m: float, gains: SmcGains) -> float:
    """Largest speed v with ``v lag + v^2 / (2 a) <= distance``: the vehicle reacts after about
    its response time, then decelerates at ``brake_m_s2``."""
    a, lag = gains.brake_m_s2, gains.brake_lag_s
    return a * (math.sqrt(lag * lag + 2.0 * distance_m / a) - lag)


def feedback_law(x_along_cross_m: Vec2, gains: SmcGains, variant: Variant) -> Vec2:
    """Feedback part of the command in leg axes: ``-[K1 X + K2 sat(X/phi)]`` ("p": ``-K1 X``).

    Each axis is capped at the speed from which the vehicle can still stop on the path
    (``sqrt(2 brake |X_i|)`` with no lag allowance); by the check in ``SmcGains`` that cap is
    never below K2 outside the boundary layer, so it does not weaken the sliding condition.
    """
    out = [0.0, 0.0]
    for i in (0, 1):
        x = x_along_cross_m[i]
        mag = gains.k1_per_s[i] * abs(x)
        if variant != "p":
            mag += gains.k2_m_s[i] * abs(_sat(x / gains.phi_m))
        mag = min(mag, _brake_speed(abs(x), gains))
        out[i] = -math.copysign(mag, x)
    return out[0], out[1]


def saturate_priority(terms: Sequence[Vec2], v_max_m_s: float) -> tuple[Vec2, tuple[float, ...]]:
    """Sum vectors in priority order, each scaled by the largest factor in [0, 1] that keeps the
    running sum within ``v_max``; returns the sum and the factors (1.0: not clipped).

    The controller passes (wind compensation, cross-track correction, along-track motion), so
    the along-track part gives way first and the wind compensation last.
    """
    sn = se = 0.0
    vv = v_max_m_s * v_max_m_s
    factors: list[float] = []
    for dn, de in terms:
        dd = dn * dn + de * de
        if dd == 0.0:
            factors.append(1.0)
            continue
        en, ee = sn + dn, se + de
        if en * en + ee * ee <= vv:
            lam = 1.0
        else:
            # Largest lam with |s + lam d| = v_max; |s| <= v_max keeps the root real and >= 0.
            bd = sn * dn + se * de
            rest = max(vv - (sn * sn + se * se), 0.0)
            lam = min(max((-bd + math.sqrt(bd * bd + dd * rest)) / dd, 0.0), 1.0)
        factors.append(lam)
        sn += lam * dn
        se += lam * de
    return (sn, se), tuple(factors)


def project_to_ball(w_n_e_m_s: Vec2, w_max_m_s: float) -> Vec2:
    """Euclidean projection of the wind estimate onto ``|w| <= w_max``."""
    norm = math.hypot(w_n_e_m_s[0], w_n_e_m_s[1])
    if norm <= w_max_m_s:
        return w_n_e_m_s
    k = w_max_m_s / norm
    return w_n_e_m_s[0] * k, w_n_e_m_s[1] * k


def reference_speed_limit(
    tangent: Vec2, w_hat_n_e_m_s: Vec2, budget_m_s: float, cruise_m_s: float
) -> float:
    """Largest pace u in [0, cruise] along ``tangent`` with ``|u t - W0hat| <= budget``.

    ``|u t - W|^2 = (u - w_a)^2 + w_c^2`` with ``w_a``, ``w_c`` the wind along and across the
    leg, so ``u <= w_a + sqrt(budget^2 - w_c^2)``; a cross wind beyond the budget gives 0.
    """
    w_a = w_hat_n_e_m_s[0] * tangent[0] + w_hat_n_e_m_s[1] * tangent[1]
    w_c = -w_hat_n_e_m_s[0] * tangent[1] + w_hat_n_e_m_s[1] * tangent[0]
    room = budget_m_s * budget_m_s - w_c * w_c
    if room < 0.0:
        return 0.0
    return min(max(w_a + math.sqrt(room), 0.0), cruise_m_s)


# --- state and diagnostics ----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class WaypointEvent:
    """A way-point resolved: reached (vehicle within the acceptance radius) or missed (timeout)."""

    index: int
    kind: str
    t_s: float
    reached: bool


@dataclass(frozen=True, slots=True)
class ControlState:
    """Everything the loop carries from one step to the next (immutable)."""

    t_s: float | None  # time of the last step; None before the first
    w_hat_n_e_m_s: Vec2  # adaptive wind estimate W0hat
    ref_arc_m: float  # arc length of p_d along the path
    ref_speed_m_s: float  # pace of p_d over the last interval
    next_index: int  # first way-point not yet resolved (== len(points) when finished)
    hold_since_s: float | None  # since when the reference holds at next_index, no progress
    events: tuple[WaypointEvent, ...]  # resolved way-points, in order
    # The vehicle's closest approach to next_index while held (m); None when not holding.
    hold_closest_m: float | None = None


@dataclass(frozen=True, slots=True)
class StepDiagnostics:
    """What one step saw and did (all NED or leg axes as named)."""

    t_s: float
    dt_s: float  # integrated step (after clamping)
    leg: int  # index of the current leg (from way-point leg to leg + 1)
    ref_n_e_m: Vec2  # p_d
    ref_speed_m_s: float
    error_n_e_m: Vec2  # X = p - p_d
    along_track_m: float  # X along the leg: + ahead of p_d, - behind
    cross_track_m: float  # distance of p from the leg's line: + right of the direction of travel
    w_hat_n_e_m_s: Vec2
    command_n_e_m_s: Vec2
    saturated: bool
    along_shrunk: bool
    cross_clipped: bool  # the cross-track correction (or the wind compensation itself) was cut
    dt_clamped: bool
    slowed: bool  # the reference paced down because the vehicle is far from it
    holding: bool  # the reference waits at a way-point the vehicle has not reached
    resolved: tuple[WaypointEvent, ...]  # way-points resolved at this step
    done: bool  # every way-point resolved


# --- the loop -----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class PathController:
    """One AUP's tracking loop: ``step(t_s, position, state) -> (command, state, diagnostics)``."""

    path: ReferencePath
    gains: SmcGains = SmcGains()
    reference: ReferenceSettings = ReferenceSettings()
    variant: Variant = "smc"

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise InputError(f"controller variant={self.variant!r} must be one of {VARIANTS}")

    def initial_state(
        self, resume_from_n_e_m: Vec2 | None = None, w_hat_n_e_m_s: Vec2 = (0.0, 0.0)
    ) -> ControlState:
        """Start at the first way-point, or (``resume_from_n_e_m``) at the point of the path
        nearest to that position, with the way-points before it left out of the record."""
        arc = 0.0 if resume_from_n_e_m is None else self.path.closest_arc_m(resume_from_n_e_m)
        nxt = bisect.bisect_left(self.path.arc_m, arc)  # first way-point at or after arc
        w = (
            project_to_ball(w_hat_n_e_m_s, self.gains.w_max_m_s)
            if self.variant == "smc"
            else (0.0, 0.0)
        )
        return ControlState(None, w, arc, 0.0, nxt, None, ())

    def step(
        self,
        t_s: float,
        position_n_e_m: Vec2,
        state: ControlState,
        pace_cap_m_s: float = math.inf,
    ) -> tuple[Vec2, ControlState, StepDiagnostics]:
        """One control step at vehicle time ``t_s`` with the measured horizontal position;
        ``pace_cap_m_s`` caps the reference's pace (`gcs.flight.lean`: the autopilot's tilt)."""
        pn, pe = position_n_e_m
        if not (math.isfinite(pn) and math.isfinite(pe) and math.isfinite(t_s)):
            raise InputError(f"control step: t_s={t_s}, position={(pn, pe)} must be finite")
        g, ref, path = self.gains, self.reference, self.path
        n_pts = len(path.points_n_e_m)

        # Time: stale or repeated samples integrate nothing; a long gap integrates max_dt_s.
        dt = 0.0 if state.t_s is None else t_s - state.t_s
        dt = max(dt, 0.0)
        dt_clamped = dt > g.max_dt_s
        dt = min(dt, g.max_dt_s)

        # 1. Move the reference on at the pace chosen last step, never past an unresolved
        #    way-point.
        nxt = state.next_index
        limit = path.arc_m[nxt] if nxt < n_pts else path.arc_m[-1]
        arc = min(state.ref_arc_m + state.ref_speed_m_s * dt, limit)

        # 2. Resolve way-points in order: reached when the vehicle is within the acceptance
        #    radius, missed when the reference has held there longer than the timeout.
        events = state.events
        resolved: list[WaypointEvent] = []
        hold_since = state.hold_since_s
        closest = state.hold_closest_m
        while nxt < n_pts:
            wp = path.points_n_e_m[nxt]
            dist = math.hypot(pn - wp[0], pe - wp[1])
            if dist <= ref.acceptance_m:
                resolved.append(WaypointEvent(nxt, path.kinds[nxt], t_s, True))
            elif arc >= path.arc_m[nxt]:
                if hold_since is None or closest is None or dist < closest - ref.hold_progress_m:
                    hold_since, closest = t_s, dist  # (re)start the clock: it came closer
                if t_s - hold_since <= ref.hold_timeout_s:
                    break
                resolved.append(WaypointEvent(nxt, path.kinds[nxt], t_s, False))
            else:
                break
            nxt += 1
            hold_since = closest = None
        if resolved:
            events = events + tuple(resolved)
        holding = nxt < n_pts and arc >= path.arc_m[nxt]

        # 3. The current leg: while holding at way-point k (or at the end) it is the leg that
        #    arrives there, so cross-track error stays relative to the line just flown.
        (rn, re), leg = path.point_at(arc)
        if nxt >= n_pts:
            leg = len(path.tangents) - 1
        elif holding and nxt > 0:
            leg = nxt - 1
        t_n, t_e = path.tangents[leg]
        xn, xe = pn - rn, pe - re
        x_along = xn * t_n + xe * t_e
        # p_d lies on the leg's line, so this is also the vehicle's cross-track error.
        x_cross = -xn * t_e + xe * t_n
        err = math.hypot(xn, xe)

        # 4. Pace of the reference for the next interval.
        w_hat = state.w_hat_n_e_m_s
        slowed = err > ref.slow_error_m
        if holding or nxt >= n_pts:
            speed = 0.0
        else:
            # Pace the wind estimate lets the vehicle follow; floored at the creep so a wind
            # beyond the budget slows progress (saturation keeps the line) but never stalls it.
            target = reference_speed_limit(
                (t_n, t_e), w_hat, g.v_max_m_s - g.v_reserve_m_s, ref.cruise_m_s
            )
            target = max(min(target, pace_cap_m_s), ref.creep_fraction * ref.cruise_m_s)
            i_stop = bisect.bisect_left(path.stop_arcs_m, arc + 1e-9)
            to_stop = path.stop_arcs_m[min(i_stop, len(path.stop_arcs_m) - 1)] - arc
            # Brake to stop at the next main way-point; a small floor so it gets there.
            target = min(target, max(math.sqrt(2.0 * ref.accel_m_s2 * max(to_stop, 0.0)), 0.05))
            if slowed:
                f = (ref.stop_error_m - err) / (ref.stop_error_m - ref.slow_error_m)
                target *= max(f, ref.creep_fraction)
            speed = min(target, state.ref_speed_m_s + ref.accel_m_s2 * dt)
            if not (math.isfinite(speed) and speed >= 0.0):
                speed = 0.0

        # 5. The law in leg axes, then saturation in priority order: wind compensation first
        #    (without it the vehicle drifts), then the cross-track correction, then along-track
        #    motion (feedback and the reference's pace), which gives way.
        fb_a, fb_c = feedback_law((x_along, x_cross), g, self.variant)
        comp = (0.0, 0.0) if self.variant == "p" else (-w_hat[0], -w_hat[1])
        along = fb_a + speed
        cmd, (lam_w, lam_c, lam_a) = saturate_priority(
            (comp, (-fb_c * t_e, fb_c * t_n), (along * t_n, along * t_e)), g.v_max_m_s
        )
        shrunk = lam_a < 1.0
        clipped = lam_c < 1.0 or lam_w < 1.0

        # 6. Adaptation W0hat += A s(X) dt, then projection. No conditional integration while
        #    saturated: into a headwind the growing along-track error is exactly what teaches the
        #    estimate the headwind, which then slows the reference until the command fits again
        #    (freezing it there deadlocks at full speed behind the reference). The projection
        #    bounds any windup.
        new_w = w_hat
        if self.variant == "smc" and dt > 0.0:
            # s(X) = c sat(X/c) rather than X: the same for small errors, rate-limited beyond,
            # so a 15 m displacement is not mistaken for wind (module docstring).
            cap = g.adapt_error_cap_m
            dw_a = g.adapt_per_s2 * cap * _sat(x_along / cap) * dt
            dw_c = g.adapt_per_s2 * cap * _sat(x_cross / cap) * dt
            new_w = project_to_ball(
                (w_hat[0] + dw_a * t_n - dw_c * t_e, w_hat[1] + dw_a * t_e + dw_c * t_n),
                g.w_max_m_s,
            )

        new_state = ControlState(
            t_s=t_s if state.t_s is None else max(t_s, state.t_s),
            w_hat_n_e_m_s=new_w,
            ref_arc_m=arc,
            ref_speed_m_s=speed,
            next_index=nxt,
            hold_since_s=hold_since if holding else None,
            hold_closest_m=closest if holding else None,
            events=events,
        )
        diag = StepDiagnostics(
            t_s=t_s,
            dt_s=dt,
            leg=leg,
            ref_n_e_m=(rn, re),
            ref_speed_m_s=speed,
            error_n_e_m=(xn, xe),
            along_track_m=x_along,
            cross_track_m=x_cross,
            w_hat_n_e_m_s=new_w,
            command_n_e_m_s=cmd,
            saturated=shrunk or clipped,
            along_shrunk=shrunk,
            cross_clipped=clipped,
            dt_clamped=dt_clamped,
            slowed=slowed,
            holding=holding,
            resolved=tuple(resolved),
            done=nxt >= n_pts,
        )
        return cmd, new_state, diag
