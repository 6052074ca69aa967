"""The plant without I/O: vehicle model + road + driver + inverters + sensors on the 1 ms grid.

    sim = PlantSim(setup)        # a plant.setup.PlantSetup, or a scenario (which composes one)
    sim.inverters["F"].receive(t, trac_nm, tv_nm, inv_mode, e2e_ok)   # commands (plant/io.py)
    sim.step(10)                                                     # 10 x 1 ms
    sim.truth()                                                      # TRUTH_FIELDS dict
    sim.imu_signals(), sim.wheel_speed_signals("F"), ...             # DBC signal dicts

Per 1 ms step: the driver's pedal/steering target is renewed every 10 ms (a human looking at
the truth), its steering-wheel lag/rate filter runs every step, the inverters turn received
commands into motor torque commands, the road gives mu under each wheel, and the vehicle
state advances one step with the inlined RK2 (plant/model/fast.py). `set_torque_override`
bypasses the inverters (plant-only tests).
"""
from __future__ import annotations

import math
import operator

import numpy as np

from plant.driver import Driver
from plant.inverter import Inverter, command_cycle_s
from plant.model.fast import make_stepper
from plant.model.road import wheel_positions
from plant.model.vehicle import initial_state, outputs
from plant.params import load_params
from plant.paths import cone_hits, make_path
from plant.sensors import Sensors
from plant.truth import TRUTH_FIELDS

DRIVER_PERIOD_STEPS = 10
# the truth fields the plant fills itself (`PlantSim.truth` builds them by name); every other
# truth field is the model output of that name
_TRUTH_OWN = ("t_s", "x_m", "y_m", "yaw_rad", "vx_m_s", "vy_m_s", "yaw_rate_rad_s",
              "steering_wheel_deg", "pedal_pct",
              "trac_torque_cmd_f_nm", "tv_torque_cmd_f_nm", "trac_torque_cmd_r_nm", "tv_torque_cmd_r_nm",
              "inv_state_f", "inv_state_r", "lateral_deviation_m", "path_y_ref_m", "path_s_m",
              "path_end_reached", "cones_hit", "done")


def _truth_pickers(own_names: tuple[str, ...]):
    """(outputs' values, own values, TRUTH_FIELDS' order): the getters `PlantSim.truth` composes,
    every one by name: ``own_names``' order is only the order in which the values are laid
    side by side, so a reordered tuple changes no record."""
    unknown = sorted(set(own_names) - set(TRUTH_FIELDS))
    if unknown or len(set(own_names)) != len(own_names):
        raise ValueError(f"the plant's own truth fields must be distinct TRUTH_FIELDS: {unknown or own_names}")
    from_outputs = tuple(f for f in TRUTH_FIELDS if f not in own_names)
    # position of each truth field in (outputs' values + own values)
    order = tuple(from_outputs.index(f) if f in from_outputs else len(from_outputs) + own_names.index(f)
                  for f in TRUTH_FIELDS)
    return (operator.itemgetter(*from_outputs), operator.itemgetter(*own_names),
            operator.itemgetter(*order))


_truth_outputs, _truth_own, _truth_order = _truth_pickers(_TRUTH_OWN)


