"""Free strapdown INS (nav.strapdown) against exact analytic motions (nav.motion).

Criteria from docs/method.md §9 (S1–S3) and peers.md §6 (coning/sculling orders).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import curve_fit

from nav.constants import DEG, DEG_PER_H, NS_PER_S
from nav.constants import WGS84_A as WGS84_A_M
from nav.earth import SPHERE, WGS84, Earth
from nav.exceptions import HilnavError
from nav.frames import attitude_error, euler_to_dcm, orthogonality_error
from nav.motion import ClimbingTurn, Oscillation, Stationary, coning, coning_sculling, reference, sculling
from nav.strapdown import InsState, run_free_ins

# the sphere, not rotating (explicit: analytic Schuler figures g/R): isolates body-frame algorithm
# errors from Earth-rate terms
NON_ROTATING = Earth(kind="sphere", rate_radps=0.0)
MS_100HZ = 10_000_000


def _errors(sol, ref) -> tuple[float, float, float]:
    """Max velocity error (m/s), attitude error (rad), horizontal position error (m)."""
    assert np.array_equal(sol.index, ref.index)
    dv = np.abs(sol.v_enu - ref.v_enu).max()
    da = np.linalg.norm(attitude_error(sol.c_bl, ref.c_bl), axis=-1).max()
    dlon = np.angle(np.exp(1j * (sol.lon - ref.lon)))
    dpos = np.hypot(sol.lat - ref.lat, dlon * np.cos(ref.lat)).max() * SPHERE.radius_m
    return float(dv), float(da), float(dpos)


@pytest.fixture(scope="module")
def s1_reference():
    """Climbing coordinated turn at 45°N, 1 h at 100 Hz (method.md S1)."""
    return reference(ClimbingTurn(), 360_000, MS_100HZ, order=4, truth_every=1000)


@pytest.mark.parametrize("attitude", ["quaternion", "dcm"])
def test_s1_ideal_closure_two_sample(s1_reference, attitude):
    ref = s1_reference
    sol = run_free_ins(ref.dtheta, ref.dv, ref.init, dt_ns=MS_100HZ, attitude=attitude, decimate=1000)
    dv, da, dpos = _errors(sol, ref)
    assert dv < 1e-3  # S1 (issue): velocity error < 1 mm/s over 1 h
    assert da < 1e-6  # attitude error < 1e-6 rad
    assert dpos < 1.0
    assert sol.t_ns[-1] == 3600 * NS_PER_S and sol.t_ns.dtype == np.int64


def test_s1_first_order_is_visibly_worse(s1_reference):
    """The same closure with the first-order algorithm misses the 1 mm/s bound (the test can fail)."""
    ref = s1_reference
    sol = run_free_ins(ref.dtheta, ref.dv, ref.init, dt_ns=MS_100HZ, algorithm="first-order", decimate=1000)
    dv, _, _ = _errors(sol, ref)
    assert dv > 1e-3


def test_s1_wgs84_closure():
    """WGS-84 radii and normal gravity: the INS closes on a motion built on the same ellipsoid."""
    ref = reference(ClimbingTurn(lat0=-33.0 * DEG), 60_000, MS_100HZ, earth=WGS84, order=4, truth_every=100)
    sol = run_free_ins(ref.dtheta, ref.dv, ref.init, dt_ns=MS_100HZ, earth=WGS84, decimate=100)
    dv, da, dpos = _errors(sol, ref)
    assert dv < 1e-4 and da < 1e-7 and dpos < 0.1
    # and on the sphere the same increments do not close: the Earth model matters
    wrong = run_free_ins(ref.dtheta, ref.dv, ref.init, dt_ns=MS_100HZ, earth=SPHERE, decimate=100)
    assert _errors(wrong, ref)[0] > 1e-2


@pytest.fixture(scope="module")
def cone_10min():
    """1 Hz, 1° classical coning at rest (non-rotating sphere): 10 min at 100 Hz, periodic."""
    return reference(coning(1.0 * DEG, 1.0), 60_000, MS_100HZ, earth=NON_ROTATING, order=6)


@pytest.mark.parametrize("attitude", ["quaternion", "dcm"])
def test_s2_orthogonality_10h(cone_10min, attitude):
    """S2 after 10 h at 100 Hz of coning: the periodic motion repeats every 10 min, so the run is
    the 10-min increments fed 60 times in a row, each chunk continuing from the last."""
    ref = cone_10min
    state = ref.init
    worst = 0.0
    for _ in range(60):
        sol = run_free_ins(ref.dtheta, ref.dv, state, dt_ns=MS_100HZ, earth=NON_ROTATING, attitude=attitude,
                           decimate=600)
        worst = max(worst, float(orthogonality_error(sol.c_bl).max()))
        state = sol.final
    assert worst < 1e-12
    # the truth after 10 h is the truth after 10 min; the INS has drifted by the two-sample
    # coning residual (≈ 1e-4 °/h here, about the cone axis = Up) and nothing else
    err = attitude_error(state.c_bl, ref.c_bl[-1])
    expected = _coning_theory(100, "two-sample", 1.0 * DEG, 1.0) * 36_000.0
    assert np.linalg.norm(err) == pytest.approx(expected, rel=0.03)
    assert abs(err[2]) == pytest.approx(expected, rel=0.03)
    assert np.linalg.norm(state.v_enu) < 1e-3


def test_chunked_run_equals_single_run(cone_10min):
    ref = cone_10min
    n = 30_000
    for attitude in ("quaternion", "dcm"):
        kw = dict(dt_ns=MS_100HZ, attitude=attitude)
        whole = run_free_ins(ref.dtheta[:n], ref.dv[:n], ref.init, **kw)
        a = run_free_ins(ref.dtheta[:12_345], ref.dv[:12_345], ref.init, **kw)
        b = run_free_ins(ref.dtheta[12_345:n], ref.dv[12_345:n], a.final, **kw)
        assert abs(b.final.lat - whole.final.lat) < 1e-15
        np.testing.assert_allclose(b.final.v_enu, whole.final.v_enu, atol=1e-12, rtol=0)
        np.testing.assert_allclose(b.final.c_bl, whole.final.c_bl, atol=1e-13, rtol=0)


# ---- S3: Schuler response of a static IMU with a sensor bias (non-rotating sphere) ----------------

OMEGA_S = math.sqrt(SPHERE.g_mps2 / SPHERE.radius_m)
SCHULER_PERIOD_S = 2.0 * math.pi / OMEGA_S


def _static_run(gyro_bias_b: np.ndarray, accel_bias_b: np.ndarray, hours: float = 1.75) -> tuple:
    ref = reference(Stationary(lat0=45.0 * DEG), 1, NS_PER_S // 10, earth=NON_ROTATING)
    n = int(hours * 36_000)
    dt = 0.1
    dtheta = np.tile(ref.dtheta[0] + gyro_bias_b * dt, (n, 1))
    dv = np.tile(ref.dv[0] + accel_bias_b * dt, (n, 1))
    sol = run_free_ins(dtheta, dv, ref.init, dt_ns=NS_PER_S // 10, earth=NON_ROTATING, decimate=10)
    return sol.t_ns / NS_PER_S, sol


def test_s3_schuler_gyro_bias():
    """1 °/h on the east-pointing gyro (heading 0: body X): δV_N = −Rε(1 − cos ω_s t)."""
    eps = 1.0 * DEG_PER_H
    t, sol = _static_run(np.array([eps, 0.0, 0.0]), np.zeros(3))
    vn = sol.v_enu[:, 1]
    (amp, omega), _ = curve_fit(lambda t, a, w: -a * (1.0 - np.cos(w * t)), t, vn, p0=(30.0, 1.2e-3))
    assert amp == pytest.approx(30.9, abs=0.05)  # the published value, ±½ in its last digit
    assert amp == pytest.approx(SPHERE.radius_m * eps, rel=2e-3)
    assert 2.0 * math.pi / omega / 60.0 == pytest.approx(84.4, abs=0.05)
    assert vn.min() == pytest.approx(-61.8, abs=0.05)
    assert np.abs(sol.v_enu[:, 0]).max() < 0.01 * amp  # the bias about East only moves V_N


def test_s3_schuler_accelerometer_bias():
    """0.003 m/s² on the north-pointing accelerometer (body Y): δV_N = (δf/ω_s) sin ω_s t."""
    t, sol = _static_run(np.zeros(3), np.array([0.0, 0.003, 0.0]))
    vn = sol.v_enu[:, 1]
    (amp, omega), _ = curve_fit(lambda t, a, w: a * np.sin(w * t), t, vn, p0=(2.0, 1.2e-3))
    assert amp == pytest.approx(2.42, abs=0.005)
    assert amp == pytest.approx(0.003 / OMEGA_S, rel=2e-3)
    assert 2.0 * math.pi / omega == pytest.approx(SCHULER_PERIOD_S, rel=2e-3)
    assert 2.0 * math.pi / omega / 60.0 == pytest.approx(84.4, abs=0.05)


# ---- coning and sculling: drift of each algorithm against its analytic order ------------------------


def _coning_drift_rate(rate_hz: int, algorithm: str, alpha: float, f_cone: float, seconds: int = 10) -> float:
    """|attitude-error drift| rad/s, slope of a line fit (the first interval has no predecessor)."""
    dt_ns = NS_PER_S // rate_hz
    ref = reference(coning(alpha, f_cone), seconds * rate_hz, dt_ns, earth=NON_ROTATING, order=8)
    sol = run_free_ins(ref.dtheta, ref.dv, ref.init, dt_ns=dt_ns, earth=NON_ROTATING, algorithm=algorithm)
    err = attitude_error(sol.c_bl, ref.c_bl)
    slope = np.polyfit(sol.t_ns / NS_PER_S, err, 1)[0]
    return float(np.linalg.norm(slope))


def _coning_theory(rate_hz: int, algorithm: str, alpha: float, f_cone: float) -> float:
    """Drift error rate (rad/s) for classical coning, λ = Ωh: the missed part of
    ½∫θ×ω = ½ sin²α (λ − sin λ) per interval; the two-sample term (1/12)Δθ_{k−1}×Δθ_k
    recovers (1/3) sin²α sin²(λ/2) sin λ of it (leading residual sin²α λ⁵/60)."""
    h = 1.0 / rate_hz
    lam = 2.0 * math.pi * f_cone * h
    missed = 0.5 * math.sin(alpha) ** 2 * (lam - math.sin(lam))
    if algorithm == "two-sample":
        missed -= math.sin(alpha) ** 2 * math.sin(0.5 * lam) ** 2 * math.sin(lam) / 3.0
    return missed / h


@pytest.mark.parametrize(("algorithm", "order"), [("first-order", 2), ("two-sample", 4)])
def test_coning_drift_order_and_magnitude(algorithm, order):
    alpha, f_cone = 1.0 * DEG, 1.0
    rates = (20, 40)
    drift = [_coning_drift_rate(r, algorithm, alpha, f_cone) for r in rates]
    theory = [_coning_theory(r, algorithm, alpha, f_cone) for r in rates]
    for d, th in zip(drift, theory, strict=True):
        assert d == pytest.approx(th, rel=0.02)
    ratio = drift[0] / drift[1]
    assert ratio == pytest.approx(2.0**order, rel=0.1)
    # the body really drifts at −Ω(1 − cos α) about its Z axis: the increments carry it
    ref = reference(coning(alpha, f_cone), 400, NS_PER_S // 40, earth=NON_ROTATING)
    true_drift = -2 * math.pi * f_cone * (1 - math.cos(alpha))
    assert ref.dtheta[:, 2].sum() / 10.0 == pytest.approx(true_drift, rel=1e-12)


def _sculling_drift(rate_hz: int, algorithm: str) -> np.ndarray:
    dt_ns = NS_PER_S // rate_hz
    ref = reference(sculling(), 10 * rate_hz, dt_ns, earth=NON_ROTATING)
    sol = run_free_ins(ref.dtheta, ref.dv, ref.init, dt_ns=dt_ns, earth=NON_ROTATING, algorithm=algorithm)
    return np.polyfit(sol.t_ns / NS_PER_S, sol.v_enu - ref.v_enu, 1)[0]


def test_sculling_vertical_drift_orders():
    """1° roll oscillation + in-phase 1 m/s² lateral acceleration at 5 Hz (rectified ½Aθ₀ =
    8.7e-3 m/s² along Up): two-sample residual ∝ h⁴ and below 1 µg at 100 Hz; first-order ∝ h²."""
    first = [abs(_sculling_drift(r, "first-order")[2]) for r in (100, 200)]
    two = [abs(_sculling_drift(r, "two-sample")[2]) for r in (100, 200)]
    assert first[0] / first[1] == pytest.approx(4.0, rel=0.1)
    assert two[0] / two[1] == pytest.approx(16.0, rel=0.1)
    assert two[0] < 1e-6 * 9.81  # < 1 µg at 100 Hz (peers.md §6: 0.3 µg)
    assert first[0] > 10 * two[0]


# ---- extremes ------------------------------------------------------------------------------------


@pytest.mark.parametrize("lat_deg", [89.9, -89.9, 0.0])
def test_extreme_latitudes(lat_deg):
    """Turn near the poles (lon rate ~5e-3 rad/s, tan φ ~ 570) and on the equator, 10 min."""
    ref = reference(ClimbingTurn(lat0=lat_deg * DEG, lon0=-170.0 * DEG), 60_000, MS_100HZ, order=4,
                    truth_every=100)
    sol = run_free_ins(ref.dtheta, ref.dv, ref.init, dt_ns=MS_100HZ, decimate=100)
    dv, da, dpos = _errors(sol, ref)
    assert dv < 1e-4 and da < 1e-7 and dpos < 0.1


@pytest.mark.parametrize(
    ("lat_deg", "lon_deg", "heading_deg"), [(40.0, 179.99, 90.0), (-40.0, -179.99, 270.0)]
)
def test_dateline_crossing(lat_deg, lon_deg, heading_deg):
    """Straight flight across ±180° east- and westbound, north and south: lon stays in (−π, π]."""
    m = ClimbingTurn(lat0=lat_deg * DEG, lon0=lon_deg * DEG, speed=100.0, turn_rate=0.0,
                     heading0=heading_deg * DEG)
    ref = reference(m, 30_000, MS_100HZ, order=4, truth_every=100)
    sol = run_free_ins(ref.dtheta, ref.dv, ref.init, dt_ns=MS_100HZ, decimate=100)
    assert np.all(np.abs(sol.lon) <= math.pi)
    assert np.sign(sol.lon[0]) != np.sign(sol.lon[-1])  # it did cross
    dv, da, dpos = _errors(sol, ref)
    assert dv < 1e-4 and da < 1e-7 and dpos < 0.1


def test_2khz_coning_sculling():
    dt_ns = NS_PER_S // 2000
    ref = reference(coning_sculling(), 2000 * 20, dt_ns, truth_every=200)
    for attitude in ("quaternion", "dcm"):
        sol = run_free_ins(ref.dtheta, ref.dv, ref.init, dt_ns=dt_ns, attitude=attitude, decimate=200)
        dv, da, _ = _errors(sol, ref)
        assert dv < 1e-6 and da < 1e-9


def test_400_deg_per_s_roll():
    """A steady 400 °/s roll (4° per 100 Hz interval, gravity and Earth rate spinning in B), 60 s:
    S1's bounds hold at 100 Hz, and the errors (two-sample residuals) fall ≥ 8× at 200 Hz."""
    m = Oscillation(roll_rate=400.0 * DEG, pitch=5.0 * DEG)
    errors = {}
    for hz in (100, 200):
        dt_ns = NS_PER_S // hz
        ref = reference(m, 60 * hz, dt_ns, order=8, truth_every=hz // 10)
        for attitude in ("quaternion", "dcm"):
            sol = run_free_ins(ref.dtheta, ref.dv, ref.init, dt_ns=dt_ns, attitude=attitude,
                               decimate=hz // 10)
            errors[hz, attitude] = _errors(sol, ref)[:2]
            assert orthogonality_error(sol.c_bl).max() < 1e-12
    for attitude in ("quaternion", "dcm"):
        (dv1, da1), (dv2, da2) = errors[100, attitude], errors[200, attitude]
        assert dv1 < 1e-3 and da1 < 1e-6
        assert dv1 / dv2 > 8 and da1 / da2 > 6


@pytest.mark.parametrize("algorithm", ["first-order", "two-sample"])
@pytest.mark.parametrize("earth", [SPHERE, WGS84], ids=["sphere", "wgs84"])
def test_stationary_vehicle_stays_put(algorithm, earth):
    """1 h at 100 Hz at rest (heading 30°, tilted): the navigation solution does not move."""
    ref = reference(Stationary(lat0=55.0 * DEG, lon0=37.0 * DEG, h0=150.0, heading=30 * DEG, pitch=2 * DEG,
                               roll=-1 * DEG), 360_000, MS_100HZ, earth=earth)
    sol = run_free_ins(ref.dtheta, ref.dv, ref.init, dt_ns=MS_100HZ, earth=earth, algorithm=algorithm,
                       decimate=36_000)
    assert np.abs(sol.v_enu).max() < 1e-6
    assert np.abs(sol.h - 150.0).max() < 1e-3
    assert np.abs(sol.lat - ref.lat[0]).max() * earth.radius_m < 1e-3
    assert np.linalg.norm(attitude_error(sol.c_bl, ref.c_bl[:1]), axis=-1).max() < 1e-9


def test_ten_hours_at_rest_rotating_sphere_and_wgs84_vertical_divergence():
    """10 h at rest, 10 Hz, rotating Earth. Sphere (constant g): the solution stays put. WGS-84:
    gravity falls with height, so the free vertical channel is unstable (e-folding √(a/2g) ≈ 570 s);
    after 10 h round-off has grown by e^63 and the run must stop with an error that says why,
    instead of handing back a 1e19 m height as it did before the range check."""
    n = 360_000
    for earth in (SPHERE, WGS84):
        still = Stationary(lat0=55.0 * DEG, h0=150.0, heading=30 * DEG)
        ref = reference(still, 1, MS_100HZ * 10, earth=earth)
        th, dv = np.tile(ref.dtheta, (n, 1)), np.tile(ref.dv, (n, 1))
        if earth is SPHERE:
            sol = run_free_ins(th, dv, ref.init, dt_ns=MS_100HZ * 10, earth=earth, decimate=36_000)
            assert np.abs(sol.v_enu).max() < 1e-6
            assert np.abs(sol.h - 150.0).max() < 1e-2
            assert np.linalg.norm(attitude_error(sol.c_bl, ref.c_bl[:1]), axis=-1).max() < 1e-9
        else:
            with pytest.raises(HilnavError, match="vertical channel is unstable"):
                run_free_ins(th, dv, ref.init, dt_ns=MS_100HZ * 10, earth=earth)


# ---- API: outputs and bad input --------------------------------------------------------------------


def test_solution_layout():
    ref = reference(Stationary(), 1, MS_100HZ)
    n = 1005
    th, dv = np.tile(ref.dtheta, (n, 1)), np.tile(ref.dv, (n, 1))
    sol = run_free_ins(th, dv, ref.init, dt_ns=MS_100HZ, t0_ns=5 * NS_PER_S, decimate=100)
    assert sol.index.tolist() == list(range(0, 1001, 100))
    assert sol.t_ns[0] == 5 * NS_PER_S and sol.t_ns[-1] == 5 * NS_PER_S + 1000 * MS_100HZ
    for a in (sol.lat, sol.lon, sol.h, sol.v_enu, sol.c_bl):
        assert a.dtype == np.float64
    assert sol.v_enu.shape == (11, 3) and sol.c_bl.shape == (11, 3, 3)
    sol_s = run_free_ins(th, dv, ref.init, dt_s=0.01, decimate=100)
    assert sol_s.t_ns is None
    np.testing.assert_array_equal(sol_s.v_enu, sol.v_enu)


def _init() -> InsState:
    return InsState(lat=0.5, lon=0.1, h=10.0, v_enu=np.zeros(3), c_bl=np.eye(3))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(dtheta=np.zeros((0, 3)), dv=np.zeros((0, 3))), "0 samples"),
        (dict(dtheta=np.zeros((5, 2)), dv=np.zeros((5, 2))), r"shape \(5, 2\)"),
        (dict(dtheta=np.zeros((5, 3)), dv=np.zeros((4, 3))), "5 samples but dv has 4"),
        (dict(algorithm="3-sample"), "algorithm '3-sample' unknown; allowed: first-order, two-sample"),
        (dict(attitude="euler"), "attitude 'euler' unknown"),
        (dict(dt_ns=0), "dt_ns must be a positive integer"),
        (dict(dt_ns=None, dt_s=float("nan")), "dt_s must be a positive finite"),
        (dict(dt_ns=None), "exactly one of dt_s and dt_ns"),
        (dict(decimate=0), "decimate must be an integer"),
        (dict(t0_ns=1.5), "t0_ns must be an integer"),
        (dict(earth="wgs84"), "earth must be a nav.earth.Earth"),
        (dict(init=InsState(lat=0.5, lon=0.0, h=0.0, v_enu=np.zeros(3), c_bl=2 * np.eye(3))), "rotation"),
        (dict(init=InsState(lat=math.pi / 2, lon=0.0, h=0.0, v_enu=np.zeros(3), c_bl=np.eye(3))), "latitude"),
        (dict(init=InsState(lat=0.1, lon=0.0, h=0.0, v_enu=np.zeros(2), c_bl=np.eye(3))), "v_enu"),
    ],
)
def test_bad_input_raises_hilnav_error(kwargs, match):
    args = dict(dtheta=np.zeros((5, 3)), dv=np.zeros((5, 3)), init=_init(), dt_ns=MS_100HZ)
    args.update(kwargs)
    with pytest.raises(HilnavError, match=match):
        run_free_ins(args.pop("dtheta"), args.pop("dv"), args.pop("init"), **args)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_input_names_first_bad_sample(bad):
    th, dv = np.zeros((100, 3)), np.zeros((100, 3))
    dv[[57, 80], 1] = bad
    with pytest.raises(HilnavError, match="dv sample 57 is not finite"):
        run_free_ins(th, dv, _init(), dt_ns=MS_100HZ)
    th[3, 2] = bad
    with pytest.raises(HilnavError, match="dtheta sample 3 is not finite"):
        run_free_ins(th, dv, _init(), dt_ns=MS_100HZ)


