r"""Radio channel models: which packets arrive.

A :class:`Channel` decides, for every beacon ``b``, which of the tracked links
``rx[e] <- tx[e]`` (receiver, sender) receive sender ``tx[e]``'s packet.  It is the
composition (logical AND of the deliveries) of its models, so a packet arrives only if every
model lets it through:

``bernoulli`` (:class:`Bernoulli`, ``comms.loss``, the default)
    One draw per packet (sender, beacon), shared by every receiver: the packet is lost with
    probability ``loss``.  The draws are ``numpy.random.default_rng(comms.seed).random(N)``
    per beacon, as before this package existed, so runs with it are unchanged bit for bit.
``distance`` (:class:`Distance`)
    One outcome per (packet, receiver): the reception probability ``R(d)`` at the
    sender-receiver distance ``d``.  Either log-distance path loss with Nakagami-m fading
    against a receiver sensitivity ``S`` (:func:`nakagami_reception`),

    .. math::

        PL(d) = PL_0 + 10\,\gamma_1 \log_{10}(d / d_0) \quad (d \le d_c), \qquad
        PL(d) = PL(d_c) + 10\,\gamma_2 \log_{10}(d / d_c) \quad (d > d_c),

        \Omega(d) = P_t - PL(d)\ \mathrm{[dBm]}, \qquad
        R(d) = P(P_{rx} \ge S) = Q\big(m(d),\ m(d)\, 10^{(S - \Omega(d))/10}\big),

    with :math:`PL_0 = 20 \log_{10}(4 \pi d_0 f / c)` (free space at :math:`d_0 = 1` m), the
    received power :math:`P_{rx} \sim \mathrm{Gamma}(m, \Omega / m)` (Nakagami-m amplitude)
    and :math:`Q` the regularised upper incomplete gamma function; or a user table of packet
    error rate against distance, linearly interpolated (held constant beyond its ends).
``gilbert-elliott`` (:class:`GilbertElliott`)
    Burst losses, one two-state Markov chain per link: state good ``G`` or bad ``B``, moving
    at every packet with ``P(G -> B) = p_gb``, ``P(B -> G) = p_bg`` and losing the packet
    with probability ``l_G`` or ``l_B`` (Gilbert 1960, Elliott 1963).  The chain starts in
    its stationary distribution :math:`\pi_B = p_{gb} / (p_{gb} + p_{bg})`, so the loss share
    is :math:`\pi_G l_G + \pi_B l_B` from the first packet (:func:`gilbert_elliott_theory`).
``outages`` (:class:`Outages`)
    Scheduled blackouts ``[start_s, end_s)`` of a set of vehicles (all, or a list): a vehicle
    in a blackout neither sends (packets sent in the window are lost) nor receives (packets
    that would arrive in the window are lost).

Common random numbers
---------------------
The per-link models draw their uniforms from a counter-based stream
(:class:`CommonUniforms`): the uniform of (seed, model, beacon, sender, receiver) is a pure
function of those five integers (SplitMix64's mixing function, Steele, Lea & Flood,
"Fast splittable pseudorandom number generators", OOPSLA 2014), not of which links a law
listens to or in which order it reads them.  So every controller compared under the same seed
meets the same packets: for the position-independent models (bernoulli, gilbert-elliott,
outages) exactly the same, and for ``distance`` the same uniform per packet and link, so that
a packet is lost in one run and received in another only where the distances (the physics)
differ: received iff ``u < R(d)``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: Speed of light [m/s] (free-space reference loss).
C_MPS = 299_792_458.0

# SplitMix64 (Steele, Lea & Flood 2014; Vigna's reference implementation): the golden-ratio
# increment and the two multipliers of its finaliser.
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S43, _S22 = (np.uint64(s) for s in (30, 27, 31, 43, 22))
_LOW21, _LOW22 = np.uint64(2**21 - 1), np.uint64(2**22 - 1)


def _mix(z: np.ndarray, tmp: np.ndarray) -> np.ndarray:
    """SplitMix64's finaliser, in place on uint64 ``z`` (``tmp``: scratch of the same shape)."""
    np.right_shift(z, _S30, out=tmp)
    np.bitwise_xor(z, tmp, out=z)
    np.multiply(z, _M1, out=z)
    np.right_shift(z, _S27, out=tmp)
    np.bitwise_xor(z, tmp, out=z)
    np.multiply(z, _M2, out=z)
    np.right_shift(z, _S31, out=tmp)
    np.bitwise_xor(z, tmp, out=z)
    return z


