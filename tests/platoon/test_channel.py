"""The channel models against their theory: delivered share against distance, Gilbert-Elliott
loss and burst length, outages, common random numbers, and the per-link figures."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

import controllers as ctl
from platoon.comms import (
    Channel,
    CommonUniforms,
    Distance,
    GilbertElliott,
    Outage,
    Outages,
    V2VLink,
    gilbert_elliott_theory,
    nakagami_reception,
)
from platoon.comms.build import per_table_reception, reception_curve
from platoon.comms.channel import Links
from platoon.comms.spec import CHENG_NAKAGAMI_M, DistanceSpec, resolve_channel
from platoon.comms.stats import LinkStats

RNG = np.random.default_rng(20261217)


def _star(distances: np.ndarray) -> tuple[Links, np.ndarray]:
    """Vehicle 0 at 0 m sending to vehicles 1..E at the given distances."""
    e = distances.size
    links = Links(rx=np.arange(1, e + 1), tx=np.zeros(e, dtype=np.int64))
    return links, np.r_[0.0, -distances]


def _cheng() -> DistanceSpec:
    from platoon.comms.spec import ChannelSpec

    return resolve_channel(ChannelSpec(models=("distance",))).distance


CURVES = {
    "nakagami (Cheng et al. defaults)": (_cheng(), 600.0),
    "per table": (DistanceSpec(per_table=((0.0, 0.0), (50.0, 0.05), (150.0, 0.3),
                                           (300.0, 0.9))), 350.0),
    "nakagami m = 1, single slope": (DistanceSpec(tx_power_dbm=10.0, sensitivity_dbm=-85.0,
                                                  frequency_hz=5.9e9, path_loss_exponent=2.7,
                                                  nakagami_m=1.0), 400.0),
}


@pytest.mark.parametrize("name", list(CURVES))
def test_delivered_share_per_distance_bin_follows_the_curve(name):
    """10^5 packets at distances spread over the curve's range: in each of 10 distance bins
    the delivered share is within 2 percentage points of the configured curve (evaluated
    exactly, scipy's gammaincc / numpy's interp, averaged over the bin's distances)."""
    spec, top = CURVES[name]
    curve, jumps = reception_curve(spec)
    d = np.sort(RNG.uniform(0.0, top, 1000))
    links, x = _star(d)
    model = Distance(curve, seed=3, jumps=jumps)
    model.bind(links, x.size)
    got = np.zeros(d.size)
    for b in range(100):
        got += model.delivered(b, 0.1 * b, 0.1 * b, x)
    exact = curve(d)
    bins = np.minimum((d / top * 10).astype(int), 9)
    for k in range(10):
        sel = bins == k
        share = got[sel].sum() / (100 * sel.sum())
        assert abs(share - exact[sel].mean()) < 0.02, (k, share, exact[sel].mean())
    assert got.sum() > 0 and got.sum() < 100 * d.size  # the curve spans the range


def test_the_nakagami_curve_is_the_closed_form():
    """R(d) against an independent computation: m = 1 (Rayleigh) gives
    exp(-S / Omega); and the default curve falls from ~1 near the car to ~0 far away."""
    d = np.array([1.0, 10.0, 50.0, 120.0, 300.0, 800.0])
    got = nakagami_reception(d, 20.0, -94.0, 5.89e9, 2.0, 1.0)
    omega_mw = 10 ** ((20.0 - (20 * np.log10(4 * np.pi * 5.89e9 / 299_792_458.0)
                               + 20 * np.log10(d))) / 10)
    np.testing.assert_allclose(got, np.exp(-10 ** (-94.0 / 10) / omega_mw), rtol=1e-12)
    spec = _cheng()
    r = reception_curve(spec)[0](np.array([5.0, 30.0, 100.0, 300.0, 2000.0]))
    assert r[0] > 0.999 and r[1] > 0.99 and r[2] > r[3] > r[4] and r[-1] < 0.01
    assert spec.nakagami_m == CHENG_NAKAGAMI_M


def test_the_per_table_is_interpolated_and_held_beyond_its_ends():
    t = ((10.0, 0.1), (20.0, 0.5))
    np.testing.assert_allclose(per_table_reception(np.array([0.0, 10.0, 15.0, 20.0, 99.0]), t),
                               [0.9, 0.9, 0.7, 0.5, 0.5])


GE_CASES = [(None, 0.2, 4.0), ((0.05, 0.2, 0.02, 0.7), None, None), (None, 0.05, 10.0)]


@pytest.mark.parametrize(("chain", "loss_rate", "mean_burst"), GE_CASES)
def test_gilbert_elliott_loss_and_bursts_match_theory(chain, loss_rate, mean_burst):
    """On 4e5 packets (40 links x 10^4 beacons: long sequences, so few bursts are cut by
    their ends) the stationary loss lies within 2 points and the mean burst length within
    5 % of theory; the per-link figures of LinkStats agree with an independent run-length
    count of the same outcomes."""
    from platoon.comms.spec import gilbert_from_loss

    if chain is None:
        p_gb, p_bg = gilbert_from_loss(loss_rate, mean_burst)
        chain = (p_gb, p_bg, 0.0, 1.0)
    theory = gilbert_elliott_theory(*chain)
    if mean_burst is not None:
        assert theory["mean_burst"] == pytest.approx(mean_burst)
        assert theory["loss_share"] == pytest.approx(loss_rate)
    e, beacons = 40, 10_000
    links = Links(rx=np.arange(1, e + 1), tx=np.zeros(e, dtype=np.int64))
    model = GilbertElliott(*chain, seed=11)
    model.bind(links, e + 1)
    ok = np.array([model.delivered(b, 0.1 * b, 0.1 * b, np.zeros(e + 1))
                   for b in range(beacons)])
    lost = ~ok
    assert abs(lost.mean() - theory["loss_share"]) < 0.02
    starts = lost & ~np.vstack([np.zeros((1, e), bool), lost[:-1]])
    realised_burst = lost.sum() / starts.sum()
    assert realised_burst == pytest.approx(theory["mean_burst"], rel=0.05)
    ls = LinkStats(e, 0.0)
    for b in range(beacons):
        ls.update(ok[b], 0.1 * (b + 1))
    np.testing.assert_array_equal(ls.bursts, starts.sum(axis=0))
    np.testing.assert_array_equal(ls.delivered, ok.sum(axis=0))
    longest = [max(len(r) for r in "".join("x" if v else "." for v in col).split("."))
               for col in lost.T]
    np.testing.assert_array_equal(ls.max_run, longest)
    times = 0.1 * (np.arange(beacons) + 1)
    gaps = [np.diff(np.r_[0.0, times[col], times[-1]]).max() for col in ok.T]
    got = [r["longest_gap_s"] for r in ls.per_link(links, np.ones(e, bool))]
    np.testing.assert_allclose(got, gaps, atol=1e-9)


def test_common_uniforms_are_uniform_independent_and_pure():
    """The counter-based uniforms: each of the three fields uniform (KS), uncorrelated
    between links, beacons and fields, and the same for a link whatever other links are
    drawn beside it."""
    tx = np.arange(500) % 7
    rx = np.arange(500) // 7 + 1
    u = CommonUniforms(5, tx, rx)
    draws = np.array([u.draw(b).copy() for b in range(200)])  # (beacon, field, link)
    for f in range(3):
        field = draws[:, f]
        assert stats.kstest(field.ravel(), "uniform").pvalue > 1e-3
        assert abs(np.corrcoef(field[:-1].ravel(), field[1:].ravel())[0, 1]) < 0.02
        assert abs(np.corrcoef(field[:, :-1].ravel(), field[:, 1:].ravel())[0, 1]) < 0.02
        other = draws[:, (f + 1) % 3]
        assert abs(np.corrcoef(field.ravel(), other.ravel())[0, 1]) < 0.02
    one = CommonUniforms(5, tx[123:124], rx[123:124])
    np.testing.assert_array_equal(one.draw(17)[:, 0], CommonUniforms(5, tx, rx).draw(17)[:, 123])
    assert CommonUniforms(6, tx, rx).draw(17)[0, 123] != one.draw(17)[0, 0]


def test_the_distance_model_draws_common_random_numbers():
    """Two runs whose links sit at different distances see the same uniform per packet and
    link: where run A's reception probability is at least run B's, every packet B received
    A received too (differences come from the physics only)."""
    spec = _cheng()
    curve, jumps = reception_curve(spec)
    d_a = RNG.uniform(0, 400, 300)
    d_b = d_a + RNG.uniform(0, 100, 300)  # B's links are longer: R_B <= R_A
    outcome = {}
    for tag, d in (("a", d_a), ("b", d_b)):
        links, x = _star(d)
        m = Distance(curve, seed=9, jumps=jumps)
        m.bind(links, x.size)
        outcome[tag] = np.array([m.delivered(b, 0.0, 0.0, x) for b in range(300)])
    assert np.all(outcome["a"] | ~outcome["b"])
    assert (outcome["a"] & ~outcome["b"]).any()


def _outage_link(vehicles=None, delay_s=0.1):
    ch = Channel([Outages([Outage(1.0, 2.0, vehicles)])], ("outages",))
    return V2VLink(3, 0.1, delay_s=delay_s, beacon_interval_s=0.1, radar=False, channel=ch)


def test_an_outage_delivers_nothing_and_the_next_packet_has_its_send_time():
    """Outage [1, 2) s of everyone, beacons every 0.1 s, delay 0.1 s: nothing sent or arriving
    in the window is received (the newest packet stays the one sent at 0.8 s); the packet
    sent at 2.0 s arrives at 2.1 s carrying its send time, read exactly (position predicted
    from it); the longest gap between packets is 1.2 s."""
    link = _outage_link()
    g = ctl.predecessor_following(3)
    x = lambda t: np.array([10.0 * t + t**2, 0.0, -10.0])  # noqa: E731
    v = lambda t: np.array([10.0 + 2 * t, 0.0, 0.0])  # noqa: E731
    newest = []
    for k in range(30):
        t = round(0.1 * k, 10)
        link.begin_step(k, t, x(t), v(t), np.array([2.0, 0.0, 0.0]))
        pos = link.neighbours("position", x(t), g)
        link.end_evaluation()
        tb = t - link.link_ages()
        newest.append(round(float(tb[link._index(np.array([1]), np.array([0]))][0]), 10))
        if t >= 2.1 - 1e-9:
            age = t - 2.0 if t < 2.2 - 1e-9 else 0.1
            assert pos[0] == pytest.approx(x(t - age)[0] + v(t - age)[0] * age + age**2)
    assert newest[9] == 0.8  # at t = 0.9 the packet of 0.8 arrived
    assert set(newest[10:21]) == {0.8}  # t = 1.0 .. 2.0: nothing (0.9 arrives at 1.0: lost)
    assert newest[21] == 2.0  # t = 2.1: the packet sent at 2.0
    st = link.stats()
    lead = next(r for r in st["links"] if (r["receiver"], r["sender"]) == (1, 0))
    assert lead["longest_gap_s"] == pytest.approx(1.2)
    assert lead["max_burst"] == 11 and lead["mean_burst"] == 11.0  # 0.9 .. 1.9


def test_an_outage_of_one_vehicle_silences_its_links_only():
    """Vehicle 1 in the outage neither sends nor receives; the others talk on."""
    link = _outage_link(vehicles=(1,))
    for k in range(30):
        t = 0.1 * k
        link.begin_step(k, t, np.array([0.0, -10.0, -20.0]), np.zeros(3), np.zeros(3))
        link.end_evaluation()
    rows = {(r["receiver"], r["sender"]): r for r in link.stats()["links"]}
    # 1 <- 0: vehicle 1 receives nothing arriving in [1, 2) s (sent 0.9 .. 1.8 s);
    # 2 <- 1: vehicle 1 sends nothing in [1, 2) s (1.0 .. 1.9 s)
    assert rows[(1, 0)]["max_burst"] == 10 and rows[(2, 1)]["max_burst"] == 10
    assert rows[(2, 0)]["max_burst"] == 0  # neither end of 2 <- 0 is in the outage


class _OldLink:
    """The link before issue 22, per sender, as an independent oracle (state signals)."""

    def __init__(self, n, step_s, delay_s, beacon_s, loss, seed):
        self.rng = np.random.default_rng(seed)
        self.loss, self.h = loss, step_s
        self.d, self.b = int(round(delay_s / step_s)), int(round(beacon_s / step_s))
        self.flight, self.held, self.held_t = [], None, None

    def begin_step(self, k, t, x, v, a):
        if self.held is None:
            self.held = [np.array(x), np.array(v), np.array(a)]
            self.held_t = np.full(len(x), t)
        if k % self.b == 0:
            ok = self.rng.random(len(x)) >= self.loss
            self.flight.append((k + self.d, t, [np.array(x), np.array(v), np.array(a)], ok))
        while self.flight and self.flight[0][0] <= k:
            _, tb, state, ok = self.flight.pop(0)
            self.held_t[ok] = tb
            for h, s in zip(self.held, state, strict=True):
                h[ok] = s[ok]
        self.t = t

    def position(self, cols):
        age = self.t - self.held_t[cols]
        x, v, a = (h[cols] for h in self.held)
        return x + age * (v + 0.5 * age * a)


@pytest.mark.parametrize(("delay_s", "beacon_s", "loss"), [(0.0, 0.1, 0.3), (0.2, 0.3, 0.5)])
def test_the_bernoulli_default_reads_what_the_old_link_read(delay_s, beacon_s, loss):
    """Per-link held state with the default channel gives bit for bit the values of the link
    it replaced (one draw per sender and beacon, shared by every receiver)."""
    n = 6
    g = ctl.bidirectional_path(n)
    link = V2VLink(n, 0.1, delay_s, beacon_s, loss, radar=False, seed=4)
    link.listen(g)
    old = _OldLink(n, 0.1, delay_s, beacon_s, loss, 4)
    for k in range(200):
        t = 0.1 * k
        x = np.cumsum(RNG.normal(size=n)) + 20 * t
        v, a = RNG.normal(size=n) + 20, RNG.normal(size=n)
        link.begin_step(k, t, x, v, a)
        old.begin_step(k, t, x, v, a)
        got = link.neighbours("position", x, g)
        link.end_evaluation()
        np.testing.assert_array_equal(got, old.position(g.cols))


def test_a_membership_change_grows_the_links_and_keeps_their_state():
    """Vehicle 2 leaves: 3 now follows 1.  The new link 3 <- 1 starts from the newest packet
    delivered (read at once, predicted to now) and counts its packets from the change; the
    old links keep their statistics and Gilbert-Elliott states; the radar and the ages of
    information follow the new predecessor."""
    ch = Channel([GilbertElliott(0.1, 0.3, 0.0, 1.0, seed=2)], ("gilbert-elliott",))
    link = V2VLink(4, 0.1, beacon_interval_s=0.1, radar=True, channel=ch)
    g = ctl.predecessor_following(4)
    link.listen(g)
    x0 = np.array([0.0, -10.0, -20.0, -30.0])
    state = lambda t: (x0 + 20 * t, np.full(4, 20.0), np.zeros(4))  # noqa: E731
    for k in range(50):
        link.begin_step(k, 0.1 * k, *state(0.1 * k))
        link.neighbours("command", np.zeros(4), g)
        link.end_evaluation()
    before = {(r["receiver"], r["sender"]): r for r in link.stats()["links"]}
    bad = dict(zip(zip(link.links.rx.tolist(), link.links.tx.tolist(), strict=True),
                   ch.models[0].bad.tolist(), strict=True))
    link.set_predecessors(np.array([-1, 0, -1, 1]))
    states = dict(zip(zip(link.links.rx.tolist(), link.links.tx.tolist(), strict=True),
                      ch.models[0].bad.tolist(), strict=True))
    assert (3, 1) in states and all(states[key] == was for key, was in bad.items())
    new = ctl.from_edges(4, [(1, 0, 1.0), (3, 1, 1.0)])
    t = 5.0
    x, v, a = state(t)
    link.begin_step(50, t, x, v, a)
    got = link.neighbours("position", x, new)
    cmd = link.neighbours("command", np.zeros(4), new)
    link.end_evaluation()
    assert got[1] == x[1]  # 3 <- 1 is the radar's now
    assert cmd.shape == (2,)
    after = {(r["receiver"], r["sender"]): r for r in link.stats()["links"]}
    assert after[(3, 1)]["sent"] <= 1 and after[(3, 2)]["sent"] == before[(3, 2)]["sent"] + 1
    ages = link.age_columns()
    assert np.isnan(ages["v2v_age_predecessor_s"][2]) and np.isnan(ages["v2v_age_leader_s"][2])
    assert not np.isnan(ages["v2v_age_predecessor_s"][3])
    assert link.leader.tolist() == [-1, 0, -1, 0]
