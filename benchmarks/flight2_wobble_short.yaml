# flight2_wobble.yaml with half the circles (issue 19): 5 circles of 0.3 m in 2 s each (10 s of
# extra hover), then flight2's path from 13 s: what the shorter manoeuvre costs in accuracy.
base: flight2
name: flight2-wobble-short
path:
  manoeuvre: {kind: wobble, radius: 0.3, period: 2.0, repeats: 5}
