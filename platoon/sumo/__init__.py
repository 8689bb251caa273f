"""The SUMO plant: the only package of the project that imports libsumo.

libsumo is imported lazily inside the functions that need it, so ``import platoon`` (and
``import platoon.sumo``) never loads it.

* :mod:`platoon.sumo.setup` - :class:`SumoSetup`, everything the plant needs, validated, and
  :func:`sumo_setup`, how an experiment becomes one;
* :mod:`platoon.sumo.network` - the road: the configuration resolved, the network and the
  route read with sumolib, the lanes chosen (:func:`read_road`);
* :mod:`platoon.sumo.launch` - the generated additional file, the command line, SUMO's
  console captured, ``libsumo.start``;
* :mod:`platoon.sumo.plant` - :class:`SumoPlant`: stepping, the batched read into a
  snapshot, commands and events.
"""

from platoon.sumo.launch import sumo_command, write_additional
from platoon.sumo.network import Road, read_road
from platoon.sumo.plant import SumoPlant, sumo_version
from platoon.sumo.setup import (
    COLLISION_ACTIONS,
    LEADER_MODES,
    NATIVE_CONTROLLERS,
    SumoSetup,
    native_controller,
    sumo_setup,
)

__all__ = [
    "COLLISION_ACTIONS",
    "LEADER_MODES",
    "NATIVE_CONTROLLERS",
    "Road",
    "SumoPlant",
    "SumoSetup",
    "native_controller",
    "read_road",
    "sumo_command",
    "sumo_setup",
    "sumo_version",
    "write_additional",
]
