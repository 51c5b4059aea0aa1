# flight3 (agile) with a degraded bird AHRS: no magnetometer usable next to the survey sensor, so the
# heading is gyro-propagated and drifts (15 deg sigma, 60 s Gauss-Markov), and the tilt suffers from
# the slung load's sustained accelerations (2.5 deg sigma, 5 s). Everything else is flight3.
# Used by benchmarks/manifold_vs_vector.py (condition "degraded-ahrs").
base: flight3
name: flight3-degraded-ahrs
ahrs: {roll_pitch_deg: 2.5, tilt_tau: 5.0, heading_deg: 15.0, heading_tau: 60.0, jitter_deg: 0.1}
