"""Every follower's command half of one tick as one batch step over followers.

The same law as :meth:`flowform.agents.FollowerAgent.command` (the readable reference, one
follower at a time), written out on arrays of F slots: the setpoint reference
(reference.py), the bearing excitation's state machine (excitation.py), the formation law
with the turning transient, smooth saturation and slew limits (control.py, or the paper's law
without the transient), the safety layer (safety.py) and the line-of-sight rate.  Each
follower's state (transient mode, turn direction, direction of travel, last command,
excitation window and phase, reference blend, tick) is a row of the arrays.  The reference,
the excitation and the law up to its saturation are a compiled loop over the rows
(control_kernel.py); the saturation, the slew limits, the safety layer and the
line-of-sight rate are numpy over the batch.

Determinism: only the scalar law's operations (+ - * /, sin, cos, tanh, hypot, floor,
min/max, comparisons) in its order, no reduction across followers, so a follower's command
depends on its own inputs only, not on how many followers share the batch (tested bit for
bit).  The kernel's sin, cos and hypot are the C library's, as numpy's float64 ones are on
the machines this project runs on; tanh stays numpy's (its own SIMD loop), as in the scalar
law.  So the two agree bit for bit here, and to rounding (1e-12, tested) otherwise.

The safety layer: for the followers whose range sensor sees something, every barrier row
a_k . U >= b_k of all of them is evaluated at once (safety.barrier_rows is element-wise);
only a follower whose nominal command breaks one of its own rows solves its QP
(safety.safe_command, one follower at a time: rare, near obstacles only).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from flowform.control import MODE_CODES, TransientParams, slew, smooth_saturation
from flowform.kinematics import line_of_sight_rate
from flowform.reference import SetpointReference
from flowform.safety import barrier_rows, safe_command


@dataclass(frozen=True)
class Commands:
    """The command halves of one tick for ``rows`` (slot indices), row by row."""

    rows: np.ndarray          # (M,) slots
    v: np.ndarray             # (M,) m/s
    omega: np.ndarray         # (M,) rad/s
    observability: np.ndarray  # (M,) line-of-sight rate on the estimate, rad/s
    safety: np.ndarray        # (M,) bool: the safety layer overrode the formation command
    excitation: np.ndarray    # (M,) the excitation's offset, rad; NaN while it does not run
    desired: np.ndarray       # (M, 2) the (rho_d, phi_d) tracked


class _Row:
    """An attribute of a _ReferenceSlot kept in its owner's array ``name``, at the slot's row:
    a float, or a pair as a tuple."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __get__(self, slot: _ReferenceSlot, owner: type | None = None) -> Any:
        value = getattr(slot._owner, self.name)[slot._slot]
        return tuple(value.tolist()) if np.ndim(value) else float(value)

    def __set__(self, slot: _ReferenceSlot, value: Any) -> None:
        getattr(slot._owner, self.name)[slot._slot] = value


class _ReferenceSlot(SetpointReference):
    """A follower's SetpointReference whose state is a row of a BatchedFormationControl: the
    agent keeps its reference object (``set_setpoint`` still works on it), the batch reads
    the rows."""

    duration, start, target, t0 = _Row("ref_duration"), _Row("ref_start"), _Row("ref_target"), _Row("ref_t0")

    def __init__(self, owner: BatchedFormationControl, slot: int) -> None:  # the state is the owner's row
        self._owner, self._slot = owner, slot


def _same(values: list, name: str) -> Any:
    """The value every follower of a batch has (``values``, one each); ValueError otherwise."""
    if any(v != values[0] for v in values[1:]):
        raise ValueError(f"followers of one batch must share the {name}")
    return values[0]


