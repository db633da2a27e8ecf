"""Replay measured voltages through candidate MJCFs, in segments, batched through ``mujoco.rollout``.

Open loop, the servo is an integrator: a replay of a long log drifts on any model error (a stick-slip event of
Coulomb friction shifts the angle for good), so each measured run is cut into segments of ``segment_s``
(multiple shooting). Each segment starts at the measured angle with the velocity estimated from the samples
around its start (or the logged ``omega``), the load centred in the gear play, or where in the play and how fast
:meth:`Replay.place_start` put it. Its residual is the predicted minus the measured angle at the measured
instants, with two nuisances projected out (least squares, per segment): a constant, because with nothing pulling
the shaft to a position the dynamics do not depend on where it is (the offset is exact to remove), and the
response to an error of the initial velocity, tau (1 - exp(-t/tau)) with the start model's time constant (the
velocity estimated from encoder counts is the least certain number of a segment's start; this makes the fit
insensitive to it to first order).

The input is the measured voltage held from sample to sample (zero-order hold), shifted by the candidate
input delay, and over each physics step a voltage with the held voltage's impulse and first moment there
(:meth:`Replay.controls`; continuous in the delay, so the delay is fitted as a real number).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from rcbf.backends.mujoco.config import MESH_JOINT
from rcbf.calibration.measured import MeasuredRun
from rcbf.calibration.params import apply_values, load_spec

# Half-width of the window of samples whose quadratic fit gives a segment's initial velocity, s. It spans
# several encoder counts at moderate speed and is shorter than the servo's time constant (~27 ms).
VELOCITY_WINDOW_S = 0.01
# Residuals start this long after a segment's start: the state of what the encoder cannot see (the gear mesh
# within its play) is unknown there, and settles within a few time constants.
BURN_IN_S = 0.05
# Lead-in of each segment's simulation when the model has gear play (see make_segments): a few reversals of the
# load's acceleration, each of which puts the load against one side of the play.
LEAD_IN_S = 0.2
# The reproducibility screen (Replay.screen): a relative change this small in one parameter moves a smooth
# replay by ~1e-10 rad; a segment it moves by more than CHAOS_TOL_RAD is chaotic (gear rattle).
CHAOS_PROBE_REL = 1e-8
CHAOS_TOL_RAD = 1e-6
# Where in the gear play each segment's load starts (Replay.place_start): these fractions of the half-gap are tried
# (-1 and 1: against either flank).
MESH_START_FRACTIONS = (-1.0, -0.5, 0.0, 0.5, 1.0)
# A segment that starts with the encoder's count constant over the velocity window (t0 +- VELOCITY_WINDOW_S) has
# its initial speed estimated as 0, but the load may creep at up to q / (2 VELOCITY_WINDOW_S) unseen (q: one
# count). With play that speed decides where the load meets a tooth, which the linear nuisance cannot take out:
# Replay.place_start tries this many speeds evenly over that range (odd: 0 is one of them).
UNSEEN_SPEEDS = 5
# Starts are rolled out in batches of at most this many segments (the rollout keeps every step's state).
ROLLOUT_BATCH = 80


@dataclass(frozen=True)
class Segment:
    """One replayed piece of a measured run: samples i0..i1 of run ``run``."""

    run: int
    i0: int
    i1: int
    t0: float
    n_step: int  # physics steps that reach the segment's last sample
    theta0: float
    omega0: float
    t_rel: np.ndarray  # times of samples i0+1..i1 from t0, s
    theta: np.ndarray  # measured angle at those samples, rad
    unseen_speed: float = 0.0  # rad/s the load may move at t0 unseen by the encoder (count constant around t0)


def _window(t: np.ndarray, i: int, window_s: float) -> tuple[int, int]:
    """The slice lo:hi of the samples within t[i] +- window_s."""
    return int(np.searchsorted(t, t[i] - window_s, "left")), int(np.searchsorted(t, t[i] + window_s, "right"))


def estimate_velocity(run: MeasuredRun, i: int, window_s: float = VELOCITY_WINDOW_S) -> float:
    """The velocity at sample ``i`` in rad/s: the logged omega, else the slope of a local quadratic fit."""
    if run.omega is not None:
        return float(run.omega[i])
    t = run.t
    lo, hi = _window(t, i, window_s)
    if hi - lo < 3:
        lo, hi = max(0, i - 1), min(len(t), i + 2)
    x = t[lo:hi] - t[i]
    coef = np.polyfit(x, run.theta[lo:hi], 2 if hi - lo >= 4 else 1)
    return float(coef[-2])


def make_segments(runs: Sequence[MeasuredRun], segment_s: float, physics_dt_s: float,
                  lead_s: float = 0.0) -> list[Segment]:
    """Cut every run into segments of about ``segment_s`` (the last one of a run takes the remainder).

    Each segment's residual samples follow one another without overlap; its simulation starts ``lead_s``
    earlier where the run has samples there (a lead-in: what the encoder cannot see, the load's place in the
    gear play, is settled by the dynamics before the residual counts), else BURN_IN_S of its samples are left
    out instead.
    """
    segs = []
    for r, run in enumerate(runs):
        t = run.t
        n_seg = max(1, int(round(run.duration_s / segment_s)))
        edges = np.searchsorted(t, t[0] + np.arange(n_seg) * run.duration_s / n_seg)
        edges = [*sorted(set(int(e) for e in edges)), run.n - 1]
        for i0, i1 in zip(edges[:-1], edges[1:], strict=True):
            if i1 - i0 < 2:
                continue
            i_sim = int(np.searchsorted(t, t[i0] - lead_s - 1e-12, "left")) if lead_s > 0 else i0
            t_sim = float(t[i_sim])
            first = int(np.searchsorted(t, t_sim + BURN_IN_S, "left"))
            if i0 > 0:  # sample i0 is the previous segment's last
                first = max(first, i0 + 1) if i_sim < i0 else first
            if i_sim < i0 and t[i0] - t_sim >= BURN_IN_S:
                first = i0 + 1 if i0 > 0 else first
            if first > i1:
                continue
            n_step = int(math.ceil((t[i1] - t_sim) / physics_dt_s - 1e-9))
            segs.append(Segment(r, i_sim, i1, t_sim, n_step, float(run.theta[i_sim]), estimate_velocity(run, i_sim),
                                t[first: i1 + 1] - t_sim, run.theta[first: i1 + 1].copy(),
                                unseen_speed(run, i_sim)))
    return segs


def unseen_speed(run: MeasuredRun, i: int, window_s: float = VELOCITY_WINDOW_S) -> float:
    """The speed at sample ``i`` that the encoder cannot see, rad/s: q / (2 window) when its reading is the same
    count over t_i +- window (q: one count; a slower load crosses no count edge there), else 0 (the count moves,
    the velocity fit sees the motion; or no encoder: ``quantum_rad`` 0, or a logged omega)."""
    if run.omega is not None or run.quantum_rad <= 0:
        return 0.0
    lo, hi = _window(run.t, i, window_s)
    held = np.ptp(run.theta[lo:hi]) < 0.5 * run.quantum_rad
    return run.quantum_rad / (2 * window_s) if held else 0.0


class Replay:
    """Predicted angles of the measured runs for candidate parameter values.

    Parameters
    ----------
    runs : the measured runs.
    model_path : the start MJCF.
    start : every parameter's value in the start model (:func:`rcbf.calibration.params.read_start`).
    physics_dt_s : the replay's physics timestep (RK4).
    segment_s : segment length in s.
    nthread : rollout threads.
    """

    def __init__(self, runs: Sequence[MeasuredRun], model_path: str | Path, start: Mapping[str, float],
                 physics_dt_s: float, segment_s: float, nthread: int = 2, lead_s: float = 0.0) -> None:
        self.runs, self.model_path, self.start = list(runs), str(model_path), dict(start)
        self.dt = physics_dt_s
        self.segments = make_segments(self.runs, segment_s, physics_dt_s, lead_s)
        self.n_step = max(s.n_step for s in self.segments)
        self.n_residuals = sum(s.theta.size for s in self.segments)
        self._spec = load_spec(self.model_path)  # copied for each candidate (to_xml would round it to 6 digits)
        self.tau_s = self._time_constant(self.build_model(self.start))
        self._basis = [self._nuisance_basis(s.t_rel) for s in self.segments]
        self._cum = [self._cumulative(run) for run in self.runs]
        self._pool = mj_rollout.Rollout(nthread=nthread)
        self._datas: list[mujoco.MjData] = []
        self.nthread = nthread
        self.n_rollouts = 0
        self.excluded: list[Segment] = []  # segments left out by screen()
        self.mesh_start = np.zeros(len(self.segments))  # each segment's load in the play, fraction of the half-gap
        self.speed_shift = np.zeros(len(self.segments))  # added to each segment's initial velocity (place_start)

    def screen(self, values: Mapping[str, float], probe: str = "damping") -> list[Segment]:
        """Leave out the segments whose replay is not reproducible at ``values``; return them.

        A load free inside the gear play, shaken by the gear, is an impact oscillator ("gear rattle"): chaotic.
        Measured on rcbf's backlash model under the experiment: a change of 1e-9 in the damping moves the angle
        of some segments by 1e-4 rad within 0.3 s, as much as a change of 1e-3 does. No initial state or physics
        step makes such a segment's replay follow the measurement, and its finite-difference Jacobian is noise;
        the others respond linearly (1e-9 -> 3e-12 rad). Probe: ``probe`` x (1 + CHAOS_PROBE_REL).
        """
        base = dict(values)
        bumped = {**base, probe: base[probe] * (1 + CHAOS_PROBE_REL)}
        a, b = self.predict([base, bumped])
        keep = [float(np.max(np.abs(x - y))) <= CHAOS_TOL_RAD for x, y in zip(a, b, strict=True)]
        dropped = [s for s, k in zip(self.segments, keep, strict=True) if not k]
        if dropped and len(dropped) < len(self.segments):
            self.excluded.extend(dropped)
            self.segments = [s for s, k in zip(self.segments, keep, strict=True) if k]
            self._basis = [q for q, k in zip(self._basis, keep, strict=True) if k]
            self.mesh_start = self.mesh_start[np.asarray(keep, bool)]
            self.speed_shift = self.speed_shift[np.asarray(keep, bool)]
            self.n_step = max(s.n_step for s in self.segments)
            self.n_residuals = sum(s.theta.size for s in self.segments)
        return dropped if len(dropped) < len(keep) else []  # all chaotic: kept (the residual will say)

    def place_start(self, values: Mapping[str, float]) -> int:
        """Start each segment's load where in the gear play, and (where the encoder saw no motion) how fast, its
        replay follows the measurement best at ``values``; return how many segments changed.

        The encoder sees the load, not where it sits in the play. A lead-in in which the load moves settles
        that, but a load held at rest through it (by Coulomb friction and a PD hold, as in the experiment's
        voltage steps) keeps whatever place it had: measured on 20 s (PRBS of seed 2) replayed at the true
        values at 0.1 ms, three step-phase segments came to 6.7, 6.3 and 5.6e-4 rad RMS with the load centred
        and to 4.1-4.5e-4 rad (the encoder's floor, q / sqrt(12) = 4.4e-4) from a flank. It is the state, not
        the numerics: with the true angle, simulated and replayed at the same step, the same segments miss by
        4.5-5.7e-4 rad centred and by 0 from a flank (tests/test_calibration.py).

        Nor does the encoder see a load creeping slower than one count per velocity window: its velocity
        estimate is 0 there. Measured on 20 s (PRBS of seed 4) replayed at the true values at 0.05 ms, three
        step-phase segments start at 0.047, -0.008 and 0.044 rad/s; started at 0 they came to 5.1, 8.0 and
        4.5e-4 rad at their best place, started at the true speed to 4.2, 3.9 and 4.2e-4. Such a segment
        (``Segment.unseen_speed`` > 0) is also tried at UNSEEN_SPEEDS speeds over the range the encoder cannot
        see, the best one refined by a parabola.

        Both are nuisances of the segment's start like the offset, chosen here and held while the fit steps
        (chosen inside the objective they would jump between candidates); the fit places them again when it
        has settled.
        """
        model = self.build_model(values)
        mesh = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, MESH_JOINT)
        if mesh < 0 or not model.jnt_limited[mesh] or len(self.segments) == 0:
            return 0
        ctrl = self.controls(float(values.get("delay", self.start["delay"])))
        levels = np.linspace(-1.0, 1.0, UNSEEN_SPEEDS)
        n = len(self.segments)
        current = [(j, float(self.mesh_start[j]), float(self.speed_shift[j])) for j in range(n)]
        grid = [(j, f, float(w)) for j, s in enumerate(self.segments) for f in MESH_START_FRACTIONS
                for w in (levels * s.unseen_speed if s.unseen_speed > 0 else [0.0])]
        now = self._start_costs(model, ctrl, current)
        costs = self._start_costs(model, ctrl, grid)
        best = [min(((c, f, w) for (jj, f, w), c in zip(grid, costs, strict=True) if jj == j)) for j in range(n)]
        refine = []
        for j, s in enumerate(self.segments):  # the best speed refined by the parabola through its two neighbours
            if s.unseen_speed <= 0:
                continue
            c0, f0, w0 = best[j]
            h = s.unseen_speed * (levels[1] - levels[0])
            k0 = int(np.argmin(np.abs(levels * s.unseen_speed - w0)))
            if not 0 < k0 < UNSEEN_SPEEDS - 1:
                continue
            row = [c for (jj, f, _w), c in zip(grid, costs, strict=True) if jj == j and f == f0]  # by speed
            below, above = row[k0 - 1], row[k0 + 1]
            curv = below - 2 * c0 + above
            if curv > 0:
                refine.append((j, f0, w0 + h * (below - above) / (2 * curv)))
        for (j, f, w), c in zip(refine, self._start_costs(model, ctrl, refine), strict=True):
            if c < best[j][0]:
                best[j] = (c, f, w)
        sizes = np.array([s.theta.size for s in self.segments])
        gain = np.sqrt(now / sizes) - np.sqrt(np.array([c for c, _f, _w in best]) / sizes)
        better = gain > CHAOS_TOL_RAD  # RMS: replays closer than this are the same
        self.mesh_start = np.where(better, [f for _c, f, _w in best], self.mesh_start)
        self.speed_shift = np.where(better, [w for _c, _f, w in best], self.speed_shift)
        return int(np.count_nonzero(better))

    def _start_costs(self, model: mujoco.MjModel, ctrl: np.ndarray, cands) -> np.ndarray:
        """Each candidate start's cost (its segment's residual squared) at ``model``: cands (segment, place in the
        play, added speed)."""
        paths = self._rollout([(model, j, f, w, ctrl[j]) for j, f, w in cands])
        return np.array([float(r @ r) for r in
                         (self._project(j, p - self.segments[j].theta) for (j, _f, _w), p in
                          zip(cands, paths, strict=True))])

    def close(self) -> None:
        self._pool.close()

    def __enter__(self) -> Replay:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @staticmethod
    def _cumulative(run: MeasuredRun) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Knots (t, I, Q, u) of the held voltage with a flat start (rest before t0) and a held end: I its
        integral and Q the integral of I at the knots, u the voltage held from each knot to the next."""
        t, u = run.t, run.u
        far = 1e3 * max(run.duration_s, 1.0)
        knots = np.concatenate([[t[0] - far], t, [t[-1] + far]])
        held = np.concatenate([[0.0], u, [u[-1]]])
        h = np.diff(knots)
        integral = np.concatenate([[0.0], np.cumsum(held[:-1] * h)])
        q = np.concatenate([[0.0], np.cumsum(integral[:-1] * h + held[:-1] * h**2 / 2)])
        return knots, integral, q, held

    @staticmethod
    def _time_constant(model: mujoco.MjModel) -> float:
        """Jeq / Bv of a model: its inertia for the whole drive turning together over the viscous damping."""
        from rcbf.calibration.params import lumped_of_model

        return lumped_of_model(model)[1]

    def _nuisance_basis(self, t_rel: np.ndarray) -> np.ndarray:
        """Orthonormal basis of the segment's nuisances (offset; initial-velocity response), shape (m, 2)."""
        basis = np.stack([np.ones_like(t_rel), self.tau_s * (1 - np.exp(-t_rel / self.tau_s))], axis=1)
        q, _ = np.linalg.qr(basis)
        return q

    def _project(self, j: int, e: np.ndarray) -> np.ndarray:
        q = self._basis[j]
        return e - q @ (q.T @ e)

    def controls(self, delay_s: float) -> np.ndarray:
        """The voltage over each physics step of each segment, shape (n_segments, n_step, 1).

        Each step gets the mean of the delayed held voltage over it, and then its first moment about the
        step's centre, M, is carried to the next step (M / dt^2 taken from this step's voltage, given to the
        next one's): the impulse and the first moment of the voltage over the steps are the held voltage's, as
        the MuJoCo backend applies an input delay (rcbf.backends.mujoco.backend.InputDelay). The mean alone
        spreads each edge of the held voltage over the step it falls in; measured on the linear servo's closed
        form with a delay off the 1 ms grid (5.3 and 5.55 ms), it moved the delay of least residual by +4.3 and
        +5.1 us (the moment: -0.1 us), as much as the 95 % interval of a 40 s fit.
        """
        out = np.zeros((len(self.segments), self.n_step, 1))
        dt = self.dt
        k = np.arange(-1, self.n_step + 1) * dt  # from one step before the segment: its moment carries in
        for j, s in enumerate(self.segments):
            knots, integral, q, held = self._cum[s.run]
            x = s.t0 + k - delay_s
            i = np.clip(np.searchsorted(knots, x, "right") - 1, 0, knots.size - 1)
            r = x - knots[i]
            big_i = integral[i] + held[i] * r
            big_q = q[i] + integral[i] * r + held[i] * r**2 / 2
            impulse = np.diff(big_i)
            moment = dt / 2 * (big_i[1:] + big_i[:-1]) - np.diff(big_q)  # about each step's centre
            volts = impulse / dt - moment / dt**2
            volts[1:] += moment[:-1] / dt**2
            out[j, :, 0] = volts[1:]
        return out

    def build_model(self, values: Mapping[str, float]) -> mujoco.MjModel:
        """The start model with ``values`` written in, delay left to the replay, stepped by RK4 at ``dt``."""
        spec = self._spec.copy()
        apply_values(spec, values, self.start, with_delay=False)
        model = spec.compile()
        model.opt.timestep = self.dt
        model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
        return model

    def _start_state(self, model: mujoco.MjModel, data: mujoco.MjData, j: int, fraction: float,
                     shift: float) -> np.ndarray:
        """Segment ``j``'s initial state: the measured angle and velocity (+ ``shift``), the load at ``fraction``
        of the half-gap in the play (the load's angle, shaft + mesh, is the measured one), moving with the shaft."""
        s = self.segments[j]
        shaft = model.joint("load_shaft")
        mesh = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, MESH_JOINT)
        mujoco.mj_resetData(model, data)
        data.qpos[shaft.qposadr[0]] = s.theta0
        data.qvel[shaft.dofadr[0]] = s.omega0 + shift
        if mesh >= 0:
            half_gap = float(model.jnt_range[mesh][1]) if model.jnt_limited[mesh] else 0.0
            offset = fraction * half_gap
            data.qpos[model.jnt_qposadr[mesh]] = offset
            data.qpos[shaft.qposadr[0]] = s.theta0 - offset
            data.qvel[model.jnt_dofadr[mesh]] = 0.0
        data.time = 0.0
        state = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
        mujoco.mj_getState(model, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        return state

    def _rollout(self, jobs) -> list[np.ndarray]:
        """Roll out jobs (model, segment, place in the play, added speed, controls (n_step, 1)) in batches of
        ROLLOUT_BATCH; each job's predicted angle at its segment's measured instants."""
        out: list[np.ndarray] = []
        grid = np.arange(self.n_step + 1) * self.dt
        for b in range(0, len(jobs), ROLLOUT_BATCH):
            batch = jobs[b: b + ROLLOUT_BATCH]
            model0 = batch[0][0]
            if len(self._datas) < self.nthread:
                self._datas = [mujoco.MjData(model0) for _ in range(self.nthread)]
            scratch = mujoco.MjData(model0)
            states = np.stack([self._start_state(m, scratch, j, f, w) for m, j, f, w, _c in batch])
            ctrl = np.stack([c for *_, c in batch])
            state, _ = self._pool.rollout([m for m, *_ in batch], self._datas, states, ctrl)
            shaft = model0.joint("load_shaft")
            mesh = mujoco.mj_name2id(model0, mujoco.mjtObj.mjOBJ_JOINT, MESH_JOINT)
            theta = state[:, :, 1 + int(shaft.qposadr[0])]
            if mesh >= 0:
                theta = theta + state[:, :, 1 + int(model0.jnt_qposadr[mesh])]
            for k, (_m, j, *_rest) in enumerate(batch):
                s = self.segments[j]
                path = np.concatenate([[s.theta0], theta[k, : s.n_step]])
                out.append(np.interp(s.t_rel, grid[: s.n_step + 1], path))
        return out

    def predict(self, value_sets: Sequence[Mapping[str, float]]) -> list[list[np.ndarray]]:
        """Predicted angle at each segment's measured instants, for each value set: [set][segment] -> (m,)."""
        jobs = []
        for values in value_sets:
            model = self.build_model(values)
            ctrl = self.controls(float(values.get("delay", self.start["delay"])))
            jobs += [(model, j, float(self.mesh_start[j]), float(self.speed_shift[j]), ctrl[j])
                     for j in range(len(self.segments))]
        flat = self._rollout(jobs)
        self.n_rollouts += len(value_sets)
        n = len(self.segments)
        return [flat[v * n: (v + 1) * n] for v in range(len(value_sets))]

    def residuals(self, value_sets: Sequence[Mapping[str, float]]) -> np.ndarray:
        """Residuals (predicted - measured, nuisances projected out), shape (m, len(value_sets))."""
        preds = self.predict(value_sets)
        cols = []
        for per in preds:
            parts = [self._project(j, p - s.theta) for j, (s, p) in enumerate(zip(self.segments, per, strict=True))]
            cols.append(np.concatenate(parts))
        return np.stack(cols, axis=1)

    def residual_by_segment(self, values: Mapping[str, float]) -> list[np.ndarray]:
        """The residual of each segment (nuisances projected out) for one value set."""
        per = self.predict([values])[0]
        return [self._project(j, p - s.theta) for j, (s, p) in enumerate(zip(self.segments, per, strict=True))]


__all__ = ["Replay", "Segment", "estimate_velocity", "make_segments"]