def _mix_scalar(value: int) -> int:
    z = np.array([value % 2**64], dtype=np.uint64)
    return int(_mix(z, np.empty_like(z))[0])


class CommonUniforms:
    """Uniforms ``u(seed, beacon, tx[e], rx[e])`` in [0, 1), three per link and beacon.

    Each link's key is ``mix(mix(mix(seed) + tx) + rx golden)``; its uniforms at beacon ``b``
    are three bit fields (21, 21 and 22 bits) of ``mix(key + (b + 1) * golden)``, i.e. of the
    ``b``-th output of a SplitMix64 generator seeded with the key.  A pure function of its
    integers: links that two runs both track get identical uniforms whatever else either run
    tracks.  The per-link models of a channel share one hash per packet and link, each
    reading its own field (``distance`` the first, ``gilbert-elliott`` the other two), so
    they are independent of one another; the resolution, 2^-21, biases a probability by less
    than 5e-7.

    Parameters
    ----------
    seed : int
        The run's channel seed.
    tx, rx : ndarray of int (E,)
        Sender and receiver of each link.
    """

    def __init__(self, seed: int, tx: np.ndarray, rx: np.ndarray) -> None:
        base = _mix_scalar(int(seed) * 0x9E3779B97F4A7C15 + 1)
        z = np.asarray(tx, np.int64).astype(np.uint64)
        tmp = np.empty_like(z)
        with np.errstate(over="ignore"):
            z = np.add(z, np.uint64(base))
            _mix(z, tmp)
            z += np.asarray(rx, np.int64).astype(np.uint64) * _GOLDEN
            _mix(z, tmp)
        self.key = z
        self._z = np.empty_like(z)
        self._tmp = tmp
        self.fields = np.empty((3, z.size))
        self._beacon = None

    def draw(self, beacon: int) -> np.ndarray:
        """The three uniforms per link of beacon ``beacon``, shape (3, E) (a view, reused)."""
        for i in range(3):
            self.field(beacon, i)
        return self.fields

    def field(self, beacon: int, i: int) -> np.ndarray:
        """Field ``i`` (0, 1 or 2) of beacon ``beacon``'s uniforms, (E,) (a view, reused):
        the hash is computed once per beacon, each field when first asked."""
        if beacon != self._beacon:
            self._beacon = beacon
            self._have = [False, False, False]
            step = np.uint64((int(beacon) + 1) * 0x9E3779B97F4A7C15 % 2**64)
            np.add(self.key, step, out=self._z)
            _mix(self._z, self._tmp)
        if not self._have[i]:
            self._have[i] = True
            z, tmp, out = self._z, self._tmp, self.fields[i]
            if i == 0:
                np.right_shift(z, _S43, out=tmp)
                np.multiply(tmp, 2.0**-21, out=out)
            elif i == 1:
                np.right_shift(z, _S22, out=tmp)
                np.bitwise_and(tmp, _LOW21, out=tmp)
                np.multiply(tmp, 2.0**-21, out=out)
            else:
                np.bitwise_and(z, _LOW22, out=tmp)
                np.multiply(tmp, 2.0**-22, out=out)
        return self.fields[i]


@dataclass(frozen=True)
class Links:
    """The links a channel decides: receiver ``rx[e]`` of sender ``tx[e]``'s packets."""

    rx: np.ndarray
    tx: np.ndarray

    @property
    def size(self) -> int:
        return int(self.rx.size)


class LossModel(ABC):
    """One loss process of a :class:`Channel`."""

    #: one outcome per (packet, link) (True) or per packet, shared by the receivers (False)
    per_link = True

    def bind(self, links: Links, n: int,  # noqa: B027 - per-sender models need none
             uniforms: CommonUniforms | None = None) -> None:
        """Prepare for these links (called once, before the first beacon); ``uniforms``:
        the channel's common random numbers (a model bound alone makes its own)."""

    def rebind(self, links: Links, n: int, uniforms: CommonUniforms | None,
               pos: np.ndarray) -> None:
        """More links (a membership change): the old ones moved to ``pos``; by default the
        model is bound anew (it keeps no per-link state)."""
        self.bind(links, n, uniforms)

    @abstractmethod
    def delivered(self, beacon: int, t_send: float, t_arrive: float,
                  x: np.ndarray) -> np.ndarray | None:
        """Delivery of beacon ``beacon``: ``(E,)`` (per link) or ``(N,)`` (per sender) bool;
        None when every packet of this beacon arrives."""


