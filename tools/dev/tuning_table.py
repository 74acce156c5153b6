"""What identify-then-tune designs across steering lags and transport delays.

Method: ``roverd.control.tuning.design_controller`` on the crisp MuJoCo rover's
identified plant (``Kdr`` 25.2, ``Kw`` 113, its speed channel), with its
steering lag replaced by each of 0.02-1 s and a transport delay of 0-0.2 s
added, at 100 Hz. Printed: the yaw-rate gain, the heading integral, the heading
reference's bandwidth, the yaw loop's crossover and its worst phase and gain
margins over 0.5-2.5 m/s.

Then the noise bound: the paper's rover and the crisp one, seen through 1-30
times the NAV420 model's noise (0.02 m/s, 0.005 rad/s, 0.002 rad a sample).
Printed: the gains, the estimators' disturbance bandwidth, and the throttle's
and steering's deviation from the noise alone through the feedback, as a share
of their limits (the bound is 10%; with ``d``'s the speed channel's total).

    python -m tools.dev.tuning_table
"""

from __future__ import annotations

from dataclasses import replace

from roverd.control.params import ControllerConfig
from roverd.control.tuning import PlantEstimate, design_controller

LAGS_S = (0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
DELAYS_S = (0.0, 0.05, 0.1, 0.2)
NOISE_TIMES = (1.0, 3.0, 10.0, 30.0)
PLANTS = {
    "paper": PlantEstimate(0.8, 2.4, 0.35, 1.6, 0.1, 0.05),
    "crisp": PlantEstimate(0.97, 2.73, 25.2, 113.0, 0.1, 0.04),
}


def main() -> int:
    print(
        "steer lag s | delay s | Kp_yaw_rate | Ki_heading | heading wn | crossover | PM deg | GM dB"
    )
    for lag in LAGS_S:
        for delay in DELAYS_S:
            plant = PlantEstimate(
                kdv=0.97, kv=2.73, kdr=25.2, kw=113.0, throttle_lag_s=0.1, steer_lag_s=lag,
                steer_delay_s=delay,
            )  # fmt: skip
            tuning = design_controller(plant, 2.5)
            yaw = [m for m in tuning.margins if m.channel == "yaw"]
            fb, ref = tuning.controller["feedback"], tuning.controller["reference"]
            print(
                f"{lag:11.2f} | {delay:7.2f} | {fb['Kp_yaw_rate']:11.3g} | {fb['Ki_heading']:10.3g}"
                f" | {ref['heading_wn_rad_s']:10.3g} | {yaw[0].crossover_rad_s:9.2f}"
                f" | {min(m.phase_margin_deg for m in yaw):6.1f}"
                f" | {min(m.gain_margin_db for m in yaw):5.1f}"
            )
    print()
    noise_table()
    return 0


def noise_table() -> None:
    defaults = ControllerConfig()
    print(
        "rover | noise x | Kp_speed | Kp_yaw_rate | Ki_heading | d rad/s | throttle % | "
        "with d % | steering %"
    )
    for name, quiet in PLANTS.items():
        for times in NOISE_TIMES:
            plant = replace(
                quiet,
                speed_noise_m_s=0.02 * times,
                yaw_rate_noise_rad_s=0.005 * times,
                heading_noise_rad=0.002 * times,
            )
            tuning = design_controller(plant, 2.5)
            c, shares = tuning.controller, tuning.noise_shares
            fb = c["feedback"]
            wd = c["adaptation"].get(
                "estimator_disturbance_bandwidth_rad_s",
                defaults.adaptation.estimator_disturbance_bandwidth_rad_s,
            )
            print(
                f"{name} | {times:4.0f} | {fb['Kp_speed']:.3g} | {fb['Kp_yaw_rate']:.3g}"
                f" | {fb['Ki_heading']:.3g} | {wd:.3g} | {100 * shares['throttle']:.1f}"
                f" | {100 * shares['throttle_with_disturbance']:.1f}"
                f" | {100 * shares['steering']:.1f}"
            )


if __name__ == "__main__":
    raise SystemExit(main())
