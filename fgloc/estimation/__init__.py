"""The estimation layer: measurements (fixes from conics), the UKF on Lie groups and the factor-graph
smoothers. It imports the base layer and ``factors``; the application layer imports it."""