def test_reaching_the_pole_is_a_clear_error():
    m = ClimbingTurn(lat0=89.99 * DEG, speed=200.0, turn_rate=0.0, heading0=0.0, climb=0.0)
    ref = reference(m, 1000, MS_100HZ, order=2, truth_every=1000)
    with pytest.raises(HilnavError, match=r"left the domain at sample \d+"):
        run_free_ins(ref.dtheta, ref.dv, ref.init, dt_ns=MS_100HZ)


def test_initial_attitude_conventions_reach_the_solution():
    """Heading 90° at rest: the INS keeps body Y (forward) pointing East."""
    c = euler_to_dcm(90 * DEG, 0.0, 0.0)
    ref = reference(Stationary(heading=90 * DEG), 100, MS_100HZ)
    sol = run_free_ins(ref.dtheta, ref.dv, ref.init, dt_ns=MS_100HZ)
    np.testing.assert_allclose(sol.c_bl[-1] @ [0, 1, 0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(sol.c_bl[0], c, atol=1e-15)


# ---- nav.motion: the reference itself is exact --------------------------------------------------

MOTIONS = {
    "turn": ClimbingTurn(),
    "cone": coning(3.0 * DEG, 2.0, heading=0.3, pitch=0.1, roll=-0.2),
    "scull": sculling(accel_dir=(0.6, 0.0, 0.8)),
    "cone+scull+roll": coning_sculling(roll_rate=2.0),
}


@pytest.mark.parametrize("name", list(MOTIONS))
def test_motion_rates_are_derivatives(name):
    """ω_{B−L} is the body rate of C_B^L (Cᵀ dC/dt = [ω×]), dV/dt and dh/dt those of v and h."""
    m = MOTIONS[name]
    t = np.linspace(0.1, 7.3, 25)
    eps = 1e-5
    (cp, _), (cm, _), (c, w) = m.attitude(t + eps), m.attitude(t - eps), m.attitude(t)
    wx = np.swapaxes(c, -1, -2) @ ((cp - cm) / (2 * eps))
    w_fd = np.stack([wx[:, 2, 1], wx[:, 0, 2], wx[:, 1, 0]], -1)
    np.testing.assert_allclose(w_fd, w, atol=1e-8 * max(1.0, np.abs(w).max()))
    (vp, _, hp), (vm, _, hm), (v, a, _) = m.kinematics(t + eps), m.kinematics(t - eps), m.kinematics(t)
    np.testing.assert_allclose((vp - vm) / (2 * eps), a, atol=1e-7)
    np.testing.assert_allclose((hp - hm) / (2 * eps), v[:, 2], atol=1e-7)
    assert orthogonality_error(c).max() < 1e-14


def test_motion_position_matches_an_ode_solver():
    """Truth lat/lon by quadrature against scipy's DOP853 (rtol 1e-12) on WGS-84, 10 min turn."""
    from scipy.integrate import solve_ivp

    m = ClimbingTurn(lat0=50.0 * DEG, lon0=-179.9 * DEG, speed=80.0)
    ref = reference(m, 60_000, MS_100HZ, earth=WGS84, order=4, truth_every=6000)

    def rhs(t, y):
        v, _, h = m.kinematics(np.array([t]))
        return WGS84.position_rates(v[0], y[0], h[0])[:2]

    sol = solve_ivp(rhs, (0.0, 600.0), [m.lat0, m.lon0], method="DOP853", rtol=1e-12, atol=1e-14,
                    t_eval=ref.t_ns / NS_PER_S)
    assert np.abs(sol.y[0] - ref.lat).max() * WGS84_A_M < 1e-4
    dlon = np.angle(np.exp(1j * (sol.y[1] - ref.lon)))
    assert np.abs(dlon).max() * WGS84_A_M < 1e-4


def test_increments_converge_with_quadrature_order():
    m = MOTIONS["cone+scull+roll"]
    lo = reference(m, 200, MS_100HZ, order=6)
    hi = reference(m, 200, MS_100HZ, order=12)
    np.testing.assert_allclose(lo.dtheta, hi.dtheta, atol=1e-15, rtol=0)
    np.testing.assert_allclose(lo.dv, hi.dv, atol=1e-14, rtol=0)
    # and they are the integrals: a stationary level IMU reads Earth rate and gravity exactly
    # (the default Earth, WGS-84: Somigliana normal gravity at its latitude and height)
    still = Stationary(lat0=30 * DEG)
    st = reference(still, 3, MS_100HZ)
    np.testing.assert_allclose(st.dtheta[0] / 0.01, [0.0, WGS84.rate_radps * math.cos(30 * DEG),
                                                     WGS84.rate_radps * math.sin(30 * DEG)], atol=1e-20)
    g = float(WGS84.gravity(30 * DEG, still.h0))
    np.testing.assert_allclose(st.dv[0] / 0.01, [0.0, 0.0, g], atol=1e-14)


def test_ins_step_is_reusable_from_another_numba_loop(cone_10min):
    """The per-step kernel drives a user's own njit loop (as the aided INS will) with the same result."""
    from numba import njit

    from nav.strapdown import ALGORITHMS, ATTITUDES, initial_state_vector, ins_step, state_from_vector

    @njit
    def loop(s, th, dv, dt, code, radius, g, rate, alg, att):
        for k in range(th.shape[0]):
            ins_step(s, th[k, 0], th[k, 1], th[k, 2], dv[k, 0], dv[k, 1], dv[k, 2], dt, code, radius, g, rate,
                     alg, att)

    ref = cone_10min
    e = NON_ROTATING
    for attitude in ("quaternion", "dcm"):
        s = initial_state_vector(ref.init, earth=e, attitude=attitude)
        loop(s, ref.dtheta[:5000], ref.dv[:5000], 0.01, e.code, e.radius_m, e.g_mps2, e.rate_radps,
             ALGORITHMS["two-sample"], ATTITUDES[attitude])
        mine = state_from_vector(s, attitude=attitude)
        sol = run_free_ins(ref.dtheta[:5000], ref.dv[:5000], ref.init, dt_ns=MS_100HZ, earth=e,
                           attitude=attitude, decimate=5000)
        assert mine.lat == sol.final.lat and mine.h == sol.final.h
        np.testing.assert_array_equal(mine.v_enu, sol.final.v_enu)
        np.testing.assert_allclose(mine.c_bl, sol.final.c_bl, atol=1e-15, rtol=0)
        np.testing.assert_array_equal(mine.memory, sol.final.memory)
