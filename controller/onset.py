"""A sine's onset, found in the steady filter's innovations and corrected at once (docs/robust.md, section 1).

With the band model (:mod:`controller.joint`, eq. (band)) every force of the forms the variant
covers is a free response of the held model from the moment it starts: a step is a jump of
``a``, a ramp's start one of ``r``, and the onset of ``A sin(Omega_0 (t - theta))`` a jump of
``(r, a''') = A (Omega_0, -Omega_0^3)`` (of ``A cos``: ``(a, a'') = A (1, -Omega_0^2)``). The
steady filter (eq. (J5)) absorbs a step or a ramp within a few time constants of its force part,
but a sine only at the pace of its band part, which is kept slow so that noise and steps do not
excite it. So the estimate is corrected once a sine is recognised.

A jump ``delta`` of the state just after the sample ``theta`` leaves the filter an error
``e_(theta+k) = F_c^k delta``, ``F_c = (I - K C) A_d``, and the innovations
``nu_(theta+k) = C A_d F_c^(k-1) delta`` beyond their white part: a known signature for each jump
direction (Willsky and Jones's generalized likelihood ratio). With ``d_j`` the step and ramp of
each mass (hypothesis H0) and, besides, their sine and cosine onsets (H1), the innovations of
the window after ``theta`` whitened by ``S = C P^- C^T + R``, ``G_k`` the whitened signatures,

    b = sum_k G_k^T nu_k,   M = sum_k G_k^T G_k + I,   alpha = M^(-1) b,   l = b^T M^(-1) b      (onset)

(``I``: a prior of std 1 m/s^2 on each amplitude, which keeps short windows well posed). A sine
has started when H1 explains the innovations far better than H0 at the best onset,
``l_1 - l_0 > max(100, 0.05 l_0)`` (``l_0`` maximised over the onset on its own), and explains
them (the residual per innovation below twice the white level); the estimate then receives the
remaining error ``F_c^(n - theta) D alpha``, blended in over ``BLEND`` s so that the input does not
jump. A step or a ramp gives ``l_1 - l_0`` of order 10 and no correction.

The test runs only around an event: once the innovations' mean square (an exponential average
over ``STAT_TIME``) exceeds ``STAT_LEVEL`` times its white value, every ``EVERY`` s from ``SETTLE``
s after that crossing (until then a sine's start looks like a ramp's) until the crossing is
``WINDOW - LEAD`` s old, over the onsets from ``LEAD`` s before the crossing up to it. One
correction per event: the test is armed again only after ``REARM`` s of white innovations.

Within its window the test cannot tell a sine's frequency (a sine of 0.25 to 0.7 Hz fits as well as
one of ``Omega_0``). :class:`SineFrequency` finds it over a few seconds from the positions since the
onset, through the same filter; the caller (:mod:`controller.robust`) then tunes the band to it.

A slow sine (0.15-0.25 Hz) the ramp part follows closely enough that the mean square never crosses
the event's level, yet the innovations are not white: the ramp part lags one way, then the other, and
their mean over ``SLOW_TIME`` s stands 8-52 of its standard deviations off zero (0.15-0.25 Hz). That is a slow event
(:attr:`SineOnsetTest.bias` above ``SLOW_LEVEL``); the caller then looks for a sine with
:class:`SineFrequency` while the bias lasts (a step's is gone 1.5 s on), against H0 at one onset or
two (:meth:`SineFrequency.two_onsets`: a ramp that ends).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["SineOnsetTest", "SineFrequency", "directions"]

#: window of innovations the onset is looked for in [s]; onsets on a grid of GRID s, at least MIN_SPAN back
WINDOW, GRID, MIN_SPAN = 1.0, 0.005, 0.02
#: the test runs every EVERY s while the innovations' mean square (averaged over STAT_TIME s) exceeds
#: STAT_LEVEL times its white value (5 standard deviations of that average above it; at 2 slow sines did not
#: cross); onsets from LEAD s before the crossing (after QUIET s below) are tried,
#: from SETTLE s after the crossing (a sine's start is a ramp's until then) until it is WINDOW - LEAD s old
EVERY, STAT_TIME, STAT_LEVEL, LEAD, QUIET, SETTLE = 0.02, 0.05, 1.6, 0.3, 0.2, 0.25
#: the test itself runs at most every TEST_EVERY s (the mean square is followed every EVERY s)
TEST_EVERY = 0.04
#: a sine is recognised when l_1 - l_0 > max(GAIN, SHARE l_0) and the fit's residual is below FIT of the white level
GAIN, SHARE, FIT = 100.0, 0.05, 2.0
#: the correction is blended in with this time constant [s]; the test is armed again after REARM s of white innovations
BLEND, REARM = 0.05, 1.0
#: a slow event: the mean of the whitened innovations over SLOW_TIME s (followed every SLOW_EVERY s) exceeds
#: SLOW_LEVEL times its standard deviation on some mass (armed again after REARM s below)
SLOW_TIME, SLOW_EVERY, SLOW_LEVEL = 0.5, 0.1, 10.0
#: SineFrequency.two_onsets: the second onset of H0 is tried every SECOND_ONSET s
SECOND_ONSET = 0.05
#: SineFrequency: the frequencies tried first, as ratios to Omega_0, a grid of RATIO_STEP (then refined)
RATIOS, RATIO_STEP = (0.4, 1.6), 0.1


def directions(m: int, n: int, omega: float) -> np.ndarray:
    """The jumps of the band model's state (``m`` long) of a step and a ramp's start on each of the ``n`` masses
    (H0), then of the onsets of ``sin(omega t)`` and ``cos(omega t)`` on each (H1): ``m x 4n``."""
    D = np.zeros((m, 4 * n))
    for i in range(n):
        D[2 * n + i, i] = 1.0
        D[3 * n + i, n + i] = 1.0
        D[3 * n + i, 2 * n + i], D[5 * n + i, 2 * n + i] = omega, -omega ** 3
        D[2 * n + i, 3 * n + i], D[4 * n + i, 3 * n + i] = 1.0, -omega ** 2
    return D


def powers(H: np.ndarray, F: np.ndarray, X: np.ndarray, length: int) -> np.ndarray:
    """``H F^k X`` for ``k = 0 .. length - 1`` (``length x rows(H) x cols(X)``): in blocks of 32 powers,
    ``H F^(32 j + i) X = (H F^(32 j)) (F^i X)``, all of them in one product."""
    block = 32
    right = [X]
    for _ in range(block - 1):
        right.append(F @ right[-1])
    jump = np.linalg.matrix_power(F, block)
    left = [H]
    for _ in range(-(-length // block) - 1):
        left.append(left[-1] @ jump)
    rows, q = H.shape[0], X.shape[1]
    G = (np.vstack(left) @ np.hstack(right)).reshape(len(left), rows, block, q)
    return G.transpose(0, 2, 1, 3).reshape(-1, rows, q)[:length]


def _whitened(Ad: np.ndarray, K: np.ndarray, P_pred: np.ndarray, r: float, n: int) -> tuple:
    """``(C, S, W, I - K C, F_c)`` of the steady filter: ``S = C P^- C^T + R`` the innovations' covariance, ``W`` the
    inverse of its Cholesky factor (``W nu`` is white), ``F_c = (I - K C) A_d`` the filter's error dynamics."""
    m = Ad.shape[0]
    C = np.eye(n, m)
    S = C @ P_pred @ C.T + r * np.eye(n)
    correct = np.eye(m) - K @ C
    return C, S, np.linalg.inv(np.linalg.cholesky(S)), correct, correct @ Ad


