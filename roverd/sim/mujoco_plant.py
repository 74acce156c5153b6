"""The paper's high-fidelity rover (section 3.1) as a MuJoCo 5-body plant.

A chassis box and four wheel cylinders; each wheel body carries three joints
in series: a suspension slide along the chassis z axis (spring, damper,
travel limits), a steering hinge about z (limited to the maximum angle), and
the wheel's spin hinge about its axle. Ground contact uses Coulomb friction
with MuJoCo's pyramidal cone (the paper's "pyramid approximation"; elliptic
as an option). The MJCF is generated from :class:`MujocoParams`.

Actuation is modelled in Python around the physics step:
- drive: per wheel a DC motor behind an ESC, ``torque = T_stall (u_lag -
  omega / omega_free)`` (torque falls with speed), ``u_lag`` a first-order
  lag of the axle's throttle;
- steering: the two bicycle angles become four double-Ackermann road-wheel
  angles, each followed by a servo with a rate limit and a first-order lag,
  driving a stiff position actuator.

Frames: MuJoCo world x = north, y = west, z = up; the plant's state is given
in the NED convention of the rest of roverd (heading clockwise from north,
positive yaw rate turning right).

What had to be chosen to make eq. 27 fit (docs/scenarios.md, "The MuJoCo 5-body rover"): the paper's
identified yaw damping Kdr = 0.35 1/s is a 2.9 s yaw lag, far slower than a
rigid four-wheel rover on grippy tyres (about 0.1 s here). That lag must come
from the actuation chain on the real MAX (servo, linkage compliance,
filtering), so it is lumped into ``steer_servo_lag_s`` (default 2.5 s).
Set it to 0.1 s for a crisp rover: the controller's model is then wrong by
an order of magnitude on yaw, which is a fine test of adaptation too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace

import mujoco
import numpy as np

from roverd.control.mathutil import FloatArray, clamp
from roverd.errors import ScenarioError
from roverd.sim.ackermann import WHEELS, wheel_angles, wheel_positions
from roverd.sim.scenario import InitialState, PlantSpec

GRAVITY = 9.81


@dataclass(frozen=True)
class MujocoParams:
    chassis_mass_kg: float = 16.0
    chassis_length_m: float = 0.60
    chassis_width_m: float = 0.36
    chassis_height_m: float = 0.12
    wheel_mass_kg: float = 1.0
    wheel_radius_m: float = 0.08
    wheel_width_m: float = 0.06
    wheelbase_m: float = 0.44
    track_m: float = 0.40
    suspension_travel_m: float = 0.03
    suspension_stiffness_n_m: float = 3000.0
    suspension_damping_n_s_m: float = 150.0
    steer_max_rad: float = 0.5
    steer_rate_limit_rad_s: float = 3.0
    steer_servo_lag_s: float = 2.5
    steer_kp_n_m_rad: float = 1000.0
    steer_damping_n_m_s: float = 10.0
    stall_torque_n_m: float = 1.2
    free_speed_rad_s: float = 37.5  # 3 m/s at full throttle on 0.08 m wheels
    esc_lag_s: float = 0.1
    mu: float = 0.9
    elliptic_cone: float = 0.0  # 1: elliptic friction cone instead of the pyramid
    timestep_s: float = 0.002
    # terrain and faults (all may change mid-run with a "param" fault)
    rolling_resistance: float = 0.0  # terrain drag coefficient: force = c m g against V
    drive_scale_front: float = 1.0  # fraction of the front motors' torque (0: drive lost)
    drive_scale_rear: float = 1.0
    steer_efficiency: float = 1.0  # fraction of the commanded angle the linkage delivers

    def validate(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value) or (
                value < 0.0 or (value == 0.0 and f.name not in _MAY_BE_ZERO)
            ):
                raise ScenarioError(f"plant.params.{f.name}: must be positive and finite")


_MAY_BE_ZERO = frozenset(
    {
        "elliptic_cone",
        "rolling_resistance",
        "drive_scale_front",
        "drive_scale_rear",
        "steer_efficiency",
    }
)
# what a "param" fault may change during a run (the MJCF is built once)
_RUNTIME_PARAMS = frozenset(
    {
        "steer_servo_lag_s",
        "steer_rate_limit_rad_s",
        "esc_lag_s",
        "stall_torque_n_m",
        "free_speed_rad_s",
        "rolling_resistance",
        "drive_scale_front",
        "drive_scale_rear",
        "steer_efficiency",
    }
)
ROLLING_SMOOTHING_M_S = 0.05
AXLE = np.array([0, 0, 1, 1])  # fl, fr, rl, rr: front, front, rear, rear


def mjcf(p: MujocoParams) -> str:
    """The model as MJCF text, generated from the parameters."""
    half = (p.chassis_length_m / 2, p.chassis_width_m / 2, p.chassis_height_m / 2)
    chassis_z = p.wheel_radius_m + 0.02 + half[2]
    wheels = []
    for name, (forward, right) in zip(
        WHEELS, wheel_positions(p.wheelbase_m, p.track_m), strict=True
    ):
        x, y, z = forward, -right, p.wheel_radius_m - chassis_z
        wheels.append(f"""
      <body name="{name}" pos="{x} {y} {z}">
        <joint name="susp_{name}" type="slide" axis="0 0 1" limited="true"
               range="{-p.suspension_travel_m} {p.suspension_travel_m}"
               stiffness="{p.suspension_stiffness_n_m}" damping="{p.suspension_damping_n_s_m}"/>
        <joint name="steer_{name}" type="hinge" axis="0 0 1" limited="true"
               range="{-p.steer_max_rad} {p.steer_max_rad}" damping="{p.steer_damping_n_m_s}"
               armature="0.01"/>
        <joint name="spin_{name}" type="hinge" axis="0 1 0" damping="0.002"/>
        <geom name="tyre_{name}" type="cylinder" size="{p.wheel_radius_m} {p.wheel_width_m / 2}"
              euler="{math.pi / 2} 0 0" mass="{p.wheel_mass_kg}" friction="{p.mu} 0.005 0.0001"
              condim="3"/>
      </body>""")
    actuators = "".join(
        f'\n    <position name="servo_{n}" joint="steer_{n}" kp="{p.steer_kp_n_m_rad}" '
        f'ctrllimited="true" ctrlrange="{-p.steer_max_rad} {p.steer_max_rad}"/>'
        f'\n    <motor name="motor_{n}" joint="spin_{n}" gear="1" ctrllimited="true" '
        f'ctrlrange="{-2 * p.stall_torque_n_m} {2 * p.stall_torque_n_m}"/>'
        for n in WHEELS
    )
    cone = "elliptic" if p.elliptic_cone >= 0.5 else "pyramidal"
    return f"""<mujoco model="max-rover">
  <compiler angle="radian"/>
  <option timestep="{p.timestep_s}" cone="{cone}" integrator="implicitfast"/>
  <worldbody>
    <geom name="ground" type="plane" size="500 500 0.1" friction="{p.mu} 0.005 0.0001"/>
    <body name="chassis" pos="0 0 {chassis_z}">
      <freejoint name="chassis"/>
      <geom name="chassis" type="box" size="{half[0]} {half[1]} {half[2]}"
            mass="{p.chassis_mass_kg}" contype="0" conaffinity="0"/>{"".join(wheels)}
    </body>
  </worldbody>
  <actuator>{actuators}
  </actuator>
