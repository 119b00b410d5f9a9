"""The robust variant: joint estimate, warm-up, a planned transition, and the law at the estimate.

``robust = true`` composes four stages (docs/robust.md):

1. :class:`controller.joint.JointEstimator`: the state, ``w = k/m_c``, ``theta = 1/m_c``
   and a slowly varying acceleration ``a_i`` (and its rate ``r_i``) on each mass, from the
   sampled positions (an EKF); ``w`` and ``theta`` are held from ``t0 + learn`` on, and from
   then the filter is its steady gain, folded with the maps, the surface and the equivalent
   control into one fixed matrix (eq. (R5)); the ``a_i`` keep being estimated.
2. Warm-up: over ``[t0, t0 + warmup)`` the input holds the model's equilibrium input of
   ``F*(t0)``, eq. (14), while the estimator converges: no input is spent on identification.
3. :func:`controller.transition.plan_transition`: at ``t0 + warmup`` the reference becomes
   ``F* + epsilon``, which starts at the estimated flat state and joins ``F*`` with the
   smallest input peak. With an actuator bound (``bounds``), the moves of ``F*`` and the
   transition are stretched in time by the smallest factor for which the planned input stays
   within the bound less a margin for the feedback (eq. (R6)).
4. The maps (15)-(21) at the estimate (:class:`controller.adaptive.AdaptiveFlatness`, with
   ``g + a_i`` as each mass's acceleration), the surface (24) and the equivalent-control law
   (:class:`controller.smc.EquivalentControlLaw`) with the switching gain and layer scaled by
   ``(w_hat / w_0)^N`` (eq. (R2)).
"""
from __future__ import annotations

import math

import numpy as np

from .adaptive import AdaptiveFlatness
from .estimators import positions
from .joint import JointEstimator, observer_matrix
from .onset import GAIN, SLOW_LEVEL, SLOW_TIME, SineFrequency, SineOnsetTest
from .flatness import FlatnessModel
from .interface import Pipeline
from .ordered import ordered_view
from .robust_plan import MAX_ROOT_SCALE, SATURATED, BACK_OFF_EVERY, OVER, PlannedReference, planning_grid
from .pipeline import at_estimate
from .smc import SlidingSurface

#: docs/robust.md, section 1: the frequency of a sine corrected at its onset is identified these times after the
#: onset [s]; the band is tuned to it if it explains the data by RETUNE_GAIN more than the configured band's
#: (l of eq. (onset)), unless within RETUNE_TOLERANCE (of Omega_0) of the band's frequency then
IDENTIFY_AFTER, RETUNE_GAIN, RETUNE_TOLERANCE = (1.5, 2.5, 4.0), 25.0, 1e-3
#: onsets tried: the test's, and every ONSET_STEP s from LOOK_BACK s before it; the record keeps RECORD s of samples
LOOK_BACK, ONSET_STEP, RECORD = 1.5, 0.05, 3.0
#: after a slow event (a slow sine's bias in the innovations, controller.onset): a look waits up to SLOW_WAIT s past
#: its time for the bias (which swings with the sine) before the next is due, and the first correction is blended in
#: with the time constant SLOW_BLEND [s] (the sine has lagged for seconds; at onset.BLEND, 50 ms, a sine from 7 s
#: corrected at 8.7 s rang in the input through the window of TV(u) late)
SLOW_WAIT, SLOW_BLEND = 1.0, 0.25
#: a track copies the record's rows when the oldest it has not is this many of the test's calls from being overwritten
KEEP_MARGIN = 5


__all__ = ["RobustPipeline"]


