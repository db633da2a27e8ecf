"""One control period of a run, in the one order every loop uses, with user code's results checked once.

A :class:`Stepper` joins a backend, a controller, a safety filter and the sensor and actuator effects. Each
control step k it

1. senses: the sensor stages turn the true state into (y, omega), the output disturbance is added, e = r - y
   (:meth:`Stepper.observe`);
2. controls: the controller's ``step(obs)`` returns u_nom (or the caller gives u_nom: the Gymnasium agent, an
   identification experiment);
3. filters: the safety filter's ``filter(u_nom, obs)`` returns the applied command;
4. actuates: the actuator stages turn the command into the voltage the plant receives;
5. steps the backend: the plant holds that voltage (plus the input disturbance) for one control period.

:func:`rcbf.core.loop.run`, the Gymnasium env (:mod:`rcbf.gym`) and identification (:mod:`rcbf.paper.identify`)
all step through it, so they cannot drift apart. Whatever user code returns is checked here, once: a result
that is not a number of volts, a non-finite voltage, an exception (``SystemExit`` included) become a
:class:`StepError` naming the step, the part and what came back.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from rcbf.core.config import describe
from rcbf.core.protocols import STATUS_NONE, Backend, Controller, FilterResult, Measurement, Observation, SafetyFilter


class Sensor:
    """Turns the true state into what the controller measures: (y, omega). Ideal: the true state.

    Sensor effects (encoder, noise, velocity estimates) are subclasses, composed in order by :class:`Sensors`.
    """

    def reset(self) -> None:
        pass

    def measure(self, m: Measurement, y: float, omega: float, k: int) -> tuple[float, float]:
        """Map the (y, omega) of the previous stage (the true state for the first) to this stage's output."""
        return y, omega

    def record_input(self, voltage_V: float) -> None:
        """The voltage the plant received this step (for observers)."""


class Sensors(Sensor):
    """A chain of sensor stages applied in order (e.g. encoder, then noise, then a velocity estimate)."""

    def __init__(self, stages: Sequence[Sensor]) -> None:
        self.stages = tuple(stages)

    def reset(self) -> None:
        for s in self.stages:
            s.reset()

    def measure(self, m: Measurement, y: float, omega: float, k: int) -> tuple[float, float]:
        for s in self.stages:
            y, omega = s.measure(m, y, omega, k)
        return y, omega

    def record_input(self, voltage_V: float) -> None:
        for s in self.stages:
            s.record_input(voltage_V)


class Actuator:
    """Turns the filtered command into the voltage the plant receives. Ideal: unchanged.

    Actuator effects (delay, amplifier saturation) are subclasses, composed in order by :class:`Actuators`.
    """

    def reset(self) -> None:
        pass

    def apply(self, u: float) -> float:
        return u


class Actuators(Actuator):
    """A chain of actuator stages applied in order (e.g. a delay, then the amplifier's saturation)."""

    def __init__(self, stages: Sequence[Actuator]) -> None:
        self.stages = tuple(stages)

    def reset(self) -> None:
        for s in self.stages:
            s.reset()

    def apply(self, u: float) -> float:
        for s in self.stages:
            u = s.apply(u)
        return u

    def find(self, kind: type) -> Actuator | None:
        """The first stage of type ``kind`` (e.g. the delay, for a filter that predicts through it)."""
        return next((s for s in self.stages if isinstance(s, kind)), None)


class StepError(RuntimeError):
    """User code failed at a step: it raised (or exited), or returned something that is not a finite voltage.

    Attributes
    ----------
    step : the control step (0 for a failure in ``reset``).
    part : ``"controller"`` or ``"filter"``: whose code failed; ``"plant"`` when the backend's state overflowed.
    kind : ``"raised"`` (an exception or ``SystemExit``), ``"type"`` (not a number) or ``"non-finite"``.
    """

    def __init__(self, message: str, step: int, part: str, kind: str) -> None:
        super().__init__(message)
        self.step, self.part, self.kind = step, part, kind


class StepRecord(NamedTuple):
    """What one control step did (SI units).

    Attributes
    ----------
    u_nom : the nominal voltage (the controller's, or the one given).
    result : the filter's :class:`FilterResult` (u: the command before the actuator); None without a filter.
    u : the voltage the plant received (after the actuator stages, before the input disturbance).
    signals : the controller's ``signals`` values at this step, in the order of :attr:`Stepper.signal_names`.
    meas : the measurement at the next control instant, with the extremes of the hold that just ended.
    """

    u_nom: float
    result: FilterResult | None
    u: float
    signals: tuple
    meas: Measurement


