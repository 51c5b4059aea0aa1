# flight2_wobble.yaml with the marker centres measured on the ground to 2 mm per axis instead of
# 1 cm (issue 19): the bird hangs along its rope (z_L = -rope direction), so the rope length and the
# markers' z are one direction for vision and the rope; only the marker prior separates them.
base: flight2
name: flight2-wobble-markers
path:
  manoeuvre: {kind: wobble, radius: 0.3, period: 2.0, repeats: 10}
priors: {rope_length: 0.03, lever_arm: 0.02, marker_position: 0.002}
