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
from rcbf.core.protocols import STATUS_NONE, FilterResult, Observation, UnstableError
from rcbf.core.references import make_disturbance, make_reference
from rcbf.core.stepper import StepError, Stepper
from rcbf.parts.effects import DAQ_LIMIT_V

ENV_ID = "rcbf/SRV02-v0"
OBSERVATION_NAMES = ("y_rad", "omega_rad_s", "r_rad", "e_rad", "r_next_rad", "phase_sin", "phase_cos")


def _reward(e: float) -> float:
    """-e^2, -inf where e^2 leaves double precision (a diverged run)."""
    try:
        return float(-e**2)
    except OverflowError:
        return -math.inf


def _filter_name(safety_filter: object) -> object:
    """``True`` -> the paper's ``cbf``, ``False`` -> ``none``; a name, a filter object or None passes through."""
    if isinstance(safety_filter, bool):
        return "cbf" if safety_filter else "none"
    return safety_filter


class SRV02Env(gym.Env[np.ndarray, np.ndarray]):
    """The SRV02 tracking a periodic reference, stepped by the loop's own :class:`~rcbf.core.stepper.Stepper`.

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
    (rad) over the hold just ended, between samples included (Safety-Gymnasium's cost; inf when the state is
    not finite: it is never counted inside), ``cost_sampled`` the same at t_{k+1} only; ``stop_reason`` ("",
    "diverged", "non-finite: ...", "unstable: ..."). The QP's wall time is left out (it would make identical
    episodes differ).

    Episodes end with ``terminated`` when the true angle passes 1e3 rad or goes non-finite, or when the
    MuJoCo physics is unstable (the observation is then the previous one, cost inf: nothing is known of the
    hold), and with ``truncated`` after ``duration_s``. ``reset(seed=s)`` rebuilds the run with
    ``RunSpec(seed=s)`` (the noise effect's seed); an unseeded reset draws the run's seed from the env's generator.

    Parameters
    ----------
    backend : ``linear`` or ``mujoco``; None: ``run_spec``'s (``linear`` by default).
    safety_filter : False (none), True (the paper's CBF-QP), a filter name (``cbf``, ``sampled-cbf``) or object;
        None: ``run_spec``'s (none by default).
    effects : unmodelled effects by name (``rcbf effects``), e.g. ``{"noise_rad": 1e-3}``.
    reference, amplitude_rad, period_s, disturbance, duration_s : the scenario (rad, s); None: the paper's.
    theta_max_rad : the safe set |theta| <= theta_max (rad); lambda_ : the CBF pole (1/s); None: the paper's.
    physics_dt_s : MuJoCo physics timestep (s); remedy : ``rcbf`` remedies joined by ``+``.
    backend_options : the backend's own options by name (MuJoCo: ``physics_dt_s``, ``integrator``, ``model_path``,
        e.g. a calibrated twin ``{"model_path": "my-srv02.xml"}``), checked by the backend.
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
        backend_options: Mapping[str, object] | None = None,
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
        if backend_options is not None and not isinstance(backend_options, Mapping):
            raise ValueError(f"backend_options must be a mapping of option name to value (got {backend_options!r})")
        given = {**dict(backend_options or {}), **given}
        self.run_spec = base.replace(controller=None, **{k: v for k, v in given.items() if v is not None})
        self.render_mode = render_mode
        self.action_space = spaces.Box(-limit, limit, shape=(1,), dtype=np.float32)
        self._limit = float(self.action_space.high[0])
        low = np.array([-np.inf] * 5 + [-1.0, -1.0], dtype=np.float32)
        self.observation_space = spaces.Box(low, -low, dtype=np.float32)
        if "rc-freeze" in self.run_spec.remedy.split("+"):
            raise ValueError("remedy rc-freeze changes the run's RC controller; in the env the agent is the "
                             "controller, so it would do nothing")
        self.run: Run = build(self.run_spec)  # built here so a bad configuration fails at make()
        scen = self.run.spec.scenario
        self._r_run, self._d_run = self.run.r, self.run.d
        n = self._n = int(self.run.r.shape[0])
        # The reference two samples and the disturbance one sample past the run (the last observations).
        t_end = np.arange(n, n + 2) * scen.ts
        r_end = make_reference(scen.reference, scen.amplitude_rad, scen.period_s, scen.ramp_fraction,
                               scen.csv_path)(t_end)
        d_end = make_disturbance(scen.disturbance)(t_end) * scen.disturbance_gain
        self._r = self.run.r.tolist() + r_end.tolist()
        self._d = self.run.d.tolist() + d_end.tolist()
        self._period = scen.period_s
        self._theta_max = self.run.spec.cbf.theta_max_rad
        self._done = True

    # ----------------------------------------------------------------------------------------- internals

    def _vector(self, obs: Observation) -> np.ndarray:
        phase = 2.0 * math.pi * (obs.t / self._period % 1.0)
        return np.array([obs.y, obs.omega, obs.r, obs.e, self._r[obs.k + 1], math.sin(phase), math.cos(phase)],
                        dtype=np.float32)

    def _info(self, **extra: object) -> dict[str, Any]:
        obs, meas = self._obs, self._stepper.meas
        return {"k": obs.k, "t": obs.t, "observation": obs, "theta": meas.theta_rad, "omega": meas.omega_rad_s,
                **extra}

    # ----------------------------------------------------------------------------------------- Gymnasium API

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Rebuild the run (seeded by ``seed``, else by the env's generator) and put the servo at rest.

        The reference and disturbance are sampled once, at construction. ``options`` is accepted and unused.
        """
        super().reset(seed=seed)
        run_seed = int(seed) if seed is not None else int(self.np_random.integers(2**31))
        self.run = run = build(self.run_spec.replace(seed=run_seed), samples=(self._r_run, self._d_run))
        self._stepper = Stepper(run.backend, None, run.filter, run.sensor, run.actuator,
                                injection=run.spec.scenario.injection)
        self._stepper.reset()
        self._obs = self._stepper.observe(0, self._r[0], self._d[0])
        self._done = False
        return self._vector(self._obs), self._info(stop_reason="")

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply the nominal voltage ``action`` (V) for one control period; see the class docstring.

        Raises :class:`~rcbf.core.stepper.StepError` when the safety filter raises or returns no finite voltage.
        """
        if self._done:
            raise RuntimeError("the episode has ended (or never started): call reset()")
        a = np.asarray(action, dtype=np.float64)
        if a.size != 1 or not math.isfinite(float(a.reshape(-1)[0])):
            raise ValueError(f"action must be one finite voltage (got {action!r})")
        u_nom = min(max(float(a.reshape(-1)[0]), -self._limit), self._limit)
        obs, k = self._obs, self._obs.k
        try:
            rec = self._stepper.step(obs, self._d[k], u_nom=u_nom)
        except (UnstableError, StepError) as ex:
            if isinstance(ex, StepError) and ex.part != "plant":
                raise
            self._done = True  # nothing is known of the hold: it is not counted inside
            reason = f"unstable: {ex}" if isinstance(ex, UnstableError) else f"non-finite: the plant {ex}"
            info = self._info(u_nom=u_nom, cost=math.inf, cost_sampled=math.inf, stop_reason=reason)
            return self._vector(obs), _reward(obs.e), True, False, info
        res = rec.result if rec.result is not None else FilterResult(u_nom, status=STATUS_NONE)
        step_info = {"u_nom": u_nom, "u_cmd": res.u, "u": rec.u, "u_lower": res.u_lower, "u_upper": res.u_upper,
                     "active_lower": bool(res.active_lower), "active_upper": bool(res.active_upper),
                     "qp_status": int(res.status)}
        meas = rec.meas
        self._obs = obs = self._stepper.observe(k + 1, self._r[k + 1], self._d[k + 1])
        peak = max(abs(meas.theta_hold_min), abs(meas.theta_hold_max), abs(meas.theta_rad))
        finite = math.isfinite(peak) and math.isfinite(meas.omega_rad_s)
        diverged = not abs(meas.theta_rad) < DIVERGED_RAD or not finite
        truncated = not diverged and k + 1 >= self._n
        self._done = diverged or truncated
        # A non-finite state is never inside the safe set: its cost is inf, not 0 (max() would drop the NaN).
        cost = max(peak - self._theta_max, 0.0) if finite else math.inf
        cost_sampled = max(abs(meas.theta_rad) - self._theta_max, 0.0) if finite else math.inf
        reason = "" if not diverged else "diverged" if finite else "non-finite: the plant's state became non-finite"
        info = self._info(**step_info, cost=cost, cost_sampled=cost_sampled, stop_reason=reason)
        return self._vector(obs), _reward(obs.e), diverged, truncated, info


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="rcbf.gym:SRV02Env", max_episode_steps=None)

__all__ = ["ENV_ID", "OBSERVATION_NAMES", "SRV02Env"]
