# flight2 with a calibration manoeuvre first (issue 19): two left-right cycles of a zig-zag tuned to
# the 7 m pendulum (one cycle per 5.31 s period: radius = speed * period / (4 * 60 deg)), flown at
# 3.5 m/s (bank 15.7 deg); the manoeuvre ends at 14.8 s (3 s hover, 11.8 s of extra flight), then
# flight2's path. tuned_manoeuvre(ZIGZAG, 3.5, 2, 7.0) in fgloc.app.plan.
base: flight2
name: flight2-zigzag
path:
  manoeuvre: {kind: zigzag, radius: 4.435555, angle_deg: 60.0, speed: 3.5, repeats: 2}