class _Track:
    """What the frequency of a sine corrected at its onset is identified from: from the sample ``start`` on (its
    estimate ``x0``), the positions and inputs (the samples up to ``kept``; those not yet filtered), the filter's
    innovations and its estimate ``x`` after those filtered; the onsets to try (samples after ``start``), the
    samples to identify it at, and the frequency last found. ``slow``: opened by a slow event of the onset test,
    not by its correction: the estimate is not corrected yet, and a look finds a sine only if it explains the data
    better than H0 at one onset or two (:meth:`controller.onset.SineFrequency.identify`)."""

    def __init__(self, start: int, x0: np.ndarray, onsets: list, due: list, slow: bool = False):
        self.x, self.onsets, self.due, self.slow = np.array(x0), onsets, due, slow
        self.ys, self.us, self.kept, self.near = [], [], start - 1, None
        self.white = []  # the innovations of the configured band's filter up to the samples kept so far


class RobustPipeline(PlannedReference, Pipeline):
    """``robust = true``: the stages in turn (see the module docstring).

    After the warm-up, with ``F_r = F* + epsilon`` and the estimate
    ``(y, v, w, theta, a, r)`` of :class:`controller.joint.JointEstimator`,

    .. math::

        \\hat F = \\mathcal F(\\hat w, \\hat y, \\hat v, g \\mathbf 1 + \\hat a, \\hat r), \\qquad
        \\hat\\sigma = c \\cdot (\\hat F - F_r), \\qquad
        \\hat u_{eq} = \\frac{1}{\\hat b}\\Big(F_r^{(2N)} + \\dot c \\cdot (F_r - \\hat F) - \\hat\\delta\\Big),
        \\tag{R1}

    eqs. (15)-(21) and (24), :func:`controller.smc.equivalent_control_combination`, with
    ``hat b = w^(N-1) theta`` and ``hat delta`` of eq. (21) at the estimate. The law is

    .. math::

        u = \\hat u_{eq} - \\frac{s W_r}{\\hat b} \\operatorname{sat}\\Big(\\frac{\\hat\\sigma}{s \\mu_r}\\Big)
            - \\frac{\\lambda_r}{\\hat b} \\hat\\sigma, \\qquad s = \\Big(\\frac{\\hat w}{w_0}\\Big)^N,
        \\tag{R2}

    the equivalent-control law called as ``law(sigma / s, u_eq, b / s)``. Once ``w`` and
    ``theta`` are held, every stage before the law is affine in ``x = [y, v, a, r]``, the
    sample and the held input, so that with the steady filter ``M`` of eq. (J5)

    .. math::

        \\begin{pmatrix} \\hat x_n \\\\ \\hat\\sigma_n - r^\\sigma_n \\\\ \\hat b\\, \\hat u_{eq,n} - r^u_n \\\\
        \\hat b\\, u_{r,n} - r^f_n \\end{pmatrix} = \\begin{pmatrix} I \\\\ \\Lambda \\end{pmatrix} M
        \\begin{pmatrix} \\hat x_{n-1} \\\\ y_n \\\\ u_{n-1} \\\\ 1 \\end{pmatrix},
        \\tag{R5}

    one product a step, with ``r^sigma, r^u, r^f`` the planned reference's parts, computed once.

    Parameters
    ----------
    estimator : JointEstimator
    maps : AdaptiveFlatness
    surface : SlidingSurface
    law : controller.smc.EquivalentControlLaw
    reference : ndarray, shape (steps + 1, 2N + 1)
        The rows of ``F*, ..., F*^(2N)`` the caller steps through; the plan is made on the longer
        grid of :func:`controller.robust_plan.planning_grid` (:attr:`reference`).
    u_hold : float
        The input of the warm-up.
    warmup_steps, learn_steps, settle_steps, transition_steps : int
        ``warmup / h``, ``learn / h``, ``settle / h`` and ``transition / h``.
    gain_exponent : float or (float, float)
        ``q`` of eq. (R3), or the pair of ``q`` where ``b_hat >= b_0`` and where ``b_hat < b_0``.
    input_filter : float
        The corner ``omega_u`` of eq. (R4).
    input_delay : int
        Steps from the output to the plant's input (:class:`controller.interface.Pipeline`).
    bounds : (float, float)
        The actuator's ``u_max`` [N] and ``du_max`` [N/s] (``inf``: none), eq. (R6).
    t0 : float
        The time of the reference's first row.
    moves : sequence of (t_start, t_end, F_from, F_to), optional
        The reference's rest-to-rest moves (a :class:`controller.Schedule`'s segments), so that the
        plan does not depend on how many rows ``reference`` has; by default found from its rows.
    root_scale_max : float
        The cap ``lambda_max`` of eq. (R3).
    onset_test : bool
        With the band model, correct the estimate once a sine's onset is recognised in the steady
        filter's innovations (:class:`controller.onset.SineOnsetTest`, docs/robust.md, section 1).
    """

    def __init__(self, estimator: JointEstimator, maps: AdaptiveFlatness, surface: SlidingSurface, law,
                 reference: np.ndarray, u_hold: float, warmup_steps: int, learn_steps: int, settle_steps: int,
                 transition_steps: int, gain_exponent=0.0, input_filter: float = math.inf,
                 input_delay: int = 0, bounds: tuple = (math.inf, math.inf), t0: float = 0.0, moves=None,
                 root_scale_max: float = MAX_ROOT_SCALE, onset_test: bool = True):
        super().__init__(input_delay)
        self.estimator, self.maps, self.law = estimator, maps, law
        self.law0 = law
        self.n = maps.n
        self.moves, self.reference = planning_grid(reference, moves, t0, estimator.h, warmup_steps, transition_steps)
        self.planned = self.reference
        self.u_hold = float(u_hold)
        self.warmup_steps, self.learn_steps = warmup_steps, learn_steps
        self.settle_steps, self.transition_steps = settle_steps, transition_steps
        self.surface0 = surface
        # the maps take the force's derivatives beyond its rate (a force model beyond K = 2, or a band)
        self._forced = estimator.band is not None
        # q of eq. (R3) where b_hat >= b_0 and where b_hat < b_0 (one number: both), and the cap on lambda
        pair = gain_exponent if isinstance(gain_exponent, tuple) else (gain_exponent, gain_exponent)
        self.gain_exponent = (float(pair[0]), float(pair[1]))
        self.root_scale_max = float(root_scale_max)
        # alpha of eq. (R4) for the corner omega_u (1: no smoothing)
        self.smoothing = 1.0 - math.exp(-input_filter * estimator.h)
        self.w0 = estimator.w0
        self.b0 = maps.input_gain(estimator.w0, estimator.theta0)
        self.bounds = (float(bounds[0]), float(bounds[1]))
        self._bounded = self.bounds[0] < math.inf
        self.t0 = float(t0)
        self._use_surface(surface)
        self.plan = None  # (first sample, epsilon on the samples of the transition), once planned
        self.stretch, self.planned_peak, self.feasible = 1.0, None, True
        self.back_offs, self.surface_scale, self._saturated, self._backed_off = 0, 1.0, 0, -SATURATED
        self.u_prev = self._u_ref_prev = 0.0
        self._fold = None
        # docs/robust.md, section 1: with the band model, a sine's onset is corrected once recognised
        self.onset_test = bool(onset_test)
        self._onset, self.onset_times = None, []
        self._frequency, self._track, self.retunes = None, None, []
        self._shape = (self.n,)

    @property
    def sine_onsets(self) -> int:
        """How many times the onset test (docs/robust.md, section 1) corrected the estimate."""
        return len(self.onset_times)

    def _use_surface(self, surface: SlidingSurface) -> None:
        """The combinations of sigma (24) and u_eq (without delta and b) on ``surface``, and their reference parts."""
        self.surface = surface
        sigma, u_eq, self._sigma_ref, self._ueq_ref = at_estimate(surface, self.n, self.planned)
        self._sigma_on_F, self._ueq_on_F = sigma.on_F.tolist(), u_eq.on_F.tolist()

    def reset(self, y0, u0: float = 0.0) -> None:
        """Back to the prior of the estimator and the configured surface, law and reference; planned again."""
        self.u_prev = self._u_ref_prev = float(u0)  # u_r of eq. (R4) at the last sample
        self._start_pending(u0)
        self.estimator.reset(y0, self.u_prev)
        self.plan, self._fold, self._onset, self.onset_times = None, None, None, []
        self._frequency, self._track, self.retunes = None, None, []
        self.stretch, self.planned_peak, self.feasible = 1.0, None, True
        self.back_offs, self.surface_scale, self._saturated, self._backed_off = 0, 1.0, 0, -SATURATED
        self.law = self.law0
        if self.surface is not self.surface0 or self.planned is not self.reference:
            self.planned = self.reference
            self._use_surface(self.surface0)

    @property
    def v_hat(self) -> list:
        """The velocities of the joint estimate at the last sample."""
        self._sync()
        return self.estimator.z[self.n:2 * self.n].tolist()

    def _sync(self) -> None:
        """After the hold, the estimate lives in the fold's vector: copy it into the estimator's ``z``."""
        if self._fold is not None:
            self.estimator.z[self.estimator.reduced] = self._w[:self._m]

    def _flat_state(self, z) -> tuple[list, list, float, float, list]:
        """``F_hat .. F_hat^(2N-1)``, each mass's acceleration ``g + a``, ``w``, ``b`` and the force's higher
        derivatives (:meth:`_maps_at`) at the estimate ``z``."""
        n = self.n
        w, theta = float(z[2 * n]), float(z[2 * n + 1])
        F, accel, higher = self._maps_at(w, z[:n], z[n:2 * n], z[2 * n + 2:])
        return F, accel, w, self.maps.input_gain(w, theta), higher

    def _maps_at(self, w: float, y, v, force) -> tuple[list, list, list]:
        """``F .. F^(2N-1)``, each mass's ``g + a`` and the force's derivatives from the second on (lists; empty
        for the model ``K = 2`` without a band, whose maps take them as zero), from ``force = [a, ..., a^(K-1)]``."""
        # the band part is zero until the hold (controller.joint): the maps without it are the same, and cheaper
        forced = self._forced and self.estimator.held
        A = self.estimator.forcing(force, 2 * self.n - 1 if forced else 2)
        accel = (self.maps.g + A[0]).tolist()
        higher = [a.tolist() for a in A[2:]] if forced else []
        return self.maps.derivatives(w, y.tolist(), v.tolist(), accel, A[1].tolist(), higher), accel, higher

    def _feedforward(self, n: int, w: float, b: float, accel, higher=()) -> float:
        """The flat feedforward of ``F_r`` at the estimate, eq. (21): ``(F_r^(2N) - delta(F_r)) / b``."""
        row = self.planned[n]
        return (float(row[2 * self.n]) - self.maps.delta(w, row[0:2 * self.n:2].tolist(), accel, higher)) / b

    def _build_fold(self, retuned: bool = False) -> None:
        """Eq. (R5): the steady filter (J5) with the maps, sigma, u_eq and the feedforward, at the held estimate
        (``retuned``: the band's frequency changed since the fold was built, :meth:`_identify`).

        With the band model and the onset test, ``N`` more rows give the innovations ``y_n - C x_n^-`` that
        :class:`controller.onset.SineOnsetTest` reads.
        """
        est, n, maps = self.estimator, self.n, self.maps
        Ad, Bd, Gd, K, P_pred = est.steady_filter()
        M = observer_matrix(Ad, Bd, Gd, K)
        m = self._m = len(est.reduced)
        w, theta = est.w, est.theta
        b = maps.input_gain(w, theta)

        def outputs(x):
            F, accel, higher = self._maps_at(w, x[:n], x[n:2 * n], x[2 * n:])
            sigma = sum(c * f for c, f in zip(self._sigma_on_F, F))
            ueq = sum(c * f for c, f in zip(self._ueq_on_F, F)) - maps.delta(w, F[0::2], accel, higher)
            ff = -maps.delta(w, [0.0] * n, accel, higher)
            return np.array([sigma, ueq, ff])

        base = outputs(np.zeros(m))
        lin = np.column_stack([outputs(np.eye(m)[i]) - base for i in range(m)])
        onset = self.onset_test and est.band is not None
        slots = m + max(n, 3)
        width = slots + (n if onset else 0) + 2
        S = np.zeros((width, width))
        S[:m, :m], S[:m, m:m + n] = M[:, :m], M[:, m:m + n]
        S[:m, width - 2], S[:m, width - 1] = M[:, m + n], M[:, m + n + 1]
        S[m:m + 3] = lin @ S[:m]
        S[m:m + 3, width - 1] += base
        if onset:
            # the innovation y_n - C (A_d x_(n-1) + B_d u_(n-1) + G_d) of the sample
            self._nu_slots = slice(slots, slots + n)
            S[self._nu_slots, :m], S[self._nu_slots, m:m + n] = -Ad[:n], np.eye(n)
            S[self._nu_slots, width - 2], S[self._nu_slots, width - 1] = -Bd[:n], -Gd[:n]
            # a back-off (eq. (R7)) rebuilds the fold on the same filter: the test goes on; a retune gives the band
            # a new filter, and a new test on the same record
            if self._onset is None or retuned:
                self._onset = SineOnsetTest(Ad, K, P_pred, est.r, n, est.band[0], est.h,
                                            record=(width, self._nu_slots), rows=self._onset.rows if retuned else None,
                                            length=int(round(RECORD / est.h)))
                if not retuned:  # the frequency is identified through the filter of the configured band, throughout
                    self._frequency = SineFrequency(Ad, Bd, Gd, K, P_pred, est.r, n, est.band[0], est.transition,
                                                    est.h)
                    self._ring, self._row = list(self._onset.rows), 0
                    self._ring_rows = len(self._ring)
                # samples until the test reads the record next (a back-off's rebuild goes on counting)
                self._block = self._due = self._onset.every
        else:
            # each sample's state is written into the next of these rows (with the onset test, the test's record)
            self._ring, self._row, self._ring_rows = [np.zeros(width), np.zeros(width)], 0, 2
            self._due = -1  # no test: counts down forever
        S[-1, -1] = 1.0
        self._S = ordered_view(S)
        # once the fold runs, its state is the record's newest row: it goes on there (the next sample's positions
        # and input are written into it, as every row's; the product reads no other slot of it)
        self._w = np.zeros(width) if self._fold is None else self._w
        self._w[:m] = est.z[est.reduced]
        self._w[width - 2], self._w[-1] = self.u_prev, 1.0
        self._u_slot, self._y_slots = width - 2, slice(m, m + n)
        self._reference_parts()
        self._inv_b, scale = 1.0 / b, (w / self.w0) ** n
        self._inv_scale, self._b_scaled = 1.0 / scale, b / scale
        self._fold = True

    def _reference_parts(self) -> None:
        """The planned reference's parts ``r^sigma, r^u, r^f`` of eq. (R5), as lists (rows from now on are read)."""
        rows, n, w = self.planned, self.n, self.estimator.w
        ff_ref = (rows[:, 2 * n] - self.maps.delta(w, [rows[:, 2 * j] for j in range(n)], [0.0] * n)).tolist()
        self._refs = list(zip(np.asarray(self._sigma_ref).tolist(), np.asarray(self._ueq_ref).tolist(), ff_ref))

    def _fast_step(self, n: int, y) -> tuple[float, float]:
        """Eq. (R5) and the law: the step once ``w`` and ``theta`` are held."""
        w = self._w
        w[self._y_slots] = y
        if self._pending is not None:
            w[self._u_slot] = self._held()
        row = self._row
        w = self._w = np.matmul(self._S, w, out=self._ring[row])
        row += 1
        self._row = row = row if row < self._ring_rows else 0
        due = self._due - 1
        if due:
            self._due = due
        else:
            self._onset_block(n, row, w)
        m = self._m
        sigma_ref, ueq_ref, ff_ref = self._refs[n]
        sigma = w.item(m) + sigma_ref
        inv_b = self._inv_b
        u_eq = (w.item(m + 1) + ueq_ref) * inv_b
        u = self.law(sigma * self._inv_scale, u_eq, self._b_scaled)
        # eq. (R4)
        u = self._smooth(u, (w.item(m + 2) + ff_ref) * inv_b)
        w[self._u_slot] = u
        self.u_prev = u
        if self._bounded:
            u_max = self.bounds[0]
            self._saturated = self._saturated + 1 if abs(u) > OVER * u_max else 0
            if self._saturated == SATURATED and (n - self._backed_off) * self.estimator.h >= BACK_OFF_EVERY:
                self._back_off()  # eq. (R7)
                self._backed_off = n
        return u, sigma

    def _onset_block(self, n: int, row: int, w: np.ndarray) -> None:
        """docs/robust.md, section 1: the onset test's samples since the last call, the newest in the row before
        ``row``; a correction once a sine is recognised, blended over a few samples (called at each one then); and
        the sine's frequency, IDENTIFY_AFTER s after its onset or after a slow event (a bias in the innovations that
        no correction explained: a slow sine's, looked for then while the bias lasts)."""
        onset, track = self._onset, self._track
        fired, slow = onset.fired, onset.slow_events
        part = onset.samples(row, self._block)
        self._block = self._due = 1 if onset.blending else onset.every
        if part is not None:
            w[:self._m] += part
            if onset.fired > fired:
                self.onset_times.append(self.t0 + n * self.estimator.h)
                if track is None or track.slow:
                    onset_at = n - onset.onset_back
                    track = self._open_track(n, row, onset_at, onset_at)
        if onset.slow_events > slow and track is None and not onset.blending:
            # the frequency is looked for first at an onset half the bias's averaging time before the event
            track = self._open_track(n, row, n, n - int(round(0.5 * SLOW_TIME / self.estimator.h)), slow=True)
        if track is None:
            return
        if n < track.due[0] or (track.slow and onset.bias <= SLOW_LEVEL):
            if n >= track.due[0]:
                # a slow event's bias is gone (a step's or a ramp's start, which the filter absorbed): the look waits
                # for it until the next one is due (after the last, SLOW_WAIT s), then is dropped
                due = track.due[1] if len(track.due) > 1 else track.due[0] + int(round(SLOW_WAIT / self.estimator.h))
                if n >= due:
                    track.due.pop(0)
                    if not track.due:
                        self._track = None
                        return
            # the record's rows are kept before the ring overwrites them (KEEP_MARGIN calls ahead), not at each call
            if n - track.kept >= self._ring_rows - KEEP_MARGIN * onset.every:
                self._keep(track, n, row)
            return
        self._keep(track, n, row)
        self._identify(n, track)

    def _open_track(self, n: int, row: int, onset_at: int, first: int, slow: bool = False) -> "_Track":
        """A :class:`_Track` at sample ``n`` for a sine whose onset is ``onset_at`` (its looks IDENTIFY_AFTER s after
        it): onsets every ONSET_STEP s from LOOK_BACK s before it (within the record, after the hold), ``first``
        tried first."""
        h = self.estimator.h
        start = max(onset_at - int(round(LOOK_BACK / h)), n - self._ring_rows + 1, self.learn_steps + 1)
        onsets = [max(first - start, 0)] + list(range(0, onset_at - start, int(round(ONSET_STEP / h))))
        self._track = _Track(start, self._ring[(row - 1 - (n - start)) % self._ring_rows][:self._m], onsets,
                             [onset_at + int(round(after / h)) for after in IDENTIFY_AFTER], slow=slow)
        return self._track

    def _keep(self, track: "_Track", n: int, row: int) -> None:
        """The positions and inputs of the samples the record completed since the last call, into ``track``: the
        row of a sample ``k`` holds ``y_(k+1)`` and the input held after ``k`` once the next sample is in."""
        first, last = track.kept + 1, n - 1
        if last < first:
            return
        rows = self._onset.rows[np.arange(row - 1 - (n - first), row - 1 - (n - last) + 1) % self._ring_rows]
        track.ys.append(rows[:, self._y_slots].copy())
        track.us.append(rows[:, self._u_slot].copy())
        track.kept = last

    def _filtered(self, track: "_Track") -> tuple[np.ndarray, np.ndarray]:
        """The innovations of the configured band's filter since the track's start and its estimate now, run on over
        the samples kept since the last time."""
        if track.ys:
            white, track.x = self._frequency.innovations(track.x, np.concatenate(track.ys), np.concatenate(track.us))
            track.white.append(white)
            track.ys, track.us = [], []
        return np.concatenate(track.white), track.x

    def _identify(self, n: int, track: "_Track") -> None:
        """docs/robust.md, section 1: the frequency of the sine whose onset was corrected, from the positions since
        (:class:`controller.onset.SineFrequency`); if it is not the band's, the band is tuned to it and the
        estimate's error blended out as the onset test's correction is. After a slow event, the sine is first
        recognised (it explains the data by GAIN more than H0 does at one onset or two), and the estimate
        corrected: as the band's sine if the frequency is the band's, else retuned as above."""
        track.due.pop(0)
        if not track.due:
            self._track = None
        est = self.estimator
        omega, state, onset, gain = self._frequency.identify(*self._filtered(track), track.onsets, track.near,
                                                             against_steps=track.slow)
        track.near, track.onsets = omega, [onset]  # the onset found: the later looks keep it
        same = abs(omega - est.band[0]) <= RETUNE_TOLERANCE * self._frequency.omega0
        slow = track.slow
        if slow:
            if gain <= GAIN:
                track.near = None  # no sine (yet): the next look tries every frequency again, at this onset
                return
            track.slow = False
            self.onset_times.append(self.t0 + n * est.h)
        elif gain <= RETUNE_GAIN or same:
            return  # the configured band's frequency explains it as well, or the band has this one already
        change = state - self._w[:self._m]
        if not same:
            self._sync()
            est.retune(omega)
            self._build_fold(retuned=True)
            self.retunes.append((self.t0 + n * est.h, omega / (2.0 * math.pi)))
        self._onset.correct(change, SLOW_BLEND if slow else None)
        self._block = self._due = 1

    def _root_scale(self, b: float) -> float:
        """Eq. (R3): the factor ``lambda = min((b / b_0)^q, lambda_max)`` on the surface's roots at the estimated
        input gain ``b``; ``q`` is the first exponent where ``b >= b_0`` (a light or stiff cable), else the second."""
        q = self.gain_exponent[0] if b >= self.b0 else self.gain_exponent[1]
        return min((b / self.b0) ** q, self.root_scale_max)

    def _smooth(self, u_law: float, u_ref: float) -> float:
        """Eq. (R4): the part of ``u_law`` beyond the planned feedforward ``u_ref``, smoothed from the one last held."""
        held = self.u_prev - self._u_ref_prev
        self._u_ref_prev = u_ref
        return u_ref + held + self.smoothing * (u_law - u_ref - held)

    def applied(self, u_act: float) -> None:
        """The input held after the last step was ``u_act`` (an actuator limited the command)."""
        self.u_prev = u_act
        if self._fold is not None:
            self._w[self._u_slot] = u_act

    def step(self, n: int, y) -> tuple[float, float]:
        """``(u_n, sigma_n)`` from the positions ``y`` measured at ``t_n``."""
        if self._fold is not None:
            # the master's row of N positions as it is (the fold copies it into its state), anything else as positions()
            return self._fast_step(n, y if type(y) is np.ndarray and y.shape == self._shape and y.dtype.kind == "f"
                                   else positions(y, self.n))
        y = positions(y, self.n)
        est = self.estimator
        z = est.update(y, self._held())
        if n == self.warmup_steps and self.plan is None:
            self._plan(n, z)
        F, accel, w, b, higher = self._flat_state(z)
        sigma = self._sigma_ref[n]
        for a, x in zip(self._sigma_on_F, F):
            sigma += a * x
        if n < self.warmup_steps:
            u = self._u_ref_prev = self.u_hold
        else:
            u_eq = self._ueq_ref[n] - self.maps.delta(w, F[0::2], accel, higher)
            for a, x in zip(self._ueq_on_F, F):
                u_eq += a * x
            # eq. (R2): the law with its switching gain and layer scaled by s = (w / w_0)^N
            scale = (w / self.w0) ** self.n
            u = self.law(sigma / scale, u_eq / b, b / scale)
            # eq. (R4): the part of u beyond the planned feedforward, smoothed from the one last held
            u_ref = self._feedforward(n, w, b, accel, higher)
            u = self._smooth(u, u_ref)
        self.u_prev = u
        if n == self.learn_steps:
            est.hold_parameters()
            if n >= self.warmup_steps:
                self._build_fold()
        return u, sigma

    def info(self) -> dict:
        """The variant's settings and its estimates at the last sample, for ``metrics.json``."""
        est = self.estimator
        self._sync()
        return {
            "robust": True,
            "robust_noise": est.noise_std,
            "robust_bandwidth": est.bandwidth,
            "robust_force_band": 0.0 if est.band is None else est.configured_band[0] / (2 * math.pi),
            "robust_band_bandwidth": None if est.band is None else est.configured_band[1],
            "warmup": self.warmup_steps * est.h,
            "learn": self.learn_steps * est.h,
            "transition": self.transition_steps * est.h,
            "settle": self.settle_steps * est.h,
            "u_hold": self.u_hold,
            "k_over_m_c_estimate": est.w,
            "m_c_estimate": 1.0 / est.theta,
            "force_estimate": est.forces.tolist(),
            "force_rate_estimate": est.force_rates.tolist(),
            "stretch": self.stretch,
            "planned_peak_u": self.planned_peak,
            "plan_within_bounds": self.feasible,
            "back_offs": self.back_offs,
            "surface_scale": self.surface_scale,
            "sine_onsets": self.sine_onsets,
            "sine_onset_times": list(self.onset_times),
            "band_retuned": [[t, f] for t, f in self.retunes],
        }


