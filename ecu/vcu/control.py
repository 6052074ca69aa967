"""VCU control step: `VcuController(cal, options).step(VcuInputs) -> VcuOutputs`.

Pure (no I/O, no clock); one call per 10 ms VCU task. Composition (Fig 4.10):

1. estimators: COO of Vx from Ax (4.29)-(4.30), COO of each axle's tyre
   forces from wheel speeds and reported motor torque (4.25)-(4.28), wheel
   slips (4.2)/(4.3) with a floor speed;
2. longitudinal chain: pedal -> F_x,tar -> vehicle WOSA (4.6)-(4.14) -> fuzzy
   front/rear split on Ax (4.4) -> per axle: fuzzy Fx adjustment factor (4.5)
   and fuzzy slip limiter (4.8.2, force form with feed-forward of the force
   the road carries, `SlipLimiter`) -> launch limit near standstill (the
   request leads the carried force by at most ``[slip] launch_lead_n``; slip
   control on only) -> an axle at its torque/power limit hands the excess to
   the other axle -> axle TracForceTarget (the Fx factor does not rise while
   slip control acts or the axle sits at its torque/power limit: anti-windup);
3. lateral chain (`ecu.control.lateral.chain.LateralChain`; ``lateral=None`` runs
   the VCU longitudinal only with F_TV = 0);
4. reactions: an axle whose MCU status or inverter feedback is lost, or whose
   inverter is tripped/ramping down or MCU is Safe, is unavailable: its share
   moves to the other axle over ``[vcu] axle_handover_time_s`` (never a step),
   within that axle's TracTorqueLimit; pedal invalid -> demand ramps to 0.

VcuMode: Init until an MCU has been heard, Normal, Degraded (one axle lost,
pedal/IMU/steering/wheel speeds invalid), Safe (both axles lost).
"""
from __future__ import annotations

from ecu.control.calibration import Calibration
from ecu.control.friction import axle_friction, axle_loads_n, peak_slip_of_capacity
from ecu.control.longitudinal import (CooFx, CooVx, FrontRearSplit, FxAdjustFactor, PedalMap, SlipLimiter,
                                      VehicleWosa, slip_ratio)
from ecu.control.sensor_noise import SeenNoise, difference_std
from ecu.control.tv_limited_slip import TvLimitedSlip
from ecu.vcu.options import CONTROLLERS, VcuOptions
from ecu.vcu.state import AXLES, VcuInputs, VcuOutputs

VCU_INIT, VCU_NORMAL, VCU_DEGRADED, VCU_SAFE = 0, 1, 2, 3
REQ_NORMAL, REQ_DEGRADED = 1, 2
INVSTATE_RAMPDOWN, INVSTATE_TRIPPED = 3, 4
MCU_SAFE = 3
_CONTROLLER_CODES = {"off": 0, "wosa": 1, "nlmpc": 2, "flc": 3, "smc": 4}
_LIMIT_SHARE = 0.97               # at >= 97 % of the available torque an axle counts as limited


def _make_lateral(options: VcuOptions, cal: Calibration):
    """The lateral chain for ``options`` on the calibration's vehicle (imported here: casadi
    loads only when needed)."""
    from ecu.control.lateral.calibration import load_lateral_calibration
    from ecu.control.lateral.chain import LateralChain, LateralOptions

    return LateralChain(load_lateral_calibration(vehicle=cal.vehicle),
                        LateralOptions(controller=options.controller, yaw_ref_limit=options.yaw_ref_limit,
                                       tv_enable=options.tv_enable, mz_ftv_surface=options.mz_ftv_surface))


