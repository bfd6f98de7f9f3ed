# Voluntary disruptions (node drains, upgrades) take at most one planning
# replica at a time: its vehicles are unreachable until it is back (until
# durability lands, issue 7), so two of three must stay up.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: blindspot
  namespace: blindspot
  labels:
    app.kubernetes.io/name: blindspot
    app.kubernetes.io/component: planner
spec:
  minAvailable: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: blindspot
      app.kubernetes.io/component: planner
---
# And one of the two balancers.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: blindspot-haproxy
  namespace: blindspot
  labels:
    app.kubernetes.io/name: blindspot
    app.kubernetes.io/component: balancer
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: blindspot
      app.kubernetes.io/component: balancer