class BadValue(TypeError):
    """User code returned something that is not of the kind asked for (a number of volts, a FilterResult)."""


_NUMBER_TYPES = (int, float, np.floating, np.integer)
_INF = math.inf
_new_tuple = tuple.__new__


def as_volts(value: object, what: str = "step") -> float:
    """``value`` as a float, or a BadValue saying what came back (NaN and inf pass: they are checked apart)."""
    if isinstance(value, _NUMBER_TYPES) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, np.ndarray) and value.size == 1 and np.issubdtype(value.dtype, np.number):
        return float(value.reshape(()))
    raise BadValue(f"{what} returned {type(value).__name__} {value!r:.60}, not a number of volts")


def as_result(value: object) -> FilterResult:
    """A filter's return value as a checked FilterResult: a FilterResult-like tuple, or a number (the volts).

    Raises BadValue when a field is not of its kind (u and the bounds numbers, the flags booleans, the status
    an integer).
    """
    if isinstance(value, tuple):
        try:
            res = FilterResult(*value)
        except TypeError:
            raise BadValue(f"filter returned a tuple of {len(value)} items; a FilterResult has u and at most "
                            f"{len(FilterResult._fields) - 1} more ({', '.join(FilterResult._fields[1:])})") from None
    else:
        return FilterResult(as_volts(value, "filter"))
    u = as_volts(res.u, "filter")
    lo = as_volts(res.u_lower, "filter (u_lower)")
    hi = as_volts(res.u_upper, "filter (u_upper)")
    status, qp_time = res.status, res.qp_time_s
    if not (isinstance(status, (int, np.integer)) and not isinstance(status, bool)):
        raise BadValue(f"filter returned status {status!r:.40}, not an integer (rcbf.core.protocols.STATUS_*)")
    return FilterResult(u, lo, hi, bool(res.active_lower), bool(res.active_upper), int(status),
                        as_volts(qp_time, "filter (qp_time_s)"))


def _signal_names(controller: object) -> tuple[str, ...]:
    """The controller's ``signals`` attribute, checked: a tuple or list of attribute names."""
    names = getattr(controller, "signals", ())
    if isinstance(names, str) or not isinstance(names, (tuple, list)) or not all(isinstance(n, str) for n in names):
        raise StepError(f"its signals attribute must be a tuple of attribute names (got {names!r:.60})", 0,
                        "controller", "type")
    missing = [n for n in names if not hasattr(controller, n)]
    if missing:
        raise StepError(f"its signals name {', '.join(missing)}, which it does not have", 0, "controller", "type")
    return tuple(names)


def _signal_value(controller: object, name: str) -> float:
    value = getattr(controller, name)
    if isinstance(value, _NUMBER_TYPES) and not isinstance(value, bool):
        return float(value)
    raise BadValue(f"its signal {name} is {type(value).__name__} {value!r:.40}, not a number")


def _call_reset(part: object, who: str) -> None:
    reset = getattr(part, "reset", None)
    if reset is None:
        return
    try:
        reset()
    except (Exception, SystemExit) as ex:
        raise StepError(f"reset() raised {describe(ex)}", 0, who, "raised") from None


