"""The link and channel an experiment describes (``[comms]``, ``[comms.channel]``)."""

from __future__ import annotations

from functools import partial
from typing import TYPE_CHECKING

import numpy as np

from platoon.comms.channel import (
    Bernoulli,
    Channel,
    Distance,
    GilbertElliott,
    Outage,
    Outages,
    nakagami_reception,
)
from platoon.comms.link import V2VLink

if TYPE_CHECKING:
    from platoon.comms.spec import DistanceSpec
    from platoon.config import Experiment


def per_table_reception(d: np.ndarray, table) -> np.ndarray:
    """``1 - PER(d)``, the table linearly interpolated (constant beyond its ends)."""
    t = np.asarray(table, float)
    return 1.0 - np.interp(d, t[:, 0], t[:, 1])


def reception_curve(spec: DistanceSpec):
    """``(R, jumps)``: the reception probability against distance the spec describes, and
    the distances where it jumps (the Nakagami m table's rows)."""
    if spec.per_table is not None:
        return partial(per_table_reception, table=spec.per_table), ()
    curve = partial(nakagami_reception, tx_power_dbm=spec.tx_power_dbm,
                    sensitivity_dbm=spec.sensitivity_dbm, frequency_hz=spec.frequency_hz,
                    exponent=spec.path_loss_exponent, m=spec.nakagami_m,
                    critical_distance_m=spec.critical_distance_m,
                    exponent_far=spec.path_loss_exponent_far)
    jumps = () if np.ndim(spec.nakagami_m) == 0 else tuple(r[0] for r in spec.nakagami_m)
    return curve, jumps


def build_channel(exp: Experiment) -> Channel:
    """The channel of ``[comms]``/``[comms.channel]`` (models in the file's order)."""
    c = exp.comms
    ch = c.channel
    seed = int(c.seed)
    models = []
    for name in ch.models:
        if name == "bernoulli":
            models.append(Bernoulli(c.loss, seed))
        elif name == "distance":
            curve, jumps = reception_curve(ch.distance)
            models.append(Distance(curve, seed, jumps))
        elif name == "gilbert-elliott":
            g = ch.gilbert_elliott
            models.append(GilbertElliott(g.p_good_bad, g.p_bad_good, g.loss_good, g.loss_bad,
                                         seed))
        else:
            models.append(Outages([Outage(o.start_s, o.end_s, None if o.vehicles == "all"
                                          else tuple(o.vehicles)) for o in ch.outages]))
    return Channel(models, ch.models)


def build_link(exp: Experiment, offsets: np.ndarray, graphs=()) -> V2VLink:
    """The V2V link of an experiment with ``[comms] enabled``, tracking the edges of
    ``graphs`` (the law's) besides every follower's predecessor and leader."""
    c = exp.comms
    link = V2VLink(exp.n, exp.step_s, c.delay_s, c.beacon_interval_s, c.loss, c.radar,
                   c.seed, offsets=offsets, channel=build_channel(exp),
                   beacon_acceleration=c.beacon_acceleration)
    link.listen(*graphs)
    return link
