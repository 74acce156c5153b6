"""What identify-then-tune designs across steering lags and transport delays.

Method: ``roverd.control.tuning.design_controller`` on the crisp MuJoCo rover's
identified plant (``Kdr`` 25.2, ``Kw`` 113, its speed channel), with its
steering lag replaced by each of 0.02-1 s and a transport delay of 0-0.2 s
added, at 100 Hz. Printed: the yaw-rate gain, the heading integral, the heading
reference's bandwidth, the yaw loop's crossover and its worst phase and gain
margins over 0.5-2.5 m/s.

    python -m tools.dev.tuning_table
"""

from __future__ import annotations

from roverd.control.tuning import PlantEstimate, design_controller

LAGS_S = (0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
DELAYS_S = (0.0, 0.05, 0.1, 0.2)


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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
