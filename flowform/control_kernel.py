"""The batched command half (batched_control.py) compiled: one follower after another, in
scalar code compiled by numba (compiled.py's settings).

Why compiled: at 100 followers the vectorised numpy law spent its time in its 200 or so
numpy calls (a few microseconds each, whatever the batch size), not in arithmetic.

What it computes, per follower row, in the scalar law's order (the same operations, so the
same bits; tested against the scalar law):

1. the setpoint reference (reference.SetpointReference.at): (rho_d, phi_d, rho_d', phi_d');
2. the bearing excitation's state machine (excitation.BearingExcitation.offset): the
   offset a(t) and its rate, the sweep window and the bound updated;
3. the law: the paper's (control.formation_command, saturated) or, with the turning
   transient, control.SmoothFormationControl's mode switch and linearising law before its
   smooth saturation and slew limits (those stay numpy functions of control.py, applied
   to the whole batch by the caller: numpy's tanh is its own SIMD loop, not the C
   library's, and the batch must give the scalar law's bits).

The safety layer (a QP near obstacles) and the line-of-sight rate stay in batched_control.py.
"""

from __future__ import annotations

import math

import numpy as np

from flowform import fpmath as fm
from flowform.compiled import helper, kernel, maximum, minimum, wrap
from flowform.control import MODE_CODES
from flowform.control import TRACK as _TRACK
from flowform.control import TURN as _TURN
from flowform.estimator import RHO_MIN
from flowform.kinematics import leader_drift

fm.load()  # fpmath's names compile to its scalar forms in the kernels below

#: The transient's modes (control.MODE_CODES; numba takes module-level ints as constants).
UNDECIDED, TURN, TRACK = MODE_CODES[None], MODE_CODES[_TURN], MODE_CODES[_TRACK]

_drift = helper(leader_drift)


@helper
def _reference(t: float, t0: float, duration: float, start: np.ndarray, target: np.ndarray
               ) -> tuple[float, float, float, float]:
    """SetpointReference.at: (rho_d, phi_d, rho_d', phi_d') of a quintic blend from ``start``
    to ``target`` over ``duration`` from ``t0``."""
    tau = (t - t0) / duration
    t2 = tau * tau
    if tau > 0.0 and tau < 1.0:
        s = t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2)
        ds = 30.0 * t2 * (1.0 - 2.0 * tau + t2)
    else:
        s = 1.0 if tau >= 1.0 else 0.0
        ds = 0.0
    d_rho = target[0] - start[0]
    d_phi = wrap(target[1] - start[1])
    rate = ds / duration
    return start[0] + s * d_rho, wrap(start[1] + s * d_phi), rate * d_rho, rate * d_phi


@helper
def _linearising(rho: float, phi: float, alpha: float, v_l: float, rho_d: float, phi_d: float,
                 rho_rate: float, phi_rate: float, k1: float, k2: float, side: float, min_sine: float
                 ) -> tuple[float, float]:
    """control.linearising_command of one follower."""
    rho = maximum(rho, RHO_MIN)
    c1 = rho_rate - k1 * (rho - rho_d)
    c2 = phi_rate - k2 * wrap(phi - phi_d)
    delta = phi - alpha
    r1 = c1 + v_l * fm.sin(delta)
    r2 = c2 + v_l * fm.cos(delta) / rho
    sin_eff = side * maximum(side * fm.sin(phi), min_sine)
    v = r1 / sin_eff
    return v, fm.cos(phi) * v / rho - r2


@helper
def _paper_law(rho: float, phi: float, alpha: float, v_l: float, rho_d: float, phi_d: float,
               k1: float, k2: float, max_speed: float, max_turn: float, min_sine: float) -> tuple[float, float]:
    """control.formation_command of one follower."""
    rho = maximum(rho, RHO_MIN)
    c1 = -k1 * (rho - rho_d)
    c2 = -k2 * wrap(phi - phi_d)
    a1, a2 = _drift((rho, phi, alpha), (v_l, 0.0))
    r1, r2 = c1 - a1, c2 - a2
    sin_phi = fm.sin(phi)
    if abs(sin_phi) < min_sine:
        sin_phi = math.copysign(min_sine, sin_phi)
    v = r1 / sin_phi
    omega = fm.cos(phi) * v / rho - r2
    return minimum(maximum(v, -max_speed), max_speed), minimum(maximum(omega, -max_turn), max_turn)