class Bernoulli(LossModel):
    """One loss draw per packet (sender, beacon) with probability ``loss``, shared by every
    receiver: ``default_rng(seed).random(N) >= loss`` per beacon (the link before this
    package, bit for bit)."""

    per_link = False

    def __init__(self, loss: float, seed: int) -> None:
        self.loss = float(loss)
        self.rng = np.random.default_rng(seed)

    def delivered(self, beacon, t_send, t_arrive, x):
        if self.loss <= 0:
            return None
        return self.rng.random(x.size) >= self.loss


def free_space_loss_db(distance_m: float, frequency_hz: float) -> float:
    """Free-space path loss ``20 log10(4 pi d f / c)`` [dB]."""
    return 20.0 * math.log10(4.0 * math.pi * distance_m * frequency_hz / C_MPS)


def path_loss_db(d: np.ndarray, frequency_hz: float, exponent: float,
                 critical_distance_m: float | None = None,
                 exponent_far: float | None = None, d0_m: float = 1.0) -> np.ndarray:
    """Log-distance (single or dual slope) path loss [dB] at distances ``d`` (module
    docstring); distances below ``d0_m`` count as ``d0_m``."""
    d = np.maximum(np.asarray(d, float), d0_m)
    pl = free_space_loss_db(d0_m, frequency_hz) + 10.0 * exponent * np.log10(d / d0_m)
    if critical_distance_m is not None and exponent_far is not None:
        dc = max(critical_distance_m, d0_m)
        far = d > dc
        pl_c = free_space_loss_db(d0_m, frequency_hz) + 10.0 * exponent * math.log10(dc / d0_m)
        pl = np.where(far, pl_c + 10.0 * exponent_far * np.log10(np.maximum(d, dc) / dc), pl)
    return pl


def nakagami_m(d: np.ndarray, m: float | Sequence[Sequence[float]]) -> np.ndarray:
    """The Nakagami shape at distances ``d``: a number, or a table ``[[from_m, m], ...]``
    (ascending ``from_m``; the row of the largest ``from_m <= d`` applies)."""
    d = np.asarray(d, float)
    if np.ndim(m) == 0:
        return np.full(d.shape, float(m))
    table = np.asarray(m, float)
    k = np.searchsorted(table[:, 0], d, side="right") - 1
    return table[np.clip(k, 0, len(table) - 1), 1]


def nakagami_reception(d: np.ndarray, tx_power_dbm: float, sensitivity_dbm: float,
                       frequency_hz: float, exponent: float, m,
                       critical_distance_m: float | None = None,
                       exponent_far: float | None = None) -> np.ndarray:
    r"""``R(d) = Q(m, m 10^{(S - \Omega(d))/10})``: the probability that a Nakagami-m faded
    packet of mean received power ``Omega(d) = P_t - PL(d)`` reaches the sensitivity ``S``
    (module docstring).  Exact (scipy's regularised incomplete gamma function)."""
    from scipy.special import gammaincc

    d = np.asarray(d, float)
    omega_dbm = tx_power_dbm - path_loss_db(d, frequency_hz, exponent, critical_distance_m,
                                            exponent_far)
    shape = nakagami_m(d, m)
    return gammaincc(shape, shape * 10.0 ** ((sensitivity_dbm - omega_dbm) / 10.0))


