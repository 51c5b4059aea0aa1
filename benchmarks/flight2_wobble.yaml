# flight2 with the wobble calibration manoeuvre first (issue 19): in the 3 s hover, 10 circles of
# 0.3 m radius in 2 s each (faster than the 7 m pendulum's 5.3 s: the UAV tilts by up to 16.8 deg,
# the bird stays nearly still, so the rope sweeps a cone in the camera frame), amplitude under a
# sin^4 envelope; 20 s of extra flight, then flight2's path from 23 s.
base: flight2
name: flight2-wobble
path:
  manoeuvre: {kind: wobble, radius: 0.3, period: 2.0, repeats: 10}
