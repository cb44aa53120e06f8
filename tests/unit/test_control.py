"""Tests of the sliding-mode path tracker (gcs.flight.control), with a kinematic plant in sim time.

The plant (tests only): ``p_dot = v_actual + w0 + dw(t)``, where ``v_actual`` follows the command
through a first-order lag (tau = 0 for none) and, optionally, the simulator's acceleration limit.
Gusts are seeded. Two gust models:

- ``BandGust``: per NED axis a sum of three sinusoids with periods in [2, 8] s and random phases,
  amplitudes 2/3 m/s each, so ``|dw_axis| <= 2 m/s`` (the issue's 2 m/s gust intensity as a
  bound, below K2 = 3 m/s) and the mean over any 30 s window is ~0: "the true mean" is w0.
- ``ClippedGaussMarkov``: the simulator's first-order Gauss-Markov process, clipped to the same
  bound; it has slow content, so the wind estimate is compared with the mean of the wind that
  actually blew over the window.

Way-point numbering in the paper's drift scenario: main way-points counted from 1 in flight order
(main way-point 4 is the fourth corner), 4 observation points between each two.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.core.errors import InputError
from gcs.flight.control import (
    ControlState,
    PathController,
    ReferencePath,
    ReferenceSettings,
    SmcGains,
    StepDiagnostics,
    Variant,
    feedback_law,
    project_to_ball,
    reference_speed_limit,
    saturate_priority,
)
from gcs.planning.coverage import observation_points

Vec2 = tuple[float, float]
DT_S = 0.02  # 50 Hz loop, the top of the 20-50 Hz
TAU_S = 0.3  # sitl_harness.physics.VehicleLimits.velocity_tau_s
ACCEL_M_S2 = 5.0  # sitl_harness.physics.VehicleLimits.max_accel_m_s2
GAINS = SmcGains()
FAST = settings(max_examples=75, deadline=None, derandomize=True)
SLOW = settings(max_examples=15, deadline=None, derandomize=True)


# --- helpers: pattern, gusts, plant -------------------------------------------------------------


def bfp(
    lines: int = 4,
    length_m: float = 50.0,
    swath_m: float = 10.0,
    heading_deg: float = 90.0,
    per_leg: int = 4,
) -> ReferencePath:
    """A back-and-forth pattern (NED): lines along ``heading_deg``, stacked to its right."""
    h = math.radians(heading_deg)
    t = (math.cos(h), math.sin(h))
    n = (-t[1], t[0])
    mains: list[Vec2] = []
    for i in range(lines):
        a = (i * swath_m * n[0], i * swath_m * n[1])
        b = (a[0] + length_m * t[0], a[1] + length_m * t[1])
        mains += [a, b] if i % 2 == 0 else [b, a]
    wps = observation_points(mains, per_leg)
    return ReferencePath.build([p for p, _ in wps], [k for _, k in wps])


def wind_towards(speed_m_s: float, azimuth_deg: float) -> Vec2:
    a = math.radians(azimuth_deg)
    return speed_m_s * math.cos(a), speed_m_s * math.sin(a)


class BandGust:
    """Bounded, zero-mean gusts: three sinusoids per axis (see the module docstring)."""

    def __init__(self, rng: random.Random, bound_m_s: float = 2.0) -> None:
        self.parts = [
            [
                (bound_m_s / 3, 2 * math.pi / rng.uniform(2.0, 8.0), rng.uniform(0, 2 * math.pi))
                for _ in range(3)
            ]
            for _ in range(2)
        ]

    def __call__(self, t_s: float) -> Vec2:
        n, e = (sum(a * math.sin(w * t_s + ph) for a, w, ph in axis) for axis in self.parts)
        return n, e


class ClippedGaussMarkov:
    """The simulator's gust process (exact discretisation), clipped to a bound, per axis."""

    def __init__(
        self,
        rng: random.Random,
        sigma_m_s: float,
        tau_s: float,
        bound_m_s: float,
        dt_s: float = DT_S,
    ) -> None:
        self.rng, self.sigma, self.bound = rng, sigma_m_s, bound_m_s
        self.a = math.exp(-dt_s / tau_s)
        self.v = [rng.gauss(0, sigma_m_s), rng.gauss(0, sigma_m_s)]

    def __call__(self, t_s: float) -> Vec2:
        k = self.sigma * math.sqrt(1 - self.a * self.a)
        self.v = [self.a * x + k * self.rng.gauss(0, 1) for x in self.v]
        b = self.bound
        return max(-b, min(b, self.v[0])), max(-b, min(b, self.v[1]))


@dataclass
class Sample:
    t_s: float
    p: Vec2
    d: StepDiagnostics
    wind: Vec2  # total wind acting over the next interval


