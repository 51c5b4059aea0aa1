# The filter against the smoothers in expectation (issue: orderings stated over seeds, not one flight).
# fgloc campaign benchmarks/campaigns/estimators.yaml --out runs/estimators
name: estimators
scenarios: [flight1, flight2, flight3]
seeds: {start: 1, count: 10}
duration: 30
methods: [ukf, fixed-lag, batch]
bound: true