class PlantSim:
    def __init__(self, scenario, params=None, seed: int | None = None, method: str | None = None,
                 substeps: int | None = None):
        self.p = params or load_params()
        self.scenario = scenario
        self.h = self.p.integrator.outer_step_s
        self.road = scenario.road.road()
        lat = scenario.driver.lateral
        lon = scenario.driver.longitudinal
        if lat.mode == "path":
            bp = self.p.body
            self.path = make_path(lat.path, lat.points or None, width_m=bp.width_m,
                                  front_m=bp.cg_to_front_axle_m + bp.front_overhang_m,
                                  rear_m=bp.cg_to_rear_axle_m + bp.rear_overhang_m)
        else:
            self.path = None
        self.driver = Driver(lon.mode, lat.mode, self.p, speed_kph=lon.speed_kph, pedal_points=lon.points,
                             steer_points=lat.points if lat.mode == "steer" else None, path=self.path,
                             preview_time_s=lat.preview_time_s)
        self.sensors = Sensors(scenario.seed if seed is None else seed, noise=scenario.sensors.noise,
                               bias=scenario.sensors.bias)
        cycle_s = command_cycle_s()
        self.inverters = {"F": Inverter(self.p, cycle_s), "R": Inverter(self.p, cycle_s)}
        self.advance = make_stepper(self.p, method, substeps)
        # the compiled stepper's array entry: the state stays a float64 array between steps and
        # `state` (a list, what every reader gets) is converted from it once per step at most
        self._on_arrays = getattr(self.advance, "on_arrays", None)
        self._ua = np.zeros(9)           # the input u as the array the compiled step reads
        # on a uniform road the inputs of the steps up to the next driver update do not depend on
        # the state: they are computed first, one row each, and integrated in one compiled call
        self._on_rows = getattr(self.advance, "on_rows", None)
        self._us = np.zeros((DRIVER_PERIOD_STEPS, 9))
        self.state = initial_state(self.p, scenario.initial.speed_kph / 3.6)
        self.k = 0                       # step counter: t = k h
        self.override = None
        self._out = None
        self._out_k = -1
        self.u = (0.0, 0.0, 0.0, 0.0, 0.0) + self.road.mu_wheels(0.0, 0.0, 0.0, self.p.body)
        self.cones_hit: set[int] = set()
        self.path_end_reached = False
        self._path_dev = (0.0, 0.0, 0.0)
        self._driver_update()

    @property
    def t_s(self) -> float:
        return self.k * self.h

    @property
    def state(self) -> list:
        """The state vector (plant/model/vehicle.py layout) as a list of floats."""
        s = self._state
        if s is None:
            s = self._state = self._x.tolist()
        return s

    @state.setter
    def state(self, s) -> None:
        self._state = list(s)
        self._x = np.array(self._state, dtype=np.float64) if self._on_arrays is not None else None

    def set_torque_override(self, trac_f: float, tv_f: float, trac_r: float, tv_r: float) -> None:
        """Motor torque commands straight to the motors (bypassing the inverters); None clears."""
        self.override = (trac_f, tv_f, trac_r, tv_r)

    def clear_torque_override(self) -> None:
        self.override = None

    def _driver_update(self) -> None:
        s = self.state
        self.driver.update(self.t_s, DRIVER_PERIOD_STEPS * self.h, s[0], s[1], s[2], s[3], s[5])

    def step(self, n: int = 1) -> None:
        """Advance n steps of 1 ms. With the compiled stepper a uniform road goes through
        `_step_rows`; the loop here serves a zoned road (mu from the state each step) and the
        Python path, and with ``_on_rows`` off (tests/plant/test_fast.py, the per-step reference
        of `_step_rows`) a uniform road on the compiled stepper, with no branch of its own."""
        if self._on_rows is not None and not self.road.zones and self._on_arrays is not None:
            self._step_rows(n)
            return
        h = self.h
        p = self.p
        bp = p.body
        ratio = bp.steering_ratio
        inv_f, inv_r = self.inverters["F"], self.inverters["R"]
        steer_filter = self.driver.steer_filter
        radians = math.radians
        override = self.override
        road = self.road
        uniform = not road.zones
        mu4 = (road.mu,) * 4
        on_arrays = self._on_arrays
        ua = self._ua
        for _ in range(n):
            k = self.k
            if k % DRIVER_PERIOD_STEPS == 0 and k:
                self._driver_update()
            sw_deg = steer_filter(h)
            if override is None:
                t = k * h
                tf, vf = inv_f.update(t, h)
                tr, vr = inv_r.update(t, h)
            else:
                tf, vf, tr, vr = override
            if uniform:
                mus = mu4
            elif on_arrays is not None:     # three floats of the array, not the whole list
                x = self._x
                mus = tuple(road.mu_wheels(float(x[0]), float(x[1]), float(x[2]), bp))
            else:
                s = self.state
                mus = tuple(road.mu_wheels(s[0], s[1], s[2], bp))
            delta = radians(sw_deg) / ratio
            self.u = (delta, tf, vf, tr, vr) + mus
            if on_arrays is not None:
                ua[0] = delta
                ua[1] = tf
                ua[2] = vf
                ua[3] = tr
                ua[4] = vr
                ua[5], ua[6], ua[7], ua[8] = mus
                self._x = on_arrays(self._x, ua, 1)
                self._state = None
            else:
                self._state = self.advance(self.state, self.u, 1)
            self.k = k = k + 1
            if k % DRIVER_PERIOD_STEPS == 0:
                self._track_path()

    def _step_rows(self, n: int) -> None:
        """`step` on a uniform road with the compiled stepper: per stretch up to the next driver
        update (every `DRIVER_PERIOD_STEPS`), the driver update at its start, then each step's
        input (steering filter, inverters: the same calls in the same order as `step` makes
        them, none of which reads the vehicle state on a uniform road) into a row, then one
        compiled call for the stretch (`on_rows`: the same numbers as one call a step), then the
        path tracking at its end."""
        h = self.h
        ratio = self.p.body.steering_ratio
        inv_f, inv_r = self.inverters["F"], self.inverters["R"]
        update_f, update_r = inv_f.update, inv_r.update
        steer_filter = self.driver.steer_filter
        radians = math.radians
        override = self.override
        mu = self.road.mu
        mus = (mu,) * 4
        us = self._us
        if us[0, 5] != mu or us[-1, 8] != mu:
            us[:, 5:] = mu
        on_rows = self._on_rows
        period = DRIVER_PERIOD_STEPS
        while n > 0:
            k = self.k
            if k % period == 0 and k:
                self._driver_update()
            m = period - k % period
            if m > n:
                m = n
            for j in range(m):
                sw_deg = steer_filter(h)
                if override is None:
                    t = (k + j) * h
                    tf, vf = update_f(t, h)
                    tr, vr = update_r(t, h)
                else:
                    tf, vf, tr, vr = override
                delta = radians(sw_deg) / ratio
                row = us[j]
                row[0] = delta
                row[1] = tf
                row[2] = vf
                row[3] = tr
                row[4] = vr
            self.u = (delta, tf, vf, tr, vr) + mus
            self._x = on_rows(self._x, us[:m] if m < period else us)
            self._state = None
            self.k = k = k + m
            n -= m
            if k % period == 0:
                self._track_path()

    def _track_path(self) -> None:
        if self.path is None:
            return
        s = self.state
        s_m, dev, _ = self.path.project(s[0], s[1])
        self._path_dev = (s_m, dev, self.path.y_at_x(s[0]))
        if s[0] >= self.path.end_x_m:
            self.path_end_reached = True
        if self.path.cones:
            bp = self.p.body
            for i in cone_hits(self.path.cones, s[0], s[1], s[2], bp.cg_to_front_axle_m + bp.front_overhang_m,
                               bp.cg_to_rear_axle_m + bp.rear_overhang_m, 0.5 * bp.width_m):
                self.cones_hit.add(i)

    # -- observation --------------------------------------------------------------------------
    def outputs(self) -> dict:
        """Model outputs at the current state (cached until the next step)."""
        if self._out_k != self.k or self._out is None:
            self._out = outputs(self.state, self.u, self.p)
            self._out_k = self.k
        return self._out

    def truth(self, done: bool = False) -> dict:
        """The ground-truth record: TRUTH_FIELDS in order, each the plant's own value (`_TRUTH_OWN`,
        named here) or else the model output of that name."""
        s = self.state
        u = self.u
        path = self.path is not None
        own = {
            "t_s": self.t_s, "x_m": s[0], "y_m": s[1], "yaw_rad": s[2],
            "vx_m_s": s[3], "vy_m_s": s[4], "yaw_rate_rad_s": s[5],
            "steering_wheel_deg": self.driver.steering_wheel_deg, "pedal_pct": self.driver.pedal_pct,
            "trac_torque_cmd_f_nm": u[1], "tv_torque_cmd_f_nm": u[2],
            "trac_torque_cmd_r_nm": u[3], "tv_torque_cmd_r_nm": u[4],
            "inv_state_f": self.inverters["F"].state, "inv_state_r": self.inverters["R"].state,
            "lateral_deviation_m": self._path_dev[1] if path else 0.0,
            "path_y_ref_m": self._path_dev[2] if path else 0.0,
            "path_s_m": self._path_dev[0] if path else s[0],
            "path_end_reached": int(self.path_end_reached),
            "cones_hit": len(self.cones_hit),
            "done": int(done),
        }
        # the outputs' values then the plant's (both picked by name), in TRUTH_FIELDS' order
        return dict(zip(TRUTH_FIELDS, _truth_order(_truth_outputs(self.outputs()) + _truth_own(own))))

    # -- sensor frames (physical DBC signal values) ---------------------------------------------
    def imu_signals(self) -> dict:
        o = self.outputs()
        sig = self.sensors.imu(o["ax_m_s2"], o["ay_m_s2"], self.state[5])
        sig["ImuStatus"] = 0
        return sig

    def wheel_speed_signals(self, axle: str) -> dict:
        base = 8 if axle == "F" else 16
        sig = self.sensors.wheel_speeds(axle, self.state[base + 4], self.state[base + 5])
        sig["EscStatus"] = 0
        return sig

    def sas_signals(self) -> dict:
        sig = self.sensors.steering(self.driver.steering_wheel_deg, self.driver.steering_wheel_rate_deg_s)
        sig["SasStatus"] = 0
        return sig

    def pedal_signals(self) -> dict:
        sig = self.sensors.pedal(self.driver.pedal_pct)
        sig["AppStatus"] = 0
        return sig

    def inverter_signals(self, axle: str) -> dict:
        base = 8 if axle == "F" else 16
        s = self.state
        inv = self.inverters[axle]
        return {"InvState": inv.state, "TracTorqueAct": s[base + 6], "TvTorqueAct": s[base + 7],
                "TracSpeed": s[base] * 60.0 / (2.0 * math.pi)}

    def inverter2_signals(self, axle: str) -> dict:
        base = 8 if axle == "F" else 16
        inv = self.inverters[axle]
        return {"TvSpeed": self.state[base + 1] * 60.0 / (2.0 * math.pi), "TempTrac": 65.0, "TempTv": 65.0,
                "DeratePct": inv.derate_pct, "FaultCode": inv.fault_code}

    def wheel_positions(self):
        s = self.state
        return wheel_positions(s[0], s[1], s[2], self.p.body)