@dataclass
class Run:
    path: ReferencePath
    samples: list[Sample] = field(default_factory=list)
    state: ControlState | None = None
    pushes: dict[int, float] = field(default_factory=dict)  # way-point index -> time of push

    def on_lines(self, t_min_s: float) -> list[float]:
        """Cross-track errors on the flight lines (every other main-to-main leg), t >= t_min."""
        line_legs = self.line_legs()
        return [
            s.d.cross_track_m for s in self.samples if s.t_s >= t_min_s and s.d.leg in line_legs
        ]

    def line_legs(self) -> set[int]:
        mains = [i for i, k in enumerate(self.path.kinds) if k == "main"]
        legs: set[int] = set()
        for j in range(0, len(mains) - 1, 2):  # legs 1-2, 3-4, ... of the mains are the lines
            legs.update(range(mains[j], mains[j + 1]))
        return legs


def simulate(
    ctrl: PathController,
    *,
    wind: Vec2 = (0.0, 0.0),
    gust: Callable[[float], Vec2] | None = None,
    tau_s: float = TAU_S,
    accel_m_s2: float = math.inf,
    t_end_s: float = 400.0,
    start: Vec2 | None = None,
    state: ControlState | None = None,
    pushes: dict[int, Vec2] | None = None,
    dt_s: float = DT_S,
) -> Run:
    """Closed loop: controller at 1/dt_s Hz on the kinematic plant, until done or t_end_s."""
    run = Run(ctrl.path)
    p = list(start if start is not None else ctrl.path.points_n_e_m[0])
    v = [0.0, 0.0]
    st_ = state if state is not None else ctrl.initial_state()
    todo = dict(pushes or {})
    alpha = 1.0 if tau_s <= 0 else 1.0 - math.exp(-dt_s / tau_s)
    k = 0
    while True:
        t = k * dt_s
        cmd, st_, d = ctrl.step(t, (p[0], p[1]), st_)
        dw = gust(t) if gust is not None else (0.0, 0.0)
        w = (wind[0] + dw[0], wind[1] + dw[1])
        run.samples.append(Sample(t, (p[0], p[1]), d, w))
        for ev in d.resolved:
            if ev.index in todo:  # instantaneous drift, as in the paper's Fig. 8
                dn, de = todo.pop(ev.index)
                p[0] += dn
                p[1] += de
                run.pushes[ev.index] = t
        if d.done or t >= t_end_s:
            break
        dv = [(cmd[i] - v[i]) * alpha for i in (0, 1)]
        m = math.hypot(dv[0], dv[1])
        if m > accel_m_s2 * dt_s:
            dv = [x * accel_m_s2 * dt_s / m for x in dv]
        v = [v[i] + dv[i] for i in (0, 1)]
        p = [p[i] + (v[i] + w[i]) * dt_s for i in (0, 1)]
        k += 1
    run.state = st_
    return run


def rms(xs: list[float]) -> float:
    return math.sqrt(sum(x * x for x in xs) / len(xs))


def mains_in_order(run: Run) -> list[int]:
    assert run.state is not None
    return [e.index for e in run.state.events if e.kind == "main" and e.reached]


def main_indices(path: ReferencePath) -> list[int]:
    return [i for i, k in enumerate(path.kinds) if k == "main"]


# --- settings and path validation ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"k1_per_s": (0.0, 1.0)}, "k1_per_s"),
        ({"k1_per_s": (1.0,)}, "k1_per_s"),
        ({"k2_m_s": (3.0, math.nan)}, "k2_m_s"),
        ({"phi_m": -1.0}, "phi_m"),
        ({"adapt_per_s2": 0.0}, "adapt_per_s2"),
        ({"w_max_m_s": math.inf}, "w_max_m_s"),
        ({"v_max_m_s": 0.0}, "v_max_m_s"),
        ({"brake_m_s2": 1.0}, "brake_m_s2"),  # < K2^2/(2 phi) = 2.25
        ({"v_reserve_m_s": 11.0}, "v_reserve_m_s"),
        ({"k2_m_s": (12.0, 12.0), "brake_m_s2": 100.0}, "k2_m_s"),
        ({"max_dt_s": 0.0}, "max_dt_s"),
    ],
)
def test_bad_gains_are_refused_with_the_field_named(
    kwargs: dict[str, object], fragment: str
) -> None:
    with pytest.raises(InputError, match=fragment):
        SmcGains(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"cruise_m_s": 0.0}, "cruise_m_s"),
        ({"acceptance_m": -2.0}, "acceptance_m"),
        ({"slow_error_m": 8.0, "stop_error_m": 8.0}, "stop_error_m"),
        ({"creep_fraction": 0.0}, "creep_fraction"),
        ({"hold_timeout_s": math.nan}, "hold_timeout_s"),
    ],
)
def test_bad_reference_settings_are_refused(kwargs: dict[str, object], fragment: str) -> None:
    with pytest.raises(InputError, match=fragment):
        ReferenceSettings(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("points", "kinds", "fragment"),
    [
        ([(0.0, 0.0)], None, "at least 2"),
        ([(0.0, 0.0), (0.0, 0.0), (5.0, 0.0)], None, "duplicates"),
        ([(0.0, 0.0), (math.nan, 1.0)], None, "finite"),
        ([(0.0, 0.0), (1.0, 1.0)], ["main", "corner"], "kind"),
        ([(0.0, 0.0), (1.0, 1.0)], ["main"], "kinds"),
    ],
)
def test_bad_paths_are_refused(points: list[Vec2], kinds: list[str] | None, fragment: str) -> None:
    with pytest.raises(InputError, match=fragment):
        ReferencePath.build(points, kinds)