class BatchedFormationControl:
    """The command halves of the followers ``agents`` (FollowerAgent, one scenario), slot j
    being ``agents[j]``.

    Built from the agents' current state (fresh ones, or ones stepped one by one so far), it
    owns that state from then on: step each agent through this batch only.  An agent's
    ``set_setpoint`` keeps working (its reference becomes a view of its row); a restart (the
    agent's ``relink``, seen by FollowerBatch) is :meth:`restart`.
    """

    def __init__(self, agents: Sequence) -> None:
        agents = list(agents)
        f = len(agents)
        self.tc = _same([a.tc for a in agents], "tc")
        self.gains = _same([a.gains for a in agents], "gains")
        self.limits = _same([a.limits for a in agents], "limits")  # (max_speed, max_turn_rate, min_bearing_sine)
        self.transient = _same([None if a.smooth is None else a.smooth.params for a in agents], "transient")
        self.excite, self.noise = _same([(a.excitation.params, a.excitation.noise) for a in agents], "excitation")
        p = self.transient  # the slew limits' steps per tick
        self.slew_steps = None if p is None else (p.max_acceleration * self.tc, p.max_angular_acceleration * self.tc)
        self.safety_params = _same([a.safety for a in agents], "safety")
        e, q = self.excite, p or TransientParams()  # the kernel's parameters, as floats (one compiled version)
        self._excite_params = (bool(e.enabled), *(float(a) for a in (self.tc, self.noise, e.sigma_on, e.sigma_off,
                                                                      e.period, e.amplitude)))
        self._law_params = (p is not None, *(float(a) for a in (q.enter_sine, q.exit_sine, q.turn_rate,
                                                                 q.reverse_speed, *self.gains, *self.limits)))
        self.window = len(agents[0].excitation.window.values)
        # per slot: command, tick, transient, excitation, reference
        self.last = np.array([a.last_command for a in agents], dtype=float).reshape(f, 2)
        self.ticks = np.array([a.tick for a in agents], dtype=np.int64)
        smooth = [a.smooth for a in agents]
        self.mode = np.array([MODE_CODES[None if s is None else s.mode] for s in smooth], dtype=np.int8)
        self.direction = np.array([1.0 if s is None else s.direction for s in smooth])
        self.reversing = np.array([False if s is None else s.reversing for s in smooth])
        self.win_re = np.zeros((f, self.window))
        self.win_im = np.zeros((f, self.window))
        self.count = np.zeros(f, dtype=np.int64)
        self.total_re, self.total_im = np.zeros(f), np.zeros(f)
        self.heading = np.zeros(f)
        self.started = np.full(f, np.nan)      # NaN: the excitation does not run
        self.stop_after = np.full(f, np.nan)   # NaN: no stop decided
        self.bound = np.full(f, np.inf)
        for j, a in enumerate(agents):
            self._copy_excitation(j, a.excitation)
        refs = [a.reference for a in agents]
        self.ref_duration = np.array([r.duration for r in refs], dtype=float)
        self.ref_start = np.array([r.start for r in refs], dtype=float).reshape(f, 2)
        self.ref_target = np.array([r.target for r in refs], dtype=float).reshape(f, 2)
        self.ref_t0 = np.array([r.t0 for r in refs], dtype=float)
        for j, a in enumerate(agents):
            a.reference = _ReferenceSlot(self, j)

    def _copy_excitation(self, j: int, exc) -> None:
        w = exc.window
        self.win_re[j], self.win_im[j] = w.values.real, w.values.imag
        self.count[j] = w.count
        self.total_re[j], self.total_im[j] = complex(w.total).real, complex(w.total).imag
        self.heading[j] = exc.heading
        self.started[j] = np.nan if exc.started is None else exc.started
        self.stop_after[j] = np.nan if exc.stop_after is None else exc.stop_after
        self.bound[j] = exc.bound

    def restart(self, slot: int, tick: int) -> None:
        """Slot ``slot`` starts anew at ``tick`` (FollowerAgent.relink): the transient picks its
        mode again and the excitation's window empties; the last command stays."""
        self.mode[slot] = MODE_CODES[None]
        self.win_re[slot] = self.win_im[slot] = 0.0
        self.count[slot] = 0
        self.total_re[slot] = self.total_im[slot] = 0.0
        self.heading[slot] = 0.0
        self.started[slot] = self.stop_after[slot] = np.nan
        self.bound[slot] = np.inf
        self.ticks[slot] = tick

    def safety_layer(self, v: np.ndarray, omega: np.ndarray, proximity: Sequence
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """agents._filtered for each row of (M,) commands given the rows' range-sensor readings
        ``proximity`` (M, agents.Proximity or None): (v, omega, overridden)."""
        overridden = np.zeros(len(v), dtype=bool)
        params = self.safety_params
        seen = [r for r, reading in enumerate(proximity) if reading is not None and len(reading[0])]
        if params is None or not seen:
            return v, omega, overridden
        points = [np.asarray(proximity[r][0], dtype=float).reshape(-1, 2) for r in seen]
        velocities = np.concatenate([np.zeros_like(p) if proximity[r][1] is None  # static points: u = 0
                                     else np.asarray(proximity[r][1], dtype=float).reshape(-1, 2)
                                     for r, p in zip(seen, points, strict=True)])
        owner = np.repeat(np.arange(len(seen)), [len(p) for p in points])
        points = np.concatenate(points)
        a, b, _ = barrier_rows(points, velocities, params)
        idx = np.array(seen)
        v0 = np.minimum(np.maximum(v[idx], -params.max_speed), params.max_speed)
        w0 = np.minimum(np.maximum(omega[idx], -params.max_turn_rate), params.max_turn_rate)
        broken = np.bincount(owner, weights=~(a[:, 0] * v0[owner] + a[:, 1] * w0[owner] >= b), minlength=len(seen))
        v, omega = v.copy(), omega.copy()
        for r in idx[broken > 0].tolist():  # the QP, one follower at a time (safety.safe_command)
            points_r, velocities_r = proximity[r]
            result = safe_command(float(v[r]), float(omega[r]), points_r, velocities_r, params)
            if result.active:
                v[r], omega[r], overridden[r] = result.v, result.omega, True
        return v, omega, overridden

    def command(self, rows: Sequence[int], x: np.ndarray, leader: np.ndarray, proximity: Sequence,
                tick: int | None = None) -> Commands:
        """The commands of tick ``tick`` (None: each row's next) for the slots ``rows``.

        Args:
            rows: (M,) slots.
            x: (M, 3) this tick's estimates (rho, phi, alpha).
            leader: (M, 2) each one's leader's (v, omega) of the last tick.
            proximity: M range-sensor readings (agents.Proximity) or None.
        """
        from flowform import control_kernel  # numba's import, on first use (compiled.py)

        # fresh C-ordered writable arrays and floats: the kernel's types, and so its compiled
        # version, are then the same for every call (FollowerBatch.warm compiles the one)
        rows = np.array(rows, dtype=np.intp)
        x, leader = np.array(x, dtype=float, order="C"), np.asarray(leader, dtype=float)
        if tick is not None:
            self.ticks[rows] = tick
        t = self.ticks[rows] * self.tc
        m, v_lead = len(rows), np.array(leader[:, 0], order="C")
        v, omega, desired, offset = np.empty(m), np.empty(m), np.empty((m, 2)), np.empty(m)
        control_kernel.command_rows(rows, x, v_lead, t, v, omega, desired, offset, *self._kernel_state())
        last = self.last[rows]
        v, omega = self._limited(v, omega, last)
        v, omega, overridden = self.safety_layer(v, omega, proximity)
        observability = line_of_sight_rate(np.moveaxis(x, -1, 0), (v_lead, None), (last[:, 0], None))
        self.last[rows, 0], self.last[rows, 1] = v, omega
        self.ticks[rows] += 1
        return Commands(rows, v, omega, observability, overridden, offset, desired)

    def _kernel_state(self) -> tuple:
        """The slots' state and the law's parameters as the command kernel takes them
        (control_kernel.command_rows, after its outputs): the rows it updates are these arrays."""
        enabled, *excite = self._excite_params
        return (self.ref_t0, self.ref_duration, self.ref_start, self.ref_target,
                enabled, self.heading, self.last, self.count, self.win_re, self.win_im, self.total_re,
                self.total_im, self.bound, self.started, self.stop_after, *excite,
                self._law_params[0], self.mode, self.direction, self.reversing, *self._law_params[1:])

    def _limited(self, v: np.ndarray, omega: np.ndarray, last: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The smooth law's saturation and slew limits (control.py) from the last commands
        ``last`` (..., 2), element-wise; the paper's law is saturated already."""
        p = self.transient
        if p is None:
            return v, omega
        return (slew(last[..., 0], smooth_saturation(v, self.limits[0], p.knee), self.slew_steps[0]),
                slew(last[..., 1], smooth_saturation(omega, self.limits[1], p.knee), self.slew_steps[1]))

    def command_ticks(self, x: np.ndarray, leader: np.ndarray, last_before: np.ndarray, first_tick: int
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`command` of every slot for T ticks in a row from ``first_tick``, up to the
        safety layer (:meth:`safety_layer`, for the ticks with a range-sensor reading), given
        each tick's estimates ``x`` (T, F, 3), leaders' (v, omega)
        of the tick before ``leader`` (T, F, 2) and the slots' own commands of the tick before
        ``last_before`` (T, F, 2): a recording's, so that replay checks a run's commands in
        one compiled call instead of one call a tick.  Returns (v, omega, observability,
        excitation offset) (T, F) each (NaN offset: the excitation does not run), the commands
        before the safety layer.  The slots' state moves on as if the ticks had run (their last
        commands: the last tick's before the safety layer)."""
        from flowform import control_kernel  # numba's import, on first use (compiled.py)

        x = np.array(x, dtype=float, order="C")
        n_ticks, f = x.shape[:2]
        v_lead = np.array(leader[..., 0], dtype=float, order="C")
        last_before = np.array(last_before, dtype=float, order="C")
        t = (first_tick + np.arange(n_ticks, dtype=np.int64))[:, None].repeat(f, axis=1) * self.tc
        v, omega, offset = np.empty((n_ticks, f)), np.empty((n_ticks, f)), np.empty((n_ticks, f))
        control_kernel.command_ticks(x, v_lead, t, last_before, v, omega, np.empty((n_ticks, f, 2)), offset,
                                     *self._kernel_state())
        v, omega = self._limited(v, omega, last_before)
        observability = line_of_sight_rate(np.moveaxis(x, -1, 0), (v_lead, None), (last_before[..., 0], None))
        if n_ticks:
            self.last[:, 0], self.last[:, 1] = v[-1], omega[-1]
        self.ticks[:] = first_tick + n_ticks
        return v, omega, observability, offset
