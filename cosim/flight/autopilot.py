"""The approach autopilot: GLS guidance on the FAS deviations, attitude loops and autothrottle.

Two rates. The guidance (``guide``) runs at ``guidance_rate_hz`` on the deviations computed from
the position the :class:`~cosim.flight.flight.PositionSource` gives (truth, or the navigator's
estimate in closed loop) and on the aircraft's own velocity: it turns the vertical deviation into
a flight-path-angle command and the lateral deviation into a track command. The inner loops
(``control``) run at the IMU rate, a sub-multiple of JSBSim's rate: pitch attitude and roll
attitude with rate damping to the elevator and ailerons, calibrated airspeed to the throttle.

Loop structure (first-order outer loops, each about twice as slow as the loop inside it):

- vertical: ``γ_c = γ_path − K_h·d_v / V_g`` (eq. F1; γ_path ≈ −GPA is the glide path's angle
  in the local frame), so the deviation decays as ``ḋ_v ≈ V_g (γ − γ_path) = −K_h d_v`` with
  time constant 1/K_h; K_h grows as 1/distance inside ``k_h_near_m`` (up to ``k_h_scale_max``
  times), as the gain on an angular deviation does;
  ``θ_c = θ_trim + K_γ (γ_c − γ) + K_γi ∫(γ_c − γ)`` (eq. F2), limited about the trim;
- lateral: ``χ_c = course − K_y·d_y / V_g`` (eq. F3; the course in the local frame) and the bank
  command ``φ_c = K_χ (χ_c − χ)`` (eq. F4) with ``χ̇ = g tan φ / V_g``: a track loop, so a
  crosswind is flown with a crab angle;
- autothrottle: ``δ_T = δ_trim + K_V ΔV + K_Vi ∫ΔV + K_Tγ (γ_c − γ)`` (eq. F6): the flight-path
  error feeds the thrust too (total-energy control), so a downdraft does not bleed the speed;
- flare once the CG is ``flare_height_m`` above its touchdown height (within 1 km of the LTP):
  the sink rate follows ``ḣ = −h'/τ_flare − 0.3 m/s`` (eq. F5), ``h'`` the height above the
  touchdown height; throttle to idle.

Pitch and roll loops are PI on the attitude with rate damping (elevator positive nose down, the
JSBSim convention); the flight-path and speed integrators stop while their outputs are limited.
The gains and limits are the aircraft's (``[guidance]`` of its ``installation.toml``,
:class:`cosim.installation.GuidanceGains`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cosim.installation import GuidanceGains


@dataclass(frozen=True)
class Airframe:
    """What the autopilot knows of its aircraft: the trim, the target speed [kt] and the CG
    height above the ground on the wheels ``td_height_m``."""

    theta_trim_rad: float
    throttle_trim: float
    target_kcas: float
    td_height_m: float


class Autopilot:
    """Guidance and control state (integrators, commands) of one flight."""

    def __init__(
        self,
        airframe: Airframe,
        guidance_dt_s: float,
        control_dt_s: float,
        flare_height_m: float,
        gains: GuidanceGains,
    ) -> None:
        self.af, self.g = airframe, gains
        self._pitch_corr_max_rad = math.radians(gains.pitch_corr_max_deg)
        self._bank_max_rad = math.radians(gains.bank_max_deg)
        self.dt_g, self.dt_c = guidance_dt_s, control_dt_s
        self.flare_height_m = flare_height_m
        self.theta_cmd_rad, self.phi_cmd_rad = airframe.theta_trim_rad, 0.0
        self.flaring = False
        self._i_gamma = self._i_theta = self._i_phi = self._i_v = self.gamma_err_rad = 0.0

    def guide(
        self,
        vert_dev_m: float,
        xtrack_dev_m: float,
        h_above_ltp_m: float,
        dist_to_ltp_m: float,
        course_rad: float,
        path_gamma_rad: float,
        vn_mps: float,
        ve_mps: float,
        vd_mps: float,
    ) -> None:
        """One guidance step -> attitude commands.

        Deviations [m] from the position source; the glide path's course and flight-path angle
        in the local NED frame there [rad]; the aircraft's NED velocity [m/s].
        """
        g = self.g
        vg = max(math.hypot(vn_mps, ve_mps), 1.0)
        gamma = math.atan2(-vd_mps, vg)
        h_flare = h_above_ltp_m - self.af.td_height_m
        self.flaring = self.flaring or (dist_to_ltp_m < 1000.0 and h_flare < self.flare_height_m)
        if self.flaring:
            gamma_c = -math.atan2(max(h_flare, 0.0) / g.flare_tau_s + 0.3, vg)  # eq. F5
        else:
            scale = min(max(g.k_h_near_m / max(dist_to_ltp_m, 1.0), 1.0), g.k_h_scale_max)
            corr = _clip(scale * g.k_h_ps * vert_dev_m / vg, g.gamma_corr_max_rad)
            gamma_c = path_gamma_rad - corr  # eq. F1
        self.gamma_err_rad = gamma_c - gamma
        corr = g.k_gamma * self.gamma_err_rad + g.k_gamma_i_ps * self._i_gamma  # eq. F2
        if abs(corr) < self._pitch_corr_max_rad:  # anti-windup: integrate only when not limited
            self._i_gamma += self.gamma_err_rad * self.dt_g
        self.theta_cmd_rad = self.af.theta_trim_rad + _clip(corr, self._pitch_corr_max_rad)
        track = math.atan2(ve_mps, vn_mps)
        track_c = course_rad - _clip(g.k_y_ps * xtrack_dev_m / vg, g.track_corr_max_rad)  # eq. F3
        err = (track_c - track + math.pi) % (2.0 * math.pi) - math.pi
        self.phi_cmd_rad = _clip(g.k_track * err, self._bank_max_rad)  # eq. F4

    def control(
        self, theta_rad: float, q_radps: float, phi_rad: float, p_radps: float, kcas: float
    ) -> tuple[float, float, float]:
        """One inner-loop step -> ``(elevator, aileron, throttle)`` commands (normalised)."""
        g = self.g
        e_theta = self.theta_cmd_rad - theta_rad
        self._i_theta += e_theta * self.dt_c
        pitch_up = g.k_theta * e_theta + g.k_theta_i_ps * self._i_theta - g.k_q_s * q_radps
        elevator = _clip(-pitch_up, 1.0)
        e_phi = self.phi_cmd_rad - phi_rad
        self._i_phi += e_phi * self.dt_c
        aileron = _clip(g.k_phi * e_phi + g.k_phi_i_ps * self._i_phi - g.k_p_s * p_radps, 1.0)
        if self.flaring:
            return elevator, aileron, 0.0
        e_v = self.af.target_kcas - kcas
        throttle = (
            self.af.throttle_trim
            + g.k_v_pkt * e_v
            + g.k_v_i_pkts * self._i_v
            + g.k_thr_gamma * self.gamma_err_rad
        )  # eq. F6
        if 0.0 < throttle < 1.0:  # anti-windup
            self._i_v += e_v * self.dt_c
        return elevator, aileron, min(max(throttle, 0.0), 1.0)


def _clip(x: float, limit: float) -> float:
    return min(max(x, -limit), limit)