class SineOnsetTest:
    """Eq. (onset) on the steady filter ``(A_d, K, P^-)`` of the band model, ``N`` masses, sampled every ``h``.

    The caller writes each sample's innovation ``y_n - C x_n^-`` into the next row of :attr:`buffer`
    (``window`` rows, used as a ring) and calls :meth:`samples` every :attr:`every` samples, and at every
    sample while :attr:`blending`: it returns the part of a correction to add to the estimate ``x_n`` now
    (an array of its length), or ``None``. :meth:`add` does both for one innovation. With
    ``record = (width, columns)`` the buffer is those columns of :attr:`rows`, ``window`` rows ``width``
    wide: the caller's own record of each sample (the fold's state, whose slots ``columns`` hold the
    innovation, :mod:`controller.robust`), written in place.
    """

    def __init__(self, Ad: np.ndarray, K: np.ndarray, P_pred: np.ndarray, r: float, n: int, omega0: float,
                 h: float, record: tuple[int, slice] | None = None, rows: np.ndarray | None = None,
                 length: int | None = None):
        m = Ad.shape[0]
        self.n, self.h = n, h
        C, S, self._whiten, _, self._Fc = _whitened(Ad, K, P_pred, r, n)
        self._white = 1.0 / np.diag(S)
        # the jump directions: a step, a ramp (H0), a sine's and a cosine's onset, on each mass
        self._D, self._q0 = directions(m, n, omega0), 2 * n
        self.onset_back = None  # of the last correction: its onset, in samples before the newest innovation
        steps = lambda seconds: max(1, int(round(seconds / h)))  # noqa: E731
        self._window, self._grid, self._min_span = steps(WINDOW), steps(GRID), steps(MIN_SPAN)
        self.every, self._lead, self._quiet, self._settle = steps(EVERY), steps(LEAD), steps(QUIET), steps(SETTLE)
        self._test_every = steps(TEST_EVERY)
        self._rearm = steps(REARM)
        self._slow_time, self._slow_every = steps(SLOW_TIME), steps(SLOW_EVERY)
        self._slow_root, self._slow_ones = math.sqrt(self._slow_time), np.ones(self._slow_time)
        self._rate = 1.0 - math.exp(-h / STAT_TIME)
        self._blend = 1.0 - math.exp(-h / BLEND)
        self._C, self._Ad, self._G_hat = C, Ad, None
        width, columns = record if record is not None else (n, slice(0, n))
        # length: rows of the record (at least the window's; the caller may keep more of its samples), or rows:
        # the record of a test before this one (its filter retuned), which goes on
        self.rows = np.zeros((max(self._window, length or 0), width)) if rows is None else rows
        self.buffer = self.rows[:, columns]
        if self.buffer.shape[1] != n or len(self.buffer) < self._window:
            raise ValueError(f"record: the columns {columns} of {len(self.rows)} rows {width} wide do not hold "
                             f"{self._window} samples of {n} innovations")
        self.fired = self.slow_events = 0
        self.reset()

    def reset(self) -> None:
        """No innovation seen, no correction pending, the test armed."""
        self.buffer[:] = 0.0
        self._i = self._count = self._due = 0
        self._stat, self._below, self._crossed, self._armed, self._tested = 1.0, self._quiet, 0, True, None
        self._pending = None
        self._slow_reset()

    def _slow_reset(self) -> None:
        """No innovation seen by the slow events, which are armed."""
        self._since_slow, self._slow_armed, self._slow_below, self.bias = 0, True, 0, 0.0

    def _slow(self) -> None:
        """Every SLOW_EVERY s: :attr:`bias`, the mean of the whitened innovations over the last SLOW_TIME s in its
        standard deviations, on the mass where it is largest; a slow event when it exceeds SLOW_LEVEL."""
        new, self._since_slow = self._since_slow, 0
        if self._count < self._slow_time:
            return
        total = self._whiten @ (self._slow_ones @ self._recent(self._slow_time))  # (a sum of the strided rows)
        self.bias = max(map(abs, total.tolist())) / self._slow_root
        if self.bias > SLOW_LEVEL:
            self._slow_below = 0
            if self._slow_armed:
                self._slow_armed = False
                self.slow_events += 1
        else:
            self._slow_below += new
            self._slow_armed = self._slow_armed or self._slow_below >= self._rearm

    @property
    def blending(self) -> bool:
        """A correction is being blended in: :meth:`samples` wants every sample until it is done."""
        return self._pending is not None

    def add(self, nu) -> np.ndarray | None:
        """The innovation of this sample; the part of a correction to add to the estimate now, or ``None``."""
        i = self._i
        self.buffer[i] = nu
        i = i + 1 if i + 1 < len(self.buffer) else 0
        self._due += 1
        if self._due < self.every and not self.blending:
            self._i = i
            return None
        k, self._due = self._due, 0
        return self.samples(i, k)

    def samples(self, i: int, k: int) -> np.ndarray | None:
        """``k`` more innovations are in :attr:`buffer`, the newest in the row before ``i``: the part of a
        correction to add to the estimate now, or ``None``."""
        self._i = i
        self._count += k
        if self._pending is not None:
            return self._blend_step()
        return self._check(k)

    def _recent(self, k: int) -> np.ndarray:
        """The last ``k`` innovations in time order."""
        i = self._i
        if k <= i:
            return self.buffer[i - k:i]
        return np.concatenate([self.buffer[i - k:], self.buffer[:i]])

    def _check(self, k: int) -> np.ndarray | None:
        """Every EVERY s (``k`` new samples): the mean square, the event's start, and the test when due."""
        last = self._recent(min(k, self._count))
        mean = float(((last * last) @ self._white).sum()) / last.size
        self._since_slow += len(last)
        if self._since_slow >= self._slow_every:
            self._slow()
        # the exponential average over STAT_TIME, advanced by EVERY samples at once
        self._stat += (1.0 - (1.0 - self._rate) ** len(last)) * (mean - self._stat)
        if self._stat <= STAT_LEVEL:
            self._below += len(last)
            if self._below >= self._rearm:
                self._armed = True
            return None
        if self._below >= self._quiet:
            self._crossed, self._tested = self._count, None
        self._below = 0
        span = self._count - self._crossed + self._lead
        if not self._armed or span > self._window:
            return None  # tested already, or an event longer than the window: its onset is out of reach
        if span < self._lead + self._settle or (self._tested is not None
                                                 and self._count - self._tested < self._test_every):
            return None
        self._tested = self._count
        found = self._test(min(self._count, span), self._count - self._crossed)
        if found is None:
            return None
        self._armed = False
        self._pending, self._pending_blend = found, self._blend
        self.fired += 1
        return self._blend_step()

    def _signatures(self) -> None:
        """The whitened signatures, their transform and the inverted M of eq. (onset): once, at the first test."""
        C, Ad, D, n = self._C, self._Ad, self._D, self.n
        q, window = D.shape[1], self._window
        # the whitened signatures G_k = W C A_d F_c^(k-1) D (k = 1..window)
        G = powers(self._whiten @ C @ Ad, self._Fc, D, window)
        # b of eq. (onset) for every onset at once is a convolution (see _test): the signatures' transform, once
        self._fft = 1 << (2 * self._window - 1).bit_length()  # no wrap-around for spans up to the window
        self._G_hat = np.ascontiguousarray(np.fft.rfft(G, n=self._fft, axis=0).transpose(1, 0, 2))  # (N, f, q)
        # M of eq. (onset) at the onsets tried (every GRID s from MIN_SPAN), inverted once
        self._spans = np.arange(self._min_span, self._window + 1, self._grid)
        # sum_(k<span) G_k^T G_k: the first span's rows, then GRID samples' at a time
        rows, first, last = G.reshape(-1, q), self._spans[0] * n, self._spans[-1] * n
        blocks = rows[first:last].reshape(len(self._spans) - 1, self._grid * n, q)
        gram = np.cumsum(np.concatenate([(rows[:first].T @ rows[:first])[None], np.swapaxes(blocks, 1, 2) @ blocks]),
                         axis=0) + np.eye(q)
        q0 = 2 * n
        self._gram_inv, self._gram0_inv = np.linalg.inv(gram), np.linalg.inv(gram[:, :q0, :q0])

    def likelihoods(self, longest: int, shortest: int = 0) -> tuple:
        """Eq. (onset) for the onsets ``shortest`` to ``longest`` samples back (on the grid):
        ``(spans, b, alpha, l_1, l_0, window)``, ``window`` the whitened innovations, oldest first.

        For the onset ``k`` samples back, ``b_k = sum_(j<k) G_j^T nu_(L-k+j)`` over the last ``L`` innovations;
        with ``y_i = nu_(L-1-i)`` (time reversed) that is ``sum_j G_j^T y_(k-1-j)``, a convolution, so every
        ``b_k`` comes from one product of transforms.
        """
        if self._G_hat is None:
            self._signatures()
        nu = self._recent(longest) @ self._whiten.T
        y_hat = np.fft.rfft(nu[::-1], n=self._fft, axis=0)
        product = self._G_hat[0] * y_hat[:, 0, None]
        for c in range(1, self.n):
            product += self._G_hat[c] * y_hat[:, c, None]
        B = np.fft.irfft(product, n=self._fft, axis=0)
        # onsets before the crossing only: the event made the innovations cross
        first = int(np.searchsorted(self._spans, shortest, side="left"))
        count = int(np.searchsorted(self._spans, longest, side="right"))
        ks = self._spans[first:count]
        b = B[ks - 1]
        alpha = (self._gram_inv[first:count] @ b[:, :, None])[:, :, 0]
        l1 = np.sum(b * alpha, axis=1)
        b0 = b[:, :self._q0]
        l0 = np.sum(b0 * (self._gram0_inv[first:count] @ b0[:, :, None])[:, :, 0], axis=1)
        return ks, b, alpha, l1, l0, nu

    def _test(self, longest: int, shortest: int = 0) -> np.ndarray | None:
        """The error a sine's onset ``shortest`` to ``longest`` samples back left in the estimate, or ``None``."""
        if longest < self._min_span:
            return None
        ks, b, alpha, l1, l0, nu = self.likelihoods(longest, shortest)
        if not len(ks):
            return None
        best = int(np.argmax(l1))
        k = int(ks[best])
        energy = np.cumsum(np.sum(nu[::-1] ** 2, axis=1))[k - 1]
        residual = (energy - l1[best]) / (k * self.n)
        if l1[best] - l0.max() <= max(GAIN, SHARE * l0.max()) or residual >= FIT:
            return None
        error = self._D @ alpha[best]
        for _ in range(k):
            error = self._Fc @ error
        self.onset_back = k
        return error

    def correct(self, error: np.ndarray, blend: float | None = None) -> None:
        """Blend the estimate's ``error`` out from the next sample, as a correction of the test's own (the caller then
        calls :meth:`samples` at every sample while :attr:`blending`), or with the time constant ``blend`` [s]."""
        self._pending = np.array(error, dtype=float)
        self._pending_blend = self._blend if blend is None else 1.0 - math.exp(-self.h / blend)

    def _blend_step(self) -> np.ndarray:
        """The part of the pending correction added at this sample; the rest follows the filter's error dynamics."""
        part = self._pending_blend * self._pending
        rest = self._Fc @ (self._pending - part)
        if np.max(np.abs(rest)) < 1e-9:
            self._pending = None
            self.buffer[:] = 0.0
            self._count, self._crossed, self._stat = 0, 0, 1.0
            self._slow_reset()
        else:
            self._pending = rest
        return part


