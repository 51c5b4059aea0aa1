"""The application layer: the command line and the orchestration of whole runs (compare, demo).

It may import every other layer; nothing imports it."""