@kernel
def command_rows(rows: np.ndarray, x: np.ndarray, v_lead: np.ndarray, t: np.ndarray,
                 # out, one per row of ``rows``
                 out_v: np.ndarray, out_omega: np.ndarray, out_desired: np.ndarray, out_offset: np.ndarray,
                 # the state and the parameters (BatchedFormationControl._kernel_state), from here on:
                 # the reference's rows
                 ref_t0: np.ndarray, ref_duration: np.ndarray, ref_start: np.ndarray, ref_target: np.ndarray,
                 # the excitation's rows (updated) and its parameters
                 excite: bool, heading: np.ndarray, last: np.ndarray, count: np.ndarray,
                 win_re: np.ndarray, win_im: np.ndarray, total_re: np.ndarray, total_im: np.ndarray,
                 bound: np.ndarray, started: np.ndarray, stop_after: np.ndarray,
                 tc: float, noise: float, sigma_on: float, sigma_off: float, period: float, amplitude: float,
                 # the law: the transient's rows (updated) and parameters, gains, limits
                 smooth: bool, mode: np.ndarray, direction: np.ndarray, reversing: np.ndarray,
                 enter_sine: float, exit_sine: float, turn_rate: float, reverse_speed: float,
                 k1: float, k2: float, max_speed: float, max_turn: float, min_sine: float) -> None:
    """Steps 1-3 of the module docstring for the slots ``rows``: ``x`` (M, 3) their estimates,
    ``v_lead`` (M,) their leaders' speeds of the last tick, ``t`` (M,) their times.  Writes
    (v, omega) (with the transient: before the saturation and slew), (rho_d, phi_d) and the
    excitation's offset (NaN while it does not run)."""
    window = win_re.shape[1]
    w = 2.0 * math.pi / period
    for m in range(rows.shape[0]):
        j = rows[m]
        rho_hat, phi, alpha, now = x[m, 0], x[m, 1], x[m, 2], t[m]
        rho_d, phi_d, rho_rate, phi_rate = _reference(now, ref_t0[j], ref_duration[j], ref_start[j], ref_target[j])
        offset = offset_rate = 0.0
        if excite:  # excitation.BearingExcitation.offset
            h = heading[j] + tc * last[j, 1]  # last: (F, 2) the last commands (v, omega)
            heading[j] = h
            los2 = 2.0 * (h + phi)
            z_re, z_im = fm.cos(los2), fm.sin(los2)
            n = count[j] + 1  # after this push
            cell = (n - 1) % window
            if n > window:
                re, im = total_re[j] - win_re[j, cell] + z_re, total_im[j] - win_im[j, cell] + z_im
            else:
                re, im = total_re[j] + z_re, total_im[j] + z_im
            win_re[j, cell], win_im[j, cell] = z_re, z_im
            total_re[j], total_im[j], count[j] = re, im, n
            # math.hypot compiled is the C library's hypot, numpy's (CPython's math.hypot is not)
            spread = 0.5 * (min(n, window) - fm.hypot(re, im))
            b = rho_hat * math.sqrt(noise) / math.sqrt(spread) if spread > 1e-12 else math.inf
            b = minimum(b, 1e9)
            bound[j] = b
            on_at, stop_at = started[j], stop_after[j]
            if math.isnan(on_at) and not b <= sigma_on:
                on_at, stop_at = now, math.nan
            running = not math.isnan(on_at)
            phase = (now - on_at) / period
            if running and math.isnan(stop_at) and b < sigma_off:
                stop_at = np.floor(phase) + 1.0
            stop = running and not math.isnan(stop_at) and phase >= stop_at - 1e-9
            if stop:
                on_at = math.nan
            started[j], stop_after[j] = on_at, stop_at
            if running and not stop:
                arg = w * (now - on_at)
                offset, offset_rate = amplitude * fm.sin(arg), amplitude * w * fm.cos(arg)
        out_desired[m, 0], out_desired[m, 1] = rho_d, phi_d
        out_offset[m] = math.nan if math.isnan(started[j]) else offset
        if not smooth:
            out_v[m], out_omega[m] = _paper_law(rho_hat, phi, alpha, v_lead[m], rho_d, phi_d + offset, k1, k2,
                                                max_speed, max_turn, min_sine)
            continue
        # control.SmoothFormationControl.command, up to its saturation
        phi_t = wrap(phi_d + offset)
        sin_d = fm.sin(phi_t)
        side = 1.0 if sin_d > 0.0 else -1.0
        s = side * fm.sin(phi)
        exit_at = minimum(exit_sine, side * sin_d)
        state = mode[j]
        to_turn = state == TRACK and s < enter_sine
        if state == UNDECIDED or to_turn:
            direction[j] = 1.0 if wrap(phi - phi_t) >= 0.0 else -1.0
        if state == UNDECIDED:
            state = TRACK if s >= enter_sine else TURN
        elif to_turn:
            state = TURN
        elif state == TURN and s >= exit_at:
            state = TRACK
        mode[j] = state
        v, omega = _linearising(rho_hat, phi, alpha, v_lead[m], rho_d, phi_t, rho_rate, phi_rate + offset_rate,
                                k1, k2, side, min_sine)
        rho = maximum(rho_hat, RHO_MIN)
        cos_phi = fm.cos(phi)
        if side < 0.0 and rho_hat >= rho_d and v < 0.0:  # never back away from a leader ahead
            v, omega = 0.0, omega - cos_phi * v / rho
        back = reversing[j]
        back = back ^ ((back and v > reverse_speed) or (not back and v < -reverse_speed))
        if ((v < 0.0) != back) and v != 0.0:  # the direction of travel changes only through a stop
            v, omega = 0.0, omega - cos_phi * v / rho
        if state == TURN:
            reversing[j] = False
            v, omega = 0.0, direction[j] * turn_rate
        else:
            reversing[j] = back
        out_v[m], out_omega[m] = v, omega


#: Where command_rows' state (its arguments after the outputs) holds the slots' last commands.
LAST = 6


@kernel
def command_ticks(x: np.ndarray, v_lead: np.ndarray, t: np.ndarray, last_before: np.ndarray,
                  out_v: np.ndarray, out_omega: np.ndarray, out_desired: np.ndarray, out_offset: np.ndarray,
                  *state) -> None:
    """:func:`command_rows` of every slot for T ticks in a row: tick k's estimates ``x[k]``
    (F, 3), leaders' speeds ``v_lead[k]`` and times ``t[k]`` (F,); before tick k the slots'
    last commands (``state[LAST]``, (F, 2)) are set to ``last_before[k]``, the commands the
    slots sent at tick k-1 (a recording's: replay checks a run's ticks in one call).
    Outputs (T, F[, 2]); ``state``: command_rows' state and parameters."""
    rows = np.arange(x.shape[1])
    last = state[LAST]
    for k in range(x.shape[0]):
        last[:, :] = last_before[k]
        command_rows(rows, x[k], v_lead[k], t[k], out_v[k], out_omega[k], out_desired[k], out_offset[k], *state)