def test_unknown_variant_and_non_finite_position_are_refused() -> None:
    path = bfp(lines=2)
    with pytest.raises(InputError, match="variant"):
        PathController(path, variant="pid")  # type: ignore[arg-type]
    ctrl = PathController(path)
    with pytest.raises(InputError, match="finite"):
        ctrl.step(0.0, (math.nan, 0.0), ctrl.initial_state())


# --- pure pieces --------------------------------------------------------------------------------

finite = st.floats(-1e6, 1e6, allow_nan=False)
vec = st.tuples(finite, finite)


@FAST
@given(st.lists(vec, min_size=1, max_size=4), st.floats(0.1, 50.0))
def test_priority_saturation_bounds_the_sum_and_keeps_earlier_terms(
    terms: list[Vec2], v_max: float
) -> None:
    (sn, se), lams = saturate_priority(terms, v_max)
    assert math.hypot(sn, se) <= v_max * (1 + 1e-9) + 1e-9
    assert all(0.0 <= lam <= 1.0 for lam in lams)
    # A term is cut only when it would not fit; everything before it is kept whole.
    first_cut = next((i for i, lam in enumerate(lams) if lam < 1.0), None)
    if first_cut is None:
        total = (sum(t[0] for t in terms), sum(t[1] for t in terms))
        assert math.isclose(sn, total[0], abs_tol=1e-6 * (1 + abs(total[0])))
    else:
        # The cut term is cut exactly to the limit: the running sum then has norm v_max.
        part = [
            sum(lam * t[i] for lam, t in zip(lams[: first_cut + 1], terms, strict=False))
            for i in (0, 1)
        ]
        assert math.hypot(*part) == pytest.approx(v_max, rel=1e-6, abs=1e-6)


@FAST
@given(
    st.floats(0, 2 * math.pi),
    st.tuples(st.floats(-15, 15), st.floats(-15, 15)),
    st.floats(0.5, 12.0),
    st.floats(0.1, 10.0),
)
def test_reference_pace_is_the_largest_feasible_one(
    heading: float, w: Vec2, budget: float, cruise: float
) -> None:
    t = (math.cos(heading), math.sin(heading))
    u = reference_speed_limit(t, w, budget, cruise)
    assert 0.0 <= u <= cruise

    def need(x: float) -> float:
        return math.hypot(x * t[0] - w[0], x * t[1] - w[1])

    # Brute force over a grid of paces: u is feasible and nothing faster (up to cruise) is.
    # (A tailwind beyond the budget makes every pace up to cruise infeasible; then any u goes.)
    feasible = [x for x in (cruise * i / 400 for i in range(401)) if need(x) <= budget]
    if feasible:
        assert need(u) <= budget + 1e-9
        assert u >= max(feasible) - 1e-9


@FAST
@given(vec, st.floats(0.1, 100.0))
def test_projection_lands_in_the_ball_and_keeps_direction(w: Vec2, w_max: float) -> None:
    pn, pe = project_to_ball(w, w_max)
    assert math.hypot(pn, pe) <= w_max * (1 + 1e-12)
    if math.hypot(*w) <= w_max:
        assert (pn, pe) == w
    else:
        assert pn * w[1] - pe * w[0] == pytest.approx(0.0, abs=1e-6 * math.hypot(*w))


def test_feedback_law_shapes() -> None:
    # Inside the layer: slope K1 + K2/phi = 2.5 1/s; outside: K1 |X| + K2, capped by braking.
    assert feedback_law((0.2, -0.2), GAINS, "smc") == pytest.approx((-0.5, 0.5))
    assert feedback_law((5.0, 0.0), GAINS, "smc")[0] == pytest.approx(
        -min(1.0 * 5 + 3.0, math.sqrt(2 * 4.0 * 5))
    )
    assert feedback_law((0.2, 0.0), GAINS, "p")[0] == pytest.approx(-0.2)
    # The braking cap never undercuts K2 outside the layer (the bound on brake_m_s2).
    for x in (2.0, 2.5, 4.0, 10.0, 100.0):
        assert abs(feedback_law((x, -x), GAINS, "smc")[1]) >= GAINS.k2_m_s[1] - 1e-12


