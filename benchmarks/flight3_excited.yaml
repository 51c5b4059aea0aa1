# flight3 with 40 m legs and short hovers/corner smoothing: the bird swings up to 41-47 deg, so the
# rope's direction seen from the camera changes a lot and separates l from dt_z (issue 14).
base: flight3
name: flight3-excited
path: {line_length: 40.0, hover: 1.0, smoothing: 1.0}
