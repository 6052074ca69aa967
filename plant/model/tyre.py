"""Tyre: Magic-Formula-type forces with combined slip, load dependence and transient slip.

Pure longitudinal / lateral force (Pacejka's Magic Formula with shape C, curvature E):

    F0(s) = D sin(C atan(B s - E (B s - atan(B s))))          (MF)
    D = mu(Fz) Fz,   mu(Fz) = mu_road (1 + p_d dfz),   dfz = (Fz - Fz0) / Fz0
    B = K / (C D)     -> the initial slope B C D = K does NOT depend on mu_road:
                         mu scales the peak, not the stiffness
    K_x = Fz c_kx (1 + p_kx dfz)                               (slip stiffness, ~18 Fz)
    K_y = c_ky sin(2 atan(Fz / (p_ky Fz0)))                    (cornering stiffness per tyre)

Combined slip by the normalised-slip (similarity) method: with the peak slips
s_pk = x_pk / B (x_pk solves the MF peak condition, plant/params.py),
u = kappa / s_pk,x, v = tan(alpha) / s_pk,y, q = sqrt(u^2 + v^2):

    Fx = D_x sin(C_x atan(...(q x_pk,x)...)) u / q,   Fy = D_y sin(C_y atan(...(q x_pk,y)...)) v / q

This reduces exactly to the pure-slip curves, keeps the initial stiffnesses, and bounds the
force vector by the friction ellipse (D_x, D_y); a spinning wheel loses its side force.

Transient slip (first-order relaxation, Pacejka ch. 7), the low-speed treatment:

    sigma_x dkappa/dt  = (omega R - vx_w) - v* kappa
    sigma_y dtan_a/dt  = -vy_w - v* tan_a,          v* = max(|vx_w|, v_floor)

In steady state kappa = (omega R - vx_w) / max(|vx_w|, v_floor): the slip ratio with a floor
speed, finite at a launch from 0 km/h, and the equations never divide by zero. The force uses
kappa_eff = kappa + tau_x dkappa/dt (tan_a likewise, tau_y faded out above a few m/s): a damping
term on the slip velocity that is zero in steady state and damps the otherwise lightly damped
low-speed wheel/tyre mode (no chatter at standstill).

Sliding limit of the longitudinal tread deflection u = sigma_x kappa (Pacejka ch. 7: the
relaxation length shrinks as the contact patch slides; in the brush model it tends to zero at
full sliding). The carcass cannot store more deflection than the peak force needs,
u <= sigma_x s_pk,x with s_pk,x = x_pk C_x D_x / K_x the wheel's peak slip at its load and
mu. Past it the relaxation length is the one that keeps u at that limit:

    sigma_eff = max(sigma_x min(1, s_pk,x / |kappa|), v* t_min)      (u = sigma_eff kappa)
    sigma_eff dkappa/dt = (omega R - vx_w) - v* kappa
    kappa_eff = kappa + tau_x ((omega R - vx_w) - v* kappa) / sigma_x

The steady state (dkappa/dt = 0, so kappa = the slip ratio and the force-slip curve) is
unchanged; below the peak slip nothing changes; a spinning wheel's slip state follows its slip
within sigma_eff / v* instead of sigma_x / v* (0.15 s at walking pace), so when the spin stops
the state comes back with it instead of releasing a deflection that no tyre holds (which drove a
15-25 Hz wheel oscillation after launch spins on ice). t_min
(``long_relaxation_min_time_s``) bounds the fastest slip eigenvalue v*/sigma_eff for the 1 ms
Heun step; it only acts above |kappa| ~ 10 s_pk,x at walking pace. The damping term keeps the
nominal sigma_x (the same slip-velocity damping as before, continuous at the limit).
"""
from __future__ import annotations

from math import atan, sin, sqrt


def mf_shape(x: float, c: float, e: float) -> float:
    """sin(C atan(x - E (x - atan x))): the Magic Formula for a normalised slip x = B s."""
    return sin(c * atan(x - e * (x - atan(x))))


def peak_mu(fz_n: float, mu_road: float, tp) -> float:
    """Load-dependent peak friction coefficient mu(Fz)."""
    return mu_road * (1.0 + tp.peak_mu_load_sensitivity * (fz_n - tp.nominal_load_n) / tp.nominal_load_n)


def cornering_stiffness_n_rad(fz_n: float, c_ky_n_rad: float, tp) -> float:
    """Cornering stiffness of one tyre, K_y(Fz) [N/rad]."""
    if fz_n <= 0.0:
        return 0.0
    return c_ky_n_rad * sin(2.0 * atan(fz_n / (tp.cornering_stiffness_peak_load_factor * tp.nominal_load_n)))


