# The batch against its Cramer-Rao bound over seeds (RMSE/sqrt(CRB) per flight, averaged over seeds),
# with the priors flight.yaml states (the simulator draws its truth from them).
# .venv/bin/python benchmarks/campaign_study.py benchmarks/campaigns/efficiency.yaml --campaign runs/efficiency --workers 2
name: efficiency
scenarios: [flight1, flight2, flight3]
seeds: {start: 1, count: 10}
duration: 30
methods: [batch]
bound: true
