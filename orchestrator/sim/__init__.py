"""Virtual time: one environment, its release policies, links and protocols.

- `environment`: `Environment`, the one loop over what is due (typed events in (time, phase,
  sequence) order), the later-instant check, the release of records, the divergence verdict;
- `events`: the typed events and the `Phase` order of work inside an instant;
- `release`: `Sequential` or `ConservativeParallel`, one readiness rule over footprints;
- `links`: `IdealLinks` or `NetworkLinks`; a message's fate is decided where it is sent;
- `protocols`: a rule mode's handlers, one module each;
- `books`: typed records in, the log and its tallies out;
- `rounds`: the parallelism of a run's events, replayed through the environment.
"""

from .books import DIVERGENCE_FACTOR, Books
from .environment import ClockError, Environment
from .events import Phase
from .links import IdealLinks, NetworkLinks
from .protocols import PROTOCOLS, protocol_for
from .release import RELEASES, ConservativeParallel, Footprint, Sequential
from .rounds import conservative_rounds

__all__ = ["Books", "ClockError", "ConservativeParallel", "DIVERGENCE_FACTOR", "Environment",
           "Footprint", "IdealLinks", "NetworkLinks", "PROTOCOLS", "Phase", "RELEASES", "Sequential",
           "conservative_rounds", "protocol_for"]
