"""GTSAM custom factors with analytic Jacobians, and IMU preintegration helpers."""
