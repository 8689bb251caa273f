"""platoon: vehicle-platoon co-simulation on Eclipse SUMO with consensus controllers.

The controller mathematics lives in the separate top-level package :mod:`controllers`;
this package holds the co-simulation: experiment files, plants (ideal, SUMO), sensing and
V2V communication, actuation, logging, analysis, reports, sweeps and the CLI.
"""

__version__ = "0.1.0"