class Distance(LossModel):
    """Reception with probability ``R(d)`` at the sender-receiver distance ``d`` (module
    docstring), one outcome per (packet, receiver) from common random numbers.

    ``curve`` maps distances [m] to reception probabilities.  It is evaluated exactly on a
    grid uniform in ``log d`` (4096 points from 0.1 m to ``max_distance_m``, plus both sides
    of every distance where it jumps), and that is tabulated every ``resolution_m`` (the
    value at the middle of each cell) up to the distance beyond which it is constant (within
    1e-9: a table's last row, ~0 for path loss): a packet reads its cell in one lookup.
    scipy's incomplete gamma function costs ~5 us per value here and a binary search per
    packet ~0.1 us, either of which would dominate the channel's cost per step.  The
    table's error is at most ``|R'| resolution_m / 2`` (1e-4 with the defaults' steepest
    slope, 5e-3 per metre, and 0.05 m cells).
    """

    GRID_MIN_M = 0.1

    def __init__(self, curve, seed: int, jumps: Sequence[float] = (),
                 max_distance_m: float = 1e5, points: int = 4096,
                 resolution_m: float = 0.05) -> None:
        self.curve = curve
        self.seed = int(seed)
        grid = np.geomspace(self.GRID_MIN_M, max_distance_m, points)
        eps = 1e-9
        extra = [j * (1 - eps) for j in jumps if j > self.GRID_MIN_M] + \
                [j for j in jumps if j > self.GRID_MIN_M]
        d = np.unique(np.r_[grid, extra])
        r = np.clip(np.asarray(curve(d), float), 0.0, 1.0)
        # beyond `reach` the curve is constant (a table's last row; ~0 for path loss)
        varying = np.flatnonzero(np.abs(r - r[-1]) > 1e-9)
        reach = float(d[min(varying[-1] + 1, d.size - 1)]) if varying.size else resolution_m
        cells = int(np.ceil(reach / resolution_m)) + 1
        self._inv = 1.0 / resolution_m
        self._last = cells - 1
        self._table = np.interp((np.arange(cells) + 0.5) * resolution_m, d, r)
        self._table[-1] = r[-1]
        self._cell = None

    def reception(self, d: np.ndarray) -> np.ndarray:
        """The tabulated ``R(d)`` (what the channel draws against)."""
        cell = (np.asarray(d, float) * self._inv).astype(np.intp)
        np.minimum(cell, self._last, out=cell)
        return self._table[cell]

    def bind(self, links: Links, n: int, uniforms: CommonUniforms | None = None) -> None:
        self.links = links
        self._u = uniforms or CommonUniforms(self.seed, links.tx, links.rx)
        self._dist = np.empty(links.size)
        self._cell = np.empty(links.size, dtype=np.intp)

    def delivered(self, beacon, t_send, t_arrive, x):
        d = self._dist
        np.subtract(x[self.links.rx], x[self.links.tx], out=d)
        np.abs(d, out=d)
        d *= self._inv
        cell = self._cell
        np.copyto(cell, d, casting="unsafe")
        np.minimum(cell, self._last, out=cell)
        return self._u.field(beacon, 0) < self._table[cell]


class GilbertElliott(LossModel):
    """Burst losses: a good/bad Markov chain per link (module docstring).

    Parameters
    ----------
    p_good_bad, p_bad_good : float
        Transition probabilities per packet, ``P(G -> B)`` and ``P(B -> G)``.
    loss_good, loss_bad : float
        Loss probability in each state.
    seed : int
    """

    def __init__(self, p_good_bad: float, p_bad_good: float, loss_good: float,
                 loss_bad: float, seed: int) -> None:
        self.p_gb, self.p_bg = float(p_good_bad), float(p_bad_good)
        self.l_g, self.l_b = float(loss_good), float(loss_bad)
        self.seed = int(seed)
        self.bad = None
        self._first = True

    def bind(self, links: Links, n: int, uniforms: CommonUniforms | None = None) -> None:
        self.links = links
        self._u = uniforms or CommonUniforms(self.seed, links.tx, links.rx)
        self.bad = np.zeros(links.size, dtype=bool)
        self._p_bad = np.empty(links.size)
        self._loss = np.empty(links.size)

    def rebind(self, links: Links, n: int, uniforms: CommonUniforms | None,
               pos: np.ndarray) -> None:
        """Old links keep their state; new ones start in the stationary distribution."""
        bad, first = self.bad, self._first
        self.bind(links, n, uniforms)
        self._first = first
        if first or bad is None:
            return
        fresh = np.ones(links.size, dtype=bool)
        fresh[pos] = False
        pi_b = gilbert_elliott_theory(self.p_gb, self.p_bg, self.l_g, self.l_b)["pi_bad"]
        self.bad[fresh] = CommonUniforms(self.seed + 1, links.tx[fresh],
                                         links.rx[fresh]).field(0, 1) < pi_b
        self.bad[pos] = bad

    def delivered(self, beacon, t_send, t_arrive, x):
        u_state = self._u.field(beacon, 1)
        if self._first:  # the stationary distribution
            self._first = False
            pi_b = gilbert_elliott_theory(self.p_gb, self.p_bg, self.l_g, self.l_b)["pi_bad"]
            np.less(u_state, pi_b, out=self.bad)
        else:  # one transition per packet: P(bad next) = p_gb, or 1 - p_bg from bad
            p = self._p_bad
            np.multiply(self.bad, 1.0 - self.p_bg - self.p_gb, out=p)
            p += self.p_gb
            np.less(u_state, p, out=self.bad)
        if self.l_g == 0.0 and self.l_b == 1.0:  # Gilbert's channel: bad loses everything
            return ~self.bad
        loss = self._loss
        np.multiply(self.bad, self.l_b - self.l_g, out=loss)
        loss += self.l_g
        return self._u.field(beacon, 2) >= loss