def slip_stiffness_n(fz_n: float, tp) -> float:
    """Longitudinal slip stiffness of one tyre, K_x(Fz) [N per unit slip]."""
    if fz_n <= 0.0:
        return 0.0
    return fz_n * tp.long_stiffness_per_load * (1.0 + tp.long_stiffness_load_sens * (fz_n - tp.nominal_load_n)
                                                / tp.nominal_load_n)


def tyre_forces(kappa: float, tan_alpha: float, fz_n: float, mu_road: float, c_ky_n_rad: float, tp):
    """(Fx, Fy) [N] in the wheel frame for slip ratio kappa and lateral slip tan(alpha).

    Sign: Fx > 0 drives (kappa > 0), Fy > 0 to the left for tan(alpha) > 0 (alpha = -vy_w/vx_w).
    """
    if fz_n <= 1.0 or mu_road <= 0.0:
        return 0.0, 0.0
    dfz = (fz_n - tp.nominal_load_n) / tp.nominal_load_n
    d = mu_road * (1.0 + tp.peak_mu_load_sensitivity * dfz) * fz_n        # D_x = D_y (isotropic mu)
    kx = fz_n * tp.long_stiffness_per_load * (1.0 + tp.long_stiffness_load_sens * dfz)
    ky = c_ky_n_rad * sin(2.0 * atan(fz_n / (tp.cornering_stiffness_peak_load_factor * tp.nominal_load_n)))
    cx = tp.long_shape_c
    cy = tp.lat_shape_c
    xpx = tp.long_peak_x
    xpy = tp.lat_peak_x
    # peak slips s_pk = x_pk / B = x_pk C D / K
    u = kappa * kx / (xpx * cx * d)
    v = tan_alpha * ky / (xpy * cy * d)
    q = sqrt(u * u + v * v)
    if q < 1e-9:
        return kx * kappa, ky * tan_alpha
    ex = tp.long_curvature_e
    ey = tp.lat_curvature_e
    x = q * xpx
    fx = d * sin(cx * atan(x - ex * (x - atan(x)))) * u / q
    y = q * xpy
    fy = d * sin(cy * atan(y - ey * (y - atan(y)))) * v / q
    return fx, fy


def long_peak_slip(fz_n: float, mu_road: float, tp) -> float:
    """Peak slip s_pk,x = x_pk C_x D_x / K_x of one tyre at its load and mu (the sliding limit of
    the slip state); 0 without load or friction."""
    if fz_n <= 1.0 or mu_road <= 0.0:
        return 0.0
    dfz = (fz_n - tp.nominal_load_n) / tp.nominal_load_n
    d = mu_road * (1.0 + tp.peak_mu_load_sensitivity * dfz) * fz_n
    kx = fz_n * tp.long_stiffness_per_load * (1.0 + tp.long_stiffness_load_sens * dfz)
    return tp.long_peak_x * tp.long_shape_c * d / kx


def slip_derivatives(kappa: float, tan_alpha: float, omega_rad_s: float, vx_w_m_s: float, vy_w_m_s: float, tp,
                     peak_slip: float = 0.0):
    """Transient slip: (dkappa/dt, dtan_alpha/dt, kappa_eff, tan_alpha_eff), see module docstring.

    ``peak_slip``: the wheel's s_pk,x (`long_peak_slip`), the sliding limit of the tread
    deflection; 0: no tyre force (no load or no friction), no limit."""
    speed = vx_w_m_s if vx_w_m_s >= 0.0 else -vx_w_m_s
    v_star = speed if speed > tp.slip_floor_speed_m_s else tp.slip_floor_speed_m_s
    sigma = tp.long_relaxation_length_m
    drive = omega_rad_s * tp.radius_m - vx_w_m_s - v_star * kappa
    ak = kappa if kappa >= 0.0 else -kappa
    sigma_eff = sigma
    if 0.0 < peak_slip < ak:                        # sliding: u = sigma_eff kappa stays at sigma s_pk
        sigma_eff = sigma * peak_slip / ak
        floor = v_star * tp.long_relaxation_min_time_s
        if sigma_eff < floor:
            sigma_eff = floor
    dk = drive / sigma_eff
    da = (-vy_w_m_s - v_star * tan_alpha) / tp.lat_relaxation_length_m
    fade = 1.0 - speed / tp.lat_slip_damping_fade_speed_m_s
    tau_y = tp.lat_slip_damping_time_s * fade if fade > 0.0 else 0.0
    return dk, da, kappa + tp.long_slip_damping_time_s * drive / sigma, tan_alpha + tau_y * da


def slip_ratio(omega_rad_s: float, vx_w_m_s: float, radius_m: float, floor_m_s: float) -> float:
    """Steady-state slip ratio (omega R - vx) / max(|vx|, v_floor) (reported truth, (4.2)/(4.3) style)."""
    speed = abs(vx_w_m_s)
    return (omega_rad_s * radius_m - vx_w_m_s) / (speed if speed > floor_m_s else floor_m_s)