class SineFrequency:
    """A sine's frequency from the positions since its onset, through the steady filter ``(A_d, B_d, G_d, K, P^-)``
    of the band model (docs/robust.md, section 1), and the state it left the plant in.

    The onset test cannot tell a sine's frequency within its second (a sine of 0.25 to 0.7 Hz fits as well as
    one of ``Omega_0``), but over a few seconds the frequency is sharp. The filter is run again over the
    positions and inputs since the onset ``theta`` (:meth:`innovations`: whatever corrected or retuned the
    loop's own estimate meanwhile, these are the innovations of this one filter). A sine of ``Omega`` that is not
    the band's is no free response of the filter: from the jump ``delta`` just after ``theta`` the plant's state
    moves by ``X_(k+1) = A X_k`` (``A`` one period of the model with ``Omega``, ``transition(Omega)[0]``), the
    filter's error by ``e_(k+1) = F_c e_k + (I - K C)(A - A_d) X_k`` (``e_0 = X_0 = delta``), and the
    innovations are ``nu_(k+1) = C A_d e_k + C (A - A_d) X_k``: the signatures of eq. (onset) at ``Omega``, with H0
    (a step and a ramp on each mass) and the sine's and cosine's onsets. ``l(Omega)`` of eq. (onset) is maximised
    over the frequency, and the plant's state now is the filter's estimate plus ``e_L alpha``.
    """

    def __init__(self, Ad: np.ndarray, Bd: np.ndarray, Gd: np.ndarray, K: np.ndarray, P_pred: np.ndarray, r: float,
                 n: int, omega0: float, transition, h: float):
        m = Ad.shape[0]
        self.n, self.omega0, self._transition = n, float(omega0), transition
        self._second = max(1, int(round(SECOND_ONSET / h)))  # two_onsets(): the second onset's grid
        C, _, self._whiten, self._correct, self._Fc = _whitened(Ad, K, P_pred, r, n)
        self._Ad, self._Bd, self._Gd, self._K = Ad, Bd, Gd, K
        self._CA = C @ Ad
        # innovations(): blocks of 16 samples, the block-Toeplitz matrix of F_c's powers within one, and the powers
        block = 16
        powers_ = [np.eye(m)]
        for _ in range(block):
            powers_.append(self._Fc @ powers_[-1])
        T = np.zeros((block * m, block * m))
        for i in range(block):
            for j in range(i + 1):
                T[i * m:(i + 1) * m, j * m:(j + 1) * m] = powers_[i - j]
        self._block = (block, T, np.array(powers_))

    def innovations(self, x: np.ndarray, ys: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The whitened innovations of the filter run from the estimate ``x`` over the positions ``ys`` at the
        next samples (``L x N``) and the inputs held before each (``us``, ``L``), and its estimate after the last.

        The filter is ``x_k = F_c x_(k-1) + z_k``, ``z_k = K y_k + (I - K C)(B_d u_(k-1) + G_d)``: in blocks of
        ``B`` samples, ``x_(jB+i) = F_c^(i+1) x_(jB-1) + sum_(l<=i) F_c^(i-l) z_(jB+l)``, the sums of every block in
        one product and only the blocks' last states in turn."""
        n, m = self.n, len(x)
        block, T, powers_ = self._block
        length = len(ys)
        count = -(-length // block)
        z = np.zeros((count * block, m))
        z[:length] = ys @ self._K.T + np.outer(us, self._correct @ self._Bd) + self._correct @ self._Gd
        sums = (z.reshape(count, block * m) @ T.T).reshape(count, block, m)
        first = np.empty((count, m))  # the state before each block
        state = np.array(x, dtype=float)
        for j in range(count):
            first[j] = state
            state = powers_[block] @ state + sums[j, -1]
        xs = (sums + np.einsum("iab,jb->jia", powers_[1:], first)).reshape(-1, m)[:length]
        before = np.vstack([x, xs[:-1]])
        nu = ys - (before @ self._CA.T + np.outer(us, self._Bd[:n]) + self._Gd[:n])
        return nu @ self._whiten.T, xs[-1]

    def _jumps(self, omega: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(step, xi, H)`` of eq. (frequency) at ``omega``: one period of ``[e; X]``, the jumps of eq. (onset) in it
        (the filter's error and the plant's state alike) and the whitened innovation it gives."""
        Ad, n = self._Ad, self.n
        m = Ad.shape[0]
        A = self._transition(omega)[0]
        delta = A - Ad
        step = np.zeros((2 * m, 2 * m))
        step[:m, :m], step[:m, m:], step[m:, m:] = self._Fc, self._correct @ delta, A
        D = directions(m, n, omega)
        H = self._whiten @ np.hstack([self._CA, delta[:n]])  # nu_(k+1) = C A_d e_k + C (A - A_d) X_k
        return step, np.vstack([D, D]), H

    def signatures(self, omega: float, length: int) -> np.ndarray:
        """The whitened signatures ``(length, N, 4N)`` at ``omega``."""
        step, xi, H = self._jumps(omega)
        return powers(H, step, xi, length)

    def error(self, omega: float, length: int) -> np.ndarray:
        """``e_L`` (``m x 4N``): the filter's error ``length`` samples after each jump at ``omega``."""
        step, xi, _ = self._jumps(omega)
        return (np.linalg.matrix_power(step, length) @ xi)[:self._Ad.shape[0]]

    def likelihood(self, omega: float, nu: np.ndarray, G: np.ndarray | None = None) -> tuple[float, np.ndarray]:
        """``(l, alpha)`` of eq. (onset) at ``omega`` on the whitened innovations ``nu`` (``L x N``) since the onset;
        ``G``: the signatures at ``omega`` (at least ``L`` of them) if known."""
        if G is None:
            G = self.signatures(omega, len(nu))
        rows = G[:len(nu)].reshape(-1, G.shape[2])
        b = rows.T @ nu.reshape(-1)
        alpha = np.linalg.solve(rows.T @ rows + np.eye(len(b)), b)
        return float(b @ alpha), alpha

    def two_onsets(self, nu: np.ndarray, G0: np.ndarray) -> float:
        """The largest ``l`` of eq. (onset) of H0 (a step and a ramp on each mass; signatures ``G0``) at the first
        sample of ``nu`` and at it and again ``s`` samples later, ``s`` every SECOND_ONSET s: a ramp that ends, say.

        With the second onset's signatures ``G0`` shifted by ``s``, ``b`` and ``M`` of eq. (onset) take the
        correlations ``sum_k G_(k+s)^T G_k`` and ``sum_k G_k^T nu_(k+s)``: for every ``s`` from one product of
        transforms."""
        L = len(nu)
        G0 = G0[:L]
        q = G0.shape[2]
        rows = G0.reshape(-1, q)
        b1, g11 = rows.T @ nu.reshape(-1), rows.T @ rows
        shifts = np.arange(self._second, L - self._second, self._second)
        if not len(shifts):
            return 0.0
        size = 1 << (2 * L - 1).bit_length()
        G_hat, nu_hat = np.fft.rfft(G0, n=size, axis=0), np.fft.rfft(nu, n=size, axis=0)
        # sum_k G_(k+s)^T G_k and sum_k G_k^T nu_(k+s) at every s, and sum_(k<L-s) G_k^T G_k
        g12 = np.fft.irfft(np.swapaxes(G_hat, 1, 2) @ G_hat.conj(), n=size, axis=0)[shifts]
        b2 = np.fft.irfft((nu_hat[:, None, :] @ G_hat.conj())[:, 0], n=size, axis=0)[shifts]
        # sum_(k<L-s) G_k^T G_k: the first (for the longest shift), then blocks of SECOND_ONSET s each
        ends, n = L - shifts[::-1], self.n
        head = rows[:ends[0] * n]
        blocks = rows[ends[0] * n:ends[-1] * n].reshape(len(ends) - 1, self._second * n, q)
        g22 = np.cumsum(np.concatenate([(head.T @ head)[None], np.swapaxes(blocks, 1, 2) @ blocks]), axis=0)[::-1]
        gram = np.empty((len(shifts), 2 * q, 2 * q))
        gram[:, :q, :q], gram[:, :q, q:], gram[:, q:, :q], gram[:, q:, q:] = g11, g12, np.swapaxes(g12, 1, 2), g22
        gram += np.eye(2 * q)
        b = np.concatenate([np.broadcast_to(b1, (len(shifts), q)), b2], axis=1)
        return float(np.max(np.sum(b * np.linalg.solve(gram, b[:, :, None])[:, :, 0], axis=1)))

    def _best_frequency(self, white: np.ndarray, ratios: np.ndarray) -> float:
        """The best ``Omega`` of ``ratios`` (times ``Omega_0``, a grid), refined by two parabolas through it and its
        neighbours, the second at a fifth of the grid's step."""
        seen = {}

        def at(ratio: float) -> float:
            """l at ``ratio`` Omega_0, each once."""
            if ratio not in seen:
                seen[ratio] = self.likelihood(ratio * self.omega0, white)[0]
            return seen[ratio]

        ls = [at(float(ratio)) for ratio in ratios]
        best = int(np.argmax(ls))
        ratio, step = float(ratios[best]), float(ratios[1] - ratios[0]) if len(ratios) > 1 else RATIO_STEP
        for _ in range(2):
            lm, l0, lp = (at(ratio + d) for d in (-step, 0.0, step))
            curve = lm - 2.0 * l0 + lp
            if curve < 0.0:  # a maximum between the neighbours: the parabola's vertex
                ratio += float(np.clip(0.5 * step * (lm - lp) / curve, -step, step))
            elif lp > lm:
                ratio += step
            else:
                ratio -= step
            step /= 5.0
        return ratio * self.omega0

    def identify(self, white: np.ndarray, x: np.ndarray, onsets, near: float | None = None,
                 against_steps: bool = False) -> tuple:
        """``(Omega, the plant's state now, the onset, gain)``: the sine's frequency that explains the data best, and
        by how much: ``l(Omega) - l(Omega_0)``, or with ``against_steps`` ``l(Omega)`` less the best ``l`` of H0 alone
        (a step and a ramp on each mass) at the onset or at it and once more later (:meth:`two_onsets`).

        ``white``: the filter's whitened innovations over the samples since some first one and ``x`` its estimate
        after them (:meth:`innovations`); ``onsets``: the onsets to try, in samples after the first (the first of
        them where the frequency is looked for first); ``near``: look within a grid step of this frequency only.
        """
        onsets = [int(k) for k in onsets]
        first = onsets[0]
        ratios = (np.arange(RATIOS[0], RATIOS[1] + 1e-9, RATIO_STEP) if near is None
                  else near / self.omega0 + RATIO_STEP * np.array([-1.0, 0.0, 1.0]))
        omega = self._best_frequency(white[first:], ratios)
        # the onset at that frequency (the test finds a slow sine's onset late), then the frequency at that onset
        G = self.signatures(omega, len(white) - min(onsets))
        onset = max(onsets, key=lambda k: self.likelihood(omega, white[k:], G)[0])
        if onset != first:
            omega = self._best_frequency(white[onset:], omega / self.omega0 + RATIO_STEP * np.array([-1.0, 0.0, 1.0]))
        nu = white[onset:]
        G = self.signatures(omega, len(nu))
        l_best, alpha = self.likelihood(omega, nu, G)
        if against_steps:  # H0's signatures are those of every frequency (its jumps leave the band's part at rest)
            steps = G[:, :, :2 * self.n]
            other = max(self.likelihood(omega, nu, steps)[0], self.two_onsets(nu, steps))
        else:
            other = self.likelihood(self.omega0, nu)[0]
        return omega, x + self.error(omega, len(nu)) @ alpha, onset, l_best - other
