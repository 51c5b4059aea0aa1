# Prediction against outcome (issue 19): the batch over 12 seeds of 30 s cuts of flight1-3 and the
# agile variant; `fgloc plan` predicts the sigmas these realized errors are compared with
# (benchmarks/bench_planning.py).
# .venv/bin/fgloc campaign benchmarks/campaigns/planning.yaml --out runs/planning --workers 1
name: planning
scenarios: [../flight3_excited.yaml, flight2, flight3, flight1]
seeds: {start: 1, count: 12}
duration: 30
methods: [batch]
