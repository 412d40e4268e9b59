"""ISA atmosphere and airspeed conversions (sim.atmosphere)."""

from __future__ import annotations

import numpy as np
import pytest

from nav.exceptions import HilnavError
from sim.atmosphere import (
    A0_MPS,
    P0_PA,
    R_GEOPOT_M,
    RHO0_KGM3,
    T0_K,
    cas_from_tas,
    cas_scalar,
    eas_from_tas,
    isa,
    isa_scalar,
    isa_temperature_scalar,
    tas_from_cas,
)


def geometric(hg: float) -> float:
    return R_GEOPOT_M * hg / (R_GEOPOT_M - hg)


def test_sea_level_and_standard_table() -> None:
    s = isa(0.0)
    assert s.temperature_k == pytest.approx(T0_K)
    assert s.pressure_pa == pytest.approx(P0_PA)
    assert s.density_kgm3 == pytest.approx(RHO0_KGM3, rel=1e-4)
    assert s.sound_speed_mps == pytest.approx(340.294, abs=1e-3)
    # ICAO table at geopotential 1000 m, 5000 m and the tropopause 11 000 m
    for hg, t, p, rho in ((1000, 281.65, 89874.6, 1.11164), (5000, 255.65, 54019.9, 0.73612),
                          (11000, 216.65, 22632.1, 0.36392)):  # fmt: skip
        s = isa(geometric(hg))
        assert s.temperature_k == pytest.approx(t, abs=1e-6)
        assert s.pressure_pa == pytest.approx(p, rel=2e-5)
        assert s.density_kgm3 == pytest.approx(rho, rel=2e-4)
    # stratosphere: isothermal, pressure falls exponentially
    s1, s2 = isa(geometric(12000)), isa(geometric(13000))
    assert s1.temperature_k == s2.temperature_k == pytest.approx(216.65)
    assert s2.pressure_pa / s1.pressure_pa == pytest.approx(np.exp(-9.80665 * 1000 / (287.05287 * 216.65)))


def test_numba_scalar_matches_numpy() -> None:
    for h in (-400.0, 0.0, 914.4, 3000.0, 11500.0, 19000.0):
        t, p, rho, a = isa_scalar(h)
        s = isa(h)
        assert (t, p, rho, a) == pytest.approx(tuple(float(v) for v in s), rel=1e-13)
        tas = 55.0
        assert cas_scalar(tas, p, a) == pytest.approx(float(cas_from_tas(tas, h)), rel=1e-13)
        assert isa_temperature_scalar(h) == t  # the same clip and layers, bit for bit
    assert isa_temperature_scalar(-9000.0) == isa_scalar(-9000.0)[0]  # clipped at the model's floor


def test_cas_tas_relations() -> None:
    # at sea level CAS = TAS at any subsonic speed (the compressibility terms cancel exactly)
    v = np.array([10.0, 50.0, 170.0])
    np.testing.assert_allclose(cas_from_tas(v, 0.0), v, rtol=1e-12)
    h = np.array([0.0, 914.4, 3000.0, 8000.0])
    tas = np.full(4, 60.0)
    cas = cas_from_tas(tas, h)
    assert np.all(np.diff(cas) < 0)  # thinner air → lower indicated speed
    np.testing.assert_allclose(tas_from_cas(cas, h), tas, rtol=1e-12)
    # at C172 speeds below 3 km CAS is within 0.2 % of EAS = TAS·sqrt(σ) (the seed's
    # formula), and above it (compressibility raises the pitot pressure)
    eas = eas_from_tas(tas, h)
    assert np.all(cas >= eas * (1 - 1e-6))
    assert np.max(np.abs(cas[:3] / eas[:3] - 1)) < 2e-3
    # 100 KIAS at 3000 ft is about 104.5 KTAS (the usual 2 %/1000 ft rule of thumb)
    kt = 1852 / 3600
    assert float(tas_from_cas(100 * kt, 914.4)) / kt == pytest.approx(104.5, abs=0.3)
    assert A0_MPS == pytest.approx(340.294, abs=1e-3)


def test_bad_input_raises() -> None:
    with pytest.raises(HilnavError, match="outside the ISA model range"):
        isa(25_000.0)
    with pytest.raises(HilnavError, match="NaN"):
        isa(np.nan)
    with pytest.raises(HilnavError, match="true airspeed"):
        cas_from_tas(-1.0, 0.0)
    with pytest.raises(HilnavError, match="supersonic"):
        cas_from_tas(400.0, 0.0)


def test_second_order_density_expansion() -> None:
    """ρ(h + Δ) ≈ ρ(h)(1 + a₁Δ + (a₁² + a₂)Δ²/2), as sim.flight uses between control steps."""
    from sim.atmosphere import dln_density_dh2_scalar, dln_density_dh_scalar

    for h in (-300.0, 0.0, 914.4, 3000.0, 10_000.0, 15_000.0):
        rho, a1, a2 = isa_scalar(h)[2], dln_density_dh_scalar(h), dln_density_dh2_scalar(h)
        for d in (-1.0, -0.05, 0.05, 1.0):
            approx = rho * (1.0 + d * (a1 + 0.5 * (a1 * a1 + a2) * d))
            assert abs(approx / isa_scalar(h + d)[2] - 1.0) < 1e-12
        # the second-order term matters: first order alone is off by ≈ (a₁² + a₂)/2 at 1 m
        assert abs(rho * (1.0 + a1) / isa_scalar(h + 1.0)[2] - 1.0) > 1e-9
    assert dln_density_dh2_scalar(25_000.0) == 0.0