# --- |v| <= v_max, estimate within w_max --------------------------------------------------------

ANY_VARIANT = st.sampled_from(("smc", "smc-fixed", "p"))


@FAST
@given(
    ANY_VARIANT,
    vec,
    st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
    st.floats(0, 1e4),
    st.floats(0, 20.0),
    st.floats(-10.0, 1e4),
)
def test_command_never_exceeds_v_max(
    variant: Variant, pos: Vec2, w_hat: Vec2, arc: float, speed: float, t_s: float
) -> None:
    path = bfp(lines=3)
    ctrl = PathController(path, variant=variant)
    # Any state, even an estimate outside the ball (as if w_max had been lowered).
    state = ControlState(0.0, w_hat, min(arc, path.length_m), speed, 0, None, ())
    cmd, new, d = ctrl.step(t_s, pos, state)
    assert math.isfinite(cmd[0]) and math.isfinite(cmd[1])
    assert math.hypot(*cmd) <= GAINS.v_max_m_s * (1 + 1e-12)
    assert d.command_n_e_m_s == cmd
    if variant == "smc" and t_s > 0:
        assert math.hypot(*new.w_hat_n_e_m_s) <= GAINS.w_max_m_s * (1 + 1e-12)


@SLOW
@given(
    st.lists(st.tuples(st.floats(-5e3, 5e3), st.floats(-5e3, 5e3)), min_size=5, max_size=60),
    st.floats(0.001, 0.25),
)
def test_wind_estimate_never_leaves_the_ball(positions: list[Vec2], dt: float) -> None:
    ctrl = PathController(bfp(lines=3), gains=SmcGains(w_max_m_s=6.0))
    state = ctrl.initial_state()
    for k, pos in enumerate(positions * 20):  # huge errors, held for many steps
        _, state, d = ctrl.step(k * dt, pos, state)
        assert math.hypot(*state.w_hat_n_e_m_s) <= 6.0 * (1 + 1e-12)
        assert d.w_hat_n_e_m_s == state.w_hat_n_e_m_s


# --- the sliding condition ----------------------------------------------------------------------


@FAST
@given(
    heading=st.floats(0, 2 * math.pi),
    x_leg=st.tuples(st.floats(-40, 40), st.floats(-40, 40)),
    w_hat=st.tuples(st.floats(-6, 6), st.floats(-6, 6)),
    resid=st.tuples(st.floats(-0.999, 0.999), st.floats(-0.999, 0.999)),
    speed=st.floats(0, 5.0),
    variant=st.sampled_from(("smc", "smc-fixed")),
)
def test_sliding_condition_outside_the_boundary_layer(
    heading: float, x_leg: Vec2, w_hat: Vec2, resid: Vec2, speed: float, variant: Variant
) -> None:
    """With the true kinematics X_dot = v + w - pd_dot (no lag) and a residual disturbance
    d = w - W0hat (wind the estimate does not cover: gusts plus estimate error) with
    |d_i| < K2_i on each leg axis i, every axis with |X_i| >= phi has
    X_i X_dot_i <= -(K2_i - |d_i|) |X_i| < 0 whenever the command is not saturated; when it is
    saturated but the wind compensation and the cross-track correction fit (only the along-track
    part gave way), the cross-track axis still satisfies it."""
    path = ReferencePath.build([(0.0, 0.0), (2000 * math.cos(heading), 2000 * math.sin(heading))])
    ctrl = PathController(path, variant=variant)
    t = path.tangents[0]
    n = (-t[1], t[0])
    if variant == "smc-fixed":
        w_hat = (0.0, 0.0)
    state = ControlState(None, w_hat, 1000.0, speed, 1, None, ())
    p_d, _ = path.point_at(1000.0)
    pos = (p_d[0] + x_leg[0] * t[0] + x_leg[1] * n[0], p_d[1] + x_leg[0] * t[1] + x_leg[1] * n[1])
    cmd, _, d = ctrl.step(0.0, pos, state)
    assert d.along_track_m == pytest.approx(x_leg[0], abs=1e-6)
    assert d.cross_track_m == pytest.approx(x_leg[1], abs=1e-6)
    d_leg = (resid[0] * GAINS.k2_m_s[0], resid[1] * GAINS.k2_m_s[1])  # |d_i| < K2_i
    w = (w_hat[0] + d_leg[0] * t[0] + d_leg[1] * n[0], w_hat[1] + d_leg[0] * t[1] + d_leg[1] * n[1])
    pd_dot = (d.ref_speed_m_s * t[0], d.ref_speed_m_s * t[1])
    xdot = (cmd[0] + w[0] - pd_dot[0], cmd[1] + w[1] - pd_dot[1])
    xdot_leg = (xdot[0] * t[0] + xdot[1] * t[1], xdot[0] * n[0] + xdot[1] * n[1])
    # Which axes must hold, derived here rather than from the controller's own flags: the
    # cross axis whenever the wind compensation plus the cross-track correction fit in v_max.
    fb_c = feedback_law(x_leg, GAINS, variant)[1]
    comp_plus_cross = (-w_hat[0] + fb_c * n[0], -w_hat[1] + fb_c * n[1])
    axes = [1] if math.hypot(*comp_plus_cross) <= GAINS.v_max_m_s * (1 - 1e-9) else []
    if not d.saturated:
        axes.append(0)
    for i in axes:
        if abs(x_leg[i]) >= GAINS.phi_m:
            bound = -(GAINS.k2_m_s[i] - abs(d_leg[i])) * abs(x_leg[i])
            assert x_leg[i] * xdot_leg[i] <= bound + 1e-6
            assert x_leg[i] * xdot_leg[i] < 0


