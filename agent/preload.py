"""What an agent process needs, imported once by the forkserver so that each agent forked from it
starts in milliseconds (a fresh interpreter importing numpy + scipy + zenoh takes ~0.5 s).

Importing is all this does: no Zenoh session exists before a fork, each agent opens its own.
"""

import numpy  # noqa: F401
import scipy.linalg  # noqa: F401  (expm)
import zenoh  # noqa: F401

from . import core, process, rules, wire, zenoh_config  # noqa: F401
