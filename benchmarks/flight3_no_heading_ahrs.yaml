# flight3 (agile) with a bird AHRS that has no usable heading: no magnetometer next to the survey
# sensor and no alignment, so the heading is an unknown offset (90 deg sigma: any initial heading
# error up to ~180 deg) that drifts slowly (Gauss-Markov, 1 h); the tilt is flight3's (0.2 deg).
# The filter starts from this AHRS heading with a 90 deg heading sigma (read from flight.yaml) and
# must recover the heading from the fiducials and the motion. Everything else is flight3.
# Used by benchmarks/manifold_vs_vector.py (condition "no-heading-ahrs").
base: flight3
name: flight3-no-heading-ahrs
ahrs: {heading_deg: 90.0, heading_tau: 3600.0}
