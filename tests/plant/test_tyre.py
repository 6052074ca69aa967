"""Tyre model (plant/model/tyre.py) against its defining properties."""
import math

import pytest

from plant.model.tyre import cornering_stiffness_n_rad, slip_derivatives, tyre_forces


def test_axle_cornering_stiffness_matches_vehicle_md_at_static_load(params):
    # docs/vehicle.md: Cf = 100.7 kN/rad, Cr = 100.9 kN/rad per AXLE; slope of Fy at 1e-5 rad
    tp, bp = params.tyre, params.body
    for fz, cky, c_axle in ((bp.static_load_front_wheel_n, tp.c_ky_front_n_rad, 100700.0),
                            (bp.static_load_rear_wheel_n, tp.c_ky_rear_n_rad, 100900.0)):
        a = 1e-5
        _fx, fy = tyre_forces(0.0, math.tan(a), fz, 1.0, cky, tp)
        assert 2.0 * fy / a == pytest.approx(c_axle, rel=1e-4)


def test_mu_scales_peak_not_initial_stiffness(params):
    tp, fz, cky = params.tyre, 3363.0, params.tyre.c_ky_front_n_rad
    for mu in (0.3, 0.5, 1.0):
        fx_small, _ = tyre_forces(1e-5, 0.0, fz, mu, cky, tp)
        assert fx_small / 1e-5 == pytest.approx(18.0 * fz, rel=1e-3)       # C_kappa = 18 Fz at Fz0
        _, fy_small = tyre_forces(0.0, 1e-5, fz, mu, cky, tp)
        assert fy_small / 1e-5 == pytest.approx(cornering_stiffness_n_rad(fz, cky, tp), rel=1e-3)
        peak_x = max(tyre_forces(k / 2000.0, 0.0, fz, mu, cky, tp)[0] for k in range(1, 2000))
        peak_y = max(tyre_forces(0.0, math.tan(a / 2000.0), fz, mu, cky, tp)[1] for a in range(1, 1000))
        assert peak_x == pytest.approx(mu * fz, rel=2e-3)                   # dfz = 0 -> D = mu Fz
        assert peak_y == pytest.approx(mu * fz, rel=2e-3)


def test_peak_slip_where_documented(params):
    tp = params.tyre
    ks = [k / 10000.0 for k in range(1, 5000)]
    fx = [tyre_forces(k, 0.0, 3363.0, 1.0, tp.c_ky_front_n_rad, tp)[0] for k in ks]
    k_peak = ks[fx.index(max(fx))]
    assert k_peak == pytest.approx(0.135, abs=0.005)
    # sliding force (large slip) = sin(C pi/2) of the peak
    f_slide = tyre_forces(50.0, 0.0, 3363.0, 1.0, tp.c_ky_front_n_rad, tp)[0]
    assert f_slide / 3363.0 == pytest.approx(math.sin(tp.long_shape_c * math.pi / 2), rel=0.02)


def test_combined_slip_inside_friction_circle_and_odd(params):
    tp, fz, cky = params.tyre, 4000.0, params.tyre.c_ky_front_n_rad
    mu = 0.8
    d = mu * (1 + tp.peak_mu_load_sensitivity * (fz - tp.nominal_load_n) / tp.nominal_load_n) * fz
    for k in (-1.0, -0.2, -0.05, 0.0, 0.03, 0.1, 0.5, 3.0):
        for a in (-0.3, -0.1, -0.02, 0.0, 0.05, 0.2):
            fx, fy = tyre_forces(k, a, fz, mu, cky, tp)
            assert math.hypot(fx, fy) <= d * (1 + 1e-9)
            fx2, fy2 = tyre_forces(-k, -a, fz, mu, cky, tp)
            assert (fx2, fy2) == pytest.approx((-fx, -fy), abs=1e-9)
    # a spinning wheel loses most of its side force
    _, fy_pure = tyre_forces(0.0, 0.05, fz, mu, cky, tp)
    _, fy_spin = tyre_forces(1.0, 0.05, fz, mu, cky, tp)
    assert abs(fy_spin) < 0.2 * abs(fy_pure)


def test_no_load_no_force(params):
    assert tyre_forces(0.3, 0.1, 0.0, 1.0, params.tyre.c_ky_front_n_rad, params.tyre) == (0.0, 0.0)


def test_transient_slip_finite_at_standstill_and_steady_state(params):
    tp = params.tyre
    # at rest, wheel turning at 1 rad/s: finite derivative (floor speed), no division by zero
    dk, da, k_eff, _ = slip_derivatives(0.0, 0.0, 1.0, 0.0, 0.0, tp)
    assert math.isfinite(dk) and dk == pytest.approx(tp.radius_m / tp.long_relaxation_length_m)
    # steady state: kappa = (w R - v) / max(|v|, floor)
    for v, w in ((0.2, 1.0), (10.0, 31.0), (30.0, 92.0)):
        k_ss = (w * tp.radius_m - v) / max(v, tp.slip_floor_speed_m_s)
        dk, _, k_eff, _ = slip_derivatives(k_ss, 0.0, w, v, 0.0, tp)
        assert dk == pytest.approx(0.0, abs=1e-9) and k_eff == pytest.approx(k_ss)


def test_tread_deflection_saturates_at_the_sliding_limit(params):
    """Issue 15: past the peak slip the relaxation length shrinks so that the deflection
    sigma_eff * kappa stays at sigma_x * s_pk; the steady state (the force-slip curve) and the
    range below the peak are unchanged."""
    from plant.model.tyre import long_peak_slip

    tp = params.tyre
    fz, mu = 3300.0, 0.3
    pk = long_peak_slip(fz, mu, tp)
    assert pk == pytest.approx(0.040, abs=0.002)           # the documented 0.040 on mu 0.3
    v = 1.0                                                 # walking pace: the floor speed
    for kappa in (0.5 * pk, 0.9 * pk):                     # below the limit: the plain relaxation
        w = (v + 0.5) / tp.radius_m
        dk, _, _, _ = slip_derivatives(kappa, 0.0, w, v, 0.0, tp, pk)
        assert dk == pytest.approx((w * tp.radius_m - v - v * kappa) / tp.long_relaxation_length_m)
    kappa = 0.5                                             # spinning at 12.5 x the peak slip
    w = (v + 0.2) / tp.radius_m                             # the wheel slowed to slip 0.2
    dk, _, _, _ = slip_derivatives(kappa, 0.0, w, v, 0.0, tp, pk)
    dk_free = (w * tp.radius_m - v - v * kappa) / tp.long_relaxation_length_m
    sigma_eff = tp.long_relaxation_length_m * (w * tp.radius_m - v - v * kappa) / dk / tp.long_relaxation_length_m
    assert dk < 0.0 and abs(dk) > 5.0 * abs(dk_free)        # the stored "deflection" follows the slip back
    assert sigma_eff * kappa <= max(tp.long_relaxation_length_m * pk, v * tp.long_relaxation_min_time_s * kappa) + 1e-9
    w = (v + v * kappa) / tp.radius_m                       # steady state at the high slip: unchanged
    dk, _, k_eff, _ = slip_derivatives(kappa, 0.0, w, v, 0.0, tp, pk)
    assert dk == pytest.approx(0.0, abs=1e-9) and k_eff == pytest.approx(kappa)