def gilbert_elliott_theory(p_good_bad: float, p_bad_good: float, loss_good: float,
                           loss_bad: float) -> dict[str, float]:
    r"""Stationary figures of a Gilbert-Elliott channel.

    :math:`\pi_B = p_{gb} / (p_{gb} + p_{bg})`; loss share
    :math:`\bar l = \pi_G l_G + \pi_B l_B`; the mean length of a run of consecutive losses is
    the loss share over the rate at which runs start,
    :math:`\bar l \,/\, \sum_{s, s'} \pi_s (1 - l_s) P_{s s'} l_{s'}` (a run starts where a
    delivered packet is followed by a lost one), which is :math:`1 / p_{bg}` for Gilbert's
    channel (:math:`l_G = 0, l_B = 1`).
    """
    total = p_good_bad + p_bad_good
    pi_b = 0.5 if total == 0 else p_good_bad / total
    pi = np.array([1.0 - pi_b, pi_b])
    lost = np.array([loss_good, loss_bad])
    trans = np.array([[1 - p_good_bad, p_good_bad], [p_bad_good, 1 - p_bad_good]])
    share = float(pi @ lost)
    starts = float((pi * (1 - lost)) @ trans @ lost)
    return {"pi_bad": float(pi_b), "loss_share": share,
            "mean_burst": math.inf if starts == 0 else share / starts}


@dataclass(frozen=True)
class Outage:
    """A blackout ``[start_s, end_s)`` of ``vehicles`` (None: all)."""

    start_s: float
    end_s: float
    vehicles: tuple[int, ...] | None = None


class Outages(LossModel):
    """Scheduled blackouts: a vehicle in one neither sends (packets sent in the window are
    lost) nor receives (packets arriving in the window are lost)."""

    def __init__(self, windows: Sequence[Outage]) -> None:
        self.windows = tuple(windows)

    def bind(self, links: Links, n: int, uniforms: CommonUniforms | None = None) -> None:
        self.links = links
        self._masks = []
        for w in self.windows:
            who = np.ones(n, dtype=bool) if w.vehicles is None else np.zeros(n, dtype=bool)
            if w.vehicles is not None:
                who[list(w.vehicles)] = True
            self._masks.append((w, who[links.tx], who[links.rx]))

    def delivered(self, beacon, t_send, t_arrive, x):
        ok = None
        eps = 1e-9
        for w, sends, receives in self._masks:
            off_tx = w.start_s - eps <= t_send < w.end_s - eps
            off_rx = w.start_s - eps <= t_arrive < w.end_s - eps
            if not (off_tx or off_rx):
                continue
            lost = (sends if off_tx else False) | (receives if off_rx else False)
            ok = ~lost if ok is None else ok & ~lost
        return ok


class Channel:
    """The composition of loss models: a packet arrives iff every model delivers it.

    Parameters
    ----------
    models : sequence of :class:`LossModel`
    names : the models' names (``metrics.json``)
    """

    def __init__(self, models: Sequence[LossModel], names: Sequence[str] = ()) -> None:
        self.models = tuple(models)
        self.names = tuple(names)
        self.links: Links | None = None
        #: the per-sender models' outcome of the last beacon, (N,) bool (None: all sent)
        self.sender_ok: np.ndarray | None = None

    @property
    def per_link(self) -> bool:
        """Whether some model decides per (packet, receiver)."""
        return any(m.per_link for m in self.models)

    def bind(self, links: Links, n: int) -> None:
        """Fix the links (before the first beacon)."""
        self.links = links
        for m in self.models:
            m.bind(links, n, self._uniforms(links))

    def _uniforms(self, links: Links) -> CommonUniforms | None:
        seeds = [m.seed for m in self.models if m.per_link and hasattr(m, "seed")]
        return CommonUniforms(seeds[0], links.tx, links.rx) if seeds else None

    def rebind(self, links: Links, n: int, pos: np.ndarray) -> None:
        """More links (a membership change): the old ones moved to ``pos`` and keep their
        models' state; the common random numbers stay a function of (sender, receiver)."""
        self.links = links
        uniforms = self._uniforms(links)
        for m in self.models:
            m.rebind(links, n, uniforms, pos)

    def delivered(self, beacon: int, t_send: float, t_arrive: float,
                  x: np.ndarray) -> np.ndarray | None:
        """Per link: beacon ``beacon`` (sent at ``t_send`` from positions ``x``, due at
        ``t_arrive``) arrives; None when every packet does."""
        ok = None
        self.sender_ok = None
        for m in self.models:
            got = m.delivered(beacon, t_send, t_arrive, x)
            if got is None:
                continue
            if not m.per_link:
                self.sender_ok = got if self.sender_ok is None else self.sender_ok & got
                got = got[self.links.tx]
            ok = got if ok is None else ok & got
        return ok
