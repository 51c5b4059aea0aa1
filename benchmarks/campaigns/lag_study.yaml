# The fixed lag's window: the same flights with 2, 5 and 10 s of lag, beside the UKF.
# fgloc campaign benchmarks/campaigns/lag_study.yaml --out runs/lag_study
name: lag-study
scenarios: [flight1, flight2, flight3]
seeds: {start: 1, count: 3}
duration: 60
methods:
  - ukf
  - {method: fixed-lag, name: fixed-lag-2s, lag: 2.0}
  - {method: fixed-lag, name: fixed-lag-5s, lag: 5.0}
  - {method: fixed-lag, name: fixed-lag-10s, lag: 10.0}
