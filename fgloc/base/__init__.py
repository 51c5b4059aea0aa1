"""The base layer: typed errors, geometry (SO(3), conics, camera, frames) and the flight format.

Nothing here imports any other part of the project; everything else may import it."""