</mujoco>
"""


class MujocoPlant:
    """Implements :class:`roverd.sim.simplant.Plant`."""

    SETTLE_S = 0.5

    def __init__(self, params: MujocoParams, initial: InitialState) -> None:
        params.validate()
        self.params = params
        self.model = mujoco.MjModel.from_xml_string(mjcf(params))
        self.data = mujoco.MjData(self.model)
        self._names = WHEELS
        self._spin_dof = [self.model.joint(f"spin_{n}").dofadr[0] for n in WHEELS]
        self._steer_q = [self.model.joint(f"steer_{n}").qposadr[0] for n in WHEELS]
        self._susp_q = [self.model.joint(f"susp_{n}").qposadr[0] for n in WHEELS]
        self._servo = [self.model.actuator(f"servo_{n}").id for n in WHEELS]
        self._motor = [self.model.actuator(f"motor_{n}").id for n in WHEELS]
        self._friction_geoms = [self.model.geom("ground").id] + [
            self.model.geom(f"tyre_{n}").id for n in WHEELS
        ]
        self._servo_ids = np.array(self._servo)
        self._motor_ids = np.array(self._motor)
        self._spin_ids = np.array(self._spin_dof)
        self._chassis = self.model.body("chassis").id
        self._total_mass_kg = float(np.sum(self.model.body_mass))
        self._esc = np.zeros(2)  # front, rear axle throttle after the ESC lag
        self._servo_target = np.zeros(4)  # rate-limited targets
        self._servo_out = np.zeros(4)  # after the servo's lag
        self._place(initial)
        self.t_s = 0.0

    def _place(self, initial: InitialState) -> None:
        yaw = -math.radians(initial.heading_deg)
        self.data.qpos[0] = initial.north_m
        self.data.qpos[1] = -initial.east_m
        self.data.qpos[3:7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        mujoco.mj_forward(self.model, self.data)
        for _ in range(round(self.SETTLE_S / self.params.timestep_s)):
            mujoco.mj_step(self.model, self.data)  # settle on the springs
        if initial.speed_m_s:
            self.data.qvel[0] = initial.speed_m_s * math.cos(yaw)
            self.data.qvel[1] = initial.speed_m_s * math.sin(yaw)
            for dof in self._spin_dof:
                self.data.qvel[dof] = initial.speed_m_s / self.params.wheel_radius_m

    # -- the Plant protocol -----------------------------------------------------------------

    def values(self) -> list[float]:
        values: list[float] = self.state.tolist()
        return values

    @property
    def state(self) -> FloatArray:
        """[north, east, V, psi, r] in NED, then the four road-wheel angles (right positive)."""
        q, v = self.data.qpos, self.data.qvel
        w, x, y, z = q[3:7]
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        speed = v[0] * math.cos(yaw) + v[1] * math.sin(yaw)
        omega_world = self.data.xmat[self.model.body("chassis").id].reshape(3, 3) @ v[3:6]
        steer = [-q[i] for i in self._steer_q]
        return np.array([q[0], -q[1], speed, -yaw, -omega_world[2], *steer])

    def step(self, u: FloatArray | Sequence[float], dt_s: float) -> None:
        p = self.params
        h = p.timestep_s
        th_f, th_r, st_f, st_r = (float(x) for x in u)
        eff = p.steer_efficiency
        targets = wheel_angles(
            eff * clamp(st_f, -p.steer_max_rad, p.steer_max_rad),
            eff * clamp(st_r, -p.steer_max_rad, p.steer_max_rad),
            p.wheelbase_m,
            p.track_m,
        )
        throttle = np.array([clamp(th_f, -1.0, 1.0), clamp(th_r, -1.0, 1.0)])
        esc_decay = math.exp(-h / p.esc_lag_s)
        servo_decay = math.exp(-h / p.steer_servo_lag_s)
        max_step = p.steer_rate_limit_rad_s * h
        goal = np.clip(np.array(targets), -p.steer_max_rad, p.steer_max_rad)
        # per wheel (fl, fr, rl, rr): its axle's drive scale; the four wheels at once in
        # numpy (the same arithmetic as wheel by wheel, a third of the Python cost)
        scale = np.array([p.drive_scale_front] * 2 + [p.drive_scale_rear] * 2)
        stall, free = p.stall_torque_n_m, p.free_speed_rad_s
        ctrl, qvel = self.data.ctrl, self.data.qvel
        servo_ids, motor_ids, spin = self._servo_ids, self._motor_ids, self._spin_ids
        target, out = self._servo_target, self._servo_out
        for _ in range(max(1, round(dt_s / h))):
            self._apply_rolling_resistance()
            self._esc = throttle + (self._esc - throttle) * esc_decay
            target += np.clip(goal - target, -max_step, max_step)
            out[:] = target + (out - target) * servo_decay
            # right-positive road-wheel angle = negative rotation about MuJoCo's z
            ctrl[servo_ids] = -out
            torque = stall * (self._esc[AXLE] - qvel[spin] / free)
            ctrl[motor_ids] = scale * np.clip(torque, -stall, stall)
            mujoco.mj_step(self.model, self.data)
            self.t_s += h

    def _apply_rolling_resistance(self) -> None:
        """Terrain drag on the chassis against its horizontal velocity (smoothed at 0)."""
        c = self.params.rolling_resistance
        if c == 0.0:
            return
        vx, vy = float(self.data.qvel[0]), float(self.data.qvel[1])
        speed = math.hypot(vx, vy)
        if speed < 1e-9:
            self.data.xfrc_applied[self._chassis, :2] = 0.0
            return
        force = c * self._total_mass_kg * GRAVITY * math.tanh(speed / ROLLING_SMOOTHING_M_S)
        self.data.xfrc_applied[self._chassis, 0] = -force * vx / speed
        self.data.xfrc_applied[self._chassis, 1] = -force * vy / speed

    def set_param(self, name: str, value: float) -> None:
        if name == "mu":
            for geom in self._friction_geoms:
                self.model.geom_friction[geom][0] = value
            self.params = replace(self.params, mu=value)
        elif name == "chassis_mass_kg":
            # mass and inertia scale together (same box, denser): a payload
            scale = value / float(self.model.body_mass[self._chassis])
            self.model.body_mass[self._chassis] = value
            self.model.body_inertia[self._chassis] *= scale
            self._total_mass_kg = float(np.sum(self.model.body_mass))
            self.params = replace(self.params, chassis_mass_kg=value)
        elif name in _RUNTIME_PARAMS:
            self.params = replace(self.params, **{name: value})
        else:
            raise ScenarioError(
                f"fault: plant parameter '{name}' cannot change during a MuJoCo run "
                f"(these can: {sorted(_RUNTIME_PARAMS | {'mu', 'chassis_mass_kg'})})"
            )

    # -- for tests and plots ----------------------------------------------------------------

    @property
    def suspension_m(self) -> FloatArray:
        return np.array([self.data.qpos[i] for i in self._susp_q])


def make_mujoco_plant(spec: PlantSpec, initial: InitialState) -> MujocoPlant:
    known = {f.name for f in fields(MujocoParams)}
    unknown = sorted(set(spec.params) - known)
    if unknown:
        raise ScenarioError(
            f"plant.params: unknown MuJoCo parameter(s) {unknown}; known: {sorted(known)}"
        )
    return MujocoPlant(MujocoParams(**{k: float(v) for k, v in spec.params.items()}), initial)
