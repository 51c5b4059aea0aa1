"""Raw flight logs to a flight directory: the import spec, readers of real formats (CSV, ROS bags,
PX4 ULog, video timestamps), time bases and angle conventions. A producer of flight directories
like :mod:`fgloc.sim`, knowing only the base (docs/real-flights.md)."""
