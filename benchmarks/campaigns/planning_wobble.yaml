# flight2 with the wobble manoeuvre (issue 19): the manoeuvre (23 s: 3 s hover, 20 s of circles)
# plus 30 s of flight2, 12 seeds, the batch; with the markers at 1 cm (flight2's priors) and measured
# to 2 mm. benchmarks/bench_planning.py counts the seeds whose l and dt errors are within 1 cm.
# .venv/bin/fgloc campaign benchmarks/campaigns/planning_wobble.yaml --out runs/planning_wobble --workers 1
name: planning-wobble
scenarios: [../flight2_wobble.yaml, ../flight2_wobble_markers.yaml]
seeds: {start: 1, count: 12}
duration: 53.0
methods: [batch]