def robust_pipeline(config, model, h: float, surface: SlidingSurface, law, reference: np.ndarray,
                    bounds: tuple = (math.inf, math.inf), t0: float = 0.0, schedule=None) -> RobustPipeline:
    """The stages of ``robust = true`` from :class:`controller.config.ControllerConfig` (times in steps of ``h``).

    ``schedule``: the :class:`controller.Schedule` of ``reference`` (its moves are planned on), or ``None``.
    """
    noise = config.robust_noise if config.robust_noise is not None else 0.0
    band = (2 * math.pi * config.robust_force_band, config.robust_band_bandwidth) if config.robust_force_band else None
    estimator = JointEstimator(model, h, noise, config.robust_bandwidth, band=band)
    # eq. (14): the model's equilibrium input for F*(t0), held over the warm-up
    u_hold = FlatnessModel(model).equilibrium(float(reference[0, 0]))[1]

    def steps(seconds: float) -> int:
        return int(round(seconds / h))

    return RobustPipeline(estimator, AdaptiveFlatness(model.n, model.g), surface, law, reference, u_hold,
                          steps(config.warmup), steps(config.learn), steps(config.settle), steps(config.transition),
                          (config.robust_gain_exponent, config.robust_gain_exponent if config.robust_gain_exponent_low is None
                           else config.robust_gain_exponent_low), config.robust_input_filter, config.input_delay or 0,
                          bounds, t0, None if schedule is None else
                          [(s.t_start, s.t_end, s.F_from, s.F_to) for s in schedule.segments], config.robust_root_scale_max,
                          config.robust_onset_test)