def test_into_the_wind_the_along_track_speed_gives_way_not_the_cross_track_correction() -> None:
    """Paper's wind (10 m/s) head-on, the reference at cruise, 1.5 m off the line: the demand
    (10 + 5 + feedback) exceeds v_max; the command keeps the full wind compensation and the
    full cross-track correction and cuts only the along-track part."""
    path = ReferencePath.build([(0.0, 0.0), (0.0, 500.0)])  # east
    ctrl = PathController(path)
    w_hat = (0.0, -10.0)  # towards the west: a headwind
    state = ControlState(None, w_hat, 100.0, 5.0, 1, None, ())
    cmd, _, d = ctrl.step(0.0, (1.5, 100.0), state)  # 1.5 m north = left of the line
    fb_c = feedback_law((0.0, d.cross_track_m), GAINS, "smc")[1]
    assert d.cross_track_m == pytest.approx(-1.5)
    assert d.along_shrunk and not d.cross_clipped
    assert math.hypot(*cmd) == pytest.approx(GAINS.v_max_m_s)
    # Cross-track (north here) component untouched; east component = what is left.
    assert cmd[0] == pytest.approx(-fb_c)  # right of an eastbound leg is south
    assert cmd[1] == pytest.approx(math.sqrt(GAINS.v_max_m_s**2 - fb_c**2))
    assert cmd[1] > 10.0  # still beating the headwind: the vehicle holds its place on the line


# --- signs and frames ---------------------------------------------------------------------------


def test_wind_estimate_converges_to_the_wind_not_its_negative() -> None:
    """A wind towards the north-east is (+, +) in NED, and so is its converged estimate; and the
    command points upwind (against it) while holding a point."""
    path = ReferencePath.build([(0.0, 0.0), (0.0, 100.0)])
    ctrl = PathController(path, reference=ReferenceSettings(cruise_m_s=0.01))  # ~hold a point
    run = simulate(ctrl, wind=(3.0, 4.0), t_end_s=40.0)
    wn, we = run.samples[-1].d.w_hat_n_e_m_s
    assert (wn, we) == pytest.approx((3.0, 4.0), abs=0.05)
    cn, ce = run.samples[-1].d.command_n_e_m_s
    assert (cn, ce) == pytest.approx((-3.0, -4.0 + 0.01), abs=0.1)


def test_an_east_error_commands_west_and_an_east_path_flies_east() -> None:
    path = ReferencePath.build([(0.0, 0.0), (0.0, 100.0)])  # a leg due east
    ctrl = PathController(path)
    state = ControlState(None, (0.0, 0.0), 50.0, 0.0, 1, None, ())
    cmd, _, d = ctrl.step(0.0, (0.0, 51.0), state)  # 1 m east of p_d: ahead
    assert d.along_track_m == pytest.approx(1.0) and cmd[1] < 0 and abs(cmd[0]) < 1e-12
    cmd, _, d = ctrl.step(0.0, (1.0, 50.0), state)  # 1 m north: left of an eastbound leg
    assert d.cross_track_m == pytest.approx(-1.0) and cmd[0] < 0
    run = simulate(ctrl, t_end_s=60.0)
    assert run.samples[-1].p[1] == pytest.approx(100.0, abs=2.0)  # it flew east
    assert all(s.d.command_n_e_m_s[1] >= -0.5 for s in run.samples)


