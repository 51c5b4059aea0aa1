# flight2 with the short wobble (issue 19): 13 s (3 s hover, 10 s of circles) plus 30 s of flight2,
# 12 seeds, the batch (as planning_wobble.yaml, half the circles).
# .venv/bin/fgloc campaign benchmarks/campaigns/planning_wobble_short.yaml --out runs/planning_wobble_short --workers 1
name: planning-wobble-short
scenarios: [../flight2_wobble_short.yaml]
seeds: {start: 1, count: 12}
duration: 43.0
methods: [batch]
