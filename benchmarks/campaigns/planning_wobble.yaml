# flight2 with the wobble manoeuvre (issue 19): the manoeuvre (23 s: 3 s hover, 20 s of circles)
# plus 30 s of flight2, 12 seeds, the batch. benchmarks/bench_planning.py counts the seeds whose l
# and dt errors are within 1 cm. planning_wobble_markers.yaml: the same with the markers measured
# to 2 mm.
# .venv/bin/fgloc campaign benchmarks/campaigns/planning_wobble.yaml --out runs/planning_wobble --workers 1
name: planning-wobble
scenarios: [../flight2_wobble.yaml]
seeds: {start: 1, count: 12}
duration: 53.0
methods: [batch]