# --- time handling ------------------------------------------------------------------------------


def test_time_is_taken_from_the_caller_and_gaps_are_clamped() -> None:
    path = bfp(lines=2)
    ctrl = PathController(path)
    s0 = ControlState(10.0, (1.0, 0.0), 15.0, 5.0, 2, None, ())  # way-point 2 is at 20 m
    pos = path.point_at(15.0)[0]
    pos = (pos[0] + 1.0, pos[1])
    _, same, d = ctrl.step(10.0, pos, s0)  # repeated timestamp: nothing integrates
    assert d.dt_s == 0.0 and same.ref_arc_m == 15.0 and same.w_hat_n_e_m_s == (1.0, 0.0)
    _, back, d = ctrl.step(9.0, pos, s0)  # time going backwards: nothing integrates either
    assert d.dt_s == 0.0 and back.t_s == 10.0 and back.ref_arc_m == 15.0
    _, late, d = ctrl.step(70.0, pos, s0)  # a minute's stall integrates only max_dt_s
    assert d.dt_clamped and d.dt_s == GAINS.max_dt_s
    assert late.ref_arc_m == pytest.approx(15.0 + 5.0 * GAINS.max_dt_s)
    assert math.hypot(late.w_hat_n_e_m_s[0] - 1.0, late.w_hat_n_e_m_s[1]) <= (
        GAINS.adapt_per_s2 * GAINS.adapt_error_cap_m * math.sqrt(2) * GAINS.max_dt_s + 1e-12
    )


# --- reference behaviour ------------------------------------------------------------------------


def test_unreached_waypoint_is_held_then_marked_missed_in_order() -> None:
    path = bfp(lines=2, per_leg=0)
    ref = ReferenceSettings(hold_timeout_s=3.0)
    ctrl = PathController(path, reference=ref)
    state = ctrl.initial_state()
    far = (500.0, 500.0)  # the vehicle never comes
    holds = []
    for k in range(1, 400):
        _, state, d = ctrl.step(k * 0.05, far, state)
        holds.append(d.holding)
        assert d.ref_speed_m_s <= ref.creep_fraction * ref.cruise_m_s + 1e-9  # far: it creeps
    assert [e.index for e in state.events] == list(range(len(state.events)))
    assert state.events and not any(e.reached for e in state.events)
    gaps = [b.t_s - a.t_s for a, b in zip(state.events, state.events[1:], strict=False)]
    assert all(g > ref.hold_timeout_s for g in gaps)  # each one held for the timeout first
    assert any(holds)


def test_a_vehicle_still_coming_closer_is_waited_for() -> None:
    # Blown back by a gust, then coming on at 0.2 m/s: the 3 s hold timeout counts only the
    # time without 0.5 m of progress, so the way-point is reached, not missed.
    path = ReferencePath.build([(0.0, 0.0), (0.0, 20.0), (0.0, 40.0)])
    ref = ReferenceSettings(hold_timeout_s=3.0)
    ctrl = PathController(path, reference=ref)
    state = ControlState(None, (0.0, 0.0), 20.0, 0.0, 1, None, ())  # held at way-point 1
    for k in range(200):  # 20 s, from 4 m short of it (beyond the 2 m acceptance)
        _, state, _ = ctrl.step(k * 0.1, (0.0, 16.0 + 0.02 * k), state)
    assert [(e.index, e.reached) for e in state.events] == [(1, True)]
    # standing still 4 m short instead: missed after the timeout
    state = ControlState(None, (0.0, 0.0), 20.0, 0.0, 1, None, ())
    for k in range(50):
        _, state, _ = ctrl.step(k * 0.1, (0.0, 16.0), state)
    assert [(e.index, e.reached) for e in state.events] == [(1, False)]
    assert state.events[0].t_s > ref.hold_timeout_s


def test_reference_slows_into_a_headwind_and_keeps_cruise_downwind() -> None:
    path = ReferencePath.build([(0.0, 0.0), (0.0, 400.0)])  # east
    for w_e, expect in ((-8.0, 1.0), (8.0, 5.0), (0.0, 5.0)):
        ctrl = PathController(path)
        run = simulate(ctrl, wind=(0.0, w_e), t_end_s=60.0)
        late = [s.d.ref_speed_m_s for s in run.samples if s.t_s >= 40.0]
        # budget v_max - reserve = 9 m/s of air speed: pace <= 9 - 8 = 1 m/s into the wind.
        assert sum(late) / len(late) == pytest.approx(expect, abs=0.15)
        assert max(abs(s.d.cross_track_m) for s in run.samples if s.t_s > 5) < 0.2


