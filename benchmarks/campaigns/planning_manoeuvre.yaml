# flight2 with the calibration manoeuvre (issue 19): the manoeuvre (14.8 s) plus 30 s of flight2,
# 12 seeds, the batch; benchmarks/bench_planning.py counts the seeds whose l and dt errors are within
# 1 cm and compares them with the plan's prediction.
# .venv/bin/fgloc campaign benchmarks/campaigns/planning_manoeuvre.yaml --out runs/planning_manoeuvre --workers 1
name: planning-manoeuvre
scenarios: [../flight2_zigzag.yaml]
seeds: {start: 1, count: 12}
duration: 44.8
methods: [batch]
