"""Identification drives: scene text for `hilnav sim render` (tests, benchmarks, planning).

A drive that makes every parameter observable (docs/identify.md, "Planning a test drive"): a
static start (ARW/VRW by Allan deviation), long straights (≥ 6 T_c for the bias steps) and many
turns of both signs (accelerometer biases, initial azimuth, vertical gyro). :func:`scene_toml`
writes such a car scene — the reference route of the method (15 m/s, 90° turns of 10 s every
``turn_every_s``, two left and one right, repeating) — and :func:`error_model_toml` an error-model
file with chosen constant biases, noise and GNSS delay.
"""

from __future__ import annotations

import math


def scene_toml(
    duration_s: float,
    *,
    seed: int = 1,
    error_model: str | None = None,
    static_s: float = 120.0,
    speed_mps: float = 15.0,
    turn_every_s: float = 100.0,
    turns: bool = True,
    lat_deg: float = 55.0,
    earth: str = "sphere",
    gnss_rate_hz: int = 10,
    lever_arm_b_m: tuple[float, float, float] | None = None,
    name: str = "car-identify",
    nmea: tuple[str, ...] = ("GGA", "RMC", "ZDA"),
    truth: bool = True,
    imu_can: bool = False,
    ideal_imu_truth: bool = False,
) -> str:
    """A car scene of ``duration_s`` (s): static start, then the reference route."""
    route = [f'  {{ segment = "static", duration_s = {static_s:g} }},'] if static_s > 0 else []
    t = static_s
    route.append(f'  {{ segment = "straight", speed_mps = {speed_mps:g}, duration_s = 30 }},')
    t += 30 + speed_mps / 1.5
    pattern = (90, 90, -90)
    k = 0
    straight = max(turn_every_s - 10.0, 5.0)
    while t < duration_s + 60:
        route.append(f'  {{ segment = "straight", speed_mps = {speed_mps:g}, duration_s = {straight:g} }},')
        t += straight
        if turns:
            ang = pattern[k % 3]
            rate = abs(ang) / 10.0
            route.append(
                f'  {{ segment = "turn", angle_deg = {ang}, yaw_rate_dps = {rate:g}, '
                f"speed_mps = {speed_mps:g} }},"
            )
            t += 10.0
            k += 1
        else:
            route.append(f'  {{ segment = "straight", speed_mps = {speed_mps:g}, duration_s = 10 }},')
            t += 10.0
    em = f'error_model = "{error_model}"\n' if error_model else ""
    la = "" if lever_arm_b_m is None else f"lever_arm_b_m = [{', '.join(f'{x:g}' for x in lever_arm_b_m)}]\n"
    outs = ['[outputs.imu_serial]\nprofile = "hg1700-ag58"']
    if imu_can:
        outs.append('[outputs.imu_can]\ndbc = "hg1700"')
    outs.append("[outputs.nmea]\nsentences = [" + ", ".join(f'"{s}"' for s in nmea) + "]")
    if truth:
        outs.append(
            f"[outputs.truth]\nrate_hz = 10\ntrajectory = false\nideal_imu = {str(ideal_imu_truth).lower()}"
        )
    return (
        "route = [\n" + "\n".join(route) + "\n]\n\n"
        f'[scene]\nname = "{name}"\ndescription = "identification drive: static start, 90-deg turns of both '
        f'signs every {turn_every_s:g} s"\nduration_s = {duration_s:g}\nseed = {seed}\n'
        'start_utc = "2026-05-20T08:00:00Z"\n\n'
        '[vehicle]\nkind = "car"\n\n'
        f"[initial]\nlat_deg = {lat_deg:g}\nlon_deg = 37.0\nh_m = 180.0\nheading_deg = 0.0\n\n"
        '[integration]\nrate_hz = 400\nintegrator = "rk4"\n\n'
        f'[environment]\nearth = "{earth}"\n\n'
        f"[sensors.imu]\n{em}"
        f"[sensors.gnss]\nrate_hz = {gnss_rate_hz}\n{em}{la}\n" + "\n".join(outs) + "\n"
    )


def error_model_toml(
    *,
    gyro_bias_sigma_deg_per_h: float | tuple[float, float, float] = 1.0,
    step_interval_s: float = 1e6,
    step_sigma_deg_per_h: float = 0.0,
    step_mean_deg_per_h: float = 0.0,
    arw_deg_per_sqrt_h: float | None = None,
    accel_bias_mps2: tuple[float, float, float] = (0.003, -0.002, 0.0),
    vrw_ft_per_s_per_sqrt_h: float | None = None,
    gnss_delay_s: float = 0.0,
    gnss_vel_sigma_mps: float | None = None,
    name: str = "identify-test",
) -> str:
    """An error-model file: wave gyro bias (constant with the defaults), optional ARW/VRW, a fixed
    accelerometer bias, GNSS delay and velocity noise."""

    def v3(x: float | tuple[float, float, float]) -> str:
        return f"[{', '.join(repr(float(a)) for a in x)}]" if isinstance(x, tuple) else repr(float(x))

    out = [f'schema = "hilnav-error-model/1"\nname = "{name}"\n', '[gyro]\nmodel = "wave"']
    if arw_deg_per_sqrt_h is not None:
        out.append(f"arw_deg_per_sqrt_h = {arw_deg_per_sqrt_h!r}")
    out.append(
        f"[gyro.wave]\nbias_sigma_deg_per_h = {v3(gyro_bias_sigma_deg_per_h)}\n"
        f"step_interval_s = {step_interval_s!r}\n"
        f"step_mean_deg_per_h = {step_mean_deg_per_h!r}\nstep_sigma_deg_per_h = {step_sigma_deg_per_h!r}"
    )
    out.append(f"[accel]\nbias_mps2 = {v3(accel_bias_mps2)}")
    if vrw_ft_per_s_per_sqrt_h is not None:
        out.append(f"vrw_ft_per_s_per_sqrt_h = {vrw_ft_per_s_per_sqrt_h!r}")
    out.append(f"[gnss]\ndelay_s = {gnss_delay_s!r}")
    if gnss_vel_sigma_mps is not None:
        out.append(f"vel_sigma_mps = {gnss_vel_sigma_mps!r}")
    return "\n".join(out) + "\n"


def drive_length_for(window_s: float, n_windows: int) -> float:
    """Seconds of drive for n_windows windows after a 2-min static start."""
    return 120.0 + math.ceil(n_windows) * window_s