def test_resume_starts_at_the_nearest_point_of_the_path() -> None:
    path = bfp(lines=4, per_leg=0)  # lines east, stacked south
    ctrl = PathController(path)
    state = ctrl.initial_state(resume_from_n_e_m=(-21.0, 30.0))  # just off line 3 (north -20)
    p, leg = path.point_at(state.ref_arc_m)
    assert p == pytest.approx((-20.0, 30.0)) and leg == 4
    assert state.next_index == 5 and state.events == ()


# --- closed loop: convergence from anywhere within 2 swaths -------------------------------------


@SLOW
@given(
    arc_frac=st.floats(0.0, 0.6),
    offset_m=st.floats(0.0, 20.0),
    angle=st.floats(0, 2 * math.pi),
    wind=st.tuples(st.floats(-5.5, 5.5), st.floats(-5.5, 5.5)),
    tau_s=st.sampled_from((0.0, TAU_S)),
)
def test_any_start_within_two_swaths_converges(
    arc_frac: float, offset_m: float, angle: float, wind: Vec2, tau_s: float
) -> None:
    path = bfp(lines=6)  # 350 m: at <= 5 m/s with a stop per corner, > 35 s from 60 % on
    ctrl = PathController(path)
    on_path, _ = path.point_at(arc_frac * path.length_m)
    start = (on_path[0] + offset_m * math.cos(angle), on_path[1] + offset_m * math.sin(angle))
    assert path.distance_m(start) <= 20.0 + 1e-9
    run = simulate(
        ctrl,
        wind=wind,
        tau_s=tau_s,
        t_end_s=35.0,
        start=start,
        state=ctrl.initial_state(resume_from_n_e_m=start),
    )
    late = [s for s in run.samples if s.t_s >= 20.0]
    assert late, "finished before 20 s: the test no longer measures convergence"
    assert max(math.hypot(*s.d.error_n_e_m) for s in late) < 0.5
    assert max(path.distance_m(s.p) for s in late) < 0.5
    assert run.state is not None and all(e.reached for e in run.state.events)


# --- closed loop: 8 m/s wind, gusts, the numbers ----------------------------------------

WIND_AZIMUTHS_DEG = (0.0, 45.0, 90.0, 135.0, 200.0, 270.0)


@pytest.mark.parametrize(
    ("azimuth_deg", "gusts"),
    [(a, True) for a in WIND_AZIMUTHS_DEG] + [(a, False) for a in WIND_AZIMUTHS_DEG[::2]],
)
def test_tracking_in_8_m_s_wind(azimuth_deg: float, gusts: bool) -> None:
    """10 m swath, cruise 5 m/s, lines east, the simulator's lag and acceleration limit.

    In steady wind the estimate is within 0.5 m/s of the wind at every step after 30 s (measured
    <= 0.20, at the corners). With gusts it follows their slow part (periods up to 8 s get
    through at ~25 %), so at every step it is within 1 m/s (measured <= 0.73) and its mean after
    30 s within 0.2 m/s (measured <= 0.03) of the true mean."""
    path = bfp(lines=4)
    w0 = wind_towards(8.0, azimuth_deg)
    gust = BandGust(random.Random(int(azimuth_deg))) if gusts else None
    run = simulate(PathController(path), wind=w0, gust=gust, accel_m_s2=ACCEL_M_S2, t_end_s=400.0)
    assert run.samples[-1].d.done
    xs = run.on_lines(30.0)
    assert len(xs) > 500
    assert rms(xs) < (0.5 if gusts else 0.05)
    assert max(abs(x) for x in xs) < (2.0 if gusts else 0.3)
    late = [s for s in run.samples if s.t_s >= 30.0]
    w_err = [math.hypot(s.d.w_hat_n_e_m_s[0] - w0[0], s.d.w_hat_n_e_m_s[1] - w0[1]) for s in late]
    assert max(w_err) < (1.0 if gusts else 0.5)
    mean = [sum(s.d.w_hat_n_e_m_s[i] for s in late) / len(late) for i in (0, 1)]
    assert math.hypot(mean[0] - w0[0], mean[1] - w0[1]) < 0.2
    assert mains_in_order(run) == main_indices(path)
    assert run.state is not None and all(e.reached for e in run.state.events)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_tracking_with_the_simulators_gust_process(seed: int) -> None:
    """Gauss-Markov gusts (sigma 0.8 m/s, 2 s, clipped at 2 m/s): the estimate follows their slow
    part, so its mean after 30 s is compared with the mean wind that actually blew then."""
    path = bfp(lines=4)
    w0 = wind_towards(8.0, 45.0 + 60.0 * seed)
    run = simulate(
        PathController(path),
        wind=w0,
        gust=ClippedGaussMarkov(random.Random(seed), 0.8, 2.0, 2.0),
        accel_m_s2=ACCEL_M_S2,
        t_end_s=400.0,
    )
    xs = run.on_lines(30.0)
    assert rms(xs) < 0.5 and max(abs(x) for x in xs) < 2.0
    late = [s for s in run.samples if s.t_s >= 30.0]
    est = [sum(s.d.w_hat_n_e_m_s[i] for s in late) / len(late) for i in (0, 1)]
    blew = [sum(s.wind[i] for s in late) / len(late) for i in (0, 1)]
    assert math.hypot(est[0] - blew[0], est[1] - blew[1]) < 0.2  # measured <= 0.08
    assert mains_in_order(run) == main_indices(path)


