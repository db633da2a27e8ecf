"""A Gymnasium environment of the SRV02 servo (``rcbf/SRV02-v0``): the agent is the controller of one rcbf run."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rcbf.builder import Run, RunSpec, build
from rcbf.core.loop import DIVERGED_RAD
from rcbf.core.protocols import STATUS_NONE, FilterResult, Measurement, Observation, UnstableError
from rcbf.core.references import make_disturbance, make_reference
from rcbf.robustness.effects import DAQ_LIMIT_V

ENV_ID = "rcbf/SRV02-v0"
OBSERVATION_NAMES = ("y_rad", "omega_rad_s", "r_rad", "e_rad", "r_next_rad", "phase_sin", "phase_cos")


def _filter_name(safety_filter: object) -> object:
    """``True`` -> the paper's ``cbf``, ``False`` -> ``none``; a name, a filter object or None passes through."""
    if isinstance(safety_filter, bool):
        return "cbf" if safety_filter else "none"
    return safety_filter


class SRV02Env(gym.Env[np.ndarray, np.ndarray]):
    """The SRV02 tracking a periodic reference, stepped by :func:`rcbf.builder.build`'s parts in the loop's order.

    Each step is one control period Ts (5 ms by default) of :func:`rcbf.core.loop.run` with the action as the nominal
    input u_nom: the optional safety filter certifies it at the observation the agent acted on, the actuator
    effects act, the plant holds the result (plus any input disturbance), the sensor effects make the next
    observation. Driving the env with the paper's PD therefore gives ``rcbf.simulate(controller="pd")``
    bit for bit (use ``info["observation"]``, the float64 :class:`~rcbf.core.protocols.Observation`).

    Action: ``Box(-action_limit_V, action_limit_V, (1,), float32)``, the nominal voltage u_nom in V, clipped to
    the box. The filter may move it past the box (use the ``voltage_limit_V`` effect for a hard amplifier limit).

    Observation (float32, see ``OBSERVATION_NAMES``), at the control instant t_k = k Ts:
    0 ``y`` measured angle (rad, after sensor effects and output disturbance); 1 ``omega`` measured or
    estimated velocity (rad/s); 2 ``r`` reference r(t_k) (rad); 3 ``e`` = r - y (rad); 4 ``r_next`` =
    r(t_{k+1}) (rad); 5, 6 sin and cos of the reference phase 2 pi t_k / Tr.

    Reward: -e_{k+1}^2 (rad^2), the tracking error of the returned observation (the state the action led to).

    Info (SI units): ``k``, ``t`` (s) and ``observation`` of the returned observation; ``theta``, ``omega`` the
    true state there; ``u_nom`` (clipped action), ``u_cmd`` (the filter's output), ``u`` (the voltage the plant
    received), ``u_lower``/``u_upper`` (the filter's safe interval, V), ``active_lower``/``active_upper``,
    ``qp_status`` (``rcbf.core.protocols.STATUS_*``) of the step; ``cost`` = max(max |theta(t)| - theta_max, 0)
    (rad) over the hold just ended, between samples included (Safety-Gymnasium's cost), ``cost_sampled`` the
    same at t_{k+1} only; ``stop_reason`` ("", "diverged", "unstable: ..."). The QP's wall time is left out
    (it would make identical episodes differ).

    Episodes end with ``terminated`` when the true angle passes 1e3 rad or goes non-finite, or when the
    MuJoCo physics is unstable (the observation is then the previous one, cost 0), and with ``truncated``
    after ``duration_s``. ``reset(seed=s)`` rebuilds the run with ``RunSpec(seed=s)`` (the noise effect's seed);
    an unseeded reset draws the run's seed from the env's generator.

    Parameters
    ----------
    backend : ``linear`` or ``mujoco``; None: ``run_spec``'s (``linear`` by default).
    safety_filter : False (none), True (the paper's CBF-QP), a filter name (``cbf``, ``sampled-cbf``) or object;
        None: ``run_spec``'s (none by default).
    effects : unmodelled effects by name (``rcbf effects``), e.g. ``{"noise_rad": 1e-3}``.
    reference, amplitude_rad, period_s, disturbance, duration_s : the scenario (rad, s); None: the paper's.
    theta_max_rad : the safe set |theta| <= theta_max (rad); lambda_ : the CBF pole (1/s); None: the paper's.
    physics_dt_s : MuJoCo physics timestep (s); remedy : ``rcbf`` remedies joined by ``+``.
    action_limit_V : bound of the action box (V). Default 10 V, the SRV02 DAQ's +/-10 V output; the paper's
        PD and RC ask for far more at the reference's start, so pass e.g. 1e6 to reproduce them.
    run_spec : a base :class:`~rcbf.builder.RunSpec` for anything else (the arguments above override it).
    render_mode : only None (no rendering).
    """

    metadata: dict[str, Any] = {"render_modes": []}
    observation_names = OBSERVATION_NAMES

    def __init__(
        self,
        backend: str | None = None,
        safety_filter: object = None,
        effects: Mapping[str, object] | None = None,
        reference: str | None = None,
        amplitude_rad: float | None = None,
        period_s: float | None = None,
        disturbance: str | None = None,
        duration_s: float | None = None,
        theta_max_rad: float | None = None,
        lambda_: float | None = None,
        physics_dt_s: float | None = None,
        remedy: str | None = None,
        action_limit_V: float = DAQ_LIMIT_V,
        run_spec: RunSpec | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode must be None: SRV02Env does not render (got {render_mode!r})")
        if effects is not None and not isinstance(effects, Mapping):
            raise ValueError(f"effects must be a mapping of effect name to value (got {effects!r})")
        limit = action_limit_V
        if not (isinstance(limit, (int, float)) and not isinstance(limit, bool) and 0 < limit < 3e38):
            raise ValueError(f"action_limit_V must be a finite number > 0 V (got {action_limit_V!r})")
        given = {"backend": backend, "filter": _filter_name(safety_filter), "effects": effects,
                 "reference": reference, "amplitude_rad": amplitude_rad, "period_s": period_s,
                 "disturbance": disturbance, "duration_s": duration_s, "theta_max_rad": theta_max_rad,
                 "lambda_": lambda_, "physics_dt_s": physics_dt_s, "remedy": remedy}
        base = run_spec if run_spec is not None else RunSpec()
        self.run_spec = base.replace(controller=None, **{k: v for k, v in given.items() if v is not None})
        self.render_mode = render_mode
        self.action_space = spaces.Box(-limit, limit, shape=(1,), dtype=np.float32)
        self._limit = float(self.action_space.high[0])
        low = np.array([-np.inf] * 5 + [-1.0, -1.0], dtype=np.float32)
        self.observation_space = spaces.Box(low, -low, dtype=np.float32)
        self.run: Run = build(self.run_spec)  # built here so a bad configuration fails at make()
        self._done = True

    # ----------------------------------------------------------------------------------------- internals

    def _observe(self, meas: Measurement, k: int) -> Observation:
        """What the loop's controller would see at step k: sensor effects, output disturbance, error."""
        y, omega = meas.theta_rad, meas.omega_rad_s
        if self.run.sensor is not None:
            y, omega = self.run.sensor.measure(meas, y, omega, k)
        if self._out_inject:
            y += self._d[k]
        r = self._r[k]
        return Observation(k, k * self.run.backend.ts, r, y, omega, r - y)

    def _vector(self, obs: Observation) -> np.ndarray:
        phase = 2.0 * math.pi * (obs.t / self._period % 1.0)
        return np.array([obs.y, obs.omega, obs.r, obs.e, self._r[obs.k + 1], math.sin(phase), math.cos(phase)],
                        dtype=np.float32)

    def _info(self, **extra: object) -> dict[str, Any]:
        obs, meas = self._obs, self._meas
        return {"k": obs.k, "t": obs.t, "observation": obs, "theta": meas.theta_rad, "omega": meas.omega_rad_s,
                **extra}

    # ----------------------------------------------------------------------------------------- Gymnasium API

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Rebuild the run (seeded by ``seed``, else by the env's generator) and put the servo at rest.

        ``options`` is accepted and unused.
        """
        super().reset(seed=seed)
        run_seed = int(seed) if seed is not None else int(self.np_random.integers(2**31))
        self.run = run = build(self.run_spec.replace(seed=run_seed))
        scen = run.spec.scenario
        n = self._n = int(run.r.shape[0])
        # The reference two samples and the disturbance one sample past the run (the last observations).
        t_end = np.arange(n, n + 2) * scen.ts
        r_end = make_reference(scen.reference, scen.amplitude_rad, scen.period_s, scen.ramp_fraction,
                               scen.csv_path)(t_end)
        d_end = make_disturbance(scen.disturbance)(t_end[:1]) * scen.disturbance_gain
        self._r = run.r.tolist() + r_end.tolist()
        self._d = run.d.tolist() + d_end.tolist()
        self._out_inject = scen.injection == "output"
        self._period = scen.period_s
        self._theta_max = run.spec.cbf.theta_max_rad
        # The loop's order: backend, filter, sensor, actuator.
        self._meas = run.backend.reset()
        for part in (run.filter, run.sensor, run.actuator):
            if callable(getattr(part, "reset", None)):
                part.reset()
        self._obs = self._observe(self._meas, 0)
        self._done = False
        return self._vector(self._obs), self._info(stop_reason="")

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply the nominal voltage ``action`` (V) for one control period; see the class docstring."""
        if self._done:
            raise RuntimeError("the episode has ended (or never started): call reset()")
        a = np.asarray(action, dtype=np.float64)
        if a.size != 1 or not math.isfinite(float(a.reshape(-1)[0])):
            raise ValueError(f"action must be one finite voltage (got {action!r})")
        u_nom = min(max(float(a.reshape(-1)[0]), -self._limit), self._limit)
        run, obs, k = self.run, self._obs, self._obs.k
        if run.filter is None:
            res = FilterResult(u_nom, status=STATUS_NONE)
        else:
            res = run.filter.filter(u_nom, obs)
            if type(res) is not FilterResult:
                res = FilterResult(*res) if isinstance(res, tuple) else FilterResult(float(res))
        u = run.actuator.apply(res.u) if run.actuator is not None else res.u
        if run.sensor is not None:
            run.sensor.record_input(u)
        step_info = {"u_nom": u_nom, "u_cmd": res.u, "u": u, "u_lower": res.u_lower, "u_upper": res.u_upper,
                     "active_lower": bool(res.active_lower), "active_upper": bool(res.active_upper),
                     "qp_status": int(res.status)}
        try:
            meas = run.backend.step(u + (0.0 if self._out_inject else self._d[k]))
        except UnstableError as ex:
            self._done = True
            info = self._info(**step_info, cost=0.0, cost_sampled=0.0, stop_reason=f"unstable: {ex}")
            return self._vector(obs), float(-obs.e**2), True, False, info
        self._meas = meas
        self._obs = obs = self._observe(meas, k + 1)
        peak = max(abs(meas.theta_hold_min), abs(meas.theta_hold_max))
        diverged = not abs(meas.theta_rad) < DIVERGED_RAD
        truncated = not diverged and k + 1 >= self._n
        self._done = diverged or truncated
        info = self._info(**step_info, cost=max(peak - self._theta_max, 0.0),
                          cost_sampled=max(abs(meas.theta_rad) - self._theta_max, 0.0),
                          stop_reason="diverged" if diverged else "")
        return self._vector(obs), float(-obs.e**2), diverged, truncated, info


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="rcbf.gym:SRV02Env", max_episode_steps=None)

__all__ = ["ENV_ID", "OBSERVATION_NAMES", "SRV02Env"]
