# flight2 with the wobble manoeuvre and the marker centres measured to 2 mm (issue 19): the rope
# length's floor falls from 0.69 to 0.14 cm. As planning_wobble.yaml otherwise.
# .venv/bin/fgloc campaign benchmarks/campaigns/planning_wobble_markers.yaml --out runs/planning_wobble_markers --workers 1
name: planning-wobble-markers
scenarios: [../flight2_wobble_markers.yaml]
seeds: {start: 1, count: 12}
duration: 53.0
methods: [batch]