# --- the paper's drift scenario -----------------------------------------------------------------

RECOVERY_BOUND_S = 8.0  # measured 2.2-5.4 s to be back within 1 m (README of the report)


@pytest.mark.parametrize("push_azimuth_deg", [0.0, 90.0, 180.0, 270.0])
def test_15_m_drifts_at_main_waypoints_4_and_10_are_recovered(push_azimuth_deg: float) -> None:
    """Back within 1 m of the (waiting) reference point within RECOVERY_BOUND_S; pushed upwind,
    it comes back downwind fast and overshoots (measured up to 5.2 m) before settling; tracking
    as usual 12 s after the push; no way-point skipped."""
    path = bfp(lines=6)
    mains = main_indices(path)
    at = (mains[3], mains[9])  # main way-points 4 and 10, counted from 1
    push = wind_towards(15.0, push_azimuth_deg)
    run = simulate(
        PathController(path),
        wind=wind_towards(8.0, 200.0),
        gust=BandGust(random.Random(7)),
        accel_m_s2=ACCEL_M_S2,
        t_end_s=600.0,
        pushes={i: push for i in at},
    )
    assert set(run.pushes) == set(at)
    for i in at:
        t_push = run.pushes[i]
        after = [s for s in run.samples if t_push < s.t_s < t_push + 20.0]
        assert math.hypot(*after[0].d.error_n_e_m) > 13.0  # the drift did happen
        # The reference waits (creeps) for the vehicle while it is far away.
        ref = ReferenceSettings()
        far = [s for s in after if math.hypot(*s.d.error_n_e_m) > ref.stop_error_m]
        assert far and after[0].d.slowed
        assert all(s.d.ref_speed_m_s <= ref.creep_fraction * ref.cruise_m_s + 1e-9 for s in far)
        back = next(s.t_s for s in after if math.hypot(*s.d.error_n_e_m) <= 1.0)
        assert back - t_push < RECOVERY_BOUND_S
        assert max(math.hypot(*s.d.error_n_e_m) for s in after if s.t_s > back) < 6.0
        assert max(math.hypot(*s.d.error_n_e_m) for s in after if s.t_s > t_push + 12.0) < 1.5
    assert run.samples[-1].d.done
    assert run.state is not None and all(e.reached for e in run.state.events)
    assert [e.index for e in run.state.events] == list(range(len(path.points_n_e_m)))


# --- side by side -------------------------------------------------------------------------------


def _compare(azimuth_deg: float) -> dict[str, tuple[float, int]]:
    path = bfp(lines=4)
    out: dict[str, tuple[float, int]] = {}
    for variant in ("smc", "smc-fixed", "p"):
        run = simulate(
            PathController(path, variant=variant),
            wind=wind_towards(8.0, azimuth_deg),
            gust=BandGust(random.Random(11)),
            accel_m_s2=ACCEL_M_S2,
            t_end_s=110.0,
        )
        assert run.state is not None
        out[variant] = (rms(run.on_lines(30.0)), sum(e.reached for e in run.state.events))
    return out


@pytest.mark.parametrize("azimuth_deg", [0.0, 45.0, 135.0, 200.0])
def test_adaptive_smc_beats_fixed_and_proportional_in_wind(azimuth_deg: float) -> None:
    """Winds with a component across the lines: the adaptive SMC has the lowest RMS cross-track
    error; without an estimate the others sit w/K downwind and miss way-points."""
    res = _compare(azimuth_deg)
    assert res["smc"][0] < 0.5
    assert res["smc"][0] < res["smc-fixed"][0]
    assert res["smc"][0] < res["p"][0]
    assert res["smc"][1] > max(res["smc-fixed"][1], res["p"][1])


def test_wind_along_the_lines_hurts_the_others_along_track() -> None:
    """Wind along the lines: the standing error of smc-fixed and p is along-track, so their
    cross-track RMS is no worse, but they miss the way-points the adaptive SMC reaches."""
    res = _compare(90.0)
    assert res["smc"][0] < 0.5
    assert res["smc"][1] > 2 * max(res["smc-fixed"][1], res["p"][1])