class VcuController:
    def __init__(self, cal: Calibration, options: VcuOptions | None = None, lateral="auto"):
        self.cal = cal
        self.options = options if options is not None else VcuOptions()
        if self.options.controller not in CONTROLLERS:
            raise ValueError(f"controller {self.options.controller!r}, expected one of {', '.join(CONTROLLERS)}")
        self.ts_s = cal.tasks.vcu_period_s
        self.n = cal.drivetrain.sun_to_carrier
        self.r_w = cal.vehicle.wheel_radius_m
        self.pedal = PedalMap(cal)
        self.vehicle_wosa = VehicleWosa(cal)
        self.split = FrontRearSplit(cal)
        self.coo_vx = CooVx(cal)
        self.coo_fx = {a: CooFx(cal) for a in AXLES}
        self.fx_adjust = {a: FxAdjustFactor(cal) for a in AXLES}
        self.slip = {a: SlipLimiter(cal) for a in AXLES}
        # the wheel-speed noise the VCU sees on each axle (SeenNoise on the wheel-speed difference: the
        # axle's launch and shaft oscillation are not in it); 0 on a noise-free sensor
        sc, sensor = cal.slip, cal.wheel_speed_sensor
        self.diff_std_rad_s = difference_std(sensor)
        self.wheel_noise = {a: SeenNoise.from_cal(sc, self.ts_s, self.diff_std_rad_s) for a in AXLES}
        # the noise of the two wheels' slip difference per unit of max(|Vx|, floor) [m/s] the wheels-alike
        # test allows with the noise seen ([slip] launch_regulation_noise_sigmas; 0 on a noise-free sensor)
        self.alike_noise_m_s = sc.launch_regulation_noise_sigmas * self.r_w * self.diff_std_rad_s
        # the wheel-speed difference within which the slip limiter takes the two wheels' mean slip, with
        # the noise seen ([slip] axle_slip_noise_sigmas x its std [m/s]; 0 without a sensor model)
        self.axle_slip_noise_m_s = (sc.axle_slip_noise_sigmas * self.r_w * self.diff_std_rad_s
                                    if sensor is not None else 0.0)
        # per-wheel slip control through the TV motor (active limited slip); needs the TV path
        self.lsd = ({a: TvLimitedSlip(cal) for a in AXLES}
                    if cal.tv_lsd is not None and cal.tv_lsd.enable else None)
        self.lateral = _make_lateral(self.options, cal) if lateral == "auto" else lateral
        self.reset()

    def reset(self) -> None:
        for obj in (self.pedal, self.vehicle_wosa, self.split, self.coo_vx, *self.coo_fx.values(),
                    *self.fx_adjust.values(), *self.slip.values(), *(self.lsd or {}).values(),
                    *self.wheel_noise.values()):
            obj.reset()
        self.mu_est = {a: 0.0 for a in AXLES}      # friction estimate per axle (0: not known yet)
        self.preview = []                           # (task due, mu, rise) for the rear axle
        self.rise_start_k = -1                      # start of the front's last grip phase queued
        self.turn_ay_m_s2 = 0.0                     # Vx r, low-passed (TV limited slip: driving straight?)
        self.task_k = 0
        if self.lateral is not None:
            self.lateral.reset()
        self.weight = {a: 1.0 for a in AXLES}       # 1: axle carries its share, 0: handed over
        self.limited = {a: False for a in AXLES}    # axle at its torque/power limit (last task)
        self.last_force_n = {a: 0.0 for a in AXLES}  # axle force request of the last task
        self.spill_in_n = {a: 0.0 for a in AXLES}    # force taken over from the other (limited) axle
        self.heard_mcu = False
        self.t_prev_s = None                        # time of the last step (VcuInputs.t_s)

    def _elapsed_s(self, t_s: float) -> tuple[float, float]:
        """``(dt_s, gap_s)``: the time since the last step, capped at ``[vcu] max_step_gap_s``,
        and uncapped (CooVx's stall recovery). The task period on the virtual clock (its float
        difference snapped to it, so virtual runs repeat bit for bit) and for callers whose time
        does not advance (t_s left at 0); the measured time on the wall clock, where a task starts
        late or a loaded machine skips one."""
        prev, self.t_prev_s = self.t_prev_s, t_s
        if prev is None:
            return self.ts_s, self.ts_s
        dt = t_s - prev
        if dt <= 0.0 or abs(dt - self.ts_s) <= 1e-9:
            return self.ts_s, self.ts_s
        return min(dt, self.cal.vcu.max_step_gap_s), dt

    def _reference_wheels(self, fb) -> list:
        """The wheel speeds the V_x estimate may pull towards (CooVx): every valid one but the wheel
        an axle's TV limited-slip shift (last task's, at least ``[tv_lsd] engage_n``) takes drive
        force from. That wheel's shaft force is (F_axle - |F_TV|) / 2 ((4.19)-(4.20) with (5.33)):
        the shift brakes it below the car's speed (slip -0.1 to -0.3 on ice at the TV capacity), and
        the drift pull-down under drive followed it: a split-mu-ice-left wall run's estimate fell
        0.55 m/s behind the car in 0.5 s at 16 m/s with no stall, both limiters then read slip
        0.03-0.05 on rolling wheels and held their floor to the end (1800 N instead of ~4500 N)."""
        out = []
        for a in AXLES:
            if not fb[a].esc_valid:
                continue
            sh = self.lsd[a].shift_n if self.lsd is not None else 0.0
            if abs(sh) < self.cal.tv_lsd.engage_n:
                out += [fb[a].wheel_speed_l_rad_s, fb[a].wheel_speed_r_rad_s]
            else:       # F_TV = F_xL - F_xR < 0: the left wheel is the braked one
                out.append(fb[a].wheel_speed_r_rad_s if sh < 0.0 else fb[a].wheel_speed_l_rad_s)
        return out

    def _axle_available(self, fb) -> bool:
        return (fb.mcu_valid and fb.inv_valid and fb.inv_state not in (INVSTATE_RAMPDOWN, INVSTATE_TRIPPED)
                and fb.mcu_mode != MCU_SAFE)

    def _capability_n(self, fb) -> tuple[float, float]:
        """(force [N], motor torque [N m]) the axle can deliver."""
        lim = self.cal.motor_limits.trac_max_torque_nm
        tq = min(fb.avail_trac_torque_nm, lim) if fb.mcu_valid else lim
        tq = max(0.0, min(tq, 255.0))
        return tq / (self.n * self.r_w), tq

    def _launch_limit(self, axle: str, f: float, vx_m_s: float, carried_n: float) -> float:
        """Launch limit of a driving axle request near standstill (``[slip] launch_lead_n``,
        ``launch_rate_speed_m_s``): the request may lead the force the axle's tyres carry
        now (COO estimate) by at most launch_lead_n, a lead that grows to unlimited at
        launch_rate_speed_m_s. On ice at walking pace a request one loop delay (~40 ms)
        ahead of what the tyre can carry spins the wheel up by more than 1 (slip) before
        the slip limiter sees it; this bounds the excess force at the moment the tyre
        saturates, whatever mu. It rate-limits the torque rise only while the carried
        force lags the request (the lag of MCU + tyre), so on high mu it costs a few tens
        of ms at a launch. Decreases are never limited."""
        c = self.cal.slip
        if c.launch_rate_speed_m_s <= 0.0 or c.launch_lead_n <= 0.0 or f <= 0.0:
            return f
        frac = vx_m_s / c.launch_rate_speed_m_s
        if frac >= 1.0:
            return f
        lead = c.launch_lead_n / max(1.0 - frac, 1e-6)
        return min(f, max(self.last_force_n[axle], max(carried_n, 0.0) + lead))

    def _friction_preview(self, vx_m_s: float, fz_axle: dict) -> None:
        """Front-to-rear friction preview: while the front wheels slide past their target (a
        lower friction than the front limiter knew), the rear wheels meet the same road one
        wheelbase later; at that time the rear limiter's capacity drops to the front's mu
        times the rear load (``[slip] preview``), so the rear engages before it spins up.
        Likewise for a rise (``[slip] preview_rise``): while the front finds more grip than its
        capacity says, the rear gets the front's mu when it meets the same road."""
        sc = self.cal.slip
        self.task_k += 1
        lim_f = self.slip["F"]
        if sc.preview and lim_f.sliding and vx_m_s > sc.floor_speed_m_s and self.mu_est["F"] > 0.0:
            wb = self.cal.vehicle.cg_to_front_axle_m + self.cal.vehicle.cg_to_rear_axle_m
            # due one wheelbase later, less the front's detection lag (``preview_lead_s``)
            due = self.task_k + max(int((wb / vx_m_s - sc.preview_lead_s) / self.ts_s), 1)
            self.preview.append((due, self.mu_est["F"], False))
        if (sc.preview_rise and lim_f.gripping and vx_m_s > sc.floor_speed_m_s and self.mu_est["R"] > 0.0
                and self.mu_est["F"] > sc.preview_rise_ratio * self.mu_est["R"]):
            # a rise: the front has been finding more grip since its grip phase began, and its
            # friction estimate is now well above the rear's; the rear meets that road one
            # wheelbase after the start of the phase (queued once per phase)
            wb = self.cal.vehicle.cg_to_front_axle_m + self.cal.vehicle.cg_to_rear_axle_m
            start = self.task_k - int(round(lim_f.grip_s / self.ts_s))
            due = max(start + int(wb / vx_m_s / self.ts_s), self.task_k + 1)
            if start > self.rise_start_k:
                self.rise_start_k = start
                self.preview.append((due, self.mu_est["F"], True))
                self.preview.sort(key=lambda e: e[0])
        while self.preview and self.preview[0][0] <= self.task_k:
            _, mu, rise = self.preview.pop(0)
            if rise:     # the front's latest estimate of the road it found (it has learnt more since)
                self.slip["R"].preview_grip(max(mu, self.mu_est["F"]) * fz_axle["R"])
            else:
                self.slip["R"].preview_capacity(mu * fz_axle["R"])

    def _lateral_opposing_share(self, vx_m_s: float) -> float:
        """How much of the lateral chain's F_TV against the limited-slip shift counts: ``[tv_lsd]
        lateral_opposing_share`` up to ``lateral_priority_speed_m_s``, rising linearly to 1 over the
        next ``lateral_priority_ramp_m_s``."""
        c = self.cal.tv_lsd
        x = (vx_m_s - c.lateral_priority_speed_m_s) / max(c.lateral_priority_ramp_m_s, 1e-6)
        x = min(max(x, 0.0), 1.0)
        return c.lateral_opposing_share + (1.0 - c.lateral_opposing_share) * x

    def _seen_noise_share(self, fb: dict) -> float:
        """0..1: the share of the sensor model's wheel-speed noise ([wheel_speed_sensor]) the VCU sees
        on its wheel speeds: `SeenNoise` on each axle's wheel-speed difference (one update per task with
        the ESC's samples; exactly 0 on a noise-free sensor), the larger of the two axles' (``fb``: the
        AxleFeedback per axle; an axle without a valid ESC frame does not count). The four sensors are one
        ESC's, one noise model, and one axle's estimate can read none: a difference oscillation at 12.5-37.5
        Hz (the walking-pace cycle, the wheel/shaft mode) makes the lag-two product negative. On the noisy
        ice launch (seed 32) the rear read 0 from the press on while the front read the model's noise, so
        the rear's noise guards (the walking-pace engagement bound, the wheels-alike test) were off: its
        regulation let go on the ratio test, the limited slip shifted 124 N on uniform ice and the favoured
        wheel spun to slip 0.42, the other braked to -0.125. Each estimate is held: the sensor's noise
        does not go away while a motion masks it (the launch's spin-up: the estimate read 0 at the noisy
        engagements of seeds 2 and 15), decaying by the model's std in ``[slip] noise_hold_s``. Only a fresh ESC
        sample (``fb.esc_fresh``) updates it, as in the TV motor (`TvMotorController._idle_share`): on
        the wall clock a task can run before the next frame, and the held sample repeated gives a
        second difference that is no sensor noise (x, x, y: a = y - x, then -(y - x)), which the lag-one
        product reads as noise and a noise-free sensor then shows a share."""
        share = 0.0
        for a in AXLES:
            if fb[a].esc_valid:
                noise = self.wheel_noise[a]
                if fb[a].esc_fresh:
                    noise.update(fb[a].wheel_speed_l_rad_s - fb[a].wheel_speed_r_rad_s)
                share = max(share, noise.share())
        return share

    def _axle_slip(self, s: float, wheel_slips, vx_m_s: float, share: float) -> float:
        """The slip the engaged axle limiter regulates, given ``s`` (the higher wheel's, or the limited
        slip's choice) and the wheel-speed noise seen (``share``). Two noisy readings of one slip: the
        higher one is biased up by sigma_d / sqrt(2 pi) = 0.4 sigma_d, sigma_d the noise of their
        difference in slip (r sqrt(2) sigma_w / max(|Vx|, floor): 0.0087 at walking pace, so +0.0035
        against targets of 0.023-0.036), and its predicted slip carries the noise of one wheel, not of
        the mean. On the noisy ice launch that higher reading's dips let the fuzzy rate raise the force
        past the capacity just over walking pace (seeds 24, 27: the rear to 0.069, band 0.057 / 0.056) and
        the walking-pace regulation held the tyres under what they carry (seed 10: 0.927 mu m g). So, while
        the higher wheel is the one taken, a difference within share x ``[slip]
        axle_slip_noise_sigmas`` x sigma_d counts as noise: the two wheels' mean, and beyond it the higher
        less that half-width (continuous; a real split reads as the higher wheel, less at most 0.013 at
        walking pace and 1.5 sigma_d at speed). The engagement keeps the higher wheel (the VCU calls this
        only while engaged): on the mean it came later, at a deeper first saturation, and the walking-pace
        cycle after it drove wheels to -0.11 to -0.16 (seeds 18, 22, 25, 29). No noise seen (share 0):
        ``s`` itself, bit for bit (every noise-free trace as before)."""
        if share <= 0.0 or self.axle_slip_noise_m_s <= 0.0:
            return s
        lo, hi = min(wheel_slips), max(wheel_slips)
        if s != hi:
            return s
        width = share * self.axle_slip_noise_m_s / max(abs(vx_m_s), self.cal.slip.floor_speed_m_s)
        return 0.5 * (lo + hi) + 0.5 * max(hi - lo - width, 0.0)

    def _wheels_alike(self, a: str, lo: float, hi: float, vx_m_s: float) -> bool:
        """Both wheels of the axle slip alike (`SlipLimiter.wheels_alike`: the walking-pace regulation,
        the grip ramp's pause, the rise preview's hold): the lower slip at least ``[slip]
        launch_regulation_alike_share`` x the higher and no TV limited-slip shift; or, with the
        wheel-speed noise seen (share > 0), the two slips within share x ``launch_regulation_noise_sigmas``
        x the noise of their difference (r sqrt(2) sigma_w / max(|Vx|, floor)) and the shift within share x
        ``launch_regulation_noise_shift_n`` (what the noise starts in the limited slip at walking pace; a
        split's shift is past it within a few tasks). Noise at walking pace failed the ratio test on every sample after the
        first cut (two slips near 0 or both negative: lo >= 0.5 hi cannot hold) and a few N of shift
        the noise started did too, so the regulation handed the axle to the fuzzy rate while its wheels
        were driven backwards (launch-low-mu noisy seeds 6, 7, 12, 16, 21, 26, 29: slip -0.10 to -0.18
        at 0.55-0.7 s). On a noise-free sensor the share is exactly 0: the ratio test alone.

        ``launch_regulation_alike_width`` (None: off, the shipped calibration): also two slips within it of
        each other. The ratio test is for split friction (hi >> lo) and fails for two equal slips at or
        under 0 (after every cut at walking pace), which hands the axle to the fuzzy rate every few tasks
        and restarts the grip search at each hand-over: an axle whose capacity was learnt low at an early
        engagement then stays starved. Task-timing loop (launch-low-mu 6.3 s, timing seeds 0-99) with 0.005:
        all criteria 83 -> 88 of 100, traction >= 0.93 mu m g 90 -> 93, band 94 -> 99, but lowest slip >= -0.1
        96 -> 95, and over 2 s (timing seeds 0-39, tests/control/test_walking_pace_task_timing.py) 40 -> 36
        of 40: the regulation's law then holds on while both wheels are driven backwards, and its P action on
        the negative slip error overshoots into the next spin. Not shipped (docs/traction-log.md (20))."""
        sc = self.cal.slip
        shift = self.lsd[a].shift_n if self.lsd is not None else 0.0
        if lo >= sc.launch_regulation_alike_share * hi and shift == 0.0:
            return True
        w = sc.launch_regulation_alike_width
        if w is not None and shift == 0.0 and hi - lo <= w:
            return True
        share = self.slip[a].noise_share
        if share <= 0.0 or self.alike_noise_m_s <= 0.0:
            return False
        width = share * self.alike_noise_m_s / max(abs(vx_m_s), sc.floor_speed_m_s)
        return hi - lo <= width and abs(shift) <= share * sc.launch_regulation_noise_shift_n

    def _lsd_target(self, a: str) -> float | None:
        """Slip target of the axle limiter while the TV shift holds the slipping wheel: the
        friction-based target (ecu.control.friction) of the gripping wheel's capacity."""
        lim, sc = self.slip[a], self.cal.slip
        if not (sc.target_peak_share > 0.0 and lim.capacity_n > 0.0 and lim.engaged_once):
            return None
        cap = self.lsd[a].gripping_capacity_n(lim.capacity_n)
        s = sc.target_peak_share * peak_slip_of_capacity(cap, self.cal.vehicle.tyre_long_stiffness_n)
        return min(max(s, sc.target_min), sc.target_max)

    def step(self, inp: VcuInputs) -> VcuOutputs:
        o, cal = self.options, self.cal
        out = VcuOutputs()
        fb = inp.axle
        fb_f, fb_r = fb["F"], fb["R"]
        avail = {"F": self._axle_available(fb_f), "R": self._axle_available(fb_r)}
        both_avail = avail["F"] and avail["R"]
        self.heard_mcu = self.heard_mcu or bool(fb_f.mcu_valid or fb_r.mcu_valid)
        esc_ok = fb_f.esc_valid and fb_r.esc_valid

        # 1. estimators ----------------------------------------------------
        wheels = []
        for f in (fb_f, fb_r):
            if f.esc_valid:
                wheels += (f.wheel_speed_l_rad_s, f.wheel_speed_r_rad_s)
        braking = self.pedal.target_n < 0.0
        coasting = abs(self.pedal.target_n) < cal.coo_vx.coast_force_n
        dt_s, gap_s = self._elapsed_s(inp.t_s)
        vx = self.coo_vx.step(inp.ax_m_s2, wheels, inp.pedal_pct if inp.pedal_valid else 0.0,
                              inp.imu_valid, braking, coasting, dt_s=dt_s, gap_s=gap_s,
                              reference_wheels_rad_s=self._reference_wheels(fb))  # (4.29)-(4.30)
        fx_est = {}
        for a in AXLES:
            if fb[a].esc_valid:
                tq = fb[a].trac_torque_act_nm if fb[a].inv_valid else 0.0
                self.coo_fx[a].step(tq, fb[a].wheel_speed_l_rad_s, fb[a].wheel_speed_r_rad_s, vx)  # (4.28)
                fx_est[a] = self.coo_fx[a].axle_force_n
            else:
                self.coo_fx[a].reset()
                fx_est[a] = (fb[a].trac_torque_act_nm / (self.n * self.r_w)) if fb[a].inv_valid else 0.0
        sc = cal.slip
        r_w, floor, definition = self.r_w, sc.floor_speed_m_s, sc.definition
        slips = {}
        for a, f in (("F", fb_f), ("R", fb_r)):                                  # (4.2)/(4.3)
            slips[a] = ([slip_ratio(f.wheel_speed_l_rad_s, vx, r_w, floor, definition),
                         slip_ratio(f.wheel_speed_r_rad_s, vx, r_w, floor, definition)]
                        if f.esc_valid else [0.0, 0.0])

        # 2. longitudinal chain ---------------------------------------------
        fx_request = self.pedal.step(inp.pedal_pct, inp.pedal_valid)
        # driver request arbitrated against what the powertrain can deliver now (the
        # axles' torque/power capability the MCUs report): the traction force target
        # the chain tracks, and the FxTarget on the bus, is the achievable one
        cap = {"F": self._capability_n(fb_f), "R": self._capability_n(fb_r)}
        fx_avail = 0.0                     # sum() of the available ones, in that order
        for a in AXLES:
            if avail[a]:
                fx_avail += cap[a][0]
        fx_target = max(-fx_avail, min(fx_avail, fx_request)) if fx_avail > 0.0 else fx_request
        fx_cmd = self.vehicle_wosa.step(fx_target, vx)                          # (4.14)
        share = self.split.step(inp.ax_m_s2, inp.imu_valid)                     # (4.4)
        axle_target = {"F": share * fx_cmd, "R": (1.0 - share) * fx_cmd}
        # 4. axle loss: hand the lost axle's share to the other one, ramped --
        dw = self.ts_s / max(cal.vcu.axle_handover_time_s, 1e-6)
        for a in AXLES:
            goal = 1.0 if avail[a] else 0.0
            self.weight[a] += max(-dw, min(dw, goal - self.weight[a]))
        demand = {}
        for a in AXLES:
            other = "R" if a == "F" else "F"
            demand[a] = self.weight[a] * axle_target[a]
            if avail[a]:
                demand[a] += (1.0 - self.weight[other]) * axle_target[other]
        slip_factor, fx_factor, slip_max = {}, {}, {}
        # driving straight: the centripetal acceleration Vx r low-passed over ``ay_filter_s`` (the
        # shift's own yaw moment and the driver's corrections swing r both ways on split friction,
        # a curve holds it on one side)
        if cal.tv_lsd is not None:
            k = min(self.ts_s / cal.tv_lsd.ay_filter_s, 1.0) if cal.tv_lsd.ay_filter_s > 0.0 else 1.0
            self.turn_ay_m_s2 += k * ((vx * inp.yaw_rate_rad_s if inp.imu_valid else 0.0) - self.turn_ay_m_s2)
        straight = cal.tv_lsd is None or abs(self.turn_ay_m_s2) <= cal.tv_lsd.max_ay_m_s2
        lsd_can = self.lsd is not None and self.lateral is not None and o.tv_enable and o.slip_control
        lsd_on = {a: (lsd_can and avail[a] and fb[a].esc_valid and demand[a] > sc.min_demand_n and straight)
                  for a in AXLES}
        noise_share = self._seen_noise_share(fb) if o.slip_control else 0.0
        for a in AXLES:
            if lsd_on[a]:        # the gripping wheel while the TV shift has authority (tv_limited_slip)
                s = self.lsd[a].axle_slip(*slips[a])
            else:
                s = max(slips[a]) if axle_target[a] >= 0.0 else max(-x for x in slips[a])
            slip_max[a] = s
            fx_f = self.fx_adjust[a].factor if o.fx_adjust else 1.0
            if o.slip_control and fb[a].esc_valid:
                self.slip[a].vx_m_s = vx
                self.slip[a].ax_m_s2 = inp.ax_m_s2 if inp.imu_valid else 0.0
                lo, hi = min(slips[a]), max(slips[a])
                self.slip[a].noise_share = noise_share
                self.slip[a].wheels_alike = self._wheels_alike(a, lo, hi, vx)
                tgt = self._lsd_target(a) if lsd_on[a] else None
                signed = slips[a] if axle_target[a] >= 0.0 else [-x for x in slips[a]]
                if self.slip[a].engaged:                   # its regulation, not its engagement
                    s = self._axle_slip(s, signed, vx, self.slip[a].noise_share)
                slip_factor[a] = self.slip[a].step(s, demand[a] * fx_f, fx_est[a], target=tgt)  # 4.8.2
            else:
                slip_factor[a] = 1.0
                self.slip[a].reset()
                self.wheel_noise[a].reset()          # its samples would span the gap (ESC lost)
            if o.fx_adjust and fb[a].esc_valid and avail[a]:
                # anti-windup: no increase while slip control acts or the axle is at its
                # torque/power limit (a larger factor cannot add force there)
                freeze = slip_factor[a] < 0.999 or self.limited[a]
                fx_factor[a] = self.fx_adjust[a].step(demand[a] + self.spill_in_n[a], fx_est[a],
                                                      freeze_increase=freeze)                  # (4.5)
            else:
                fx_factor[a] = self.fx_adjust[a].factor if o.fx_adjust else 1.0

        raw = {}
        for a in AXLES:
            raw[a] = demand[a] * fx_factor[a] * slip_factor[a]
            if o.slip_control:
                raw[a] = self._launch_limit(a, raw[a], vx, fx_est[a])
        # an axle at its torque/power limit hands what it cannot deliver to the other one
        # (within that one's limit; slip-limited requests are not handed over)
        spill = {a: (raw[a] - max(-cap[a][0], min(cap[a][0], raw[a]))) if avail[a] else 0.0 for a in AXLES}
        for a in AXLES:
            req = out.axle[a]
            cap_n, cap_nm = cap[a]
            other = "R" if a == "F" else "F"
            f = raw[a]
            if avail[a]:
                self.spill_in_n[a] = 0.0
                if spill[other] * f > 0.0 and slip_factor[a] >= 0.999:
                    self.spill_in_n[a] = spill[other]
                    f += spill[other]
                f = max(-cap_n, min(cap_n, f))
            self.last_force_n[a] = f
            tq_avail = fb[a].avail_trac_torque_nm
            self.limited[a] = (abs(f) >= _LIMIT_SHARE * cap_n
                               or (fb[a].mcu_valid and tq_avail > 0.0
                                   and abs(fb[a].trac_torque_act_nm) >= _LIMIT_SHARE * tq_avail))
            req.trac_force_target_n = f
            req.trac_torque_limit_nm = cap_nm if avail[a] or self.weight[a] > 0.0 else 0.0
            req.req_mode = REQ_NORMAL if avail[a] and both_avail else REQ_DEGRADED
            req.speed_hold = o.speed_hold

        # 3. lateral ----------------------------------------------------------
        if self.lateral is not None:
            res = self.lateral.step(inp, vx, axle_available=dict(avail))
            res.fill_outputs(out)
            r = inp.yaw_rate_rad_s if inp.imu_valid else 0.0
            for a in AXLES:                # a lost axle gets no TV request
                if self.lsd is not None:   # + the limited-slip shift, within the TV capacity
                    # only while the axle is slip-limited or over its target (a wheel slips): not a
                    # yaw-control tool, the slip difference TV makes in a lane change stays TV's
                    lim = self.slip[a]
                    slipping = lim.engaged or max(slips[a]) > lim.target
                    sh = self.lsd[a].step(*slips[a], lim.target, vx, r, lsd_on[a] and slipping,
                                         axle_force_n=min(self.last_force_n[a], fx_est[a]),
                                         axle_request_n=self.last_force_n[a])
                    f_max = self.lsd[a].f_tv_max_n
                    # the yaw controller's F_TV against the shift counts only in part: it saw the
                    # shift's yaw moment as a disturbance and took back half the shift (the shift
                    # then saturated at the TV capacity and handed the slipping wheel back to the
                    # axle limiter: split-mu-ice-left 3262 N); the rest of that moment is the
                    # driver's to steer against, as with a mechanical limited slip. At speed the
                    # yaw controller keeps its priority (lane changes on mu 0.5 at 120 km/h)
                    lat = out.axle[a].tv_force_target_n
                    if lat * sh < 0.0:
                        lat *= self._lateral_opposing_share(vx)
                    out.axle[a].tv_force_target_n = max(-f_max, min(f_max, lat + sh))
                if not avail[a]:
                    out.axle[a].tv_force_target_n = 0.0
                out.axle[a].tv_enable = o.tv_enable and avail[a]
        else:
            out.lat_controller = _CONTROLLER_CODES[o.controller]

        # status ----------------------------------------------------------------
        if not self.heard_mcu:
            out.vcu_mode = VCU_INIT
        elif not (avail["F"] or avail["R"]):
            out.vcu_mode = VCU_SAFE
        elif (not both_avail or not inp.pedal_valid or not inp.imu_valid or not inp.sas_valid
              or not esc_ok):
            out.vcu_mode = VCU_DEGRADED
        else:
            out.vcu_mode = VCU_NORMAL
        out.axle_avail_f, out.axle_avail_r = avail["F"], avail["R"]
        fz_f, fz_r = axle_loads_n(cal, inp.ax_m_s2 if inp.imu_valid else 0.0)
        fz_axle = {"F": fz_f, "R": fz_r}
        for a in AXLES:               # friction estimate (ecu.control.friction), once a limiter has acted
            self.mu_est[a] = axle_friction(self.slip[a].capacity_n, fz_axle[a]) if self.slip[a].engaged_once else 0.0
        if o.slip_control:
            self._friction_preview(vx, fz_axle)
        slip, fx_adjust = self.slip, self.fx_adjust
        out.slip_ctrl_active = o.slip_control and bool(slip["F"].active or slip["R"].active)
        out.fx_adj_active = o.fx_adjust and (abs(fx_adjust["F"].factor - 1.0) > 1e-3
                                             or abs(fx_adjust["R"].factor - 1.0) > 1e-3)
        out.vx_est_m_s = vx
        out.fx_est_n = fx_est["F"] + fx_est["R"]
        out.fx_target_n = fx_target
        out.front_share = share
        out.fx_adj_factor = fx_factor
        out.slip_adj_factor = slip_factor
        out.slip_est_max = max(0.0, max(slip_max.values()))
        return out
