"""The C172's loading, trim and drag against JSBSim's c172p (issue 13 item 3).

Weight and balance from the stations' point masses; moments about the aerodynamic reference
point with the CG offset and the thrust line; trims, drag and modes at two loadings against an
independent level-flight trim of JSBSim's own c172p data (tests/c172p_reference.py) and the figures
the issue quotes from JSBSim 1.3.3 (2300 lb: I = 1557 / 1438 / 2584 slug·ft²); the full-throttle
climb against the POH (≈ 700 ft/min at 2400 lb, sea level); the elevator stops; the bank and
heading holds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from c172p_reference import LB, level_trim, mass_and_cg

from nav.constants import FT, KNOT, SLUG_FT2
from nav.exceptions import HilnavError
from nav.frames import dcm_to_euler
from sim.aircraft import Aircraft, load_aircraft
from sim.atmosphere import isa_scalar, tas_from_cas
from sim.flight import simulate_flight
from sim.propulsion import thrust_n
from sim.scene import Scene, load_scene
from sim.trim import longitudinal_modes, state_from_trim, trim

ALT = 3000 * FT
#: the issue's JSBSim check: pilot and co-pilot 180 lb, rear passengers 120 lb each, fuel 2 × 100 lb
FULL_LB = {"pilot": 180.0, "copilot": 180.0, "rear_left": 120.0, "rear_right": 120.0,
           "fuel_left": 100.0, "fuel_right": 100.0}
#: JSBSim c172p's own default loading: the pilot and 2 × 100 lb of fuel (1880 lb)
LIGHT_LB = {"pilot": 180.0, "copilot": 0.0, "rear_left": 0.0, "rear_right": 0.0,
            "fuel_left": 100.0, "fuel_right": 100.0}
LOADINGS = {"2300 lb": FULL_LB, "1880 lb": LIGHT_LB}


def _aircraft(loading_lb: dict[str, float]) -> Aircraft:
    return load_aircraft("c172p").with_loading({k: v * LB for k, v in loading_lb.items()})


def test_weight_and_balance_of_the_2300_lb_loading_is_jsbsims() -> None:
    ac = load_aircraft("c172p")  # its default loading is the 2300 lb one
    assert ac.mass.mass_kg / LB == pytest.approx(2300.0, abs=0.01)
    inertia = np.array([ac.mass.ixx_roll_kgm2, ac.mass.iyy_pitch_kgm2, ac.mass.izz_yaw_kgm2]) / SLUG_FT2
    np.testing.assert_allclose(inertia, [1557, 1438, 2584], atol=1.5)  # JSBSim 1.3.3's figures
    _, cgx, cgz = mass_and_cg(FULL_LB)
    np.testing.assert_allclose(ac.cg_m() / 0.0254, [cgx, 0.0, cgz], atol=1e-3)
    same = _aircraft(FULL_LB)  # the same loading given station by station
    assert same.mass.mass_kg == pytest.approx(ac.mass.mass_kg, rel=1e-6)
    np.testing.assert_allclose(same.params(), ac.params(), rtol=2e-5, atol=1e-9)  # TOML kg: 0.1 g


def test_empty_aircraft_is_the_empty_weight_and_inertia() -> None:
    ac = load_aircraft("c172p")
    empty = ac.with_loading({st.name: 0.0 for st in ac.balance.stations})  # type: ignore[union-attr]
    assert empty.mass.mass_kg / LB == pytest.approx(1500.0, abs=0.01)
    inertia = np.array([empty.mass.ixx_roll_kgm2, empty.mass.iyy_pitch_kgm2, empty.mass.izz_yaw_kgm2])
    np.testing.assert_allclose(inertia / SLUG_FT2, [948, 1346, 1967], atol=0.01)
    np.testing.assert_allclose(empty.cg_m() / 0.0254, [41.0, 0.0, 36.5], atol=1e-3)
    # the gear is measured from the default loading's CG: a lighter loading moves it, not the runway
    light = _aircraft(LIGHT_LB)
    p0, p1 = ac.params(), light.params()
    assert not np.array_equal(p0, p1)


def test_loading_errors_name_the_station() -> None:
    ac = load_aircraft("c172p")
    with pytest.raises(HilnavError, match="unknown station 'cargo'; allowed: pilot, copilot"):
        ac.with_loading({"cargo": 10.0})
    with pytest.raises(HilnavError, match=r"baggage = 80.0 kg outside \[0, 54.4\] kg"):
        ac.with_loading({"baggage": 80.0})
    data = load_scene("cessna-pattern").scene.model_dump(exclude_none=True)
    data["vehicle"]["loading"] = {"pilot": -5.0}
    with pytest.raises(ValueError, match=r"vehicle.loading.*pilot = -5.0 kg outside"):
        Scene.model_validate(data)


@pytest.mark.parametrize("name", sorted(LOADINGS))
def test_trim_elevator_and_level_thrust_match_jsbsims_c172p(name: str) -> None:
    loading = LOADINGS[name]
    ac = _aircraft(loading)
    p = ac.params()
    rho = isa_scalar(ALT)[2]
    for kcas in (60, 70, 80, 90, 100, 110):
        t = trim(ac, kcas * KNOT, ALT)
        a_ref, de_ref, thrust_ref = level_trim(float(tas_from_cas(kcas * KNOT, ALT)), rho, loading)
        assert math.degrees(abs(t.elevator - de_ref)) < 2.0, (kcas, t.elevator, de_ref)
        assert thrust_n(p, t.throttle, t.tas, rho) == pytest.approx(thrust_ref, rel=0.10), kcas
        assert math.degrees(abs(t.alpha - a_ref)) < 1.0, kcas


@pytest.mark.parametrize("name", sorted(LOADINGS))
def test_short_period_and_phugoid(name: str) -> None:
    """The seed's modes at 2300 lb agreed with JSBSim's within 2–4 % (short period) and 2 %
    (phugoid) (issue 13): the new mass balance and moments keep them within 10 % of those."""
    seed = {60: (1.863, 16.3), 80: (1.396, 21.7), 110: (1.016, 29.9)}  # s, the seed's at 2300 lb
    ac = _aircraft(LOADINGS[name])
    for kcas, (sp_s, ph_s) in seed.items():
        sp, ph = longitudinal_modes(ac, trim(ac, kcas * KNOT, ALT))
        assert sp.period_s == pytest.approx(sp_s, rel=0.10) and 0.4 < sp.damping < 0.8, kcas
        assert ph.period_s == pytest.approx(ph_s, rel=0.10), kcas


def test_full_throttle_climb_against_the_poh() -> None:
    """POH (172P): ≈ 700 ft/min at 2400 lb, sea level, standard day, best-rate speed ≈ 74 KIAS."""
    heavy = _aircraft({**FULL_LB, "fuel_left": 150.0, "fuel_right": 150.0})  # 2400 lb
    assert heavy.mass.mass_kg / LB == pytest.approx(2400.0, abs=0.01)
    t = trim(heavy, 74 * KNOT, 0.0, throttle=1.0)
    assert t.climb_rate / FT * 60 == pytest.approx(700, rel=0.10)


def test_trim_respects_the_elevator_stops() -> None:
    ac = load_aircraft("c172p")
    t = trim(ac, 60 * KNOT, ALT)
    assert math.radians(-28) < t.elevator < math.radians(23)
    stiff = ac.model_copy(update={"surfaces": ac.surfaces.model_copy(update={"elevator_min_deg": -6.0})})
    with pytest.raises(HilnavError, match=r"not trimmable at 60 KIAS.*elevator -8\.\d°, beyond the full "
                                          r"nose-up stop \(-6…23°\)"):
        trim(stiff, 60 * KNOT, ALT)
    trim(stiff, 75 * KNOT, ALT)  # a faster speed needs less: still trimmable


@pytest.mark.parametrize("name", sorted(LOADINGS))
def test_bank_and_heading_holds_settle_on_the_command(name: str) -> None:
    ac = _aircraft(LOADINGS[name])
    x0 = state_from_trim(trim(ac, 100 * KNOT, ALT), ALT)
    cruise = dict(name="cruise", elevator="altitude", alt_ft=3000, throttle="ias", ias_kt=100)
    tr = simulate_flight(ac, x0, [{**cruise, "lateral": "bank", "bank_deg": 30}], duration_s=90, rate_hz=100)
    bank = np.degrees(dcm_to_euler(tr.c_bl)[:, 2])
    assert np.max(np.abs(bank[-3000:] - 30.0)) < 0.5  # the last 30 s
    sched = [{**cruise, "lateral": "heading", "heading_deg": 90.0, "bank_max_deg": 25}]
    tr = simulate_flight(ac, x0, sched, duration_s=150, rate_hz=100)
    hdg = np.degrees(dcm_to_euler(tr.c_bl)[:, 0])
    assert np.max(np.abs(hdg[-3000:] - 90.0)) < 0.5
    assert np.max(hdg) < 90.0 + 3.0  # no large overshoot from the integrals
