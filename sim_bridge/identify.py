"""Nomoto K-T identification from a simulated zigzag (docs/vessels.md, "Nomoto identification").

First-order model T r_dot + r = K delta (Nomoto, Taguchi, Honda & Hirano 1957, "On the
steering qualities of ships", Int. Shipbuild. Prog. 4(35), 354-370).

Least squares on the once-integrated first-order model
    psi(t) = K I1(t) - T r(t) + c,   I1(t) = integral_0^t delta dt
over the zigzag record: needs no differentiation and is insensitive to noise in r.
numpy's lstsq only (no scipy).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from sim_bridge.maneuvers import Record, zigzag
from sim_bridge.vessel import VesselParams

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class NomotoFit:
    """First-order Nomoto indices T r_dot + r = K delta (+ offset)."""

    K_per_s: float
    T_s: float
    K_prime: float                   # K L / U_0
    T_prime: float                   # T U_0 / L
    offset_deg: float                # c of the fit [deg]
    rms_heading_error_deg: float
    window_s: float                  # fitting window [0, window_s]
    zigzag_deg: float

    def summary(self) -> dict[str, float]:
        """The JSON keys of `sim-bridge identify --json`."""
        return {k: getattr(self, k) for k in (
            "K_per_s", "T_s", "K_prime", "T_prime", "offset_deg", "rms_heading_error_deg",
            "window_s", "zigzag_deg")}


def fit_nomoto(rec: Record, length_m: float, speed_mps: float, zigzag_deg: float = 10.0,
               window_s: float | None = None) -> NomotoFit:
    """Fit K, T (and a constant) to a recorded manoeuvre by linear least squares (module doc).

    Args:
        rec: time histories (uniform step). length_m: L_pp. speed_mps: U_0 (for K', T').
        zigzag_deg: rudder angle of the record, for the report only.
        window_s: fit over [0, window_s] (None = whole record).
    Returns:
        NomotoFit.
    """
    t = np.asarray(rec.t_s)
    n = len(t) if window_s is None else int(np.searchsorted(t, window_s, side="right"))
    t = t[:n]
    psi = np.asarray(rec.psi_rad[:n]) - rec.psi_rad[0]
    r = np.asarray(rec.r_rad_s[:n])
    delta = np.asarray(rec.rudder_rad[:n])
    i1 = np.concatenate(([0.0], np.cumsum(0.5 * (delta[1:] + delta[:-1]) * np.diff(t))))
    a = np.column_stack((i1, -r, np.ones_like(t)))
    (k, tt, c), *_ = np.linalg.lstsq(a, psi, rcond=None)
    rms = float(np.sqrt(np.mean((a @ np.array([k, tt, c]) - psi) ** 2)))
    return NomotoFit(float(k), float(tt), float(k) * length_m / speed_mps, float(tt) * speed_mps / length_m,
                     math.degrees(c), math.degrees(rms), float(t[-1]), zigzag_deg)


def identify_nomoto(params: VesselParams, angle_deg: float = 10.0, dt_s: float | None = None,
                    executions: int = 4, window_s: float | None = None) -> NomotoFit:
    """Simulate an angle/angle zigzag (starboard first) and fit K, T (module doc).

    Args:
        params: vessel. angle_deg: zigzag angle [deg]. dt_s: step (None = default).
        executions: rudder reversals; the record ends at the last switch.
        window_s: fitting window [0, window_s] (None = whole record).
    Returns:
        NomotoFit at the vessel's service speed.
    """
    z = zigzag(params, angle_deg, "starboard", dt_s=dt_s, executions=executions)
    fit = fit_nomoto(z.record, params.principal.length_m, params.principal.service_speed_mps, angle_deg,
                     window_s)
    log.info("%s: K = %.4g 1/s, T = %.4g s (rms %.3f deg)", params.name, fit.K_per_s, fit.T_s,
             fit.rms_heading_error_deg)
    return fit
