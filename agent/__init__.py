"""One agent of the swarm: dynamics, observer, trigger rules, wire format and its process."""
