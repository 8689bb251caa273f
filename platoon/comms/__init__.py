"""Sensing and V2V communication: what each vehicle knows of the others.

A protocol from :mod:`controllers` asks its *link* for neighbour values edge by edge:
``link.neighbours(signal, values, graph)`` returns, for every edge ``rows[e] <- cols[e]`` of
``graph``, what receiver ``rows[e]`` knows of sender ``cols[e]``'s ``signal`` (``position``,
``speed``, ``acceleration``, ``command``, or an intermediate value a law passes on, such as the
compositional ``L1x``).

Beacons (:class:`V2VLink`, :mod:`platoon.comms.link`)
------------------------------------------------------
Every ``beacon_interval_s`` each vehicle broadcasts **one packet** (:class:`Packet`): its
send time ``t_b`` and its own (measured) state, position ``x_b``, speed ``v_b``, acceleration
``a_b``, its last command ``u_b``, and the intermediate values its law computed in that step.
The channel (:mod:`platoon.comms.channel`: bernoulli loss, distance with Nakagami fading or a
table, Gilbert-Elliott bursts, scheduled outages, composed) decides which receivers get it;
a delivered packet arrives ``delay_s`` later.  Each receiver holds, per sender, the newest
packet it received (state per link, receiver and sender) and compensates its age
``tau = t - t_b`` by constant-acceleration prediction:

    x_hat = x_b + v_b tau + a_b tau^2 / 2,      v_hat = v_b + a_b tau,      a_hat = a_b,

so a platoon in steady motion reads its neighbours exactly, however old the last packet is.
Intermediate values (``L1x``, ``xi2^(0)``, ...) are relative quantities and are held as sent.
The age ``tau`` of each follower's newest packet from its predecessor and from the leader
(age of information) is logged every step (:data:`AGE_COLUMNS`); the controllers'
fallback layer (:mod:`controllers.fallback`) switches on it.

Radar
-----
With ``radar = true`` the vehicle directly ahead is measured on board, current and exact (plus
sensor noise): the gap and the relative speed, nothing else.  The predecessor's position and
speed the laws read on that edge are what those two numbers imply, ``x_i + gap_i +
length_{i-1}`` and ``v_i + dv_i``; its acceleration and intermediate values still come by V2V.

Cut-ins (:class:`CutIns`, :mod:`platoon.comms.cutins`)
-------------------------------------------------------
When a stranger (a vehicle not of the platoon) is directly ahead of member ``m`` (the SUMO
plant's ``cut_in`` flag), the graph the laws act on changes for as long as it stays there
(the paper's time-varying Laplacian):

* ``m``'s edge to ``m-1`` is retargeted to the stranger, which the radar measures: ``m``
  reads the position and speed implied by the radar gap and the stranger's speed, so it keeps
  the spacing policy's gap *behind the stranger*; a stranger sends no V2V, so the
  acceleration, command and intermediate values ``m`` reads on that edge are 0, as of a
  leader in steady motion (the stranger is a virtual leader of the members behind it);
* every other edge that crosses the stranger (a leader or look-ahead edge from behind it, a
  backward edge from ahead of it) drops out: the receiver reads its own value, so the edge
  contributes nothing.  Each member still reaches a root (the leader or the stranger), so
  every operator keeps a directed spanning tree;
* when the stranger leaves, the graph is restored.

All of this is explicit state updated once per step (:meth:`V2VLink.begin_step`), so the
protocols remain pure functions of what they receive.
"""

from platoon.comms.build import build_channel, build_link
from platoon.comms.channel import (
    Bernoulli,
    Channel,
    CommonUniforms,
    Distance,
    GilbertElliott,
    Outage,
    Outages,
    gilbert_elliott_theory,
    nakagami_reception,
)
from platoon.comms.cutins import CutInLink, CutIns
from platoon.comms.link import AGE_COLUMNS, RADAR_SIGNALS, STATE_SIGNALS, Packet, V2VLink
from platoon.comms.sensing import Sensing

__all__ = [
    "AGE_COLUMNS",
    "Bernoulli",
    "Channel",
    "CommonUniforms",
    "CutInLink",
    "CutIns",
    "Distance",
    "GilbertElliott",
    "Outage",
    "Outages",
    "Packet",
    "RADAR_SIGNALS",
    "STATE_SIGNALS",
    "Sensing",
    "V2VLink",
    "build_channel",
    "build_link",
    "gilbert_elliott_theory",
    "nakagami_reception",
]