class Stepper:
    """The parts of a run joined for one control period at a time (see the module docstring for the order).

    Parameters
    ----------
    backend : the plant.
    controller : the controller, or None when every step is given its u_nom (an agent, an experiment).
    safety : the safety filter, or None.
    sensor, actuator : measurement and actuation effects (ideal when None).
    injection : ``"input"`` (the disturbance is volts added to the plant's input) or ``"output"`` (radians added
        to the measured angle).
    """

    def __init__(self, backend: Backend, controller: Controller | None, safety: SafetyFilter | None = None,
                 sensor: Sensor | None = None, actuator: Actuator | None = None, *, injection: str = "input") -> None:
        self.backend, self.controller, self.safety = backend, controller, safety
        self.sensor = sensor or Sensor()
        self.actuator = actuator or Actuator()
        self.ts = backend.ts
        self.output_injection = injection == "output"
        self.signal_names: tuple[str, ...] = ()
        self.meas: Measurement | None = None
        # The ideal sensor and actuator change nothing: their calls (three per step) are skipped.
        self._measure = None if type(self.sensor) is Sensor else self.sensor.measure
        self._record_input = None if type(self.sensor) is Sensor else self.sensor.record_input
        self._apply = None if type(self.actuator) is Actuator else self.actuator.apply
        self._control = controller.step if controller is not None else None
        self._filter = safety.filter if safety is not None else None
        # rcbf's own filters return checked FilterResults; anyone else's result is checked field by field.
        self._trusted_filter = type(safety).__module__.startswith("rcbf.core.")
        self._after_filter = getattr(controller, "after_filter", None)
        self._step_backend = backend.step

    def reset(self) -> Measurement:
        """Put the plant at rest and reset every part (backend, controller, filter, sensor, actuator).

        Raises StepError (step 0) when the controller's or the filter's ``reset`` raises, or the controller's
        ``signals`` are not attribute names.
        """
        self.meas = self.backend.reset()
        if self.controller is not None:
            self.signal_names = _signal_names(self.controller)
            controller, names = self.controller, self.signal_names
            read = operator.attrgetter(*names) if names else None

            def read_signals() -> tuple:
                if len(names) == 1:  # the paper's RC: one signal, u_rc
                    v = read(controller)
                    return (v,) if type(v) is float else (_signal_value(controller, names[0]),)
                values = read(controller)
                if all(type(v) is float for v in values):
                    return values
                return tuple(_signal_value(controller, n) for n in names)

            self._read_signals = read_signals
        _call_reset(self.controller, "controller")
        _call_reset(self.safety, "filter")
        self.sensor.reset()
        self.actuator.reset()
        return self.meas

    def observe(self, k: int, r_k: float, d_k: float) -> Observation:
        """What the controller sees at t_k: the sensor stages' (y, omega), the output disturbance, e = r - y."""
        meas = self.meas
        if self._measure is None:
            y, omega = meas.theta_rad, meas.omega_rad_s
        else:
            y, omega = self._measure(meas, meas.theta_rad, meas.omega_rad_s, k)
        if self.output_injection:
            y += d_k
        return Observation(k, k * self.ts, r_k, y, omega, r_k - y)

    def step(self, obs: Observation, d_k: float, u_nom: float | None = None) -> StepRecord:
        """Control, filter, actuate and hold for one period from ``obs``; the plant's new state is :attr:`meas`.

        ``u_nom`` given: it is the nominal input (the controller, if any, is not called). ``d_k`` is the
        disturbance at t_k (V added to the plant input unless the injection is at the output).

        Raises
        ------
        StepError
            When user code raises or exits, or returns something that is not a finite number of volts.
        UnstableError
            From the backend, when its physics cannot be trusted.
        """
        part = "controller"
        try:
            if u_nom is None:
                u_nom = self._control(obs)
                if type(u_nom) is not float:
                    u_nom = as_volts(u_nom)
            if not -_INF < u_nom < _INF:
                raise StepError(f"returned a non-finite voltage ({u_nom!r})", obs.k, part, "non-finite")
            if self._filter is not None:
                part = "filter"
                res = self._filter(u_nom, obs)
                if not self._trusted_filter or type(res) is not FilterResult:
                    res = as_result(res)
                u_cmd = res.u
                if not -_INF < u_cmd < _INF:
                    raise StepError(f"returned a non-finite voltage ({u_cmd!r})", obs.k, part, "non-finite")
            else:
                res, u_cmd = None, u_nom
            part = "controller"
            if self._after_filter is not None:
                self._after_filter(res if res is not None else FilterResult(u_nom, status=STATUS_NONE))
            signals = self._read_signals() if self.signal_names else ()
        except StepError:
            raise
        except (Exception, SystemExit) as ex:
            kind = "type" if isinstance(ex, BadValue) else "raised"
            message = str(ex) if kind == "type" else f"raised {describe(ex)}"
            raise StepError(message, obs.k, part, kind) from None
        u = u_cmd if self._apply is None else self._apply(u_cmd)
        if self._record_input is not None:
            self._record_input(u)
        try:
            self.meas = meas = self._step_backend(u if self.output_injection else u + d_k)
        except ArithmeticError as ex:  # e.g. OverflowError: the plant's state left double precision
            raise StepError(f"state overflowed ({describe(ex)}) under {u!r} V", obs.k, "plant", "non-finite") from None
        return _new_tuple(StepRecord, (u_nom, res, u, signals, meas))  # StepRecord(...) without its Python __new__


__all__ = ["Actuator", "Actuators", "BadValue", "Sensor", "Sensors", "StepError", "StepRecord", "Stepper", "as_result",
           "as_volts"]
